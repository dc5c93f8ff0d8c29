"""Files <-> objects: sessions, calibration files, keypoint files, the annotation store."""
