"""What a recording shows of a simulated (``--source sim``) episode: the draw's own scene and renders.

A sim look table is built over a synthetic set (:mod:`agents.simdata.synthetic`) whose
``manifest.json`` holds the set's config and every scene draw (object, pose, distance, tilt, yaw,
offset, burial, scale, sonar range window, ...). From it this module rebuilds, per sequence, the
view source that rendered the frames, so that a recording can show

- the world of that draw (:meth:`SimScenes.world`): the target in the draw's yaw, offset, burial
  and scale, on the turntable or the seafloor, the UUV at the draw's distance and altitude with the
  sonar head at the draw's tilt, and the draw's sonar (range window) for the field of view;
- the full render of each look (:meth:`SimScenes.images`): the polar image and its per-cell labels,
  the fan and its labels, the box the dataset crop was cut from, and (as for real looks) the crop's
  preprocessed CNN input. Frame ``i`` is rendered again with the generator the set was made with
  (``default_rng([seed, object, draw, i])``), so it is the frame the look table's crop came from,
  as long as the simulator renders as it did when the set was made: when the re-rendered crop
  differs from the stored PNG, :attr:`SonarImages.note` says so and the recording logs a warning.
"""

from __future__ import annotations

import dataclasses
import json
import re
from functools import lru_cache
from pathlib import Path

import numpy as np

from agents.recording.images import SonarImages, TurntableImages
from agents.recording.world import World, scene_world, viewpoint_azimuths_deg
from agents.simdata.config import MAX_DRAWS, SyntheticConfig
from agents.simdata.synthetic import MANIFEST_NAME, SceneDraw, draw_tag, draw_view_source
from models.errors import ActiveFLSError
from models.look_table import LookTable
from sim.view_source import SimTarget, SimViewSource

_FRAME_NAME = re.compile(r"object-(?P<pose>[a-z]+?)(?P<tag>[a-z]{2})-frame-(?P<index>\d+)\.png$")


class SimSceneError(ActiveFLSError, ValueError):
    """A sim look table's frames cannot be traced back to their synthetic set."""


def draw_from_json(data: dict) -> SceneDraw:
    return SceneDraw(**{**data, "target_offset_m": tuple(data["target_offset_m"])})


@dataclasses.dataclass(frozen=True)
class SimSequence:
    """Where one look-table sequence came from: its synthetic set, draw and frame files."""

    config: SyntheticConfig
    draw: SceneDraw
    object_index: int
    draw_index: int
    frame_indexes: tuple[int, ...]
    """Per table frame, the index ``i`` of the set's frame (its azimuth is 360 i / frames)."""


class _KeepingFrame(SimViewSource):
    """A view source that keeps the full frame of its last look (the crop is cut from it)."""

    last_frame = None

    def render(self, *args, **kwargs):
        self.last_frame = super().render(*args, **kwargs)
        return self.last_frame


@lru_cache(maxsize=8)
def _manifest(folder: str) -> dict:
    path = Path(folder) / MANIFEST_NAME
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise SimSceneError(f"cannot read the synthetic set's manifest {path}: {error}") from error


class SimScenes:
    """The scenes and renders behind a sim look table (an :class:`~agents.recording.images.ImageSource`)."""

    def __init__(self, table: LookTable) -> None:
        self.table = table
        self._crops = TurntableImages(table)
        self._sequences: dict[int, SimSequence] = {}
        self._sources: dict[int, tuple[_KeepingFrame, SimTarget]] = {}

    def sequence(self, sequence_index: int) -> SimSequence:
        if sequence_index not in self._sequences:
            self._sequences[sequence_index] = self._trace(sequence_index)
        return self._sequences[sequence_index]

    def _trace(self, sequence_index: int) -> SimSequence:
        looks = self.table.sequences[sequence_index]
        if not looks.frame_paths:
            raise SimSceneError(f"sequence {looks.sequence_id} has no frame files: not a rendered sim sequence")
        paths = [Path(p) for p in looks.frame_paths]
        matches = [_FRAME_NAME.search(p.name) for p in paths]
        if not all(matches):
            bad = next(p for p, m in zip(paths, matches) if not m)
            raise SimSceneError(f"{bad} is not named like a synthetic frame (object-<pose><tag>-frame-NNN.png)")
        folder = paths[0].parent.parent
        manifest = _manifest(str(folder))
        config = SyntheticConfig.from_json(manifest["config"])
        if config.config_hash != manifest.get("config_hash"):
            raise SimSceneError(f"{folder / MANIFEST_NAME}: its config does not hash to its config_hash")
        object_name = paths[0].parent.name
        pose, tag = matches[0]["pose"], matches[0]["tag"]
        draws = [draw_from_json(d) for d in manifest["sequences"]]
        draw = next((d for d in draws if d.object_name == object_name and d.file_pose == pose + tag), None)
        if draw is None or object_name not in config.objects:
            raise SimSceneError(f"{folder / MANIFEST_NAME} has no draw {object_name}/{pose}{tag}")
        draw_index = next(i for i in range(MAX_DRAWS) if draw_tag(i) == draw.tag)
        return SimSequence(config, draw, config.objects.index(object_name), draw_index,
                           tuple(int(m["index"]) for m in matches))

    def _source(self, sequence_index: int) -> tuple[_KeepingFrame, SimTarget]:
        if sequence_index not in self._sources:
            seq = self.sequence(sequence_index)
            source, target = draw_view_source(seq.config, seq.draw)
            self._sources[sequence_index] = (_KeepingFrame(source.scene, source.crop), target)
        return self._sources[sequence_index]

    def world(self, sequence_index: int, phi_deg: float) -> World:
        """The draw's world, with viewpoint k at ``phi + 45 k`` on the draw's circle."""
        source, target = self._source(sequence_index)
        scene = source.scene
        altitude = scene.boresight_altitude_m(target.object_name, target.distance_m, target.pose,
                                              target.on_platform) + target.layout.altitude_change_m
        return scene_world(scene, target.object_name, viewpoint_azimuths_deg(phi_deg), target.distance_m,
                           pose=target.pose, on_platform=target.on_platform, yaw_deg=target.layout.yaw_deg,
                           target_offset_m=target.layout.target_offset_m, sonar_altitude_m=altitude,
                           burial_m=target.burial_m)

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages:
        """The look's full render (polar, labels, fan, crop box) plus the crop's CNN input."""
        crops = self._crops.images(sequence_index, frame, draw)
        seq = self.sequence(sequence_index)
        source, target = self._source(sequence_index)
        index = seq.frame_indexes[frame]
        view = source.view(target, 360.0 * index / seq.config.frames,
                           np.random.default_rng([seq.config.seed, seq.object_index, seq.draw_index, index]))
        rendered = source.last_frame
        note = None
        if crops.fan is None or crops.fan.shape != view.image.shape or not np.array_equal(crops.fan, view.image):
            note = (f"the re-rendered frame {index} of {seq.draw.object_name}/{seq.draw.file_pose} differs from the "
                    f"stored crop {self.table.sequences[sequence_index].frame_paths[frame]} (the simulator changed "
                    f"since the set was made): polar and fan show today's render, the CNN input the stored crop")
        return SonarImages(polar=rendered.polar_u8, fan=rendered.fan, polar_labels=rendered.labels,
                           fan_labels=rendered.fan_labels, cnn_input=crops.cnn_input,
                           crop_box=tuple(int(v) for v in view.meta["crop_box_fan"]), note=note)
