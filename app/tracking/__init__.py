"""Ball tracking: the Kalman filter on the flight model and the hitting-plane prediction."""
