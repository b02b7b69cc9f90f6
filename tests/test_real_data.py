"""Tests on the real turntable dataset. CI always has it; without it these fail, never skip."""

from __future__ import annotations

import numpy as np
import pytest

from agents.cli import main
from models.orientation import OrientationEstimator, axial_difference_deg, orientation_reference
from models.preprocess import preprocess
from models.splits import DROPPED, TEST, TRAIN, sector_partition
from models.turntable import CROPS, Task, TurntableDataset, read_gray, scan_sequences

pytestmark = pytest.mark.real_data


def test_data_check_passes(real_data_dir, capsys):
    assert main(["data", "check", "--data-dir", str(real_data_dir)]) == 0
    assert "4942 frames" in capsys.readouterr().out


def test_reader_finds_the_documented_layout(real_data_dir):
    total = sum(len(f) for crop in CROPS for f in scan_sequences(real_data_dir, crop).values())
    assert total == 4942
    dataset = TurntableDataset.open(real_data_dir)  # default task: 17 objects, object crop
    assert len(dataset.class_names) == 17 and "rotating-platform" not in dataset.class_names
    assert len(TurntableDataset.open(real_data_dir, Task("classes12")).class_names) == 12
    assert len(TurntableDataset.open(real_data_dir, Task("materials6")).class_names) == 6
    for frames in dataset.sequences.values():
        assert 88 <= len(frames) <= 135
        codes = sector_partition(np.array([f.azimuth_deg for f in frames]))
        assert (codes == TRAIN).sum() > 20 and (codes == TEST).sum() > 20 and (codes == DROPPED).sum() > 0


def test_fast_orientation_agrees_with_the_reference_on_real_frames(real_data_dir):
    dataset = TurntableDataset.open(real_data_dir)
    estimator = OrientationEstimator()
    frames = dataset.frames[::2]
    errors = []
    for frame in frames:
        image = preprocess(read_gray(frame.path))
        errors.append(abs(axial_difference_deg(estimator(image), orientation_reference(image))))
    assert np.mean(np.array(errors) <= 2.0) >= 0.95


@pytest.mark.slow
def test_end_to_end_on_real_data(real_data_dir, tmp_path):
    """Tiny budgets, real frames: CNN (cross-fitted) -> look table -> PPO -> evaluation report."""
    import json

    from agents.evaluation.evaluate import EvaluateConfig, evaluate
    from agents.training.config import TrainConfig
    from agents.training.ppo import train_policy
    from models.look_table_builder import load_or_build_look_table
    from models.train_cnn import CNNTrainConfig, train_cnn

    cnn_dir = tmp_path / "cnn"
    report = train_cnn(CNNTrainConfig(max_epochs=2, patience=1, width=8, seed=0), real_data_dir, cnn_dir)
    assert report["frames"]["test"] > 900 and report["split_leaks"] is False
    assert report["test_accuracy"] > 2.0 / 17  # far from trained, but above chance
    table = load_or_build_look_table(cnn_dir, real_data_dir, perturbed_draws=1, progress=False)
    assert len(table.sequences) == 22
    policy_dir = tmp_path / "ppo"
    train_policy(TrainConfig(agent="proposed", out_dir=policy_dir, cnn_dir=cnn_dir, timesteps=256, n_envs=2,
                             n_steps=64, batch_size=64, n_epochs=1, checkpoint_every=128, bench_steps=200), table=table)
    out = tmp_path / "eval"
    evaluate(EvaluateConfig(agents=("proposed", "greedy_eig", "sweep", "all_views"), out_dir=out, episodes=30,
                            cnn_dir=cnn_dir, data_dir=real_data_dir, policy_dirs=(("proposed", policy_dir),),
                            live_timing_episodes=2, warmup_episodes=1), table=table)
    result = json.loads((out / "report.json").read_text())
    assert result["protocol"]["timing_source"] == "live"
    for condition in ("clean", "perturbed"):
        metrics = result["conditions"][condition]["agents"]["all_views"]
        assert metrics["mean_observations"] == 8
        assert 0.0 <= metrics["final_accuracy"] <= 1.0
