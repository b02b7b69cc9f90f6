"""Perception: dataset readers, split protocol, preprocessing, CNN, calibration, orientation, belief."""
