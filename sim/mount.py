"""Where the sonar sits relative to the target by default: one home for the mount's geometry,
importable without MuJoCo."""

DEFAULT_SONAR_TILT_DEG = 20.0
"""Downward pitch of the sonar head below the UUV's body axis."""
DEFAULT_STANDOFF_M = 3.0
"""Horizontal distance from the sonar to the turntable centre, as in the real recordings."""
