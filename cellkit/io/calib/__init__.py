"""Files of a calibration session: the session reader, detection and its cache, the review session and its decision store."""
