"""Rerun recordings of episodes: what the UUV saw, what it believed and why it moved, one .rrd each.

Library code only: every function takes an explicit :class:`rerun.RecordingStream` (never the
global one), and nothing records unless a caller asks. The pieces, in the order a caller uses them:

- :func:`agents.episode.play_episode` runs one given episode with an agent and returns an
  :class:`~agents.episode.EpisodeRecord`; it logs nothing.
- :func:`agents.recording.world.turntable_world` lays out the 3D world of a real turntable episode from the MuJoCo
  scene (``sim``): the object's catalogue geometry on the turntable disc, the UUV and its
  sonar head placed at each of the 8 viewpoints exactly as the simulator would place them;
  :meth:`agents.recording.sim.SimScenes.world` lays out a sim episode's own scene draw, and
  :class:`~agents.recording.sim.SimScenes` gives its looks' full renders (polar, fan, labels).
- :func:`log_episode` (this module) writes a record into a stream;
  :func:`agents.recording.files.write_recording` saves one into
  an ``.rrd`` file atomically (temporary file in the target folder, then rename) and opens it
  with :func:`episode_blueprint` as the default layout.
- ``agents.recording.files.record_episode`` does all three for one episode;
  ``record_evaluation_episodes``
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
    sonar                                                  static: annotation context of the labels
                                                           (no echo, seafloor, platform, target)
    sonar/polar, sonar/polar/labels                        per look (sim): polar image and its label per cell
    sonar/fan, sonar/fan/labels, sonar/fan/crop            per look: fan image (real: the dataset crop;
                                                           sim: the full fan, its labels, the crop's box)
    sonar/cnn_input                                        per look: the 64x64 image the CNN classified
    belief/bars, posterior/bars                            per look: one bar per class (LineStrips2D)
    belief/bars/names, posterior/bars/names                per look: class name and probability per bar
    belief/scale, posterior/scale                          static: outline of a bar of probability 1
    metrics/*, reward/*, motion/cumulative_m               per look: scalars
    log/actions                                            per look: the action / the decision (TextLog)
    log/images                                             a warning where a sim re-render differs from its crop
    episode                                                static: metadata (TextDocument)

Timeline ``step``: look t (0-based) of the episode. Rewards appear at the look they paid for
(move, look and information terms at the look a move produced; the class term at the last look).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from agents.episode import EpisodeRecord, LookRecord
from agents.recording.images import ImageSource, SonarImages
from agents.recording.world import Primitives, World, arc_points, rotate, sonar_fov_lines
from models.look_table import LookTable
from models.protocol import NUM_VIEWPOINTS, STOP_ACTION
from sim.scene import SceneLabel

APPLICATION_ID = "active-fls"
_SEAFLOOR_RGBA = (194, 178, 128, 255)
_CIRCLE_RGBA = (90, 160, 220, 255)
_PATH_RGBA = (255, 140, 0, 255)
_FOV_RGBA = (80, 220, 120, 255)
_BELIEF_RGBA = (60, 120, 255, 255)
_POSTERIOR_RGBA = (255, 140, 0, 255)
_SCALE_RGBA = (140, 140, 140, 255)
_CROP_RGBA = (80, 220, 120, 255)
_VIEWPOINT_RGBA = {"unvisited": (150, 150, 150, 255), "visited": (60, 120, 255, 255),
                   "current": (255, 140, 0, 255)}
_LABEL_RGBA = {SceneLabel.NO_ECHO: (0, 0, 0, 0), SceneLabel.SEAFLOOR: (194, 178, 128, 110),
               SceneLabel.PLATFORM: (120, 120, 255, 140), SceneLabel.TARGET: (255, 60, 60, 170)}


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

BAR_ROWS_HEIGHT = 140.0
"""Height of the class-bar panels in their 2D space (bar length 100 = probability 1; with the names
left of the bars this is about the shape of those panels in the layout)."""
BAR_NAME_X = -50.0
"""Where the class names are centred, left of the bars (which start at 0)."""
BAR_NAME_RAISE = 6.3
"""rerun draws a point's label about 12 screen pixels below the point; raised by this much (about
12 pixels in the default layout at 1600x900) each name sits level with its bar."""


def episode_blueprint(polar: bool = False) -> rrb.Blueprint:
    """The layout a recording opens with: 3D world and time series left, images, bars and text right.

    ``polar``: the episode has polar images (sim), so a polar panel sits between the fan and the
    CNN input; real episodes have none and get no (empty) polar panel.
    """
    sonar = [rrb.Spatial2DView(origin="sonar/fan", name="Sonar fan + labels" if polar else "Sonar crop")]
    if polar:
        sonar.append(rrb.Spatial2DView(origin="sonar/polar", name="Sonar polar + labels"))
    sonar.append(rrb.Spatial2DView(origin="sonar/cnn_input", name="CNN input"))
    bounds = rrb.VisualBounds2D(x_range=[2 * BAR_NAME_X - 1.0, 101.0], y_range=[-1.0, BAR_ROWS_HEIGHT + 1.0])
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
                rrb.Horizontal(*sonar),
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="belief", name="Belief after the look", visual_bounds=bounds),
                    rrb.Spatial2DView(origin="posterior", name="CNN posterior of the look", visual_bounds=bounds),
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


def _bar_rows(num_classes: int) -> tuple[np.ndarray, float]:
    """Centre row of each class's bar and the bar's half height, in the bar panels' 2D space."""
    pitch = BAR_ROWS_HEIGHT / num_classes
    return (np.arange(num_classes) + 0.5) * pitch, 0.35 * pitch


