"""Rerun recordings: a headless episode recording verifies, reads back with the expected entities,
one sonar image and one belief per look, names files findably, and never leaves partial files."""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from agents.episode import play_episode
from agents.recording import files as recording_files
from agents.recording.files import RecordingWriteError, record_episode, record_evaluation_episodes, write_recording
from agents.recording.images import SonarImages
from agents.recording.log import EpisodeMetadata
from agents.recording.world import sonar_fov_lines
from agents.commands import episode as episode_command
from agents.env import ActiveFLSEnv
from agents.policies.base import AgentContext
from agents.policies.registry import make_agent
from tests.fixtures import synthetic_look_table
from tests.recording_fixtures import sim_episode, sim_look_table
from sonar_render import ARIS_EXPLORER_3000

RERUN_CLI = Path(sys.executable).with_name("rerun")
OBJECTS = ("can", "large-tire", "valve", "drink-carton")
"""Catalogue objects standing in for the synthetic classes, so the 3D debris geometry is drawn."""


class TinyImages:
    """A few-pixel polar image, fan image, label image and CNN input per look."""

    def images(self, sequence_index: int, frame: int, draw: int) -> SonarImages:
        polar = np.full((12, 8), frame % 256, dtype=np.uint8)
        labels = np.zeros((12, 8), dtype=np.uint8)
        labels[4:8, 2:6] = 3
        return SonarImages(polar=polar, fan=np.zeros((10, 14), dtype=np.uint8), polar_labels=labels,
                                     fan_labels=np.ones((10, 14), dtype=np.uint8),
                                     cnn_input=np.zeros((8, 8), dtype=np.float32))


@pytest.fixture(scope="module")
def table():
    table = synthetic_look_table(np.random.default_rng(1), num_classes=4, sequences_per_class=1)
    sequences = tuple(replace(s, sequence_id=f"{OBJECTS[i]}/object-{'sideways' if i == 1 else 'standing'}")
                      for i, s in enumerate(table.sequences))
    return replace(table, sequences=sequences)


def _episode(table, agent_name="sweep", seed=3, sequence_index=1):
    env = ActiveFLSEnv(table, partition="test")
    agent = make_agent(agent_name, AgentContext(table=table, stop_confidence=0.999))
    spec = replace(env.sample_episode(np.random.default_rng(seed)), sequence_index=sequence_index)
    return env, agent, spec


def _rows_by_entity(path: Path) -> tuple[dict[str, int], dict[str, int], set[str]]:
    """Rows on the step timeline and static rows per entity, and the component columns seen."""
    temporal: dict[str, int] = {}
    static: dict[str, int] = {}
    components: set[str] = set()
    for chunk in rr.chunk.RrdReader(path).stream():
        target = static if chunk.is_static else temporal
        if chunk.is_static or "step" in chunk.timeline_names:
            target[chunk.entity_path] = target.get(chunk.entity_path, 0) + chunk.num_rows
        components.update(f"{chunk.entity_path}:{name}" for name in chunk.to_record_batch().schema.names)
    return temporal, static, components


def test_recorded_episode_verifies_and_reads_back(table, tmp_path):
    env, agent, spec = _episode(table)
    path = tmp_path / "episode.rrd"
    metadata = EpisodeMetadata(agent="sweep", seed=3, checkpoint="none", table_key=table.key)
    record = record_episode(path, env, agent, spec, 3, metadata, ARIS_EXPLORER_3000, TinyImages())
    looks = len(record.looks)
    assert looks >= 2

    verify = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr

    temporal, static, components = _rows_by_entity(path)
    for entity in ("/sonar/polar", "/sonar/fan", "/sonar/polar/labels", "/sonar/cnn_input", "/belief/bars",
                   "/belief/bars/names", "/posterior/bars", "/posterior/bars/names", "/world/uuv", "/world/path", "/world/viewpoints", "/metrics/entropy_nats",
                   "/metrics/information_gain_nats", "/motion/cumulative_m", "/reward/class", "/reward/move",
                   "/log/actions"):
        assert temporal.get(entity) == looks, (entity, temporal.get(entity))
    for entity in ("/world/seafloor", "/world/debris/capsules", "/world/turntable/cylinders",
                   "/world/viewpoint_circle", "/world/uuv/sonar", "/world/uuv/sonar/fov", "/episode",
                   "/belief/scale", "/posterior/scale", "/sonar"):
        assert static.get(entity) == 1, entity
    assert "/sonar/polar:Image:buffer" in components and "/belief/bars/names:Points2D:labels" in components
    assert not any(entity.startswith(("/belief/bars", "/posterior/bars", "/sonar/")) for entity in static)
    reader = rr.chunk.RrdReader(path)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1


