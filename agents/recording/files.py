"""Recordings on disk: one ``.rrd`` per episode, written atomically, named so they can be found, never
over a file that is not a recording."""

from __future__ import annotations

import os
import re
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import rerun as rr

from agents.env import ActiveFLSEnv, EpisodeSpec
from agents.episode import EpisodeRecord, play_episode
from agents.policies.base import Agent
from agents.recording.images import ImageSource, SonarImages, TurntableImages
from agents.recording.sim import SimScenes
from agents.recording.log import APPLICATION_ID, EpisodeMetadata, episode_blueprint, log_episode
from agents.recording.world import World, turntable_world
from models.io import atomic_path, ensure_writable_dir
from models.look_table import LookTable
from sim.mount import DEFAULT_SONAR_TILT_DEG
from sonar_render import SonarConfig
from models.errors import ActiveFLSError


class RecordingWriteError(ActiveFLSError, OSError):
    """A recording could not be written; the message names the file."""


RRD_SUFFIX = ".rrd"
RRD_MAGIC = b"RRF"
"""How every rerun recording file starts (``RRF2`` in rerun 0.41)."""


def check_recording_target(path: str | os.PathLike) -> Path:
    """``path`` if a recording may be written there: it ends in ``.rrd`` and is either absent, empty
    or already a rerun recording. Anything else (a checkpoint, a folder, a typo'd path) is refused
    with a :class:`RecordingWriteError` naming it, so a recording never overwrites another file."""
    path = Path(path)
    if path.suffix != RRD_SUFFIX:
        raise RecordingWriteError(f"recording path {path} must end in {RRD_SUFFIX}")
    if path.is_dir():
        raise RecordingWriteError(f"recording path {path} is a folder")
    if path.exists():
        try:
            with path.open("rb") as handle:
                head = handle.read(len(RRD_MAGIC))
        except OSError as error:
            raise RecordingWriteError(f"cannot read existing {path}: {error.strerror or error}") from error
        if head and head != RRD_MAGIC:
            raise RecordingWriteError(f"refusing to overwrite {path}: it exists and is not a rerun recording")
    return path


def recording_images(record: EpisodeRecord, images: ImageSource | None) -> list[SonarImages] | None:
    """The images of every look of ``record`` (None without an image source)."""
    if images is None:
        return None
    return [images.images(look.sequence_index, look.frame, look.draw) for look in record.looks]


class _Prefetched:
    """The images of one episode's looks, fetched once (the blueprint needs to know what there is)."""

    def __init__(self, record: EpisodeRecord, images: list[SonarImages]) -> None:
        self._by_look = {(look.sequence_index, look.frame, look.draw): image
                         for look, image in zip(record.looks, images)}

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages:
        return self._by_look[(sequence_index, frame, draw)]


def write_recording(path: str | os.PathLike, record: EpisodeRecord, table: LookTable, metadata: EpisodeMetadata,
                    world: World | None = None, images: ImageSource | None = None) -> Path:
    """Record one episode into the ``.rrd`` file ``path``, atomically; returns the path.

    ``path`` must pass :func:`check_recording_target`. The recording goes to a temporary file in
    the target folder (created if missing), which is renamed into place once complete: a reader
    never sees a partial file, a failure leaves none behind, and the orphan of a killed writer is
    removed by the next write of the same path. The layout shows a polar panel only when the looks
    have polar images. :class:`RecordingWriteError` names the path when it cannot be written.
    """
    path = check_recording_target(path)
    looks = recording_images(record, images)
    polar = looks is not None and any(image.polar is not None for image in looks)
    try:
        with atomic_path(path) as temporary:
            stream = rr.RecordingStream(APPLICATION_ID, recording_id=path.stem, send_properties=False)
            stream.save(temporary, default_blueprint=episode_blueprint(polar=polar))
            log_episode(stream, record, table, metadata, world, None if looks is None else _Prefetched(record, looks))
            stream.flush()
            stream.disconnect()
    except OSError as error:
        raise RecordingWriteError(f"cannot write recording {path}: {error.strerror or error}") from error
    return path


