"""Pure computation on numpy arrays: no Panel, no file paths, no printing."""
