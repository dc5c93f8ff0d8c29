"""Panel Viewer components, one per file."""
