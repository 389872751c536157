"""The ``fleet`` CLI: scenarios, orchestration, offline simulation, recording, topic tools, reports."""

import fsmc_dynamics  # noqa: F401  (first: it sets the BLAS thread default before numpy loads)
