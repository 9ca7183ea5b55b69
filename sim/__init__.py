"""Simulated MAVLink 2 vehicles (a pool of unicycle autopilots); independent of gcs."""
