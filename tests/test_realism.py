"""The realism report (``active-fls realism``): its JSON schema and figures, a domain classifier
and cue probes whose held-out AUCs are near 0.5 for one distribution on both sides and near 1 for
clearly different ones, real test-sector frames never read, a real recogniser's labels of the synthetic
crops scored against each object's label under the checkpoint's grouping, and bad input refused
with one message."""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from itertools import product
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from agents.cli import main
from agents.evaluation.domain_cues import ALL_FAMILIES, CUE_FAMILIES
from agents.evaluation.realism import (FIGURE_NAME, MEAN_VIEW_SIZE, REPORT_NAME, REPORTED_STATISTICS,
                                       VIEWS_FIGURE_NAME, roc_auc)
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate
from models.cnn import CNNCheckpoint, CNNConfig, SonarCNN
from models.splits import TRAIN, sector_partition
from models.turntable import Task, TurntableDataset, real_pose
from sim.crop_statistics import STATISTICS

OBJECTS = ("can", "wrench")
TINY = SyntheticConfig(per_object=2, frames=24, objects=OBJECTS, seed=0)
EPOCHS = "8"


def _as_real(sim_dir: Path, out: Path, transform=None) -> Path:
    """A folder in the real layout holding a synthetic set's frames (no manifest), optionally
    transformed, with every frame outside the training sectors overwritten by garbage: reading
    one fails."""
    for object_name in OBJECTS:
        shutil.copytree(sim_dir / object_name, out / object_name)
    for run in TurntableDataset.open(out, Task("objects18")).sequences.values():
        training = sector_partition(np.array([f.azimuth_deg for f in run])) == TRAIN
        for frame, keep in zip(run, training):
            if not keep:
                frame.path.write_bytes(b"not a PNG: a test-sector frame must never be read")
            elif transform is not None:
                cv2.imwrite(str(frame.path), transform(cv2.imread(str(frame.path), cv2.IMREAD_GRAYSCALE)))
    return out


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> dict[str, Path]:
    """A tiny synthetic set, and "real" folders made of another draw of the same simulator
    (same distribution) and of that draw inverted (clearly different)."""
    root = tmp_path_factory.mktemp("realism")
    sim = generate(TINY, root / "sim", progress=False)
    other = generate(SyntheticConfig(per_object=2, frames=24, objects=OBJECTS, seed=1), root / "other", progress=False)
    return {"root": root, "sim": sim, "same": _as_real(other, root / "same"),
            "inverted": _as_real(other, root / "inverted", lambda image: 255 - image)}


def _training_frames(root: Path, object_name: str) -> int:
    return sum(int(np.sum(sector_partition(np.array([f.azimuth_deg for f in run])) == TRAIN))
               for run in TurntableDataset.open(root, Task("objects18")).sequences.values()
               if run[0].object_name == object_name)


def _realism(sim: Path, real: Path, out: Path, *extra: str) -> int:
    return main(["realism", "--synthetic", str(sim), "--data-dir", str(real), "--out", str(out), "--epochs", EPOCHS,
                 *extra])


def test_roc_auc_is_the_share_of_pairs_ranked_right():
    rng = np.random.default_rng(0)
    scores = rng.integers(0, 5, 40).astype(float)  # many ties
    positive = rng.random(40) < 0.4
    weights = rng.uniform(0.5, 2.0, 40)
    pairs = [(weights[i] * weights[j], 1.0 if scores[i] > scores[j] else 0.5 if scores[i] == scores[j] else 0.0)
             for i, j in product(np.flatnonzero(positive), np.flatnonzero(~positive))]
    expected = sum(w * win for w, win in pairs) / sum(w for w, _ in pairs)
    assert roc_auc(scores, positive, weights) == pytest.approx(expected)
    assert roc_auc([0.1, 0.2, 0.9], [False, False, True]) == 1.0
    assert roc_auc([0.9, 0.2, 0.1], [False, False, True]) == 0.0


