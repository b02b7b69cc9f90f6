"""The 3D world of an episode as rerun primitives: the debris, the turntable, the UUV at every
viewpoint and the sonar's field of view, laid out with the simulator's own scene."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from models.protocol import NUM_VIEWPOINTS, VIEWPOINT_SPACING_DEG
from sim.catalogue import DEBRIS_NAMES, PLATFORM_NAME, POSES, STANDING
from sim.physics import FlsPhysics
from sim.mount import DEFAULT_SONAR_TILT_DEG
from sim.scene import SonarScene
from sonar_render import SonarConfig

ARC_SAMPLES_PER_DEG = 0.5
"""Points per degree of the drawn path arcs."""


@dataclass(frozen=True)
class Primitives:
    """MuJoCo geoms of one entity as rerun primitives, in that entity's frame."""

    kinds: tuple[str, ...]
    """Per geom: boxes, ellipsoids, cylinders or capsules (see _GEOM_KINDS)."""
    centres: np.ndarray
    """(G, 3) geom centres."""
    quaternions_xyzw: np.ndarray
    """(G, 4) geom orientations."""
    sizes: np.ndarray
    """(G, 3) MuJoCo ``geom_size`` (half sizes, or radius and half length)."""
    colors: np.ndarray
    """(G, 4) uint8 RGBA."""


@dataclass(frozen=True)
class World:
    """The static 3D layout of one episode plus the UUV pose at every viewpoint."""

    debris: Primitives | None
    """The target's geometry (None when the target is not in the sim catalogue)."""
    turntable: Primitives | None
    """The turntable disc (real episodes; None when the target sits on the seafloor)."""
    uuv_hull: Primitives
    """The UUV's geoms in the UUV body frame."""
    uuv_positions: np.ndarray
    """(8, 3) UUV body position at each viewpoint."""
    uuv_quaternions_xyzw: np.ndarray
    """(8, 4) UUV body orientation at each viewpoint."""
    sonar_in_uuv: tuple[np.ndarray, np.ndarray]
    """(translation (3,), quaternion xyzw (4,)) of the sonar head in the UUV frame."""
    sonar_positions: np.ndarray
    """(8, 3) sonar head position at each viewpoint (on the viewpoint circle)."""
    viewpoint_azimuths_deg: np.ndarray
    """(8,) azimuth of each viewpoint on the circle."""
    radius_m: float
    """Radius of the viewpoint circle."""
    sonar: SonarConfig
    """The sensor whose field of view is drawn."""


def quat_xyzw(rotation: np.ndarray) -> np.ndarray:
    wxyz = np.empty(4)
    mujoco.mju_mat2Quat(wxyz, np.ascontiguousarray(rotation, dtype=np.float64).ravel())
    return np.roll(wxyz, -1)


