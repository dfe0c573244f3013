"""corridor_safe.shields (stage package; see DESIGN.md)."""
