"""The sim-to-real experiment: k-shot draws and a --quick smoke run on the real data."""

from __future__ import annotations

import json

import numpy as np

from agents.cli import main
from agents.experiments.sim2real import k_shot_indices
from models.splits import TRAIN, crossfit_fold, sector_partition
from models.train_cnn import FrameSet


def test_k_shot_draws_k_training_frames_per_class():
    labels = np.repeat(np.arange(3), 40)
    azimuth = np.tile(np.linspace(0, 360, 40, endpoint=False), 3)
    frames = FrameSet([None] * 120, labels, azimuth, labels, sector_partition(azimuth), crossfit_fold(azimuth))
    picked = k_shot_indices(frames, "5", np.random.default_rng(0))
    assert np.bincount(labels[picked]).tolist() == [5, 5, 5]
    assert np.all(frames.partition[picked] == TRAIN)
    everything = k_shot_indices(frames, "all", np.random.default_rng(0))
    assert np.array_equal(everything, np.flatnonzero(frames.partition == TRAIN))


def test_quick_run_writes_the_schema_and_resumes(tmp_path, real_data_dir):
    argv = ["experiment", "sim2real", "--quick", "--out", str(tmp_path), "--data-dir", str(real_data_dir),
            "--real-cnn", str(tmp_path / "no-real-cnn")]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "sim2real.json").read_text())
    arms = summary["arms"]
    assert set(arms) == {"real_only", "sim_only", "sim_pretrained"}
    assert set(arms["real_only"]) == set(arms["sim_pretrained"]) == {"5", "all"}
    for block in (*arms["real_only"].values(), *arms["sim_pretrained"].values(), arms["sim_only"]):
        assert 0.0 <= block["mean"] <= 1.0 and block["std"] >= 0.0
    assert set(summary["active"]["results"]) == {"sim_episodes", "real_episodes_sim_cnn"}
    assert (tmp_path / "sim2real.png").is_file()
    cached = sorted(p.name for p in (tmp_path / "results").iterdir())
    stamps = {p: (tmp_path / "results" / p).stat().st_mtime_ns for p in cached}
    assert main(argv) == 0  # resumes: every arm/seed result is reused, not refitted
    assert {p: (tmp_path / "results" / p).stat().st_mtime_ns for p in cached} == stamps
