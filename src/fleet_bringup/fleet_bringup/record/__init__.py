"""What a run keeps: the run record in memory (``run_record``), its building from the
monitor's or the nodes' data (``record_builder``), the rosbag2 recorder and the ``fleet bag``
verbs (``bag_recorder``, ``bags``)."""
