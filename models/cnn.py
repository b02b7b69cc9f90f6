"""The CNN observation model: architecture and checkpoint files.

``SonarCNN``: four 3x3 conv blocks (BatchNorm, ReLU, 2x2 max-pool) of widths w, 2w, 4w, 4w on
a 1 x 64 x 64 image, global average pooling (no dense layer over positions, so a shifted target
gives nearly the same features, which the jitter perturbation needs), dropout and one linear
layer. With w = 24 it has about 0.14 M parameters and runs a 1-image forward pass in well under
a millisecond on one CPU thread.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from models.io import atomic_path
from models.errors import ActiveFLSError

@dataclass(frozen=True)
class CNNConfig:
    num_classes: int
    width: int = 24
    dropout: float = 0.3
    input_size: int = 64


class SonarCNN(nn.Module):
    def __init__(self, config: CNNConfig):
        super().__init__()
        self.config = config
        w = config.width
        widths = [1, w, 2 * w, 4 * w, 4 * w]
        blocks = []
        for c_in, c_out in zip(widths[:-1], widths[1:]):
            blocks += [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out),
                       nn.ReLU(inplace=True), nn.MaxPool2d(2)]
        self.features = nn.Sequential(*blocks)
        self.head = nn.Sequential(nn.Flatten(), nn.Dropout(config.dropout), nn.Linear(widths[-1], config.num_classes))
        # channels-last (NHWC) on CPU: oneDNN's convolutions and max-pooling run without layout
        # reorders, so fits and batched predictions are faster than in NCHW (README, Perception)
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.contiguous(memory_format=torch.channels_last)
        return self.head(self.features(x).mean(dim=(2, 3), keepdim=True))


class MeanLogits(nn.Module):
    """CNNs of one config as one network whose logits are the mean of theirs (the cross-fit CNNs).
    Stacking a pair into grouped convolutions saved 2% under ONNX Runtime (1.22 against 1.25 ms
    a look on the development machine), not worth the code, so the members run one after the other."""

    def __init__(self, members: list[SonarCNN]):
        super().__init__()
        if not members or any(member.config != members[0].config for member in members):
            raise ValueError("MeanLogits needs one or more CNNs of the same config")
        self.members = nn.ModuleList(members)
        self.config = members[0].config
        self.eval()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([member(x) for member in self.members]).mean(dim=0)


DEPLOY_MODES = ("full", "crossfit_adjacent", "crossfit_mean")
"""Which CNN answers for looks the cross-fitted CNNs did not hold out (test frames, live looks):
``full``, the CNN fitted on every training frame; ``crossfit_adjacent``, a cross-fit CNN that
fitted the training half-sector next to the frame, where its nearest training frames lie
(`models.splits.adjacent_crossfit_model`); ``crossfit_mean``, the mean logits of every cross-fit
CNN (2 or 4 forward passes a look). The two cross-fit modes use the model family that produced
the training beliefs (out of fold), at the same nearest-training-frame distance as ``full``, so
the beliefs a policy meets at deployment are distributed like the ones it trained on; ``full``
fits 2.7 (2 folds) or 1.5 (4 folds) times as many frames as a cross-fit CNN and is more accurate
and more confident than anything the training beliefs show."""
DEFAULT_DEPLOY = "full"


class CheckpointError(ActiveFLSError, ValueError):
    """A checkpoint file is missing, unreadable or not what it claims; the message names it."""


CHECKPOINT_FORMAT = 2
"""Version of the file layout below (1: pickled payloads, no longer read)."""


def _state_dict_hash(state_dict: dict, digest) -> None:
    for name in sorted(state_dict):
        digest.update(name.encode())
        digest.update(state_dict[name].detach().cpu().contiguous().numpy().tobytes())


@dataclass(frozen=True)
class CNNCheckpoint:
    """A trained observation model, as ``cnn.pt`` holds it.

    The file is ``torch.save`` of a dict of tensors and plain JSON types only, read back with
    ``torch.load(weights_only=True)``: loading a file can never run code. Every field is
    checked on load, so a damaged or foreign file fails with a message instead of NaN outputs.
    """

    cnn_config: dict
    """:class:`CNNConfig` fields."""
    state_dict: dict
    """Weights of the deployed CNN."""
    class_names: tuple[str, ...]
    class_prior: np.ndarray
    """(C,) class frequencies of the training frames."""
    temperature: float
    """Calibration temperature (> 0) applied to the logits."""
    heldout_confusion: np.ndarray
    """(C, C) P(CNN predicts z | class x) on frames the CNN did not fit, rows summing to 1."""
    data_manifest_hash: str
    """Manifest hash of the dataset the CNN was trained on."""
    train_config: dict
    """The training settings (grouping, crop, split, ...)."""
    crossfit_state_dicts: tuple[dict, ...] = ()
    """Weights of the cross-fitted CNNs (sector split: one per fold)."""
    experiment_hash: str | None = None
    """Set by experiments that cache a checkpoint under their own settings."""

    def __post_init__(self) -> None:
        classes = len(self.class_names)
        if classes < 2 or not all(isinstance(n, str) and n for n in self.class_names):
            raise CheckpointError(f"class_names must be at least 2 non-empty names, got {self.class_names!r}")
        if self.cnn_config.get("num_classes") != classes:
            raise CheckpointError(f"cnn_config.num_classes {self.cnn_config.get('num_classes')} does not match "
                                  f"{classes} class names")
        if not (np.isfinite(self.temperature) and self.temperature > 0):
            raise CheckpointError(f"temperature must be a finite number > 0, got {self.temperature}")
        prior = np.asarray(self.class_prior, dtype=np.float64)
        if prior.shape != (classes,) or not np.all(np.isfinite(prior)) or prior.min() < 0 or not np.isclose(prior.sum(), 1):
            raise CheckpointError(f"class_prior must be {classes} non-negative numbers summing to 1")
        confusion = np.asarray(self.heldout_confusion, dtype=np.float64)
        if (confusion.shape != (classes, classes) or not np.all(np.isfinite(confusion)) or confusion.min() < 0
                or not np.allclose(confusion.sum(1), 1)):
            raise CheckpointError(f"heldout_confusion must be a {classes}x{classes} matrix of probability rows")

    def model(self, state_dict: dict | None = None) -> SonarCNN:
        """The deployed CNN (or one of ``crossfit_state_dicts``), in eval mode."""
        return build_model(self.cnn_config, self.state_dict if state_dict is None else state_dict)

    def deployed_model(self, deploy: str = DEFAULT_DEPLOY) -> nn.Module:
        """The network that answers for every look under `deploy` (`DEPLOY_MODES`; not
        ``crossfit_adjacent``, whose member depends on the frame's azimuth), in eval mode."""
        if deploy == "full":
            return self.model()
        if deploy == "crossfit_mean":
            if len(self.crossfit_state_dicts) < 2:
                raise CheckpointError(f"deploy 'crossfit_mean' needs a cross-fitted CNN (two or more cross-fit "
                                      f"weight sets), this one has {len(self.crossfit_state_dicts)}")
            return MeanLogits([self.model(state) for state in self.crossfit_state_dicts])
        raise ValueError(f"deploy must be 'full' or 'crossfit_mean' for a frame-independent network, got {deploy!r}")

    def content_hash(self) -> str:
        """Hash of the weights and metadata (not of the file: ``torch.save`` output is not
        reproducible byte for byte)."""
        digest = hashlib.sha256()
        for state in (self.state_dict, *self.crossfit_state_dicts):
            _state_dict_hash(state, digest)
        meta = {k: v for k, v in self._payload().items() if k not in ("state_dict", "crossfit_state_dicts")}
        digest.update(json.dumps({k: (v.tolist() if isinstance(v, torch.Tensor) else v) for k, v in meta.items()},
                                 sort_keys=True).encode())
        return digest.hexdigest()[:16]

    def _payload(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "cnn_config": dict(self.cnn_config), "state_dict": self.state_dict,
                "class_names": list(self.class_names),
                "class_prior": torch.as_tensor(np.asarray(self.class_prior, dtype=np.float64)),
                "temperature": float(self.temperature),
                "heldout_confusion": torch.as_tensor(np.asarray(self.heldout_confusion, dtype=np.float64)),
                "data_manifest_hash": self.data_manifest_hash, "train_config": json.loads(json.dumps(self.train_config, default=str)),
                "crossfit_state_dicts": list(self.crossfit_state_dicts), "experiment_hash": self.experiment_hash}

    def save(self, path: str | Path) -> None:
        """Atomic write: a temporary file in the same folder, then rename."""
        with atomic_path(Path(path)) as temporary:
            torch.save(self._payload(), temporary)

    @classmethod
    def load(cls, path: str | Path) -> "CNNCheckpoint":
        payload = _load_payload(Path(path), set(f.name for f in fields(cls)))
        try:
            checkpoint = cls(
                cnn_config=payload["cnn_config"], state_dict=payload["state_dict"],
                class_names=tuple(payload["class_names"]), class_prior=_array(payload["class_prior"]),
                temperature=float(payload["temperature"]), heldout_confusion=_array(payload["heldout_confusion"]),
                data_manifest_hash=str(payload["data_manifest_hash"]), train_config=dict(payload["train_config"]),
                crossfit_state_dicts=tuple(payload["crossfit_state_dicts"]), experiment_hash=payload["experiment_hash"])
            for state in (checkpoint.state_dict, *checkpoint.crossfit_state_dicts):
                checkpoint.model(state)
        except (CheckpointError, TypeError, ValueError, RuntimeError, KeyError) as error:
            raise CheckpointError(f"{path}: invalid CNN checkpoint: {error}") from error
        return checkpoint


def save_weights(path: str | Path, model: SonarCNN, tag: str) -> None:
    """Bare CNN weights (an experiment's intermediate model), with a ``tag`` naming the settings
    they were trained under; the same safe file layout as :class:`CNNCheckpoint`."""
    with atomic_path(Path(path)) as temporary:
        torch.save({"format": CHECKPOINT_FORMAT, "cnn_config": asdict(model.config), "state_dict": model.state_dict(),
                    "tag": tag}, temporary)


def load_weights(path: str | Path) -> tuple[SonarCNN, str]:
    """The model and tag written by :func:`save_weights`."""
    payload = _load_payload(Path(path), {"cnn_config", "state_dict", "tag"})
    try:
        return build_model(payload["cnn_config"], payload["state_dict"]), str(payload["tag"])
    except (TypeError, ValueError, RuntimeError) as error:
        raise CheckpointError(f"{path}: invalid CNN weights: {error}") from error


def _array(value) -> np.ndarray:
    return value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value, dtype=np.float64)


def _load_payload(path: Path, expected: set[str]) -> dict:
    """The dict in ``path``, loaded without unpickling objects, with exactly ``expected`` keys."""
    if not path.is_file():
        raise FileNotFoundError(f"CNN checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for a damaged or unsafe file
        raise CheckpointError(f"{path}: not a readable active-fls checkpoint ({str(error).splitlines()[0]})") from error
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an active-fls checkpoint of format {CHECKPOINT_FORMAT}")
    keys = set(payload) - {"format"}
    if keys != expected:
        missing, unknown = sorted(expected - keys), sorted(keys - expected)
        raise CheckpointError(f"{path}: checkpoint keys differ (missing {missing}, unknown {unknown})")
    return payload


def build_model(config_dict: dict, state_dict: dict) -> SonarCNN:
    model = SonarCNN(CNNConfig(**config_dict))
    model.load_state_dict(state_dict)
    return model.eval()
