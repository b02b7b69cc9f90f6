"""The MuJoCo side of the scene: loading the MJCF, placing bodies, and named readouts.

dm_control-style: this wrapper knows bodies, poses and geoms, nothing of episodes, viewpoints
or rewards. All bodies are mocap bodies placed kinematically; `forward` recomputes the world
poses that ray casting reads.

A model holds only the debris it is asked for: the others are deleted from the MJCF spec
before compiling, because `mj_multiRay` visits every geom of the model for every ray (parked
geoms far away still cost about as much as visible ones).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import mujoco
import numpy as np

from sim.catalogue import CATALOGUE, PLATFORM_NAME, POSES, SCENE_PATH, SIDEWAYS, debris_spec

SONAR_GEOM_GROUP = 4
"""MJCF geom group of everything the sonar can see (groups 2 and 3 are visual and collision)."""

_SIDEWAYS_ROLL_DEG = 90.0

_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], dtype=float)
"""The eight corners of the unit box, as fractions of a box's extent (placement reads them every look)."""
_BOX_CORNERS.flags.writeable = False

PLATE_GEOM_NAME = "platform_plate"
"""The turntable's plate geom: the support objects rest on."""


def _shape_platform(spec: mujoco.MjSpec, side_m: float, top_m: float) -> None:
    """Resize the turntable's plate to a square of `side_m` and move the body so its top is at `top_m`."""
    if not side_m > 0 or not top_m > 0:
        raise ValueError(f"plate side and top must be > 0, got {side_m}, {top_m}")
    plate = spec.geom(PLATE_GEOM_NAME)
    half_thickness = float(plate.size[2])
    if top_m < 2 * half_thickness:
        raise ValueError(f"plate top {top_m} m is below the plate's thickness {2 * half_thickness} m")
    shift = top_m - (float(plate.pos[2]) + half_thickness)
    plate.size = [0.5 * side_m, 0.5 * side_m, half_thickness]
    for geom in spec.body(debris_spec(PLATFORM_NAME).body_name).geoms:
        if geom.name == PLATE_GEOM_NAME:
            geom.pos = [geom.pos[0], geom.pos[1], geom.pos[2] + shift]
        elif geom.name == "platform_base":
            # The base stands on the floor and reaches the plate's underside.
            height = max(top_m - 2 * half_thickness, 1e-3)
            geom.size = [geom.size[0], 0.5 * height, 0.0]
            geom.pos = [geom.pos[0], geom.pos[1], 0.5 * height]
        else:
            geom.pos = [geom.pos[0], geom.pos[1], geom.pos[2] + shift]


def yaw_quat(yaw_deg: float) -> np.ndarray:
    half = math.radians(yaw_deg) / 2
    return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def pitch_quat(pitch_deg: float) -> np.ndarray:
    """Rotation about +y; a positive angle tips +x downwards."""
    half = math.radians(pitch_deg) / 2
    return np.array([math.cos(half), 0.0, math.sin(half), 0.0])


