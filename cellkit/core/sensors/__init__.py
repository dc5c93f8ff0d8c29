"""The cell's other sensors, calibrated against the cameras: robot hand-eye and the depth channel of RGB-D cameras."""
