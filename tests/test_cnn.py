"""CNN smoke test on a tiny dataset the test writes: training, checkpoint, report, classify,
look table."""

import dataclasses
import json
import shutil

import numpy as np
import pytest

from agents.cli import main
import torch

from models.calibration import softmax
from models.cnn import CheckpointError, CNNCheckpoint
from models.preprocess import preprocess
from models.look_table_builder import load_or_build_look_table
from models.perception import Perception
from pathlib import Path

from models.splits import TEST, TRAIN, adjacent_crossfit_model, crossfit_fold
from models.turntable import read_gray
from models.train_cnn import CNNTrainConfig, train_cnn

REPORT_KEYS = {"test_accuracy", "test_accuracy_perturbed", "test_accuracy_recropped", "shortcut_size_only_accuracy",
               "test_nll", "ece_before", "ece_after", "temperature", "per_class_accuracy", "confusion"}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from tests.conftest import write_fake_turntable

    root = write_fake_turntable(tmp_path_factory.mktemp("data"))
    out = tmp_path_factory.mktemp("cnn")
    config = CNNTrainConfig(max_epochs=3, patience=2, width=8, threads=1, seed=0)
    report = train_cnn(config, root, out)
    return root, out, report


@pytest.fixture(scope="module")
def trained2(trained, tmp_path_factory):
    """The same data with 2 cross-fit folds (the default has 4)."""
    root = trained[0]
    out = tmp_path_factory.mktemp("cnn2")
    config = CNNTrainConfig(max_epochs=3, patience=2, width=8, threads=1, seed=0, crossfit_folds=2)
    return root, out, train_cnn(config, root, out)


def test_report_and_checkpoint(trained):
    root, out, report = trained
    assert REPORT_KEYS <= set(report)
    on_disk = json.loads((out / "cnn_report.json").read_text())
    assert on_disk["test_accuracy"] == report["test_accuracy"]
    assert 0.0 <= report["test_accuracy"] <= 1.0 and report["temperature"] > 0
    assert np.array(report["confusion"]).sum() == report["frames"]["test"]
    checkpoint = CNNCheckpoint.load(out / "cnn.pt")
    assert checkpoint.class_names == ("can", "valve", "wrench")
    assert len(checkpoint.crossfit_state_dicts) == 4 and report["config"]["crossfit_folds"] == 4
    assert np.allclose(checkpoint.heldout_confusion.sum(1), 1.0)
    assert not list(out.glob("*.tmp"))


def test_perception_observe(trained):
    root, out, _ = trained
    perception = Perception.load(out / "cnn.pt")
    image = (np.random.default_rng(0).rayleigh(10, (70, 80))).astype(np.uint8)
    observation = perception.observe(image)
    assert observation.posterior.shape == (3,) and np.isclose(observation.posterior.sum(), 1.0)
    assert 0.0 <= observation.orientation_deg < 180.0
    with pytest.raises(ValueError, match="rng"):
        perception.observe(image, perturbed=True)
    # The optimised forward pass computes what the eager model computes.
    x = preprocess(image)
    with torch.inference_mode():
        eager = softmax(perception.model(torch.from_numpy(x)[None, None]).numpy()[0], perception.temperature)
    assert np.allclose(perception.posterior_of_preprocessed(x), eager, atol=1e-5)


def test_classify_reports_bad_images_and_keeps_going(trained, capsys, tmp_path):
    root, out, _ = trained
    good = root / "can" / "object-sideways-frame-000.png"
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    code = main(["classify", "--checkpoint", str(out / "cnn.pt"), str(bad), str(good)])
    captured = capsys.readouterr()
    assert code == 1
    assert "broken.png" in captured.err
    line = json.loads(captured.out.strip().splitlines()[-1])
    assert line["image"] == str(good) and set(line["posterior"]) == {"can", "valve", "wrench"}


def test_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    assert main(["classify", "--checkpoint", str(tmp_path / "none.pt"), "x.png"]) == 2
    assert "CNN checkpoint not found" in capsys.readouterr().err


