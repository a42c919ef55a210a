"""The simulated world: real ball-state sources and the physics stub's pure parts."""