def _log_bar_scale(stream: rr.RecordingStream, path: str, num_classes: int) -> None:
    """Static outline of the full-length (probability 1) bar of every class."""
    rows, half = _bar_rows(num_classes)
    stream.log(f"{path}/scale", rr.Boxes2D(centers=np.stack([np.full(num_classes, 50.0), rows], axis=-1),
                                           half_sizes=[(50.0, half)] * num_classes, colors=[_SCALE_RGBA],
                                           radii=0.15), static=True)


def _log_bars(stream: rr.RecordingStream, path: str, distribution: np.ndarray, class_names: Sequence[str],
              true_label: int, color: tuple[int, int, int, int]) -> None:
    """One horizontal bar per class (``path``) and, left of it, the class's name and probability
    (``path/names``, labels of points too small to see): rerun's BarChart carries no per-bar
    names, so the bars are thick line strips in a 2D view."""
    values = np.clip(np.asarray(distribution, dtype=np.float64), 0.0, 1.0)
    rows, half = _bar_rows(len(values))
    strips = [np.array([(0.0, row), (max(100.0 * value, 0.3), row)]) for row, value in zip(rows, values)]
    stream.log(path, rr.LineStrips2D(strips, radii=half, colors=[color]))
    labels = [f"{name} {value:.2f}" + (" (true)" if i == true_label else "")
              for i, (name, value) in enumerate(zip(class_names, values))]
    stream.log(f"{path}/names", rr.Points2D(np.stack([np.full(len(values), BAR_NAME_X), rows - BAR_NAME_RAISE], axis=-1),
                                            radii=0.01, colors=[color], labels=labels, show_labels=True))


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
            axes = np.stack([rotate(q, np.array([0.0, 0.0, 1.0])) for q in quats]).reshape(-1, 3)
            archetype = rr.Capsules3D(lengths=2 * sizes[:, 1], radii=sizes[:, 0],
                                      translations=centres - axes * sizes[:, 1:2], quaternions=rotations,
                                      colors=colors)
        stream.log(f"{path}/{kind}", archetype, static=True)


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
        "Classes:",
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
    for path in ("belief", "posterior"):
        _log_bar_scale(stream, path, len(names))
    visited: set[int] = set()
    path: list[np.ndarray] = []
    previous: int | None = None
    for look in record.looks:
        stream.set_time("step", sequence=look.step)
        if world is not None:
            if previous is not None:
                path.append(arc_points(world, previous, look.viewpoint))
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
        _log_bars(stream, "belief/bars", look.belief, names, record.label, _BELIEF_RGBA)
        _log_bars(stream, "posterior/bars", look.posterior, names, record.label, _POSTERIOR_RGBA)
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
    if images.crop_box is not None:
        row_start, row_stop, col_start, col_stop = images.crop_box
        stream.log("sonar/fan/crop", rr.Boxes2D(mins=[(col_start, row_start)],
                                                sizes=[(col_stop - col_start, row_stop - row_start)],
                                                colors=[_CROP_RGBA], labels=["CNN crop"], radii=1.0))
    if images.cnn_input is not None:
        stream.log("sonar/cnn_input", rr.Image(np.asarray(images.cnn_input, dtype=np.float32)))
    if images.note is not None:
        stream.log("log/images", rr.TextLog(images.note, level="WARN"))