def _check_out_of_fold(table, checkpoint: CNNCheckpoint, folds: int, deploy: str = "full") -> dict[str, int]:
    """A training frame's clean posterior is the cross-fit CNN's that held out its fold (and not
    another's); a test frame's is the deployed CNN's, or under ``crossfit_adjacent`` the CNN
    `models.splits.adjacent_crossfit_model` names. Returns the frames checked per partition."""
    models = {"deployed": checkpoint.model(), **{k: checkpoint.model(state)
                                                 for k, state in enumerate(checkpoint.crossfit_state_dicts)}}
    assert len(models) == folds + 1
    checked = {"train": 0, "test": 0}
    for seq in table.sequences[:2]:
        fold = crossfit_fold(seq.azimuth_deg, folds)
        adjacent = adjacent_crossfit_model(seq.azimuth_deg, folds)
        for i in range(len(seq.azimuth_deg)):
            x = torch.from_numpy(preprocess(read_gray(Path(seq.frame_paths[i]))))[None, None]
            with torch.inference_mode():
                outputs = {k: softmax(m(x).numpy()[0], checkpoint.temperature) for k, m in models.items()}
            if seq.partition[i] == TRAIN:
                expected = outputs[int(fold[i])]
                for k in range(folds):
                    if k != fold[i]:
                        assert not np.allclose(seq.posterior[i, 0], outputs[k], atol=1e-6)
                checked["train"] += 1
            elif seq.partition[i] == TEST:
                expected = outputs["deployed" if deploy == "full" else int(adjacent[i])]
                checked["test"] += 1
            else:
                continue
            assert np.allclose(seq.posterior[i, 0], expected, atol=1e-5)
    return checked


def test_look_table_is_cached_and_out_of_fold(trained):
    root, out, _ = trained
    table = load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    assert len(list(out.glob("looks-*.npz"))) == 1
    again = load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    assert again.key == table.key
    seq = table.sequences[0]
    assert seq.posterior.shape[1:] == (1 + 2 + seq.occluded_draws, 3) and np.allclose(seq.posterior.sum(-1), 1.0)
    assert seq.occluded_draws > 0
    assert (seq.partition == TRAIN).any() and (seq.partition == TEST).any()
    assert np.all((seq.orientation_deg >= 0) & (seq.orientation_deg < 180))
    checked = _check_out_of_fold(table, CNNCheckpoint.load(out / "cnn.pt"), 4)
    assert checked["train"] > 0 and checked["test"] > 0


@pytest.mark.parametrize("folds,deploy", [(4, "crossfit_adjacent"), (2, "full"), (2, "crossfit_adjacent")])
def test_look_table_is_out_of_fold_for_each_fold_count(trained, trained2, folds, deploy, tmp_path):
    """Every training frame's posterior comes from the one cross-fit CNN that held it out; under
    ``crossfit_adjacent`` a test frame's from the CNN that fitted the half-sector next to it."""
    root, trained_dir, report = trained if folds == 4 else trained2
    out = tmp_path / "cnn"  # its own folder: the tables it caches stay out of the other tests' way
    out.mkdir()
    shutil.copy(trained_dir / "cnn.pt", out / "cnn.pt")
    checkpoint = CNNCheckpoint.load(out / "cnn.pt")
    assert len(checkpoint.crossfit_state_dicts) == folds == report["config"]["crossfit_folds"]
    table = load_or_build_look_table(out, root, perturbed_draws=1, progress=False, deploy=deploy)
    checked = _check_out_of_fold(table, checkpoint, folds, deploy)
    assert checked["train"] > 0 and checked["test"] > 0


