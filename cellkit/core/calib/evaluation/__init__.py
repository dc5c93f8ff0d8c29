"""Judging a calibration: errors against known truth (accuracy), board rigidity, held-out sets."""
