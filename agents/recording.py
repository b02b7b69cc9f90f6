"""Rerun recordings of episodes: what the UUV saw, what it believed and why it moved, one .rrd each.

Library code only: every function takes an explicit :class:`rerun.RecordingStream` (never the
global one), and nothing records unless a caller asks. The pieces, in the order a caller uses them:

- :func:`play_episode` runs one given episode with an agent and returns an :class:`EpisodeRecord`
  (per look: viewpoint, frame, posterior, belief, entropy, information gain, reward parts,
  motion, the agent's next action). It logs nothing.
- :func:`turntable_world` lays out the 3D world of a real turntable episode from the MuJoCo
  scene (``sim``): the object's catalogue geometry on the turntable disc, the UUV and its
  sonar head placed at each of the 8 viewpoints exactly as the simulator would place them.
- :func:`log_episode` writes a record into a stream; :func:`write_recording` saves one into
  an ``.rrd`` file atomically (temporary file in the target folder, then rename) and opens it
  with :func:`episode_blueprint` as the default layout.
- :func:`record_episode` does all three for one episode; :func:`record_evaluation_episodes`
  records the first K episodes of an evaluation run, one file each.

Entity paths (``docs/rerun.md`` describes each panel)::

    world/seafloor, world/turntable, world/debris         static geometry (MuJoCo primitives)
    world/viewpoint_circle                                 static: the circle the sonar head travels
    world/viewpoints                                       per look: the 8 viewpoints, coloured by state
    world/uuv                                              per look: UUV body pose (Transform3D)
    world/uuv/hull                                         static: the UUV's own geoms
    world/uuv/sonar                                        static: the sonar head's mount (offset, tilt)
    world/uuv/sonar/fov                                    static: field of view from SonarConfig
    world/path                                             per look: the arcs travelled so far
    sonar/polar, sonar/polar/labels                        per look: polar image (+ sim label overlay)
    sonar/fan, sonar/fan/labels                            per look: fan image (real: the dataset crop)
    sonar/cnn_input                                        per look: the 64x64 image the CNN classified
    belief, posterior                                      per look: bar charts over the classes
    metrics/*, reward/*, motion/cumulative_m               per look: scalars
    log/actions                                            per look: the action / the decision (TextLog)
    episode                                                static: metadata (TextDocument)

Timeline ``step``: look t (0-based) of the episode. Rewards appear at the look they paid for
(move, look and information terms at the look a move produced; the class term at the last look).
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol, Sequence

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from agents.env import NUM_VIEWPOINTS, STOP_ACTION, VIEWPOINT_SPACING_DEG, ActiveFLSEnv, EpisodeSpec
from agents.policies import Agent
from models.atomic_file import atomic_path
from models.belief import entropy
from models.look_table import LookTable
from sim.catalogue import DEBRIS_NAMES, PLATFORM_NAME, POSES, STANDING
from sim.physics import FlsPhysics
from sim.scene import SceneLabel, SonarScene
from sonar_render import SonarConfig

APPLICATION_ID = "active-fls"
DEFAULT_SONAR_TILT_DEG = 20.0
"""Downward pitch of the sonar head drawn for real episodes (the simulator scene's default)."""
REWARD_PARTS = ("reward_class", "reward_move", "reward_look", "reward_info", "reward_invalid")
"""The env's reward terms (``info`` keys), logged under ``reward/<term without the prefix>``."""

_SEAFLOOR_RGBA = (194, 178, 128, 255)
_CIRCLE_RGBA = (90, 160, 220, 255)
_PATH_RGBA = (255, 140, 0, 255)
_FOV_RGBA = (80, 220, 120, 255)
_BELIEF_RGBA = (60, 120, 255, 255)
_POSTERIOR_RGBA = (255, 140, 0, 255)
_VIEWPOINT_RGBA = {"unvisited": (150, 150, 150, 255), "visited": (60, 120, 255, 255),
                   "current": (255, 140, 0, 255)}
_LABEL_RGBA = {SceneLabel.NO_ECHO: (0, 0, 0, 0), SceneLabel.SEAFLOOR: (194, 178, 128, 110),
               SceneLabel.PLATFORM: (120, 120, 255, 140), SceneLabel.TARGET: (255, 60, 60, 170)}
_ARC_SAMPLES_PER_DEG = 0.5


class RecordingWriteError(OSError):
    """A recording could not be written; the message names the file."""


# --------------------------------------------------------------------------- what an episode did
@dataclass(frozen=True)
class LookRecord:
    """One look of an episode and what followed it."""

    step: int
    """Look index in the episode (0 = the look taken at reset)."""
    viewpoint: int
    """Viewpoint 0..7 the look was taken from."""
    sequence_index: int
    """Index into the look table's sequences."""
    frame: int
    """Frame of that sequence the look showed."""
    draw: int
    """0 = clean image, 1..D = perturbed draw."""
    posterior: np.ndarray
    """(C,) the CNN posterior of this look alone."""
    belief: np.ndarray
    """(C,) the fused belief after this look."""
    prediction: int
    """The class the env would declare after this look."""
    entropy_nats: float
    """Entropy of the fused belief after this look."""
    information_gain_nats: float
    """Entropy reduction this look brought (0 for the first look)."""
    distance_m: float
    """Arc travelled to reach this look."""
    cumulative_motion_m: float
    """Arc travelled in the episode up to this look."""
    reward_parts: dict[str, float]
    """Reward terms paid for this look (keys of REWARD_PARTS)."""
    action: int | None
    """What the agent chose after this look (None when the 8th look ended the episode)."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One whole episode, ready to log."""

    spec: EpisodeSpec
    label: int
    looks: tuple[LookRecord, ...]
    prediction: int
    correct: bool

    @property
    def path_length_m(self) -> float:
        return self.looks[-1].cumulative_motion_m


@dataclass(frozen=True)
class EpisodeMetadata:
    """Who played the episode and with what (shown in the ``episode`` document)."""

    agent: str
    seed: int
    source: str = "real"
    """View source: ``real`` (turntable) or ``sim``."""
    condition: str = "clean"
    checkpoint: str | None = None
    """CNN checkpoint the look table came from."""
    policy_dir: str | None = None
    """Trained policy folder (PPO agents)."""
    table_key: str | None = None


def play_episode(env: ActiveFLSEnv, agent: Agent, spec: EpisodeSpec, seed: int) -> EpisodeRecord:
    """Play ``spec`` with ``agent`` (seeded like :func:`agents.evaluation.run_episode`); log nothing."""
    observation, info = env.reset(seed=seed, options={"episode": spec})
    agent.reset(np.random.default_rng(seed))
    steps: list[dict] = []

    def add_look(distance_m: float, gain: float, parts: dict[str, float]) -> None:
        sequence_index, frame, draw = env.current_frame
        state = env.decision_state()
        motion = (steps[-1]["cumulative_motion_m"] if steps else 0.0) + distance_m
        steps.append(dict(step=len(steps), viewpoint=state.viewpoint, sequence_index=sequence_index, frame=frame,
                          draw=draw, posterior=state.posterior.copy(), belief=state.belief.copy(),
                          prediction=env.prediction(), entropy_nats=entropy(state.belief),
                          information_gain_nats=gain, distance_m=distance_m, cumulative_motion_m=motion,
                          reward_parts={p: parts.get(p, 0.0) for p in REWARD_PARTS}, action=None))

    add_look(0.0, 0.0, {})
    correct = False
    while True:
        state = env.decision_state(observation)
        action = int(agent.act(state))
        steps[-1]["action"] = action
        observation, _, terminated, _, info = env.step(action)
        parts = {p: float(info[p]) for p in REWARD_PARTS}
        if action == STOP_ACTION or info["invalid_action"]:
            for part, value in parts.items():
                steps[-1]["reward_parts"][part] += value
        else:
            add_look(float(info["distance_m"]), float(info["entropy_reduction"]), parts)
        if terminated:
            correct = bool(info["correct"])
            break
    looks = tuple(LookRecord(**s) for s in steps)
    return EpisodeRecord(spec=spec, label=env.label, looks=looks, prediction=env.prediction(), correct=correct)


# --------------------------------------------------------------------------- the 3D world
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


def _quat_xyzw(rotation: np.ndarray) -> np.ndarray:
    wxyz = np.empty(4)
    mujoco.mju_mat2Quat(wxyz, np.ascontiguousarray(rotation, dtype=np.float64).ravel())
    return np.roll(wxyz, -1)


_GEOM_KINDS = {int(mujoco.mjtGeom.mjGEOM_BOX): "boxes", int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoids",
               int(mujoco.mjtGeom.mjGEOM_SPHERE): "ellipsoids", int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinders",
               int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsules"}
"""MuJoCo geom type -> the rerun primitive batch (entity ``<path>/<kind>``) that draws it."""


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
        quats.append(_quat_xyzw(rotation))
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
    physics = scene.target_model(placed, on_platform=True).physics
    azimuths = viewpoint_azimuths_deg(phi_deg)
    uuv_positions, uuv_quats, sonar_positions = [], [], []
    for azimuth in azimuths:
        scene.place(placed, float(azimuth), radius_m, 0.0, pose=pose, on_platform=True)
        uuv_positions.append(physics.data.xpos[physics.uuv_body_id].copy())
        uuv_quats.append(np.roll(physics.data.xquat[physics.uuv_body_id], -1))
        sonar_positions.append(physics.sonar_position)
    uuv_rotation = physics.data.xmat[physics.uuv_body_id].reshape(3, 3)
    uuv_position = physics.data.xpos[physics.uuv_body_id]
    sonar_in_uuv = (uuv_rotation.T @ (physics.sonar_position - uuv_position),
                    _quat_xyzw(uuv_rotation.T @ physics.sonar_rotation))
    uuv_geoms = np.flatnonzero(np.isin(physics.model.geom_bodyid,
                                       [physics.uuv_body_id, physics.sonar_mount_body_id]))
    world_frame = (np.zeros(3), np.eye(3))
    debris = geom_primitives(physics, physics.debris_geom_ids(placed), *world_frame) if object_name else None
    turntable = None
    if object_name != PLATFORM_NAME:  # the empty-turntable class is the debris itself
        turntable = geom_primitives(physics, physics.debris_geom_ids(PLATFORM_NAME), *world_frame)
    return World(debris=debris, turntable=turntable,
                 uuv_hull=geom_primitives(physics, uuv_geoms, uuv_position, uuv_rotation),
                 uuv_positions=np.asarray(uuv_positions), uuv_quaternions_xyzw=np.asarray(uuv_quats),
                 sonar_in_uuv=sonar_in_uuv, sonar_positions=np.asarray(sonar_positions),
                 viewpoint_azimuths_deg=azimuths, radius_m=float(radius_m), sonar=sonar)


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


def _arc(world: World, from_viewpoint: int, to_viewpoint: int) -> np.ndarray:
    """Points along the shortest arc between two viewpoints, at the sonar head's height."""
    start = world.viewpoint_azimuths_deg[from_viewpoint]
    delta = (to_viewpoint - from_viewpoint) % NUM_VIEWPOINTS
    delta = delta - NUM_VIEWPOINTS if delta > NUM_VIEWPOINTS // 2 else delta
    sweep = delta * VIEWPOINT_SPACING_DEG
    angles = np.radians(start + np.linspace(0.0, sweep, max(2, int(abs(sweep) * _ARC_SAMPLES_PER_DEG) + 1)))
    height = world.sonar_positions[from_viewpoint, 2]
    return np.stack([world.radius_m * np.cos(angles), world.radius_m * np.sin(angles),
                     np.full_like(angles, height)], axis=-1)


# --------------------------------------------------------------------------- images of a look
@dataclass(frozen=True)
class SonarImages:
    """What the sonar showed at one look; any field may be None."""

    polar: np.ndarray | None = None
    """(range bins, beams) uint8 polar image (sim)."""
    fan: np.ndarray | None = None
    """uint8 fan image (sim) or the dataset's Cartesian crop (real)."""
    polar_labels: np.ndarray | None = None
    """Ground-truth ``SceneLabel`` per polar cell (sim only)."""
    fan_labels: np.ndarray | None = None
    """Ground-truth ``SceneLabel`` per fan pixel (sim only)."""
    cnn_input: np.ndarray | None = None
    """The preprocessed float image the CNN classified (perturbed where the look was)."""


class ImageSource(Protocol):
    """Gives the images of one look (the recording's only image I/O)."""

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages: ...


class TurntableImages:
    """Real turntable looks: the dataset crop as the fan image, and the CNN's 64x64 input.

    For a perturbed draw ``d`` the CNN input is rebuilt the way the look table was built
    (:mod:`models.look_table_builder`: the clean preprocessed image perturbed ``d`` times in
    sequence from the generator seeded ``[PERTURBATION_SEED, sequence, frame]``), so the image
    shown is the one whose posterior the table holds.
    """

    def __init__(self, table: LookTable) -> None:
        self.table = table

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages:
        from models.augment import perturb
        from models.look_table_builder import PERTURBATION_SEED
        from models.preprocess import preprocess
        from models.turntable import read_gray

        paths = self.table.sequences[sequence_index].frame_paths
        if not paths:
            return SonarImages()
        crop = read_gray(Path(paths[frame]))
        view = preprocess(crop)
        rng = np.random.default_rng([PERTURBATION_SEED, sequence_index, frame])
        perturbed = view
        for _ in range(draw):
            perturbed = perturb(view, rng)
        return SonarImages(fan=crop, cnn_input=perturbed)


# --------------------------------------------------------------------------- logging
def episode_blueprint() -> rrb.Blueprint:
    """The layout a recording opens with: 3D world and time series left, images, bars and text right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="World (UUV, sonar field of view, path)"),
                rrb.Tabs(
                    rrb.TimeSeriesView(origin="metrics", name="Entropy, information gain, confidence"),
                    rrb.TimeSeriesView(origin="reward", name="Reward parts"),
                    rrb.TimeSeriesView(origin="motion", name="Cumulative motion [m]"),
                ),
                row_shares=[3, 2],
            ),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="sonar/fan", name="Sonar fan"),
                    rrb.Spatial2DView(origin="sonar/polar", name="Sonar polar"),
                    rrb.Spatial2DView(origin="sonar/cnn_input", name="CNN input"),
                ),
                rrb.Horizontal(
                    rrb.BarChartView(origin="belief", name="Belief after the look"),
                    rrb.BarChartView(origin="posterior", name="CNN posterior of the look"),
                ),
                rrb.Horizontal(
                    rrb.TextLogView(origin="log", name="Actions and decision"),
                    rrb.TextDocumentView(origin="episode", name="Episode"),
                ),
                row_shares=[2, 2, 1],
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def _log_primitives(stream: rr.RecordingStream, path: str, primitives: Primitives) -> None:
    kinds = np.asarray(primitives.kinds)
    for kind in sorted(set(primitives.kinds)):
        sel = kinds == kind
        centres, quats = primitives.centres[sel], primitives.quaternions_xyzw[sel]
        sizes, colors = primitives.sizes[sel], primitives.colors[sel]
        rotations = [rr.Quaternion(xyzw=q) for q in quats]
        if kind == "boxes":
            archetype = rr.Boxes3D(half_sizes=sizes, centers=centres, quaternions=rotations, colors=colors,
                                   fill_mode="solid")
        elif kind == "ellipsoids":
            archetype = rr.Ellipsoids3D(half_sizes=sizes, centers=centres, quaternions=rotations, colors=colors,
                                        fill_mode="solid")
        elif kind == "cylinders":
            archetype = rr.Cylinders3D(lengths=2 * sizes[:, 1], radii=sizes[:, 0], centers=centres,
                                       quaternions=rotations, colors=colors, fill_mode="solid")
        else:  # capsule: rerun's runs from its origin along +z, MuJoCo's is centred
            axes = np.stack([_rotate(q, np.array([0.0, 0.0, 1.0])) for q in quats]).reshape(-1, 3)
            archetype = rr.Capsules3D(lengths=2 * sizes[:, 1], radii=sizes[:, 0],
                                      translations=centres - axes * sizes[:, 1:2], quaternions=rotations,
                                      colors=colors)
        stream.log(f"{path}/{kind}", archetype, static=True)


def _rotate(quat_xyzw: np.ndarray, vector: np.ndarray) -> np.ndarray:
    result = np.empty(3)
    mujoco.mju_rotVecQuat(result, vector, np.roll(quat_xyzw, 1))
    return result


def log_world(stream: rr.RecordingStream, world: World) -> None:
    """The static scene: seafloor, turntable, debris, viewpoint circle, UUV hull and sonar field of view."""
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    extent = world.radius_m + 1.0
    stream.log("world/seafloor", rr.Boxes3D(half_sizes=[[extent, extent, 0.005]], centers=[[0, 0, -0.005]],
                                            colors=[_SEAFLOOR_RGBA], fill_mode="solid"), static=True)
    if world.turntable is not None:
        _log_primitives(stream, "world/turntable", world.turntable)
    if world.debris is not None:
        _log_primitives(stream, "world/debris", world.debris)
    angles = np.radians(np.linspace(0.0, 360.0, 181))
    height = float(world.sonar_positions[0, 2])
    circle = np.stack([world.radius_m * np.cos(angles), world.radius_m * np.sin(angles),
                       np.full_like(angles, height)], axis=-1)
    stream.log("world/viewpoint_circle", rr.LineStrips3D([circle], colors=[_CIRCLE_RGBA], radii=0.005), static=True)
    _log_primitives(stream, "world/uuv/hull", world.uuv_hull)
    translation, quat = world.sonar_in_uuv
    stream.log("world/uuv/sonar", rr.Transform3D(translation=translation, quaternion=rr.Quaternion(xyzw=quat)),
               static=True)
    stream.log("world/uuv/sonar/fov", rr.LineStrips3D(sonar_fov_lines(world.sonar), colors=[_FOV_RGBA],
                                                      radii=0.004), static=True)


def _viewpoint_colors(visited: set[int], current: int) -> list[tuple[int, int, int, int]]:
    return [_VIEWPOINT_RGBA["current"] if k == current else
            _VIEWPOINT_RGBA["visited"] if k in visited else _VIEWPOINT_RGBA["unvisited"]
            for k in range(NUM_VIEWPOINTS)]


def _top_classes(distribution: np.ndarray, class_names: Sequence[str], count: int = 3) -> str:
    order = np.argsort(distribution)[::-1][:count]
    return ", ".join(f"{class_names[i]} {distribution[i]:.2f}" for i in order)


def _action_text(look: LookRecord, record: EpisodeRecord, world: World | None, class_names: Sequence[str]) -> str:
    if look.action is None or look.action == STOP_ACTION or look is record.looks[-1]:
        verdict = "correct" if record.correct else "wrong"
        how = "stop" if look.action == STOP_ACTION else "all viewpoints seen"
        return (f"decision after {len(record.looks)} looks ({how}): {class_names[record.prediction]} "
                f"(true {class_names[record.label]}, {verdict}); belief: {_top_classes(look.belief, class_names)}")
    where = "" if world is None else f" at {world.viewpoint_azimuths_deg[look.action]:.1f} deg"
    return (f"look {look.step} from viewpoint {look.viewpoint}: belief {_top_classes(look.belief, class_names)}; "
            f"move to viewpoint {look.action}{where}")


def _metadata_markdown(record: EpisodeRecord, metadata: EpisodeMetadata, table: LookTable) -> str:
    names = table.class_names
    sequence = table.sequences[record.spec.sequence_index]
    lines = [
        f"# {metadata.agent}: {names[record.label]} -> {names[record.prediction]} "
        f"({'correct' if record.correct else 'wrong'})",
        "",
        "| field | value |", "| --- | --- |",
        f"| agent | `{metadata.agent}` |",
        f"| policy | `{metadata.policy_dir}` |",
        f"| CNN checkpoint | `{metadata.checkpoint}` |",
        f"| look table | `{metadata.table_key or table.key}` |",
        f"| seed | {metadata.seed} |",
        f"| source / condition | {metadata.source} / {metadata.condition} |",
        f"| true class | {names[record.label]} |",
        f"| sequence | `{sequence.sequence_id}` |",
        f"| phi (viewpoint 0) | {record.spec.phi_deg:.2f} deg |",
        f"| start viewpoint | {record.spec.start_viewpoint} |",
        f"| perturbed draws | {list(record.spec.draws)} |",
        f"| looks | {len(record.looks)} |",
        f"| path | {record.path_length_m:.2f} m |",
        "",
        "Bar index -> class (belief and posterior bar charts):",
        "",
        ", ".join(f"{i}: {n}" for i, n in enumerate(names)),
        "",
        "| step | viewpoint | frame | draw | prediction | entropy [nats] | gain [nats] |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [f"| {look.step} | {look.viewpoint} | {look.frame} | {look.draw} | {names[look.prediction]} | "
              f"{look.entropy_nats:.3f} | {look.information_gain_nats:.3f} |" for look in record.looks]
    return "\n".join(lines) + "\n"


def log_episode(stream: rr.RecordingStream, record: EpisodeRecord, table: LookTable, metadata: EpisodeMetadata,
                world: World | None = None, images: ImageSource | None = None) -> None:
    """Log one played episode into ``stream`` (static world once, then one ``step`` per look)."""
    names = table.class_names
    stream.log("episode", rr.TextDocument(_metadata_markdown(record, metadata, table), media_type="text/markdown"),
               static=True)
    stream.log("sonar", rr.AnnotationContext([(int(label), label.name.lower(), _LABEL_RGBA[label])
                                              for label in SceneLabel]), static=True)
    if world is not None:
        log_world(stream, world)
    visited: set[int] = set()
    path: list[np.ndarray] = []
    previous: int | None = None
    for look in record.looks:
        stream.set_time("step", sequence=look.step)
        if world is not None:
            if previous is not None:
                path.append(_arc(world, previous, look.viewpoint))
            visited.add(look.viewpoint)
            previous = look.viewpoint
            stream.log("world/uuv", rr.Transform3D(
                translation=world.uuv_positions[look.viewpoint],
                quaternion=rr.Quaternion(xyzw=world.uuv_quaternions_xyzw[look.viewpoint])))
            stream.log("world/viewpoints", rr.Points3D(
                world.sonar_positions, radii=0.04, colors=_viewpoint_colors(visited, look.viewpoint),
                labels=[str(k) for k in range(NUM_VIEWPOINTS)], show_labels=True))
            stream.log("world/path", rr.LineStrips3D(path or [world.sonar_positions[[look.viewpoint] * 2]],
                                                     colors=[_PATH_RGBA], radii=0.012))
        if images is not None:
            _log_images(stream, images.images(look.sequence_index, look.frame, look.draw))
        stream.log("belief", rr.BarChart(look.belief, color=_BELIEF_RGBA))
        stream.log("posterior", rr.BarChart(look.posterior, color=_POSTERIOR_RGBA))
        stream.log("metrics/entropy_nats", rr.Scalars(look.entropy_nats))
        stream.log("metrics/information_gain_nats", rr.Scalars(look.information_gain_nats))
        stream.log("metrics/confidence", rr.Scalars(float(np.max(look.belief))))
        stream.log("motion/cumulative_m", rr.Scalars(look.cumulative_motion_m))
        for part, value in look.reward_parts.items():
            stream.log(f"reward/{part.removeprefix('reward_')}", rr.Scalars(value))
        final = look is record.looks[-1]
        stream.log("log/actions", rr.TextLog(_action_text(look, record, world, names),
                                             level=("INFO" if record.correct else "WARN") if final else "DEBUG"))


def _log_images(stream: rr.RecordingStream, images: SonarImages) -> None:
    for path, image in (("sonar/polar", images.polar), ("sonar/fan", images.fan)):
        if image is not None:
            stream.log(path, rr.Image(np.asarray(image)))
    for path, labels in (("sonar/polar/labels", images.polar_labels), ("sonar/fan/labels", images.fan_labels)):
        if labels is not None:
            stream.log(path, rr.SegmentationImage(np.asarray(labels, dtype=np.uint8), opacity=0.5))
    if images.cnn_input is not None:
        stream.log("sonar/cnn_input", rr.Image(np.asarray(images.cnn_input, dtype=np.float32)))


# --------------------------------------------------------------------------- files
def write_recording(path: str | os.PathLike, record: EpisodeRecord, table: LookTable, metadata: EpisodeMetadata,
                    world: World | None = None, images: ImageSource | None = None) -> Path:
    """Record one episode into the ``.rrd`` file ``path``, atomically; returns the path.

    The recording goes to a temporary file in the target folder (created if missing), which is
    renamed into place once complete: a reader never sees a partial file, and a failure leaves
    none behind. :class:`RecordingWriteError` names the path when it cannot be written.
    """
    path = Path(path)
    try:
        with atomic_path(path) as temporary:
            stream = rr.RecordingStream(APPLICATION_ID, recording_id=path.stem, send_properties=False)
            stream.save(temporary, default_blueprint=episode_blueprint())
            log_episode(stream, record, table, metadata, world, images)
            stream.flush()
            stream.disconnect()
    except OSError as error:
        raise RecordingWriteError(f"cannot write recording {path}: {error.strerror or error}") from error
    return path


def _write_turntable_episode(path: Path, env: ActiveFLSEnv, record: EpisodeRecord, metadata: EpisodeMetadata,
                             sonar: SonarConfig, images: ImageSource | None, sonar_tilt_deg: float) -> Path:
    sequence_id = env.table.sequences[record.spec.sequence_index].sequence_id
    world = turntable_world(sequence_id, record.spec.phi_deg, env.radius_m, sonar, sonar_tilt_deg)
    return write_recording(path, record, env.table, metadata, world, images)


def record_episode(path: str | os.PathLike, env: ActiveFLSEnv, agent: Agent, spec: EpisodeSpec, seed: int,
                   metadata: EpisodeMetadata, sonar: SonarConfig, images: ImageSource | None = None,
                   sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG) -> EpisodeRecord:
    """Play one real-turntable episode and record it to ``path``; returns what happened."""
    record = play_episode(env, agent, spec, seed)
    _write_turntable_episode(Path(path), env, record, metadata, sonar, images, sonar_tilt_deg)
    return record


def recording_name(condition: str, agent: str, index: int, true_class: str, correct: bool) -> str:
    """``{condition}_{agent}_ep{index:04d}_{trueclass}_{correct|wrong}.rrd``, safe as a file name."""
    safe = [re.sub(r"[^A-Za-z0-9.+-]+", "-", part) for part in (condition, agent, true_class)]
    return f"{safe[0]}_{safe[1]}_ep{index:04d}_{safe[2]}_{'correct' if correct else 'wrong'}.rrd"


def check_writable_dir(folder: str | os.PathLike) -> Path:
    """Create ``folder`` if needed and prove a file can be written there (before a long run)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise RecordingWriteError(f"cannot write recordings to {folder}: {error.strerror or error}") from error
    return folder


def record_evaluation_episodes(folder: str | os.PathLike, condition: str, env: ActiveFLSEnv, agent: Agent,
                               specs: Sequence[EpisodeSpec], seeds: Sequence[int], metadata: EpisodeMetadata,
                               sonar: SonarConfig, images: ImageSource | None = None,
                               sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG) -> list[Path]:
    """Record each of ``specs`` (with its seed) as one file in ``folder``, named by :func:`recording_name`
    from ``metadata.agent`` and ``condition``."""
    folder = check_writable_dir(folder)
    paths = []
    for index, (spec, seed) in enumerate(zip(specs, seeds)):
        record = play_episode(env, agent, spec, seed)
        name = recording_name(condition, metadata.agent, index, env.table.class_names[record.label], record.correct)
        paths.append(_write_turntable_episode(folder / name, env, record,
                                              replace(metadata, seed=int(seed), condition=condition),
                                              sonar, images, sonar_tilt_deg))
    return paths
