"""People widgets: the view-selection inspector, zone editing and labeling, agreement, the served pages."""
