"""Sonar geometry and image formation (numpy/OpenCV only; never imports mujoco or torch)."""
