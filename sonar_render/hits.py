"""`RayHits`: what the ray caster hands the image formation, and nothing more.

This is the boundary between the physics side (anything that can intersect rays with a scene,
here MuJoCo in ``sim/``) and the sonar side (``sonar_render``), which never sees the scene.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class RayHits:
    """First intersection of every ray of a `SonarConfig`, in its ray order.

    distance_m: (num_rays,) float, metres to the first surface; negative where the ray hit nothing.
    normal:     (num_rays, 3) float, unit surface normal at the hit in the sensor frame, pointing
                out of the surface (towards the sensor for a surface that faces it).
    geom_id:    (num_rays,) int, id of the surface hit (an index into the caller's per-surface
                reflectivity and label tables); negative where the ray hit nothing.
    """

    distance_m: np.ndarray
    normal: np.ndarray
    geom_id: np.ndarray

    def __post_init__(self) -> None:
        num_rays = self.distance_m.shape[0]
        if self.distance_m.shape != (num_rays,):
            raise ValueError(f"RayHits.distance_m must be 1-D, got shape {self.distance_m.shape}")
        if self.normal.shape != (num_rays, 3):
            raise ValueError(f"RayHits.normal must have shape ({num_rays}, 3), got {self.normal.shape}")
        if self.geom_id.shape != (num_rays,):
            raise ValueError(f"RayHits.geom_id must have shape ({num_rays},), got {self.geom_id.shape}")

    @property
    def num_rays(self) -> int:
        return self.distance_m.shape[0]
