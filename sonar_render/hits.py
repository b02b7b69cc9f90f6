"""`RayHits` and `EchoPaths`: what the ray caster hands the image formation, and nothing more.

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
    reflectivity_factor: (num_rays,) float >= 0 or None, factor on the hit surface's reflectivity
                where it varies over the surface (a texture); None: 1 for every ray.
    """

    distance_m: np.ndarray
    normal: np.ndarray
    geom_id: np.ndarray
    reflectivity_factor: np.ndarray | None = None

    def __post_init__(self) -> None:
        num_rays = self.distance_m.shape[0]
        if self.distance_m.shape != (num_rays,):
            raise ValueError(f"RayHits.distance_m must be 1-D, got shape {self.distance_m.shape}")
        if self.normal.shape != (num_rays, 3):
            raise ValueError(f"RayHits.normal must have shape ({num_rays}, 3), got {self.normal.shape}")
        if self.geom_id.shape != (num_rays,):
            raise ValueError(f"RayHits.geom_id must have shape ({num_rays},), got {self.geom_id.shape}")
        factor = self.reflectivity_factor
        if factor is not None:
            if factor.shape != (num_rays,):
                raise ValueError(f"RayHits.reflectivity_factor must have shape ({num_rays},), got {factor.shape}")
            if not (np.all(np.isfinite(factor)) and np.all(factor >= 0)):
                raise ValueError("RayHits.reflectivity_factor must be finite and >= 0")

    @property
    def num_rays(self) -> int:
        return self.distance_m.shape[0]


@dataclasses.dataclass(frozen=True)
class EchoPaths:
    """Echoes that travel other paths than a ray's first hit and straight back: through thin shells
    (a back wall, the water inside, the support seen through the object), or via a bounce off the
    support (the object-support double bounce). Each echo is carried by one ray of the
    `SonarConfig`, whose transmit energy and footprint it uses.

    ray_index:  (n,) int, the ray (in `SonarConfig` ray order) whose energy the path carries.
    range_m:    (n,) float, apparent range: half the round-trip path length.
    normal:     (n, 3) float, unit normal of the scattering surface in the sensor frame, facing the
                arriving wave (a back wall's inner side faces the sensor).
    geom_id:    (n,) int, the scattering surface (index into the per-surface tables), >= 0.
    path_gain:  (n,) float >= 0, intensity factor of the path beyond the scatterer's own
                reflectivity (wall transmissions, the support's specular reflection, ...).
    incident:   (n, 3) float or None, unit direction the wave travels as it reaches the scatterer
                (None: the ray's own direction, i.e. straight from the sensor).
    scattered:  (n, 3) float or None, unit direction from the scatterer to the sensor (None: back
                along the ray). With both None the echo is monostatic, like a first hit.
    beam:       (n,) int or None, the receive beam (image column) the echo arrives in (None: the
                ray's own beam).
    extent_m:   (n,) float or None, range extent the echo is spread over evenly, centred on
                range_m (a volume echo between two walls); None or 0: a surface echo.
    """

    ray_index: np.ndarray
    range_m: np.ndarray
    normal: np.ndarray
    geom_id: np.ndarray
    path_gain: np.ndarray
    incident: np.ndarray | None = None
    scattered: np.ndarray | None = None
    beam: np.ndarray | None = None
    extent_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        count = self.ray_index.shape[0]
        for name in ("ray_index", "range_m", "geom_id", "path_gain", "beam", "extent_m"):
            value = getattr(self, name)
            if value is not None and value.shape != (count,):
                raise ValueError(f"EchoPaths.{name} must have shape ({count},), got {value.shape}")
        for name in ("normal", "incident", "scattered"):
            value = getattr(self, name)
            if value is not None and value.shape != (count, 3):
                raise ValueError(f"EchoPaths.{name} must have shape ({count}, 3), got {value.shape}")
        if (self.incident is None) != (self.scattered is None):
            raise ValueError("EchoPaths.incident and EchoPaths.scattered must be given together")
        if count and np.any(self.path_gain < 0):
            raise ValueError("EchoPaths.path_gain must be >= 0")

    @property
    def count(self) -> int:
        return self.ray_index.shape[0]
