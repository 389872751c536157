"""Reading a run: the metrics of metrics.json, the figures, the animation, the report
that writes them, and the formation study that flies every reference method."""
