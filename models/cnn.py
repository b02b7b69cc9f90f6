"""The CNN observation model: architecture and checkpoint files.

``SonarCNN``: four 3x3 conv blocks (BatchNorm, ReLU, 2x2 max-pool) of widths w, 2w, 4w, 4w on
a 1 x 64 x 64 image, global average pooling (no dense layer over positions, so a shifted target
gives nearly the same features, which the jitter perturbation needs), dropout and one linear
layer. With w = 24 it has about 0.14 M parameters and runs a 1-image forward pass in well under
a millisecond on one CPU thread.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn

from models.io import atomic_path

CHECKPOINT_FORMAT = 1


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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x).mean(dim=(2, 3), keepdim=True))


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic torch.save: a temporary file in the same folder, then rename."""
    with atomic_path(path) as temporary:
        torch.save({"format": CHECKPOINT_FORMAT, **payload}, temporary)


def load_checkpoint(path: Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"CNN checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # torch raises several types for a damaged file
        raise ValueError(f"{path}: not a readable CNN checkpoint ({error})") from error
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an active-fls CNN checkpoint (format {CHECKPOINT_FORMAT})")
    return payload


def build_model(config_dict: dict, state_dict: dict) -> SonarCNN:
    model = SonarCNN(CNNConfig(**config_dict))
    model.load_state_dict(state_dict)
    return model.eval()


def config_dict(config: CNNConfig) -> dict:
    return asdict(config)
