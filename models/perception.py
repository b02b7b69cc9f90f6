"""The per-look perception pipeline: image -> preprocessing -> calibrated CNN posterior and
Radon orientation. The same object serves real turntable frames and rendered sonar images."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models import augment
from models.calibration import softmax
from models.cnn import CNNCheckpoint, SonarCNN
from models.orientation import OrientationEstimator
from models.preprocess import preprocess


def _compile_for_one_image(model: SonarCNN) -> torch.jit.ScriptModule:
    """Trace, freeze and optimise the eval-mode CNN for 1-image CPU inference (folds BatchNorm
    into the convolutions and uses oneDNN kernels): about 2.3x faster than eager per look."""
    size = model.config.input_size
    # torch 2.13 marks TorchScript deprecated in favour of torch.compile, which would need a C
    # compiler and seconds of start-up per process; TorchScript is kept while torch is pinned.
    with warnings.catch_warnings(), torch.inference_mode():
        warnings.simplefilter("ignore", DeprecationWarning)
        traced = torch.jit.trace(model.eval(), torch.zeros(1, 1, size, size))
        return torch.jit.optimize_for_inference(torch.jit.freeze(traced))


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
        self._forward = _compile_for_one_image(self.model)

    @classmethod
    def load(cls, checkpoint_path: str | Path) -> "Perception":
        checkpoint = CNNCheckpoint.load(checkpoint_path)
        return cls(checkpoint.model(), checkpoint.temperature, checkpoint.class_names, checkpoint.class_prior,
                   checkpoint.heldout_confusion, checkpoint.data_manifest_hash)

    def posterior_of_preprocessed(self, image: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            logits = self._forward(torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32))[None, None])
        return softmax(logits.numpy()[0], self.temperature)

    def observe(self, image: np.ndarray, rng: np.random.Generator | None = None, perturbed: bool = False) -> Observation:
        """One look. ``perturbed`` applies the GUIDE's occlusion and jitter (needs ``rng``)."""
        x = preprocess(image)
        if perturbed:
            if rng is None:
                raise ValueError("a perturbed observation needs an explicit rng")
            x = augment.perturb(x, rng)
        return Observation(self.posterior_of_preprocessed(x), self.orientation(x))
