"""The sim view source and sim episodes: crops, aspect, env checkers, every agent end to end."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents.env import ActiveFLSEnv
from agents.evaluation.evaluate import EvaluateConfig, evaluate
from agents.policies.registry import AGENT_FACTORIES
from agents.training.config import TrainConfig
from agents.training.ppo import train_policy
from agents.simdata.look_tables import sim_look_table
from agents.simdata.config import SyntheticConfig
from dataclasses import asdict

from models.cnn import CNNCheckpoint, CNNConfig, SonarCNN
from sim.scene import SonarScene, TargetLayout
from sim.view_source import CropSpec, SimTarget, SimViewSource
from sonar_render import ARIS_EXPLORER_3000

OBJECTS = ("can", "valve", "wrench")


@pytest.fixture(scope="module")
def source() -> SimViewSource:
    return SimViewSource(SonarScene(ARIS_EXPLORER_3000))


def test_view_is_an_8bit_crop_around_the_target_with_its_true_aspect(source):
    target = SimTarget("valve", layout=TargetLayout(30.0, (0.0, 0.0), 0.0))
    view = source.view(target, 90.0, np.random.default_rng(0))
    assert view.image.dtype == np.uint8 and view.image.ndim == 2
    assert view.aspect_deg == pytest.approx(60.0)
    row_start, row_stop, col_start, col_stop = view.meta["crop_box_fan"]
    assert view.image.shape == (row_stop - row_start, col_stop - col_start)
    assert min(view.image.shape) >= CropSpec().min_crop_px * (1 - CropSpec().jitter_fraction) - 1


def test_unjittered_crop_contains_the_target(source):
    exact = SimViewSource(source.scene, CropSpec(jitter_fraction=0.0))
    frame = exact.render(SimTarget("wrench"), 0.0, np.random.default_rng(1))
    view = exact.view(SimTarget("wrench"), 0.0, np.random.default_rng(1))
    rows, cols = np.nonzero(frame.fan_labels == 3)
    row_start, row_stop, col_start, col_stop = view.meta["crop_box_fan"]
    assert row_start <= rows.min() and rows.max() < row_stop
    assert col_start <= cols.min() and cols.max() < col_stop


def test_same_seed_same_view(source):
    target = SimTarget("can", on_platform=False, burial_m=0.02)
    a = source.view(target, 45.0, np.random.default_rng(3))
    b = source.view(target, 45.0, np.random.default_rng(3))
    np.testing.assert_array_equal(a.image, b.image)


@pytest.fixture(scope="module")
def sim_table(tmp_path_factory):
    """A sim look table of a tiny untrained CNN over 3 rendered objects."""
    root = tmp_path_factory.mktemp("sim_source")
    model = SonarCNN(CNNConfig(len(OBJECTS), 4, 0.0, 64))
    CNNCheckpoint(cnn_config=asdict(model.config), state_dict=model.state_dict(), class_names=OBJECTS,
                  class_prior=np.full(len(OBJECTS), 1 / 3), temperature=0.05, heldout_confusion=np.full((3, 3), 1 / 3),
                  data_manifest_hash="untrained",
                  train_config={"split": "sector", "grouping": "objects17", "crop": "object"}).save(root / "cnn" / "cnn.pt")
    targets = SyntheticConfig(per_object=1, frames=32, objects=OBJECTS, seed=5)
    table = sim_look_table(root / "cnn", targets, root=root / "sim", progress=False)
    return root, table


def test_sim_table_follows_the_sector_protocol(sim_table):
    _, table = sim_table
    assert table.class_names == OBJECTS
    assert len(table.sequences) == len(OBJECTS)
    for sequence in table.sequences:
        assert sequence.posterior.shape[0] == 32
        np.testing.assert_allclose(sequence.posterior.sum(-1), 1.0, atol=1e-6)
        assert {"train", "test"} <= {("train", "val", "test", "dropped")[p] for p in sequence.partition}


@pytest.mark.parametrize("partition", ["train", "test"])
def test_sim_env_passes_both_checkers(sim_table, partition):
    _, table = sim_table
    gymnasium_check_env(ActiveFLSEnv(table, partition=partition, perturbed_probability=0.5), skip_render_check=True)
    sb3_check_env(ActiveFLSEnv(table, partition=partition))


def test_every_agent_runs_sim_episodes_end_to_end(sim_table):
    root, table = sim_table
    policies = []
    for agent in ("proposed", "model_free"):
        config = TrainConfig(agent=agent, out_dir=root / agent, timesteps=64, n_envs=1, n_steps=64, batch_size=64,
                             n_epochs=1, checkpoint_every=64, bench_steps=50)
        policies.append((agent, train_policy(config, table=table)))
    agents = tuple(AGENT_FACTORIES)
    report = evaluate(EvaluateConfig(agents=agents, out_dir=root / "report", episodes=4, source="sim",
                                     conditions=("clean",), live_timing_episodes=0, warmup_episodes=0,
                                     policy_dirs=tuple(policies)), table=table)
    results = report["conditions"]["clean"]["agents"]
    assert report["protocol"]["source"] == "sim"
    assert set(agents) <= set(results)
    for metrics in results.values():
        assert 0.0 <= metrics["final_accuracy"] <= 1.0
        assert 1.0 <= metrics["mean_observations"] <= 8.0
