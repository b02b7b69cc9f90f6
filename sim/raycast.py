"""Ray casting for the sonar: one `mj_multiRay` call over every ray of a `SonarConfig`.

Each cast rotates the sensor-frame ray directions into the world, intersects them with the
sonar-visible geoms (the UUV excluded) and hands back `RayHits` with normals in the sensor frame.
The rotations are `cv2.transform` calls (one SIMD pass, no BLAS: numpy's BLAS thread pool would
otherwise wake for a (rays x 3) @ (3 x 3) product and spin beside mj_multiRay on the same cores).
`cast` has mj_multiRay write into fresh arrays that `RayHits` then owns, so nothing is copied.

Elevation jitter (`SonarConfig.elevation_jitter`): given a generator, `cast` moves every ray to a
uniformly random elevation inside its own elevation slice, by a first-order step along its
elevation tangent (the slice is 0.2 deg wide, so the step's second-order error is below 1e-5 of the
direction). Each ray still carries its slice's share of the beam's energy, so the expected image is
the integral over the slice, and an object thinner than the ray spacing is hit in proportion to the
part of the slice it covers, frame by frame, instead of always or never.

`cast_subset` casts some of the last cast's rays again (same directions) from any origin, with
another body excluded: what lies behind a thin-shelled object, or the mirror-image rays of a bounce
off the support.
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from sonar_render import RayHits, SonarConfig


class SonarRayCaster:
    """Casts a sonar's rays through a MuJoCo model.

    Args:
        model, data: the compiled scene and its state (poses must be current: call mj_kinematics).
        config: the sonar whose rays to cast; rays further than range_max_m are not followed.
        geom_group: the one MJCF geom group the sonar sees.
        exclude_body_id: a body whose geoms are never hit (the vehicle carrying the sonar).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        config: SonarConfig,
        geom_group: int,
        exclude_body_id: int,
    ) -> None:
        self.model, self.data, self.config = model, data, config
        self.exclude_body_id = int(exclude_body_id)
        self._geom_groups = np.zeros(mujoco.mjNGROUP, dtype=np.uint8)
        self._geom_groups[geom_group] = 1
        num_rays = config.num_rays
        self._sensor_directions = np.ascontiguousarray(config.ray_directions, dtype=np.float64).reshape(-1, 1, 3)
        self._jitter_step = np.ascontiguousarray(
            config.ray_elevation_tangents * np.radians(config.elevation_spacing_deg), dtype=np.float64
        ).reshape(-1, 1, 3)
        self._jittered = np.empty_like(self._sensor_directions)
        self._world_directions = np.empty((num_rays, 3))
        self._distance = np.empty(num_rays)
        self._geom_id = np.empty(num_rays, dtype=np.int32)
        self._world_normal = np.empty((num_rays, 3))
        self._origin = np.empty(3)

    def aim(self, position: np.ndarray, rotation: np.ndarray, rng: np.random.Generator | None = None) -> None:
        """Set the rays' origin and rotate them into the world (rotation: sensor to world); with a
        generator and `SonarConfig.elevation_jitter`, jitter each ray inside its elevation slice."""
        self._origin[:] = position
        directions = self._sensor_directions
        if rng is not None and self.config.elevation_jitter:
            offsets = rng.random(self.config.num_rays)
            offsets -= 0.5
            # One offset per coordinate: a contiguous product is faster than numpy's broadcast over 3,
            # and cv2.merge interleaves the three copies faster than np.repeat.
            np.multiply(self._jitter_step, cv2.merge((offsets, offsets, offsets)).reshape(-1, 1, 3), out=self._jittered)
            directions = np.add(self._jittered, self._sensor_directions, out=self._jittered)
        cv2.transform(
            directions,
            np.asarray(rotation, dtype=np.float64),
            dst=self._world_directions.reshape(-1, 1, 3),
        )

    @property
    def origin(self) -> np.ndarray:
        """The origin of the last aimed rays (world frame; a view, do not modify)."""
        return self._origin

    @property
    def world_directions(self) -> np.ndarray:
        """(num_rays, 3) directions of the last aimed rays in the world (a view, do not modify)."""
        return self._world_directions

    def cast_subset(
        self, rays: np.ndarray, origin: np.ndarray, directions: np.ndarray, exclude_body_id: int, cutoff_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit of `directions` (world, (n, 3)) from `origin`, `exclude_body_id`'s geoms excluded.

        `rays` only sizes the call (the rays' indices in the config); returns (distance (n,), geom
        id (n,), world normal (n, 3)), distance -1 and geom -1 where nothing is hit before `cutoff_m`.
        """
        count = int(np.asarray(rays).shape[0])
        distance = np.empty(count)
        geom_id = np.empty(count, dtype=np.int32)
        normal = np.empty((count, 3))
        if count:
            mujoco.mj_multiRay(
                m=self.model,
                d=self.data,
                pnt=np.ascontiguousarray(origin, dtype=np.float64),
                vec=np.ascontiguousarray(directions, dtype=np.float64).reshape(-1),
                geomgroup=self._geom_groups,
                flg_static=1,
                bodyexclude=int(exclude_body_id),
                geomid=geom_id,
                dist=distance,
                normal=normal.reshape(-1),
                nray=count,
                cutoff=float(cutoff_m),
            )
        return distance, geom_id, normal

    def intersect(self) -> None:
        """The bare `mj_multiRay` over the aimed rays, into the caster's own buffers."""
        self._multi_ray(self._distance, self._geom_id, self._world_normal)

    def _multi_ray(self, distance: np.ndarray, geom_id: np.ndarray, world_normal: np.ndarray) -> None:
        mujoco.mj_multiRay(
            m=self.model,
            d=self.data,
            pnt=self._origin,
            vec=self._world_directions.reshape(-1),
            geomgroup=self._geom_groups,
            flg_static=1,
            bodyexclude=self.exclude_body_id,
            geomid=geom_id,
            dist=distance,
            normal=world_normal.reshape(-1),
            nray=self.config.num_rays,
            cutoff=self.config.range_max_m,
        )

    def cast(self, position: np.ndarray, rotation: np.ndarray, rng: np.random.Generator | None = None) -> RayHits:
        """First hit of every ray from a sonar at `position` with sensor-to-world `rotation` (rays
        jittered in elevation when a generator is given and the config asks for it)."""
        self.aim(position, rotation, rng)
        num_rays = self.config.num_rays
        distance = np.empty(num_rays)
        geom_id = np.empty(num_rays, dtype=np.int32)
        self._multi_ray(distance, geom_id, self._world_normal)
        # Sensor-frame normal: rotation^T applied to each world normal.
        normal = cv2.transform(self._world_normal.reshape(-1, 1, 3), np.ascontiguousarray(rotation.T, dtype=np.float64))
        return RayHits(distance_m=distance, normal=normal.reshape(num_rays, 3), geom_id=geom_id)
