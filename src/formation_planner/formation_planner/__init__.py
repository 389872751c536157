"""Leader-follower potential fields (Eqs. 47-67), the leader mission, and the planner node."""
