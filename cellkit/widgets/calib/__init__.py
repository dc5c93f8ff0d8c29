"""Calibration review widgets: frame curation, corners, reprojection, the pair graph, the 3-D rig, the served pages."""