def roll_quat(roll_deg: float) -> np.ndarray:
    half = math.radians(roll_deg) / 2
    return np.array([math.cos(half), math.sin(half), 0.0, 0.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    product = np.empty(4)
    mujoco.mju_mulQuat(product, a, b)
    return product


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, quat)
    return matrix.reshape(3, 3)


def _scale_body(body: mujoco.MjsBody, scale: float) -> None:
    """Scale every geom of a (primitive-only) debris body uniformly about the body origin."""
    if not scale > 0:
        raise ValueError(f"debris scale must be > 0, got {scale}")
    for geom in body.geoms:
        geom.size = geom.size * scale
        geom.pos = geom.pos * scale
        if np.all(np.isfinite(geom.fromto)):
            geom.fromto = geom.fromto * scale


class FlsPhysics:
    """The compiled scene: a UUV with a tilted sonar head, a seafloor, and the named debris.

    Args:
        sonar_tilt_deg: downward pitch of the sonar head relative to the UUV's body axis.
        debris_names: catalogue objects to keep in the model (the rest are left out).
        scene_path: the MJCF to load (the packaged scene by default).
        debris_scale: uniform size factor per object (missing objects keep their MJCF size).
        plate: (side, top height) of the turntable plate in metres (None: the MJCF's).
    """

    def __init__(
        self,
        sonar_tilt_deg: float,
        debris_names: Sequence[str],
        scene_path: Path = SCENE_PATH,
        debris_scale: Mapping[str, float] | None = None,
        plate: tuple[float, float] | None = None,
    ) -> None:
        keep = set(debris_names)
        for name in keep:
            debris_spec(name)
        spec = mujoco.MjSpec.from_file(str(scene_path))
        for entry in CATALOGUE:
            if entry.name not in keep:
                spec.delete(spec.body(entry.body_name))
        for name, scale in (debris_scale or {}).items():
            if name not in keep:
                raise ValueError(f"debris_scale names {name!r}, which is not among the debris {sorted(keep)}")
            _scale_body(spec.body(debris_spec(name).body_name), scale)
        if plate is not None and PLATFORM_NAME in keep:
            _shape_platform(spec, *plate)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.sonar_tilt_deg = float(sonar_tilt_deg)
        self.uuv_body_id = self._id(mujoco.mjtObj.mjOBJ_BODY, "uuv")
        self.sonar_site_id = self._id(mujoco.mjtObj.mjOBJ_SITE, "sonar")
        self.sonar_mount_body_id = self._id(mujoco.mjtObj.mjOBJ_BODY, "sonar_mount")
        self.seafloor_geom_id = self._id(mujoco.mjtObj.mjOBJ_GEOM, "seafloor")
        # The tilt goes on the mount body: kinematics reads body_quat, while a site's own quat may be
        # skipped when the compiler marks it as sharing its body's frame.
        self.model.body_quat[self.sonar_mount_body_id] = pitch_quat(self.sonar_tilt_deg)

        self._debris_body_ids = {
            entry.name: self._id(mujoco.mjtObj.mjOBJ_BODY, entry.body_name) for entry in CATALOGUE if entry.name in keep
        }
        self._debris_geom_ids = {
            name: np.flatnonzero(self.model.geom_bodyid == body_id) for name, body_id in self._debris_body_ids.items()
        }
        self._standing_bounds = {name: self._body_frame_bounds(name) for name in self._debris_body_ids}
        self.plate_geom_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, PLATE_GEOM_NAME)
        self._heights: dict[tuple[str, str], float] = {}
        mujoco.mj_forward(self.model, self.data)
        # The sonar site's offset in the UUV frame, after the tilt (fixed for the model's life).
        self._sonar_offset_in_uuv = self._site_offset_in_uuv()

    def _id(self, kind: mujoco.mjtObj, name: str) -> int:
        index = mujoco.mj_name2id(self.model, kind, name)
        if index < 0:
            raise ValueError(f"the scene has no {kind.name} named {name!r}")
        return index

    def _mocap_index(self, body_id: int) -> int:
        return int(self.model.body_mocapid[body_id])

    def _body_frame_bounds(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (low, high corners) of an object's geoms in its body frame."""
        corners = []
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        for geom in self._debris_geom_ids[name]:
            centre, half = self.model.geom_aabb[geom, :3], self.model.geom_aabb[geom, 3:]
            local = centre + signs * half
            corners.append(local @ quat_to_matrix(self.model.geom_quat[geom]).T + self.model.geom_pos[geom])
        points = np.concatenate(corners)
        return points.min(axis=0), points.max(axis=0)

    def _site_offset_in_uuv(self) -> np.ndarray:
        uuv_rotation = self.data.xmat[self.uuv_body_id].reshape(3, 3)
        return uuv_rotation.T @ (self.data.site_xpos[self.sonar_site_id] - self.data.xpos[self.uuv_body_id])

    # ----- placement -------------------------------------------------------------------------

    def debris_orientation(self, name: str, yaw_deg: float, pose: str) -> np.ndarray:
        """World quaternion of an object at `yaw_deg` in `pose` (standing, or rolled sideways)."""
        debris_spec(name)
        if pose not in POSES:
            raise ValueError(f"pose must be one of {POSES}, got {pose!r}")
        quat = yaw_quat(yaw_deg)
        if pose == SIDEWAYS:
            quat = quat_multiply(quat, roll_quat(_SIDEWAYS_ROLL_DEG))
        return quat

    def debris_world_bounds(self, name: str, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the object's body-frame box rotated by `quat`, relative to the body origin."""
        low, high = self._standing_bounds[name]
        corners = (low + _BOX_CORNERS * (high - low)) @ quat_to_matrix(quat).T
        return corners.min(axis=0), corners.max(axis=0)

    def place_debris(self, name: str, xy_m: np.ndarray, yaw_deg: float, pose: str, support_height_m: float) -> None:
        """Rest an object, centred over `xy_m`, with its lowest point at `support_height_m` (0 = seafloor)."""
        quat = self.debris_orientation(name, yaw_deg, pose)
        low, high = self.debris_world_bounds(name, quat)
        centre = 0.5 * (low + high)
        mocap = self._mocap_index(self._debris_body_ids[name])
        # Centre the bounding box over `xy_m`: a rolled object's body origin is no longer under it.
        self.data.mocap_pos[mocap] = [xy_m[0] - centre[0], xy_m[1] - centre[1], support_height_m - low[2]]
        self.data.mocap_quat[mocap] = quat

    def place_sonar(self, sonar_position_m: np.ndarray, heading_deg: float) -> None:
        """Put the UUV so that its sonar head sits at `sonar_position_m`, nose along `heading_deg`."""
        quat = yaw_quat(heading_deg)
        mocap = self._mocap_index(self.uuv_body_id)
        self.data.mocap_pos[mocap] = np.asarray(sonar_position_m) - quat_to_matrix(quat) @ self._sonar_offset_in_uuv
        self.data.mocap_quat[mocap] = quat

    def forward(self) -> None:
        """Recompute world poses after placement (kinematics only: nothing here moves by itself)."""
        mujoco.mj_kinematics(self.model, self.data)

    # ----- readouts --------------------------------------------------------------------------

    @property
    def sonar_position(self) -> np.ndarray:
        return self.data.site_xpos[self.sonar_site_id].copy()

    @property
    def sonar_rotation(self) -> np.ndarray:
        """Sensor-to-world rotation (columns: the sonar's forward, port and up axes in the world)."""
        return self.data.site_xmat[self.sonar_site_id].reshape(3, 3).copy()

    def debris_position(self, name: str) -> np.ndarray:
        return self.data.xpos[self._debris_body_ids[name]].copy()

    def debris_geom_ids(self, name: str) -> np.ndarray:
        return self._debris_geom_ids[name]

    def debris_body_id(self, name: str) -> int:
        return self._debris_body_ids[name]

    @property
    def platform_top_m(self) -> float:
        """Height of the turntable plate's top above the platform body's origin (what objects rest on)."""
        if self.plate_geom_id < 0:
            raise ValueError("this model has no turntable plate")
        return float(self.model.geom_pos[self.plate_geom_id][2] + self.model.geom_size[self.plate_geom_id][2])

    def debris_height_m(self, name: str, pose: str) -> float:
        """Height of the object's bounding box when resting in `pose` (yaw does not change it)."""
        key = (name, pose)
        if key not in self._heights:
            low, high = self.debris_world_bounds(name, self.debris_orientation(name, 0.0, pose))
            self._heights[key] = float(high[2] - low[2])
        return self._heights[key]
