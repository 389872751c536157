"""Measuring the fleet: ``make bench`` (``speed_bench``), the host calibration it scales by,
``make realtime-check`` and ``make latency-check``. ``python -m fleet_bringup.bench`` runs the bench."""
