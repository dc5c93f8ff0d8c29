"""Synthetic cells with known truth: the calibration cell, its renderer, and the people cell."""
