"""Multi-camera calibration: boards, detection, intrinsics, the pair graph, bundle adjustment, metrics."""
