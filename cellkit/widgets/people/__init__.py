"""People widgets: `views/` (the view-selection inspector and its page), `zones/` (zone editing, labeling by a
team, agreement, their page) and, shared, the 3-D skeleton view (`skeleton_view`, drawn by `_orbit_sketch`)."""