def test_crossfit_mean_deploys_the_mean_logits_of_every_cross_fit_cnn(trained, tmp_path):
    """Under ``--deploy crossfit_mean`` a test frame's posterior is softmax of the mean of the four
    cross-fit CNNs' logits (checked against each eager model), training frames keep their
    out-of-fold posteriors, and the live perception runs the same ensemble."""
    root, trained_dir, _ = trained
    out = tmp_path / "cnn"  # its own folder: the tables it caches stay out of the other tests' way
    out.mkdir()
    shutil.copy(trained_dir / "cnn.pt", out / "cnn.pt")
    full = load_or_build_look_table(out, root, perturbed_draws=1, progress=False)
    pair = load_or_build_look_table(out, root, perturbed_draws=1, progress=False, deploy="crossfit_mean")
    assert pair.key != full.key
    checkpoint = CNNCheckpoint.load(out / "cnn.pt")
    folds = [checkpoint.model(state) for state in checkpoint.crossfit_state_dicts]
    perception = Perception.load(out / "cnn.pt", deploy="crossfit_mean")
    checked = 0
    for seq_full, seq_pair in zip(full.sequences, pair.sequences):
        training = seq_full.partition == TRAIN
        assert np.array_equal(seq_pair.posterior[training], seq_full.posterior[training])
        for i in np.flatnonzero(seq_full.partition == TEST)[::7]:
            x = preprocess(read_gray(Path(seq_full.frame_paths[i])))
            with torch.inference_mode():
                logits = [m(torch.from_numpy(x)[None, None]).numpy()[0] for m in folds]
            assert len(logits) == 4
            expected = softmax(np.mean(logits, axis=0), checkpoint.temperature)
            assert np.allclose(seq_pair.posterior[i, 0], expected, atol=1e-5)
            assert not np.allclose(seq_pair.posterior[i, 0], seq_full.posterior[i, 0], atol=1e-4)
            assert np.allclose(perception.posterior_of_preprocessed(x), expected, atol=1e-5)
            checked += 1
    assert checked > 0
    with pytest.raises(ValueError, match="frame-independent"):
        checkpoint.deployed_model("crossfit_adjacent")
    single = dataclasses.replace(checkpoint, crossfit_state_dicts=())
    with pytest.raises(CheckpointError, match="crossfit_mean"):
        single.deployed_model("crossfit_mean")


def test_choices_ignore_test_labels(trained, tmp_path, monkeypatch):
    """Scrambling every test-sector label leaves early stopping, the temperature, the held-out
    confusion matrix and the fusion model unchanged: none of them reads a test label."""
    import models.train_cnn as train_module
    from agents.training.fusion import fit_fusion_for_table

    root, out, report = trained
    original = train_module.load_frames

    def scrambled(*args, **kwargs):
        frames = original(*args, **kwargs)
        test = frames.partition == TEST
        rng = np.random.default_rng(99)
        frames.labels = frames.labels.copy()
        frames.labels[test] = (frames.labels[test] + rng.integers(1, 3, test.sum())) % 3
        return frames

    monkeypatch.setattr(train_module, "load_frames", scrambled)
    config = CNNTrainConfig(max_epochs=3, patience=2, width=8, threads=1, seed=0)
    other = train_cnn(config, root, tmp_path / "scrambled")
    assert other["test_accuracy"] != report["test_accuracy"] or other["confusion"] != report["confusion"]
    assert other["temperature"] == report["temperature"]
    assert other["epochs"]["deployed"] == report["epochs"]["deployed"]
    a, b = CNNCheckpoint.load(out / "cnn.pt"), CNNCheckpoint.load(tmp_path / "scrambled" / "cnn.pt")
    assert np.array_equal(a.heldout_confusion, b.heldout_confusion)
    monkeypatch.undo()
    table_a = load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    table_b = load_or_build_look_table(tmp_path / "scrambled", root, perturbed_draws=2, progress=False)
    assert fit_fusion_for_table(table_a, episodes=200)[0] == fit_fusion_for_table(table_b, episodes=200)[0]


def test_a_cached_look_table_still_needs_its_data(trained, tmp_path):
    root, out, _ = trained
    load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    with pytest.raises(FileNotFoundError, match="turntable dataset not found"):
        load_or_build_look_table(out, tmp_path / "moved-away", perturbed_draws=2, progress=False)


def test_a_truncated_cache_is_rebuilt(trained):
    root, out, _ = trained
    table = load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    cache = next(out.glob("looks-*.npz"))
    cache.write_bytes(cache.read_bytes()[:100])
    with pytest.warns(UserWarning, match="unreadable look table cache"):
        rebuilt = load_or_build_look_table(out, root, perturbed_draws=2, progress=False)
    assert rebuilt.key == table.key
    np.testing.assert_array_equal(rebuilt.sequences[0].posterior, table.sequences[0].posterior)


def test_the_table_key_follows_the_weights_not_the_file_bytes(trained, tmp_path):
    root, out, _ = trained
    key = load_or_build_look_table(out, root, perturbed_draws=2, progress=False).key
    copy = tmp_path / "cnn"
    copy.mkdir()
    CNNCheckpoint.load(out / "cnn.pt").save(copy / "cnn.pt")  # a new file, the same weights
    assert load_or_build_look_table(copy, root, perturbed_draws=2, progress=False).key == key
