"""Zenoh bus: neighbour-state exchange between agents."""
