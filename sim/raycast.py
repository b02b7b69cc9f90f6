"""Ray casting for the sonar: one `mj_multiRay` call over every ray of a `SonarConfig`.

Each cast rotates the sensor-frame ray directions into the world, intersects them with the
sonar-visible geoms (the UUV excluded) and hands back `RayHits` with normals in the sensor frame.
The rotations are `cv2.transform` calls (one SIMD pass, no BLAS: numpy's BLAS thread pool would
otherwise wake for a (rays x 3) @ (3 x 3) product and spin beside mj_multiRay on the same cores).
`cast` has mj_multiRay write into fresh arrays that `RayHits` then owns, so nothing is copied.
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
        self._world_directions = np.empty((num_rays, 3))
        self._distance = np.empty(num_rays)
        self._geom_id = np.empty(num_rays, dtype=np.int32)
        self._world_normal = np.empty((num_rays, 3))
        self._origin = np.empty(3)

    def aim(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Set the rays' origin and rotate them into the world (rotation: sensor to world)."""
        self._origin[:] = position
        cv2.transform(
            self._sensor_directions,
            np.asarray(rotation, dtype=np.float64),
            dst=self._world_directions.reshape(-1, 1, 3),
        )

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

    def cast(self, position: np.ndarray, rotation: np.ndarray) -> RayHits:
        """First hit of every ray from a sonar at `position` with sensor-to-world `rotation`."""
        self.aim(position, rotation)
        num_rays = self.config.num_rays
        distance = np.empty(num_rays)
        geom_id = np.empty(num_rays, dtype=np.int32)
        self._multi_ray(distance, geom_id, self._world_normal)
        # Sensor-frame normal: rotation^T applied to each world normal.
        normal = cv2.transform(self._world_normal.reshape(-1, 1, 3), np.ascontiguousarray(rotation.T, dtype=np.float64))
        return RayHits(distance_m=distance, normal=normal.reshape(num_rays, 3), geom_id=geom_id)
