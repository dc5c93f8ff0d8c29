"""Files of the cell's other sensors: robot pose CSVs, depth frames and their [depth] configuration, the hand_eye and depth entries of the calibration file."""