def episode_world(env: ActiveFLSEnv, record: EpisodeRecord, metadata: EpisodeMetadata, sonar: SonarConfig,
                  sonar_tilt_deg: float, sim: SimScenes | None = None) -> World:
    """The 3D world of a recorded episode: a sim draw's own scene (``metadata.source == "sim"``,
    from ``sim``), else the real turntable layout with ``sonar`` at ``sonar_tilt_deg``."""
    if metadata.source == "sim":
        return (sim or SimScenes(env.table)).world(record.spec.sequence_index, record.spec.phi_deg)
    sequence_id = env.table.sequences[record.spec.sequence_index].sequence_id
    return turntable_world(sequence_id, record.spec.phi_deg, env.radius_m, sonar, sonar_tilt_deg)


def episode_images(table: LookTable, metadata: EpisodeMetadata, images: ImageSource | None,
                   sim: SimScenes | None = None) -> ImageSource | None:
    """What a recording shows of each look: for a sim episode the full renders (:class:`SimScenes`,
    in place of the bare crops of :class:`TurntableImages`), else ``images`` as given."""
    if metadata.source == "sim" and (images is None or isinstance(images, TurntableImages)):
        return sim or SimScenes(table)
    return images


def _write_episode(path: Path, env: ActiveFLSEnv, record: EpisodeRecord, metadata: EpisodeMetadata,
                   sonar: SonarConfig, images: ImageSource | None, sonar_tilt_deg: float,
                   sim: SimScenes | None = None) -> Path:
    if metadata.source == "sim" and sim is None:
        sim = SimScenes(env.table)
    world = episode_world(env, record, metadata, sonar, sonar_tilt_deg, sim)
    return write_recording(path, record, env.table, metadata, world, episode_images(env.table, metadata, images, sim))


def record_episode(path: str | os.PathLike, env: ActiveFLSEnv, agent: Agent, spec: EpisodeSpec, seed: int,
                   metadata: EpisodeMetadata, sonar: SonarConfig, images: ImageSource | None = None,
                   sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG) -> EpisodeRecord:
    """Play one episode and record it to ``path`` (sim episodes, ``metadata.source == "sim"``, with
    their draw's scene and renders); returns what happened."""
    path = check_recording_target(path)
    record = play_episode(env, agent, spec, seed)
    _write_episode(path, env, record, metadata, sonar, images, sonar_tilt_deg)
    return record


def recording_name(condition: str, agent: str, index: int, true_class: str, correct: bool) -> str:
    """``{condition}_{agent}_ep{index:04d}_{trueclass}_{correct|wrong}.rrd``, safe as a file name."""
    safe = [re.sub(r"[^A-Za-z0-9.+-]+", "-", part) for part in (condition, agent, true_class)]
    return f"{safe[0]}_{safe[1]}_ep{index:04d}_{safe[2]}_{'correct' if correct else 'wrong'}.rrd"


def check_writable_dir(folder: str | os.PathLike) -> Path:
    """Create ``folder`` if needed and prove a file can be written there (before a long run)."""
    try:
        return ensure_writable_dir(folder, "recordings")
    except OSError as error:
        raise RecordingWriteError(str(error)) from None


def record_evaluation_episodes(folder: str | os.PathLike, condition: str, env: ActiveFLSEnv, agent: Agent,
                               specs: Sequence[EpisodeSpec], seeds: Sequence[int], metadata: EpisodeMetadata,
                               sonar: SonarConfig, images: ImageSource | None = None,
                               sonar_tilt_deg: float = DEFAULT_SONAR_TILT_DEG) -> list[Path]:
    """Record each of ``specs`` (with its seed) as one file in ``folder``, named by :func:`recording_name`
    from ``metadata.agent`` and ``condition``."""
    folder = check_writable_dir(folder)
    sim = SimScenes(env.table) if metadata.source == "sim" else None
    paths = []
    for index, (spec, seed) in enumerate(zip(specs, seeds)):
        record = play_episode(env, agent, spec, seed)
        name = recording_name(condition, metadata.agent, index, env.table.class_names[record.label], record.correct)
        paths.append(_write_episode(folder / name, env, record, replace(metadata, seed=int(seed), condition=condition),
                                    sonar, images, sonar_tilt_deg, sim))
    return paths