def test_record_pays_each_reward_at_its_look(table):
    env, agent, spec = _episode(table, agent_name="greedy_eig", seed=5)
    record = play_episode(env, agent, spec, 5)
    log = record.log()
    assert log.viewpoints[0] == spec.start_viewpoint and log.predictions[-1] == record.prediction
    assert record.correct == (record.prediction == record.label) == log.correct
    assert record.path_length_m == pytest.approx(sum(look.distance_m for look in record.looks))
    assert record.looks[-1].reward_parts["reward_class"] in (1.0, -1.0)
    assert sum(look.reward_parts["reward_class"] for look in record.looks[:-1]) == 0.0


def test_fov_follows_sonar_config():
    lines = sonar_fov_lines(ARIS_EXPLORER_3000)
    points = np.concatenate(lines)
    ranges = np.linalg.norm(points, axis=1)
    assert ranges.min() == pytest.approx(ARIS_EXPLORER_3000.range_min_m)
    assert ranges.max() == pytest.approx(ARIS_EXPLORER_3000.range_max_m)
    azimuth = np.degrees(np.arctan2(-points[:, 1], points[:, 0]))
    assert np.abs(azimuth).max() == pytest.approx(0.5 * ARIS_EXPLORER_3000.azimuth_fov_deg)


def test_unwritable_path_gives_clear_error_and_no_file(table, tmp_path):
    env, agent, spec = _episode(table)
    record = play_episode(env, agent, spec, 3)
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where a folder should be")
    target = blocker / "episode.rrd"
    with pytest.raises(RecordingWriteError, match=re.escape(str(target))):
        write_recording(target, record, table, EpisodeMetadata(agent="sweep", seed=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not-a-folder"]


def test_failure_while_logging_leaves_no_partial_file(table, tmp_path, monkeypatch):
    env, agent, spec = _episode(table)
    record = play_episode(env, agent, spec, 3)

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(recording_files, "log_episode", broken)
    target = tmp_path / "episode.rrd"
    with pytest.raises(RecordingWriteError, match="No space left"):
        write_recording(target, record, table, EpisodeMetadata(agent="sweep", seed=3))
    assert list(tmp_path.iterdir()) == []


def test_evaluation_episodes_are_named_findably(table, tmp_path):
    env, agent, spec = _episode(table)
    specs = [spec, replace(spec, sequence_index=0)]
    paths = record_evaluation_episodes(tmp_path / "rrd", "clean", env, agent, specs, [3, 4],
                                                 EpisodeMetadata(agent="sweep", seed=0),
                                                 ARIS_EXPLORER_3000)
    names = [p.name for p in paths]
    assert all(re.fullmatch(r"clean_sweep_ep000[01]_class-[0-9]_(correct|wrong)\.rrd", n) for n in names), names
    assert sorted(p.name for p in (tmp_path / "rrd").iterdir()) == sorted(names)


def test_episode_command_accepts_only_known_sources():
    import argparse

    parser = argparse.ArgumentParser()
    episode_command.register(parser.add_subparsers())
    args = parser.parse_args(["episode", "--agent", "sweep", "--seed", "2", "--rerun", "x.rrd"])
    assert (args.source, args.agent, args.seed, args.rerun) == ("real", "sweep", 2, Path("x.rrd"))
    assert parser.parse_args(["episode", "--source", "sim", "--agent", "sweep"]).source == "sim"
    with pytest.raises(SystemExit):
        parser.parse_args(["episode", "--source", "holoocean", "--agent", "sweep"])


def test_evaluate_records_k_episodes_per_agent_and_condition(table, tmp_path):
    from agents.evaluation.evaluate import EvaluateConfig, evaluate

    config = EvaluateConfig(agents=("sweep", "random"), out_dir=tmp_path / "report", episodes=4,
                            live_timing_episodes=0, warmup_episodes=0, trajectory_agent="sweep",
                            rerun_dir=tmp_path / "rrd", rerun_episodes=2)
    evaluate(config, table=table)
    names = sorted(p.name for p in (tmp_path / "rrd").iterdir())
    assert len(names) == 3 * 2 * 2  # conditions x agents x episodes
    for condition in ("clean", "perturbed", "occluded-arc"):
        for agent in ("sweep", "random"):
            assert sum(n.startswith(f"{condition}_{agent}_ep") for n in names) == 2


def _chunks(path: Path, store: str = "recording"):
    reader = rr.chunk.RrdReader(path)
    entry = reader.blueprints()[0] if store == "blueprint" else reader.recordings()[0]
    for chunk in reader.stream(store=entry):
        yield chunk.entity_path, chunk.to_record_batch()


def _column(path: Path, entity: str, component: str, store: str = "recording") -> list:
    values = []
    for chunk_entity, batch in _chunks(path, store):
        if chunk_entity == entity and component in batch.schema.names:
            values += batch.column(component).to_pylist()
    return values


def _view_origins(path: Path) -> set[str]:
    return {origin[0] for _, batch in _chunks(path, "blueprint") if "ViewBlueprint:space_origin" in batch.schema.names
            for origin in batch.column("ViewBlueprint:space_origin").to_pylist()}


def test_bars_carry_class_names_in_class_order(table, tmp_path):
    env, agent, spec = _episode(table)
    path = tmp_path / "episode.rrd"
    record = record_episode(path, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3), ARIS_EXPLORER_3000)
    labels = _column(path, "/belief/bars/names", "Points2D:labels")
    assert len(labels) == len(record.looks)
    last = labels[-1]
    assert [label.split()[0] for label in last] == list(table.class_names)
    belief = record.looks[-1].belief
    assert [float(label.split()[1]) for label in last] == pytest.approx(belief, abs=0.006)
    assert last[record.label].endswith("(true)") and sum(label.endswith("(true)") for label in last) == 1


def test_real_episode_layout_has_no_polar_panel(table, tmp_path):
    env, agent, spec = _episode(table)
    real = tmp_path / "real.rrd"
    record_episode(real, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3), ARIS_EXPLORER_3000)
    assert "sonar/polar" not in _view_origins(real)
    assert {"sonar/fan", "sonar/cnn_input", "belief", "posterior", "world"} <= _view_origins(real)
    with_polar = tmp_path / "with_polar.rrd"
    record_episode(with_polar, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3), ARIS_EXPLORER_3000,
                   TinyImages())
    assert "sonar/polar" in _view_origins(with_polar)