_GEOM_KINDS = {int(mujoco.mjtGeom.mjGEOM_BOX): "boxes", int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoids",
               int(mujoco.mjtGeom.mjGEOM_SPHERE): "ellipsoids", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinders",
               int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsules"}
"""MuJoCo geom type -> the rerun primitive batch (entity ``<path>/<kind>``) that draws it."""


def rotate(quat_xyzw: np.ndarray, vector: np.ndarray) -> np.ndarray:
    """``vector`` turned by the rotation ``quat_xyzw``."""
    result = np.empty(3)
    mujoco.mju_rotVecQuat(result, vector, np.roll(quat_xyzw, 1))
    return result


def geom_primitives(physics: FlsPhysics, geom_ids: np.ndarray, frame_position: np.ndarray,
                    frame_rotation: np.ndarray) -> Primitives:
    """The placed geoms ``geom_ids`` of ``physics`` as primitives in a frame given in world terms."""
    model, data = physics.model, physics.data
    kinds, centres, quats, sizes, colors = [], [], [], [], []
    for geom in np.asarray(geom_ids, dtype=int):
        kind = _GEOM_KINDS.get(int(model.geom_type[geom]))
        if kind is None:
            raise ValueError(f"geom {geom} has type {int(model.geom_type[geom])}, which recording cannot draw")
        size = model.geom_size[geom].copy()
        if int(model.geom_type[geom]) == int(mujoco.mjtGeom.mjGEOM_SPHERE):
            size[:] = size[0]
        rotation = frame_rotation.T @ data.geom_xmat[geom].reshape(3, 3)
        material = int(model.geom_matid[geom])
        rgba = model.mat_rgba[material] if material >= 0 else model.geom_rgba[geom]
        kinds.append(kind)
        centres.append(frame_rotation.T @ (data.geom_xpos[geom] - frame_position))
        quats.append(quat_xyzw(rotation))
        sizes.append(size)
        colors.append(np.round(np.clip(rgba, 0, 1) * 255).astype(np.uint8))
    return Primitives(tuple(kinds), np.reshape(centres, (-1, 3)), np.reshape(quats, (-1, 4)),
                      np.reshape(sizes, (-1, 3)), np.reshape(colors, (-1, 4)).astype(np.uint8))


def viewpoint_azimuths_deg(phi_deg: float) -> np.ndarray:
    """Azimuth of each viewpoint on the circle: viewpoint k at phi + 45 k degrees."""
    return np.mod(phi_deg + VIEWPOINT_SPACING_DEG * np.arange(NUM_VIEWPOINTS), 360.0)


def sequence_object(sequence_id: str) -> tuple[str | None, str]:
    """(catalogue object or None, pose) of a sequence id ``<object>/<crop>-<pose>[<draw tag>]``
    (real sequences, or synthetic ones whose pose carries a draw tag such as ``standingab``)."""
    object_name, _, crop_pose = sequence_id.partition("/")
    named = crop_pose.rpartition("-")[2]
    pose = next((p for p in POSES if named.startswith(p)), STANDING)
    return (object_name if object_name in DEBRIS_NAMES else None), pose


def turntable_world(sequence_id: str, phi_deg: float, radius_m: float, sonar: SonarConfig,
                    sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG) -> World:
    """The world of a real turntable episode, drawn with the simulator's scene.

    The object stands (or lies, in its sequence's pose) on the turntable disc at the origin;
    the sonar head sits on the viewpoint circle at turntable azimuth ``phi + 45 k`` and looks at
    the object's mid-height. The dataset's azimuth zero is arbitrary, so the object's drawn yaw
    is 0 and only relative aspects are meaningful. An object the catalogue does not know (a
    synthetic table) is drawn as the empty turntable.
    """
    object_name, pose = sequence_object(sequence_id)
    placed = object_name or PLATFORM_NAME
    if placed == PLATFORM_NAME:
        pose = STANDING
    scene = SonarScene(sonar, sonar_tilt_deg=sonar_tilt_deg)
    return scene_world(scene, placed, viewpoint_azimuths_deg(phi_deg), radius_m, pose=pose, on_platform=True,
                       draw_debris=object_name is not None)


def scene_world(scene: SonarScene, object_name: str, azimuths_deg: np.ndarray, distance_m: float, *,
                pose: str = STANDING, on_platform: bool = True, yaw_deg: float = 0.0,
                target_offset_m: tuple[float, float] = (0.0, 0.0), sonar_altitude_m: float | None = None,
                burial_m: float = 0.0, draw_debris: bool = True) -> World:
    """The world of ``scene`` placed with :meth:`SonarScene.place` at each of ``azimuths_deg``: the
    target (in its yaw, offset, burial and the scene's object scale), the turntable disc when the
    target stands on it, and the UUV and sonar head (the scene's tilt) at every viewpoint."""
    physics = scene.target_model(object_name, on_platform).physics
    uuv_positions, uuv_quats, sonar_positions = [], [], []
    for azimuth in azimuths_deg:
        scene.place(object_name, float(azimuth), distance_m, yaw_deg, pose=pose, on_platform=on_platform,
                    target_offset_m=target_offset_m, sonar_altitude_m=sonar_altitude_m, burial_m=burial_m)
        uuv_positions.append(physics.data.xpos[physics.uuv_body_id].copy())
        uuv_quats.append(np.roll(physics.data.xquat[physics.uuv_body_id], -1))
        sonar_positions.append(physics.sonar_position)
    uuv_rotation = physics.data.xmat[physics.uuv_body_id].reshape(3, 3)
    uuv_position = physics.data.xpos[physics.uuv_body_id]
    sonar_in_uuv = (uuv_rotation.T @ (physics.sonar_position - uuv_position),
                    quat_xyzw(uuv_rotation.T @ physics.sonar_rotation))
    uuv_geoms = np.flatnonzero(np.isin(physics.model.geom_bodyid,
                                       [physics.uuv_body_id, physics.sonar_mount_body_id]))
    world_frame = (np.zeros(3), np.eye(3))
    debris = geom_primitives(physics, physics.debris_geom_ids(object_name), *world_frame) if draw_debris else None
    turntable = None
    if on_platform and object_name != PLATFORM_NAME:  # the empty-turntable class is the debris itself
        turntable = geom_primitives(physics, physics.debris_geom_ids(PLATFORM_NAME), *world_frame)
    elif object_name == PLATFORM_NAME and not draw_debris:
        turntable = geom_primitives(physics, physics.debris_geom_ids(PLATFORM_NAME), *world_frame)
    return World(debris=debris, turntable=turntable,
                 uuv_hull=geom_primitives(physics, uuv_geoms, uuv_position, uuv_rotation),
                 uuv_positions=np.asarray(uuv_positions), uuv_quaternions_xyzw=np.asarray(uuv_quats),
                 sonar_in_uuv=sonar_in_uuv, sonar_positions=np.asarray(sonar_positions),
                 viewpoint_azimuths_deg=np.asarray(azimuths_deg, dtype=float), radius_m=float(distance_m),
                 sonar=scene.config)


def sonar_fov_lines(sonar: SonarConfig, arc_samples: int = 17) -> list[np.ndarray]:
    """Outline of the sonar's field of view in the sensor frame (x forward, y port, z up).

    The near and far range arcs at the top and bottom of the elevation aperture, and the four
    corner edges between them; aperture and range window come from ``sonar``.
    """
    half_azimuth = 0.5 * sonar.azimuth_fov_deg
    half_elevation = 0.5 * sonar.elevation_fov_deg

    def point(range_m: float, azimuth_deg: np.ndarray, elevation_deg: float) -> np.ndarray:
        azimuth = np.radians(azimuth_deg)  # positive to starboard, i.e. towards -y
        elevation = math.radians(elevation_deg)
        return np.stack([range_m * math.cos(elevation) * np.cos(azimuth),
                         -range_m * math.cos(elevation) * np.sin(azimuth),
                         np.full_like(azimuth, range_m * math.sin(elevation))], axis=-1)

    sweep = np.linspace(-half_azimuth, half_azimuth, arc_samples)
    corners = np.array([-half_azimuth, half_azimuth])
    lines = [point(r, sweep, e) for r in (sonar.range_min_m, sonar.range_max_m)
             for e in (-half_elevation, half_elevation)]
    for elevation in (-half_elevation, half_elevation):
        near, far = point(sonar.range_min_m, corners, elevation), point(sonar.range_max_m, corners, elevation)
        lines += [np.stack([near[i], far[i]]) for i in range(2)]
    return lines


def arc_points(world: World, from_viewpoint: int, to_viewpoint: int) -> np.ndarray:
    """Points along the shortest arc between two viewpoints, at the sonar head's height."""
    start = world.viewpoint_azimuths_deg[from_viewpoint]
    delta = (to_viewpoint - from_viewpoint) % NUM_VIEWPOINTS
    delta = delta - NUM_VIEWPOINTS if delta > NUM_VIEWPOINTS // 2 else delta
    sweep = delta * VIEWPOINT_SPACING_DEG
    angles = np.radians(start + np.linspace(0.0, sweep, max(2, int(abs(sweep) * ARC_SAMPLES_PER_DEG) + 1)))
    height = world.sonar_positions[from_viewpoint, 2]
    return np.stack([world.radius_m * np.cos(angles), world.radius_m * np.sin(angles),
                     np.full_like(angles, height)], axis=-1)