def test_one_distribution_on_both_sides_gives_auc_near_half(sets, capsys):
    out = sets["root"] / "same-report"
    assert _realism(sets["sim"], sets["same"], out) == 0  # would fail reading a corrupt test-sector frame
    report = json.loads((out / REPORT_NAME).read_text())
    classifier = report["domain_classifier"]
    assert abs(classifier["auc"] - 0.5) < 0.2, classifier
    assert set(classifier["per_object"]) == set(OBJECTS) == set(report["statistics"])
    assert all(0.0 <= auc <= 1.0 for auc in classifier["per_object"].values())
    for fold in classifier["folds"]:  # balanced: as many crops of each object from each side
        assert all(n > 0 for n in fold["train_crops_per_domain"].values())
        assert 0.0 <= fold["train_auc"] <= 1.0
    for entry in report["statistics"].values():
        for side in ("real", "sim"):
            assert set(REPORTED_STATISTICS) | set(STATISTICS) <= set(entry[side])
        assert set(entry["standardised_distance"]) >= set(STATISTICS)
    assert report["crops"]["real"] == {o: _training_frames(sets["same"], o) for o in OBJECTS}
    assert report["crops"]["sim"] == {o: TINY.per_object * TINY.frames for o in OBJECTS}
    assert report["synthetic_set"]["config_hash"] == TINY.config_hash
    assert set(classifier["cues"]["auc"]) == {*CUE_FAMILIES, ALL_FAMILIES} == set(classifier["cues"]["what"])
    assert all(0.0 <= auc <= 1.0 for auc in classifier["cues"]["auc"].values())
    assert abs(classifier["cues"]["auc"][ALL_FAMILIES] - 0.5) < 0.2, classifier["cues"]
    assert abs(np.median(list(classifier["cues"]["auc"].values())) - 0.5) < 0.15, classifier["cues"]
    for views in report["mean_views"].values():
        assert np.shape(views["real"]) == np.shape(views["sim"]) == (MEAN_VIEW_SIZE, MEAN_VIEW_SIZE)
    assert set(report["mean_views"]) == set(OBJECTS)
    assert (out / FIGURE_NAME).stat().st_size > 0 and (out / VIEWS_FIGURE_NAME).stat().st_size > 0
    printed = capsys.readouterr().out
    assert "held-out AUC" in printed and "level_distribution" in printed


def test_inverted_images_are_told_apart(sets):
    out = sets["root"] / "inverted-report"
    assert _realism(sets["sim"], sets["inverted"], out) == 0
    classifier = json.loads((out / REPORT_NAME).read_text())["domain_classifier"]
    assert classifier["auc"] > 0.95, classifier
    assert min(classifier["per_object"].values()) > 0.9, classifier
    assert classifier["cues"]["auc"][ALL_FAMILIES] > 0.9, classifier["cues"]


def test_same_seed_gives_the_same_report(sets):
    first, second = sets["root"] / "seeded-1", sets["root"] / "seeded-2"
    for out in (first, second):
        assert _realism(sets["sim"], sets["same"], out, "--seed", "3") == 0
    reports = [json.loads((out / REPORT_NAME).read_text()) for out in (first, second)]
    assert reports[0]["domain_classifier"] == reports[1]["domain_classifier"]
    assert reports[0]["statistics"] == reports[1]["statistics"]


def _only_can(sets) -> Path:
    folder = sets["root"] / "only-can"
    if not folder.exists():
        shutil.copytree(sets["same"] / "can", folder / "can")
    return folder


def _one_draw(sets) -> Path:
    return generate(SyntheticConfig(per_object=1, frames=4, objects=("can",), seed=2), sets["root"] / "one-draw",
                    progress=False)


@pytest.mark.parametrize("case, token", [
    ("missing", "does not exist"),
    ("not-synthetic", "not a synthetic set"),
    ("object-missing-from-real", "no real frames of wrench"),
    ("one-sequence-per-object", "--per-object 2"),
])
def test_bad_input_is_refused_with_one_message(sets, capsys, case, token):
    sim, real = {
        "missing": lambda: (sets["root"] / "nowhere", sets["same"]),
        "not-synthetic": lambda: (sets["same"], sets["same"]),
        "object-missing-from-real": lambda: (sets["sim"], _only_can(sets)),
        "one-sequence-per-object": lambda: (_one_draw(sets), sets["same"]),
    }[case]()
    assert _realism(sim, real, sets["root"] / f"bad-{case}") == 2
    error = capsys.readouterr().err
    assert token in error and "Traceback" not in error, error
    assert error.count("error:") == 1


