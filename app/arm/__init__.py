"""The arm: kinematics (pinocchio), waiting posture, strike trajectories."""
