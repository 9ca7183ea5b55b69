"""Closed-form Dubins planning, circular obstacles and the formation reference (Sec. 4.3-4.4)."""