@pytest.mark.real_data
def test_realism_on_the_real_data(real_data_dir, tmp_path):
    sim = generate(SyntheticConfig(per_object=2, frames=8, objects=("can",), seed=0), tmp_path / "sim", progress=False)
    assert main(["realism", "--synthetic", str(sim), "--out", str(tmp_path / "out"), "--data-dir", str(real_data_dir),
                 "--epochs", "2"]) == 0
    report = json.loads((tmp_path / "out" / REPORT_NAME).read_text())
    assert set(report["domain_classifier"]["per_object"]) == {"can"}
    training = _training_frames(real_data_dir, "can")
    assert report["crops"]["real"]["can"] == training
    assert report["statistics"]["can"]["real"]["width_beams"]["crops"] == training


def _always(tmp_path: Path, classes: tuple[str, ...], answer: str, grouping: str = "objects17") -> Path:
    """A checkpoint whose CNN answers `answer` for every image (zero weights into the last layer,
    a large bias on that class)."""
    model = SonarCNN(CNNConfig(len(classes), 4))
    with torch.no_grad():
        model.head[-1].weight.zero_()
        model.head[-1].bias.copy_(torch.tensor([10.0 if name == answer else 0.0 for name in classes]))
    path = tmp_path / f"always-{answer}-{grouping}.pt"
    CNNCheckpoint(cnn_config=asdict(model.config), state_dict=model.state_dict(), class_names=classes,
                  class_prior=np.full(len(classes), 1 / len(classes)), temperature=1.0,
                  heldout_confusion=np.full((len(classes), len(classes)), 1 / len(classes)),
                  data_manifest_hash="real", train_config={"grouping": grouping}).save(path)
    return path


def test_a_real_recogniser_is_scored_by_each_objects_label(sets, tmp_path):
    """Hand-computed: a CNN that always says `can` recognises every rendered can and no wrench;
    under the materials grouping, where both are metal, one that always says `metal` recognises both."""
    always_can = _always(tmp_path, ("can", "valve", "wrench"), "can")
    assert _realism(sets["sim"], sets["same"], tmp_path / "objects", "--recogniser", str(always_can)) == 0
    transfer = json.loads((tmp_path / "objects" / REPORT_NAME).read_text())["real_recogniser"]
    crops = TINY.per_object * TINY.frames
    assert transfer["per_object"] == {"can": {"accuracy": 1.0, "crops": crops, "taken_for": ["can", 1.0]},
                                      "wrench": {"accuracy": 0.0, "crops": crops, "taken_for": ["can", 1.0]}}
    assert transfer["accuracy"] == 0.5 and transfer["chance"] == pytest.approx(1 / 3)
    assert transfer["prediction_shares"] == {"can": 1.0, "valve": 0.0, "wrench": 0.0}
    runs = TurntableDataset.open(sets["sim"], Task("objects18")).sequences.values()
    poses = sorted({real_pose(frame.pose) for run in runs for frame in run})
    assert sorted(transfer["by_pose"]) == poses
    folder = tmp_path / "materials-cnn"  # a train-cnn folder stands for its cnn.pt
    folder.mkdir()
    _always(tmp_path, ("glass", "metal", "plastic"), "metal", grouping="materials6").rename(folder / "cnn.pt")
    assert _realism(sets["sim"], sets["same"], tmp_path / "materials", "--recogniser", str(folder)) == 0
    transfer = json.loads((tmp_path / "materials" / REPORT_NAME).read_text())["real_recogniser"]
    assert transfer["accuracy"] == 1.0 and transfer["checkpoint"]["grouping"] == "materials6"


@pytest.mark.parametrize("case, token", [("missing", "checkpoint not found"), ("corrupt", "not a readable"),
                                         ("foreign-classes", "hold none of the synthetic set's objects")])
def test_a_bad_recogniser_is_refused_with_one_message(sets, tmp_path, capsys, case, token):
    path = {"missing": lambda: tmp_path / "nowhere.pt",
            "corrupt": lambda: tmp_path / "corrupt.pt",
            "foreign-classes": lambda: _always(tmp_path, ("valve", "glass-jar"), "valve")}[case]()
    if case == "corrupt":
        path.write_bytes(b"not a checkpoint")
    assert _realism(sets["sim"], sets["same"], tmp_path / "out", "--recogniser", str(path)) == 2
    error = capsys.readouterr().err
    assert token in error and "Traceback" not in error, error
    assert not (tmp_path / "out" / REPORT_NAME).exists()
