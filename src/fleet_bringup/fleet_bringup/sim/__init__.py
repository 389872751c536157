"""The offline simulator: the same equations as the nodes, in one process, tick for tick
(``offline``), and the continuous-time reference run (``continuous``)."""
