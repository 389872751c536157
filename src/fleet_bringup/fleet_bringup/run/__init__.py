"""A run of the fleet: the processes it starts (plan, lifecycle, container), their start-up
and supervision, the run's monitor, the node parameters handed to them, and a run split over
two network namespaces (``two_hosts``)."""
