"""Writers and readers of the synthetic sessions (calibration cell and people cell) with their truth."""
