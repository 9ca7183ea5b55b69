"""Formation geometry, gain design and the hybrid control law (paper Sec. 4.1-4.2)."""
