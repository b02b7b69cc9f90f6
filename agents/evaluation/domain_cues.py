"""By what synthetic crops differ from real ones: a linear probe per family of image cues.

The realism report's domain classifier (a small CNN) says whether real and synthetic crops can be
told apart at all. It cannot say by what. Here each cue family is a short feature vector computed
from the view the recogniser sees (`models.preprocess.preprocess`, 64 x 64, rows along range and
columns along bearing). A logistic regression on that vector alone is fitted and scored on the
domain classifier's own held-out parts. A family whose AUC stays near 0.5 matches the real sonar.
One near 1 gives the renders away by itself, and is what the physics should fix first.

The families are built so that each ignores what the others carry. The level distribution and
the spatial spectrum do not change when the crop is mirrored. The level distribution does not
change when its pixels are shuffled. The range profile does not change when the crop is mirrored
across bearing. `tests/test_domain_cues.py` checks each of these.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import torch

_QUANTILES = np.linspace(0.01, 0.99, 33)
_GRADIENT_QUANTILES = np.linspace(0.05, 0.99, 20)
_LAGS = (1, 2, 3, 4)
_SPECTRUM_BINS = 32
_LAYOUT_BLOCKS = 8
_L2 = 1e-3
"""Ridge penalty on the standardised weights (per mean log-loss): keeps the 64-feature profiles
from fitting the training part's noise."""
_CHUNK = 1024
"""Views per pass when computing features, so a large set never holds all its views at once."""


def _level_distribution(views: np.ndarray) -> np.ndarray:
    return np.quantile(views.reshape(len(views), -1), _QUANTILES, axis=1).T


def _spatial_spectrum(views: np.ndarray) -> np.ndarray:
    centred = views - views.mean(axis=(1, 2), keepdims=True)
    power = np.abs(np.fft.fftshift(np.fft.fft2(centred), axes=(1, 2))) ** 2
    size = views.shape[1]
    rows, columns = np.mgrid[:size, :size] - size // 2
    radius = np.minimum(np.hypot(rows, columns) * (_SPECTRUM_BINS / (size / 2)), _SPECTRUM_BINS - 1).astype(int)
    counts = np.bincount(radius.ravel(), minlength=_SPECTRUM_BINS)
    sums = np.stack([np.bincount(radius.ravel(), p.ravel(), _SPECTRUM_BINS) for p in power])
    return np.log(sums / np.maximum(counts, 1) + 1e-6)


def _texture_correlation(views: np.ndarray) -> np.ndarray:
    centred = views - views.mean(axis=(1, 2), keepdims=True)
    variance = (centred**2).mean(axis=(1, 2)) + 1e-9
    along_range = [(centred[:, k:, :] * centred[:, :-k, :]).mean(axis=(1, 2)) / variance for k in _LAGS]
    along_bearing = [(centred[:, :, k:] * centred[:, :, :-k]).mean(axis=(1, 2)) / variance for k in _LAGS]
    return np.stack(along_range + along_bearing, axis=1)


def _gradient_distribution(views: np.ndarray) -> np.ndarray:
    d_range, d_bearing = np.gradient(views, axis=(1, 2))
    magnitude = np.hypot(d_range, d_bearing).reshape(len(views), -1)
    return np.quantile(magnitude, _GRADIENT_QUANTILES, axis=1).T


def _range_profile(views: np.ndarray) -> np.ndarray:
    return views.mean(axis=2)


def _bearing_profile(views: np.ndarray) -> np.ndarray:
    return views.mean(axis=1)


def _coarse_layout(views: np.ndarray) -> np.ndarray:
    n, size = len(views), views.shape[1]
    block = size // _LAYOUT_BLOCKS
    return views.reshape(n, _LAYOUT_BLOCKS, block, _LAYOUT_BLOCKS, block).mean(axis=(2, 4)).reshape(n, -1)


CUE_FAMILIES: dict[str, tuple[Callable[[np.ndarray], np.ndarray], str]] = {
    "level_distribution": (_level_distribution, "33 quantiles of the view's levels (no layout, no texture)"),
    "spatial_spectrum": (_spatial_spectrum, "log power per spatial frequency, averaged over direction "
                                            "(texture and feature scale; no position)"),
    "texture_correlation": (_texture_correlation, "autocorrelation at lags 1-4 px along range and along "
                                                  "bearing (speckle grain)"),
    "gradient_distribution": (_gradient_distribution, "20 quantiles of the gradient magnitude (edge sharpness)"),
    "range_profile": (_range_profile, "mean level of each row: what lies before and behind the object"),
    "bearing_profile": (_bearing_profile, "mean level of each column: what lies beside the object"),
    "coarse_layout": (_coarse_layout, "mean levels of an 8 x 8 grid of blocks (where bright and dark lie)"),
}
"""Cue family -> (features of a (N, S, S) stack of views, what it carries)."""
ALL_FAMILIES = "all_families"
"""The probe on every family's features together."""
FAMILY_DESCRIPTIONS = {**{name: what for name, (_, what) in CUE_FAMILIES.items()},
                       ALL_FAMILIES: "every family's features together"}
"""What each probe of the report sees, by name."""


def cue_features(views: Iterable[np.ndarray]) -> dict[str, np.ndarray]:
    """Each family's (N, d) features of the views (each a preprocessed square image), computed a
    chunk of views at a time."""
    parts: dict[str, list[np.ndarray]] = {name: [] for name in CUE_FAMILIES}
    chunk: list[np.ndarray] = []

    def flush() -> None:
        stack = np.stack(chunk).astype(np.float64)
        if stack.ndim != 3 or stack.shape[1] != stack.shape[2] or stack.shape[1] % _LAYOUT_BLOCKS:
            raise ValueError(f"views must be squares whose side is a multiple of {_LAYOUT_BLOCKS}, got {stack.shape[1:]}")
        if not np.all(np.isfinite(stack)):
            raise ValueError("a view contains NaN or infinite values")
        for name, (features, _) in CUE_FAMILIES.items():
            parts[name].append(features(stack))
        chunk.clear()

    for view in views:
        chunk.append(np.asarray(view))
        if len(chunk) == _CHUNK:
            flush()
    if chunk:
        flush()
    if not parts["level_distribution"]:
        raise ValueError("no views to compute cue features from")
    families = {name: np.concatenate(blocks) for name, blocks in parts.items()}
    families[ALL_FAMILIES] = np.concatenate([families[name] for name in CUE_FAMILIES], axis=1)
    return families


def probe_scores(features: np.ndarray, positive: np.ndarray, train: np.ndarray, test: np.ndarray) -> np.ndarray:
    """Scores of rows ``test`` from a ridge logistic regression fitted on rows ``train`` (labels
    ``positive``), features standardised on the training rows; deterministic (L-BFGS from zero)."""
    mean = features[train].mean(axis=0)
    spread = features[train].std(axis=0)
    spread[spread < 1e-9] = 1.0  # a constant feature carries nothing; leave it at 0
    x = torch.from_numpy((features[train] - mean) / spread)
    y = torch.from_numpy(np.asarray(positive, dtype=np.float64)[train])
    weights = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    bias = torch.zeros(1, dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.LBFGS([weights, bias], max_iter=500, tolerance_grad=1e-9, line_search_fn="strong_wolfe")

    def loss() -> torch.Tensor:
        optimiser.zero_grad()
        value = torch.nn.functional.binary_cross_entropy_with_logits(x @ weights + bias, y) + _L2 * weights.square().sum()
        value.backward()
        return value

    optimiser.step(loss)
    with torch.no_grad():
        return (torch.from_numpy((features[test] - mean) / spread) @ weights + bias).numpy()
