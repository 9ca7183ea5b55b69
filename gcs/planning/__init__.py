"""Closed-form Dubins planning, obstacles (circles, polygons, a roadmap round them) and the
formation reference (Sec. 4.3-4.4)."""
