"""Ball physics shared by the tracker, the planner and the simulator (world frame, SI units)."""
