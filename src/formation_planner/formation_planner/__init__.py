"""Leader-follower potential fields (Eqs. 47-67), the leader mission, and the planner node."""

import fsmc_dynamics  # noqa: F401  (first: it sets the BLAS thread default before numpy loads)
