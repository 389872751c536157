"""``python -m fleet_bringup.bench``: ``make bench``."""
from fleet_bringup.bench.speed_bench import main

raise SystemExit(main())
