"""Recordings on disk: one ``.rrd`` per episode, written atomically, named so they can be found."""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import rerun as rr

from agents.env import ActiveFLSEnv, EpisodeSpec
from agents.episode import EpisodeRecord, play_episode
from agents.policies.base import Agent
from agents.recording.images import ImageSource
from agents.recording.log import APPLICATION_ID, EpisodeMetadata, episode_blueprint, log_episode
from agents.recording.world import World, turntable_world
from models.io import atomic_path
from models.look_table import LookTable
from sim.scene import DEFAULT_SONAR_TILT_DEG
from sonar_render import SonarConfig
from models.errors import ActiveFLSError


class RecordingWriteError(ActiveFLSError, OSError):
    """A recording could not be written; the message names the file."""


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
