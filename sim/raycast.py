"""Ray casting for the sonar: one `mj_multiRay` call over every ray of a `SonarConfig`.

Buffers are allocated once per caster; each cast rotates the sensor-frame ray directions into
the world, intersects them with the sonar-visible geoms (the UUV excluded) and hands back
`RayHits` with normals in the sensor frame.
"""

from __future__ import annotations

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
        self._world_directions = np.empty((num_rays, 3))
        self._distance = np.empty(num_rays)
        self._geom_id = np.empty(num_rays, dtype=np.int32)
        self._world_normal = np.empty((num_rays, 3))
        self._origin = np.empty(3)

    def aim(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Set the rays' origin and rotate them into the world (rotation: sensor to world)."""
        self._origin[:] = position
        np.matmul(self.config.ray_directions, rotation.T, out=self._world_directions)

    def intersect(self) -> None:
        """The bare `mj_multiRay` over the aimed rays, into the preallocated buffers."""
        mujoco.mj_multiRay(
            m=self.model,
            d=self.data,
            pnt=self._origin,
            vec=self._world_directions.reshape(-1),
            geomgroup=self._geom_groups,
            flg_static=1,
            bodyexclude=self.exclude_body_id,
            geomid=self._geom_id,
            dist=self._distance,
            normal=self._world_normal.reshape(-1),
            nray=self.config.num_rays,
            cutoff=self.config.range_max_m,
        )

    def cast(self, position: np.ndarray, rotation: np.ndarray) -> RayHits:
        """First hit of every ray from a sonar at `position` with sensor-to-world `rotation`."""
        self.aim(position, rotation)
        self.intersect()
        # Copies: the buffers are overwritten by the next cast.
        return RayHits(
            distance_m=self._distance.copy(),
            normal=self._world_normal @ rotation,
            geom_id=self._geom_id.copy(),
        )
