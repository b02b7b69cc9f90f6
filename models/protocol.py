"""The episode protocol's fixed geometry and conditions (GUIDE, "Evaluation protocol").

One home for what every part of the project agrees on: how many viewpoints the circle has, how
far apart they are, its radius, the stop action's index and the evaluation conditions.
"""

from __future__ import annotations

NUM_VIEWPOINTS = 8
"""Viewpoints on the circle, 45 degrees apart (two sectors of the split, so parity is kept)."""
VIEWPOINT_SPACING_DEG = 360.0 / NUM_VIEWPOINTS
STOP_ACTION = NUM_VIEWPOINTS
"""Action index of "stop and declare"; actions 0..NUM_VIEWPOINTS-1 move to a viewpoint."""
VIEWPOINT_RADIUS_M = 3.0
"""Radius of the viewpoint circle: the ARIS images the target from a few metres."""


def viewpoint_angle_deg(index: int) -> float:
    """Azimuth of viewpoint `index` relative to viewpoint 0."""
    if not 0 <= index < NUM_VIEWPOINTS:
        raise ValueError(f"viewpoint index must lie in [0, {NUM_VIEWPOINTS}), got {index}")
    return VIEWPOINT_SPACING_DEG * index


CONDITIONS = {"clean": 0.0, "perturbed": 1.0}
"""Evaluation condition -> share of episodes with perturbed looks (the GUIDE's occlusion and
jitter on every look of such an episode)."""
