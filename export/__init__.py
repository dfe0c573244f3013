"""corridor_safe.export (stage package; see DESIGN.md)."""
