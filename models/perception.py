"""The per-look perception pipeline: image -> preprocessing -> calibrated CNN posterior and
Radon orientation. The same object serves real turntable frames and rendered sonar images."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models import augment
from models.calibration import softmax
from models.cnn import SonarCNN, build_model, load_checkpoint
from models.orientation import OrientationEstimator
from models.preprocess import preprocess


@dataclass(frozen=True)
class Observation:
    posterior: np.ndarray  # (C,) calibrated p(class | image)
    orientation_deg: float  # Radon theta* in [0, 180)


class Perception:
    """A loaded CNN checkpoint with its temperature, plus the fast orientation estimator."""

    def __init__(self, model: SonarCNN, temperature: float, class_names: tuple[str, ...],
                 class_prior: np.ndarray, heldout_confusion: np.ndarray, manifest_hash: str):
        self.model = model.eval()
        self.temperature = float(temperature)
        self.class_names = class_names
        self.class_prior = np.asarray(class_prior, dtype=np.float64)
        self.heldout_confusion = np.asarray(heldout_confusion, dtype=np.float64)
        self.manifest_hash = manifest_hash
        self.orientation = OrientationEstimator()

    @classmethod
    def load(cls, checkpoint_path: str | Path) -> "Perception":
        payload = load_checkpoint(Path(checkpoint_path))
        return cls(build_model(payload["cnn_config"], payload["state_dict"]), payload["temperature"],
                   tuple(payload["class_names"]), payload["class_prior"], payload["heldout_confusion"],
                   payload["data_manifest_hash"])

    def posterior_of_preprocessed(self, image: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            logits = self.model(torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None, None])
        return softmax(logits.numpy()[0], self.temperature)

    def observe(self, image: np.ndarray, rng: np.random.Generator | None = None, perturbed: bool = False) -> Observation:
        """One look. ``perturbed`` applies the GUIDE's occlusion and jitter (needs ``rng``)."""
        x = preprocess(image)
        if perturbed:
            if rng is None:
                raise ValueError("a perturbed observation needs an explicit rng")
            x = augment.perturb(x, rng)
        return Observation(self.posterior_of_preprocessed(x), self.orientation(x))
