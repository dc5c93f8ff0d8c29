"""The view-selection inspector and its served page: per-frame views, probabilities, timeline, camera health,
the pictures' tile route."""
