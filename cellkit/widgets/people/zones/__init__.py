"""Zones and labels: the zone editor, the frame labeler, agreement, the annotators' served page."""
