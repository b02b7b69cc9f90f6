"""CNN checkpoints: loading can never run code, and a damaged or foreign file fails with a
message naming it instead of giving NaN outputs."""

from __future__ import annotations

import os
import pickle
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from agents.cli import main
from models.cnn import CHECKPOINT_FORMAT, CheckpointError, CNNCheckpoint, CNNConfig, SonarCNN, load_weights, save_weights


def _checkpoint(classes: int = 3) -> CNNCheckpoint:
    model = SonarCNN(CNNConfig(classes, 4))
    return CNNCheckpoint(cnn_config=asdict(model.config), state_dict=model.state_dict(),
                         class_names=tuple(f"c{i}" for i in range(classes)), class_prior=np.full(classes, 1 / classes),
                         temperature=0.5, heldout_confusion=np.full((classes, classes), 1 / classes),
                         data_manifest_hash="abc", train_config={"split": "sector"})


class _RunsCode:
    """Unpickling this calls os.system: what a crafted checkpoint would do."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_crafted_checkpoint_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "cnn.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "payload": _RunsCode(str(marker))}, path)
    with pytest.raises(CheckpointError, match="not a readable active-fls checkpoint"):
        CNNCheckpoint.load(path)
    assert main(["classify", "--checkpoint", str(path), str(tmp_path / "x.png")]) == 2
    assert not marker.exists()
    with open(path, "wb") as handle:  # a bare pickle (not a torch zip) as well
        pickle.dump(_RunsCode(str(marker)), handle)
    with pytest.raises(CheckpointError):
        CNNCheckpoint.load(path)
    assert not marker.exists()


def test_round_trip_and_content_hash(tmp_path):
    checkpoint = _checkpoint()
    checkpoint.save(tmp_path / "a.pt")
    checkpoint.save(tmp_path / "b.pt")
    loaded = CNNCheckpoint.load(tmp_path / "a.pt")
    assert loaded.class_names == checkpoint.class_names
    assert loaded.content_hash() == CNNCheckpoint.load(tmp_path / "b.pt").content_hash() == checkpoint.content_hash()
    other = replace(checkpoint, temperature=0.6)
    assert other.content_hash() != checkpoint.content_hash()


def _payload(checkpoint: CNNCheckpoint) -> dict:
    return checkpoint._payload()


@pytest.mark.parametrize("damage, message", [
    (lambda p: p.pop("temperature"), r"missing \['temperature'\]"),
    (lambda p: p.update(extra=1), r"unknown \['extra'\]"),
    (lambda p: p.update(temperature=float("nan")), "temperature must be a finite number > 0"),
    (lambda p: p.update(temperature=0.0), "temperature must be a finite number > 0"),
    (lambda p: p.update(class_names=["c0", "c1"]), "does not match 2 class names"),
    (lambda p: p.update(state_dict={k: (v[..., :1] if v.dim() else v) for k, v in p["state_dict"].items()}),
     "size mismatch"),
    (lambda p: p.update(heldout_confusion=torch.zeros(3, 3)), "heldout_confusion"),
    (lambda p: p.update(format=1), "format 2"),
])
def test_damaged_checkpoints_are_refused_on_load(tmp_path, damage, message):
    payload = _payload(_checkpoint())
    damage(payload)
    path = tmp_path / "cnn.pt"
    torch.save(payload, path)
    with pytest.raises(CheckpointError, match=message):
        CNNCheckpoint.load(path)


def test_bare_weights_round_trip(tmp_path):
    model = SonarCNN(CNNConfig(3, 4))
    save_weights(tmp_path / "w.pt", model, "tag-1")
    loaded, tag = load_weights(tmp_path / "w.pt")
    assert tag == "tag-1"
    for name, tensor in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[name], tensor)
