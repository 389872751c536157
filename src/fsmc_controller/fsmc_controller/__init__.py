"""Fractional operators, the FSMC + PD control law and GA tuning (pure), plus the controller node."""

import fsmc_dynamics  # noqa: F401  (first: it sets the BLAS thread default before numpy loads)
