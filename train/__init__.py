"""corridor_safe.train (stage package; see DESIGN.md)."""
