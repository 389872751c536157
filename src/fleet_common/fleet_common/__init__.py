"""What every package of the fleet shares: the compiled-kernel decorator and validation
errors, the simulation clock and lockstep bookkeeping, the model state as Odometry
numbers, message builders and their wire format, and the ROS plumbing of the nodes
(``qos``, ``publishers``, ``start_gate``, ``diagnostics``, ``graph_watch``,
``dds_profile``, ``node_main``, the ``executor``).

Pure modules (``jit``, ``validation``, ``timing``, ``lockstep``, ``state_odometry``,
``process_setup``) import without rclpy; the ROS plumbing, ``messages``
and ``wire`` need it. Importing the package does nothing else: a process calls
:func:`fleet_common.process_setup.prepare_process` itself, first.
"""