@pytest.fixture(scope="module")
def sim_table(tmp_path_factory):
    return sim_look_table(tmp_path_factory.mktemp("sim"))


def test_sim_episode_records_polar_labels_fan_and_its_draws_world(sim_table, tmp_path):
    from agents.recording.sim import SimScenes
    from agents.simdata.synthetic import sample_draw
    from agents.recording.world import turntable_world
    from tests.recording_fixtures import SIM_FRAMES, SIM_OBJECT
    from agents.simdata.config import SyntheticConfig

    env, agent, spec = sim_episode(sim_table)
    path = tmp_path / "sim.rrd"
    record = record_episode(path, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3, source="sim"),
                            ARIS_EXPLORER_3000)
    looks = len(record.looks)
    temporal, static, components = _rows_by_entity(path)
    for entity in ("/sonar/polar", "/sonar/polar/labels", "/sonar/fan", "/sonar/fan/labels", "/sonar/fan/crop",
                   "/sonar/cnn_input"):
        assert temporal.get(entity) == looks, (entity, temporal.get(entity))
    assert "/log/images" not in temporal  # the re-render matches the stored crops
    assert "sonar/polar" in _view_origins(path)
    context = _column(path, "/sonar", "AnnotationContext:context", "recording")
    assert {e["class_description"]["info"]["label"] for e in context[0][0]} == {"no_echo", "seafloor", "platform", "target"}

    # polar labels are the renderer's: target cells exist and are drawn with the target class
    scenes = SimScenes(sim_table)
    first = record.looks[0]
    images = scenes.images(first.sequence_index, first.frame, first.draw)
    assert images.polar.shape == images.polar_labels.shape and (images.polar_labels == 3).any()
    assert images.fan.shape == images.fan_labels.shape and images.note is None

    # the world is the draw's own: object yaw, offset, tilt and distance, not the nominal turntable
    config = SyntheticConfig(per_object=1, frames=SIM_FRAMES, objects=(SIM_OBJECT,), seed=11)
    draw = sample_draw(config, 0, 0)
    world = scenes.world(first.sequence_index, record.spec.phi_deg)
    nominal = turntable_world(sim_table.sequences[first.sequence_index].sequence_id, record.spec.phi_deg,
                              env.radius_m, ARIS_EXPLORER_3000)
    assert world.radius_m == pytest.approx(draw.distance_m)
    assert np.hypot(*world.sonar_positions[0, :2]) == pytest.approx(draw.distance_m, abs=1e-6)
    centre = world.debris.centres.mean(axis=0)[:2]
    assert centre == pytest.approx(np.asarray(draw.target_offset_m), abs=0.02)
    assert not np.allclose(world.debris.quaternions_xyzw, nominal.debris.quaternions_xyzw, atol=1e-3)
    tilt = np.degrees(np.arcsin(-_sonar_forward(world)[2]))
    assert tilt == pytest.approx(draw.tilt_deg, abs=0.5)
    assert (world.turntable is not None) == draw.on_platform

    # what the CLI and evaluate pass (the bare crops) is replaced by the full renders for sim
    from agents.recording.images import TurntableImages

    cli = tmp_path / "cli.rrd"
    record_episode(cli, env, agent, spec, 3, EpisodeMetadata(agent="sweep", seed=3, source="sim"),
                   ARIS_EXPLORER_3000, TurntableImages(sim_table))
    assert _rows_by_entity(cli)[0].get("/sonar/polar/labels") == looks


