"""Learned models: the small networks (no file IO), the junction-point calibration and the load
model."""
