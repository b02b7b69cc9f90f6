"""The episode protocol's fixed geometry and conditions (GUIDE, "Evaluation protocol").

One home for what every part of the project agrees on: how many viewpoints the circle has, how
far apart they are, its radius, the stop action's index and the evaluation conditions.
"""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class Condition:
    """How the looks of an episode are degraded."""

    perturbed_probability: float = 0.0
    """Share of episodes whose every look gets the GUIDE's perturbation (occlusion 10-30% of the
    image with probability 0.5, jitter)."""
    arc_probability: float = 0.0
    """Share of episodes (among those not perturbed) with a persistent occluded arc: every look
    from a viewpoint inside the arc gets the large occluder and jitter, the others are clean."""

    def __post_init__(self) -> None:
        for name in ("perturbed_probability", "arc_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")


CONDITIONS = {
    "clean": Condition(),
    "perturbed": Condition(perturbed_probability=1.0),
    "occluded_arc": Condition(arc_probability=0.5),
}
"""Evaluation conditions (GUIDE, "Evaluation protocol")."""
TRAINING_CONDITION = Condition(perturbed_probability=1.0 / 3.0, arc_probability=0.5)
"""The mix PPO policies and the fusion model are trained on: a third of the episodes perturbed,
a third with an occluded arc, a third clean (one policy serves every condition)."""

OCCLUDED_ARC_DEG = (90.0, 135.0)
"""Width range of the occluded arc of the viewpoint circle (uniform; placed uniformly)."""
OCCLUDED_ARC_AREA = (0.40, 0.60)
"""Share of the object's area (bounding box of its bright returns) the arc's occluder covers."""


def viewpoints_in_arc(start_deg: float, width_deg: float) -> tuple[bool, ...]:
    """Per viewpoint k: does its angle 45 k lie in the arc [start, start + width) (mod 360)?"""
    if not 0.0 < width_deg < 360.0:
        raise ValueError(f"arc width must lie in (0, 360), got {width_deg}")
    return tuple(bool(((VIEWPOINT_SPACING_DEG * k - start_deg) % 360.0) < width_deg) for k in range(NUM_VIEWPOINTS))