def _sonar_forward(world) -> np.ndarray:
    from agents.recording.world import rotate

    translation, quat = world.sonar_in_uuv
    return rotate(world.uuv_quaternions_xyzw[0], rotate(quat, np.array([1.0, 0.0, 0.0])))


def test_recording_refuses_a_file_that_is_not_a_recording(table, tmp_path):
    env, agent, spec = _episode(table)
    record = play_episode(env, agent, spec, 3)
    checkpoint = tmp_path / "cnn.pt"
    checkpoint.write_bytes(b"PK\x03\x04 weights")
    for target, message in ((checkpoint, "must end in .rrd"), (tmp_path / "x.rrd.bak", "must end in .rrd")):
        with pytest.raises(RecordingWriteError, match=re.escape(str(target)) + ".*" + re.escape(message)):
            write_recording(target, record, table, EpisodeMetadata(agent="sweep", seed=3))
    disguised = tmp_path / "cnn.rrd"
    disguised.write_bytes(b"PK\x03\x04 weights")
    with pytest.raises(RecordingWriteError, match=re.escape(str(disguised)) + ".*not a rerun recording"):
        write_recording(disguised, record, table, EpisodeMetadata(agent="sweep", seed=3))
    assert checkpoint.read_bytes() == disguised.read_bytes() == b"PK\x03\x04 weights"
    existing = write_recording(tmp_path / "ok.rrd", record, table, EpisodeMetadata(agent="sweep", seed=3))
    write_recording(existing, record, table, EpisodeMetadata(agent="sweep", seed=4))  # a recording: overwritten
    assert existing.read_bytes()[:3] == b"RRF"


def test_episode_command_refuses_a_checkpoint_path_with_exit_code_2(tmp_path):
    checkpoint = tmp_path / "cnn.pt"
    checkpoint.write_bytes(b"weights")
    result = subprocess.run([sys.executable, "-m", "agents.cli", "episode", "--agent", "sweep", "--rerun",
                             str(checkpoint), "--cnn", str(tmp_path / "no-cnn")], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    assert result.returncode == 2, result.stderr
    assert result.stderr.count(str(checkpoint)) == 1 and "must end in .rrd" in result.stderr
    assert "Traceback" not in result.stderr and checkpoint.read_bytes() == b"weights"


def test_a_killed_writers_temporary_is_removed_by_the_next_write(table, tmp_path):
    env, agent, spec = _episode(table)
    record = play_episode(env, agent, spec, 3)
    target = tmp_path / "episode.rrd"
    script = (
        "import os, signal, sys\n"
        "sys.path.insert(0, sys.argv[2])\n"
        "from pathlib import Path\n"
        "import agents.recording.files as files\n"
        "def die(*args, **kwargs):\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
        "files.log_episode = die\n"
        "from tests.test_recording import _killed_write\n"
        "_killed_write(Path(sys.argv[1]))\n"
    )
    killed = subprocess.run([sys.executable, "-c", script, str(target), str(Path(__file__).resolve().parents[1])],
                            capture_output=True, text=True)
    assert killed.returncode == -9, killed.stderr
    orphans = list(tmp_path.glob(".episode.rrd.*.tmp"))
    assert len(orphans) == 1 and not target.exists()
    write_recording(target, record, table, EpisodeMetadata(agent="sweep", seed=3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.rrd"]


def _killed_write(target: Path) -> None:
    """Helper of the test above, run in a child process that dies (SIGKILL) while recording."""
    table = synthetic_look_table(np.random.default_rng(1), num_classes=4, sequences_per_class=1)
    env, agent, spec = _episode(table)
    write_recording(target, play_episode(env, agent, spec, 3), table, EpisodeMetadata(agent="sweep", seed=3))
