"""The sim-to-real experiment: the validation frames and k-shot pools, test frames steering no fit,
the calibration flag, and a --quick smoke run on the real data (schema and resume)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

import agents.experiments.sim2real as sim2real
from agents.cli import main
from agents.experiments.sim2real import (SIM_ARMS, Sim2RealExperiment, epoch_indices, every_nth_of_each_sequence,
                                         k_shot_indices, validation_indices)
from agents.experiments.sim2real_config import QUICK, SHOTS
from models.cnn import CNNConfig, SonarCNN
from models.preprocess import preprocess
from models.splits import CROSSFIT_GUARD_DEG, TEST, TRAIN, crossfit_member, sector_partition
from models.train_cnn import FrameSet, predict_logits
from sim.appearance import SimAppearance


def _frames(classes: int = 3, lengths: tuple[int, ...] = (103,), seed: int = 0) -> FrameSet:
    """Sequences of `lengths` frames per class over one rotation; image k of class c is a square
    blob of side 8 + 6c on noise, so that a tiny CNN learns something."""
    rng = np.random.default_rng(seed)
    images, labels, azimuth, sequence = [], [], [], []
    for c in range(classes):
        for length in lengths:
            for i in range(length):
                image = rng.integers(0, 60, (40, 40)).astype(np.uint8)
                side = 8 + 6 * c
                image[20 - side // 2:20 + side // 2, 20 - side // 2:20 + side // 2] = 200
                images.append(image)
                labels.append(c)
                azimuth.append(360.0 * i / length)
                sequence.append(len(set(sequence)) if i == 0 else sequence[-1])
    azimuth = np.array(azimuth)
    return FrameSet(images, np.array(labels), azimuth, np.array(sequence), sector_partition(azimuth),
                    crossfit_member(azimuth))


def test_accuracy_by_pose_splits_the_frames_of_a_partition_by_their_pose(tmp_path):
    frames = _frames(lengths=(40,))
    frames = dataclasses.replace(frames, poses=["standing" if i % 3 else "sideways" for i in range(len(frames.labels))])
    experiment = Sim2RealExperiment(QUICK, tmp_path, tmp_path / "no-data", tmp_path / "no-sim", progress=False)
    experiment._real, experiment._class_names = frames, ("a", "b", "c")
    model = SonarCNN(CNNConfig(num_classes=3, width=4)).eval()
    index = np.flatnonzero(frames.partition == TRAIN)
    correct = predict_logits(model, [preprocess(frames.images[i]) for i in index]).argmax(1) == frames.labels[index]
    poses = np.array(frames.poses)[index]
    by_pose = experiment.accuracy_by_pose(model, TRAIN)
    assert by_pose == pytest.approx({"sideways": correct[poses == "sideways"].mean(),
                                     "standing": correct[poses == "standing"].mean()})
    assert experiment.accuracy(model, TRAIN) == pytest.approx(correct.mean())


def test_k_shot_draws_k_pool_frames_per_class():
    frames = _frames(lengths=(103,))
    picked = k_shot_indices(frames, "5", np.random.default_rng(0))
    assert np.bincount(frames.labels[picked]).tolist() == [5, 5, 5]
    assert np.all(frames.partition[picked] == TRAIN)
    everything = k_shot_indices(frames, "all", np.random.default_rng(0))
    assert set(picked) <= set(everything) and set(everything) < set(np.flatnonzero(frames.partition == TRAIN))


def test_validation_frames_are_disjoint_from_every_pool_and_the_test_sectors():
    frames = _frames(classes=4, lengths=(88, 103, 135))  # the real dataset's sequence lengths span 88-135
    validation = validation_indices(frames)
    assert validation.size and np.all(frames.partition[validation] == TRAIN)
    assert set(np.unique(frames.labels[validation])) == set(range(4))  # every class validates
    drawn = np.unique(np.concatenate([k_shot_indices(frames, k, np.random.default_rng([seed, SHOTS.index(k)]))
                                      for k in SHOTS for seed in range(3)]))
    assert not set(drawn) & set(validation)
    assert not set(validation) & set(np.flatnonzero(frames.partition == TEST))
    for v in validation:  # the cross-fit guard band lies between validation and anything drawn
        same = drawn[frames.sequence[drawn] == frames.sequence[v]]
        gap = np.abs(frames.azimuth_deg[same] - frames.azimuth_deg[v]) % 360.0
        assert np.minimum(gap, 360.0 - gap).min() >= CROSSFIT_GUARD_DEG


def test_the_synthetic_stopping_set_takes_every_nth_frame_of_each_sequence():
    frames = _frames(classes=2, lengths=(10, 7))
    assert every_nth_of_each_sequence(frames, 4).tolist() == [0, 4, 8, 10, 14, 17, 21, 25, 27, 31]


def test_small_training_sets_are_repeated_to_an_epoch():
    assert epoch_indices(np.arange(85), 1024).size == 85 * 12
    assert np.array_equal(epoch_indices(np.arange(2000), 1024), np.arange(2000))


def test_fits_are_keyed_by_the_settings_they_depend_on():
    more = dataclasses.replace(QUICK, seeds=3, shots=SHOTS, policy_timesteps=0)
    assert more.fits_hash == QUICK.fits_hash and more.config_hash != QUICK.config_hash
    assert dataclasses.replace(QUICK, epoch_views=128).fits_hash != QUICK.fits_hash
    calibrated = QUICK.with_appearance(SimAppearance().replace_flat({"gain_db": 3.0}))
    assert calibrated.fits_hash != QUICK.fits_hash and calibrated.calibrated and not QUICK.calibrated
    assert calibrated.uncalibrated_synthetic == QUICK.synthetic


def test_an_uncalibrated_run_fits_each_sim_cnn_once(tmp_path):
    """Uncalibrated, sim_only and sim_only_uncalibrated train on one set with one stopping: run
    side by side (Ray) both would fit it; the twin must wait and read the fit."""
    jobs = [(arm, None, seed) for seed in (0, 1) for arm in SIM_ARMS]
    uncalibrated = Sim2RealExperiment(QUICK, tmp_path, tmp_path / "no-data", tmp_path / "no-sim", progress=False)
    distinct, twins = uncalibrated._distinct_fits(jobs)
    assert twins == [("sim_only_uncalibrated", None, 0), ("sim_only_uncalibrated", None, 1)]
    assert sorted(distinct + twins) == sorted(jobs)
    calibrated = Sim2RealExperiment(QUICK.with_appearance(SimAppearance().replace_flat({"gain_db": 3.0})),
                                    tmp_path, tmp_path / "no-data", tmp_path / "no-sim", progress=False)
    assert calibrated._distinct_fits(jobs) == (jobs, [])


def _experiment(tmp_path, real: FrameSet, sim: FrameSet) -> Sim2RealExperiment:
    """An experiment on in-memory frames (no dataset, no rendering): its frame caches filled directly."""
    config = dataclasses.replace(QUICK, epoch_views=32).with_appearance(SimAppearance().replace_flat({"gain_db": 3.0}))
    experiment = Sim2RealExperiment(config, tmp_path, tmp_path / "no-data", tmp_path / "no-sim", progress=False)
    experiment._real, experiment._class_names = real, ("a", "b", "c")
    for synthetic in (config.synthetic, config.uncalibrated_synthetic, config.heldout_synthetic):
        experiment._synthetic[synthetic.config_hash] = sim
    return experiment


def test_test_sector_frames_steer_no_fit(tmp_path, monkeypatch):
    """Scrambling every test-sector label and image changes no fit: the same epochs, histories and weights."""
    fits = []

    def recording_fit(*args, **kwargs):
        result = fit(*args, **kwargs)
        fits.append((result.best_epoch, result.history, {k: v.clone() for k, v in result.model.state_dict().items()}))
        return result

    fit = sim2real.fit
    monkeypatch.setattr(sim2real, "fit", recording_fit)
    torch.set_num_threads(1)
    real, sim = _frames(seed=0), _frames(seed=1)
    scrambled = dataclasses.replace(real, images=list(real.images), labels=real.labels.copy())
    test = np.flatnonzero(real.partition == TEST)
    scrambled.labels[test] = (scrambled.labels[test] + 1) % 3
    for i in test:
        scrambled.images[i] = 255 - real.images[i]
    runs = []
    for name, frames in (("clean", real), ("scrambled", scrambled)):
        fits.clear()
        experiment = _experiment(tmp_path / name, frames, sim)
        results = [experiment.run_arm(arm, None, 0) for arm in SIM_ARMS]
        results += [experiment.run_arm(arm, "5", 0) for arm in ("real_only", "sim_pretrained")]
        runs.append((results, list(fits)))
    (clean, clean_fits), (mixed, mixed_fits) = runs
    assert len(clean_fits) == 5  # one per arm (sim_pretrained starts from sim_only's saved CNN)
    for a, b in zip(clean_fits, mixed_fits):
        assert a[0] == b[0] and a[1] == b[1]
        assert all(torch.equal(a[2][k], b[2][k]) for k in a[2])
    for a, b in zip(clean, mixed):
        assert {k: v for k, v in a.items() if k not in ("test_accuracy", "seconds", "fit_seconds")} == \
               {k: v for k, v in b.items() if k not in ("test_accuracy", "seconds", "fit_seconds")}


def _calibration_file(tmp_path) -> str:
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps({"appearance": SimAppearance().replace_flat({"gain_db": 3.0}).to_json()}))
    return str(path)


@pytest.mark.parametrize("content, message", [("not json", "not readable JSON"), ("{}", 'no "appearance"'),
                                              ('{"appearance": {"gain_db": 99}}', "gain_db")])
def test_a_bad_calibration_file_is_a_clear_error(tmp_path, capsys, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    assert main(["experiment", "sim2real", "--quick", "--out", str(tmp_path / "e"), "--calibration", str(path)]) == 2
    error = capsys.readouterr().err
    assert str(path) in error and message in error
    assert not (tmp_path / "e").exists()


def test_a_missing_shipped_calibration_says_what_to_do(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("sim.appearance.CALIBRATION_FILE", tmp_path / "aris_calibration.json")
    assert main(["experiment", "sim2real", "--quick", "--out", str(tmp_path / "e")]) == 2
    error = capsys.readouterr().err
    assert "aris_calibration.json does not exist" in error and "--calibration none" in error


def test_quick_run_writes_the_schema_and_resumes(tmp_path, real_data_dir):
    argv = ["experiment", "sim2real", "--quick", "--out", str(tmp_path), "--data-dir", str(real_data_dir),
            "--real-cnn", str(tmp_path / "no-real-cnn"), "--calibration", _calibration_file(tmp_path)]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "sim2real.json").read_text())
    arms = summary["arms"]
    assert set(arms) == {"real_only", "sim_pretrained", "sim_only", "sim_only_uncalibrated", "sim_only_synthetic_val"}
    assert set(arms["real_only"]) == set(arms["sim_pretrained"]) == {"5", "all"}
    for block in (*arms["real_only"].values(), *arms["sim_pretrained"].values(),
                  *(arms[arm] for arm in SIM_ARMS)):
        assert 0.0 <= block["mean"] <= 1.0 and block["std"] >= 0.0
    assert summary["calibrated"] is True
    assert summary["stopped_on"]["sim_only"] == "real" and summary["stopped_on"]["sim_only_synthetic_val"] == "synthetic"
    assert summary["validation"]["real_frames"] > 0 and summary["validation"]["pool_frames"] > 0
    assert summary["config"]["synthetic"]["appearance"]["gain_db"] == 3.0
    assert all(r["best_epoch"] <= r["epochs_run"] <= QUICK.cnn.max_epochs for r in summary["per_seed"])
    assert set(summary["active"]["sim_trained"]) == {"final_accuracy", "mean_observations"}
    assert summary["active"]["sim_trained"]["final_accuracy"] == \
           summary["active"]["results"]["real_episodes_sim_cnn"]["proposed"]["final_accuracy"]
    assert set(summary["active"]["results"]) == {"sim_episodes", "real_episodes_sim_cnn"}
    assert (tmp_path / "sim2real.png").is_file()
    cached = sorted(p.name for p in (tmp_path / "results").iterdir())
    stamps = {p: (tmp_path / "results" / p).stat().st_mtime_ns for p in cached}
    assert main(argv) == 0  # resumes: every arm/seed result is reused, not refitted
    assert {p: (tmp_path / "results" / p).stat().st_mtime_ns for p in cached} == stamps
