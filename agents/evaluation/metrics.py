"""Evaluation metrics of the GUIDE, computed from per-episode logs (pure functions, no I/O).

Definitions (GUIDE, "Evaluation protocol"):

- ``final_accuracy``: share of episodes whose declared class is right.
- ``accuracy_by_observations[n-1]``, n = 1..8: share right after min(n, looks of that
  episode) looks, so a stopped episode keeps its decision.
- ``steps_to_90``: moves m = looks - 1 at which that curve first reaches 0.90, linearly
  interpolated between whole moves; 0 if the first look already does; None if never.
- 95% intervals are Wilson score intervals; ``ece_final_belief`` is the expected calibration
  error of the declaring distribution's top probability at the end of each episode.
- timing medians are over all measured decisions / looks / episodes, in milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from models.protocol import NUM_VIEWPOINTS
from models.calibration import calibration_error

WILSON_Z_95 = 1.959963984540054
ACCURACY_THRESHOLD = 0.90


@dataclass(frozen=True)
class EpisodeLog:
    """What one agent did in one episode."""

    label: int
    """True class."""
    predictions: tuple[int, ...]
    """Declared class after each look (length = looks taken, 1..8)."""
    viewpoints: tuple[int, ...]
    """Viewpoint of each look, in order."""
    beliefs: np.ndarray
    """(looks, C) the declaring distribution after each look."""
    path_length_m: float
    """Distance moved on the circle, metres."""
    decision_ms: tuple[float, ...]
    """Time of each action choice, milliseconds."""
    episode_ms: float
    """Wall time of the whole episode, milliseconds."""

    @property
    def looks(self) -> int:
        """Looks taken (1..8)."""
        return len(self.predictions)

    @property
    def correct(self) -> bool:
        return self.predictions[-1] == self.label

    @property
    def final_confidence(self) -> float:
        return float(np.max(self.beliefs[-1]))


def accuracy_by_observations(logs: Sequence[EpisodeLog], max_looks: int = NUM_VIEWPOINTS) -> np.ndarray:
    """(max_looks,) share of episodes right after min(n, looks) looks, n = 1..max_looks."""
    if not logs:
        raise ValueError("no episodes")
    right = np.zeros(max_looks)
    for log in logs:
        for n in range(1, max_looks + 1):
            right[n - 1] += log.predictions[min(n, log.looks) - 1] == log.label
    return right / len(logs)


def steps_to_threshold(curve: Sequence[float], threshold: float = ACCURACY_THRESHOLD) -> float | None:
    """Moves (curve index) where ``curve`` first reaches ``threshold``, linearly interpolated."""
    curve = np.asarray(curve, dtype=np.float64)
    reached = np.flatnonzero(curve >= threshold)
    if reached.size == 0:
        return None
    i = int(reached[0])
    if i == 0:
        return 0.0
    below, above = curve[i - 1], curve[i]
    return float(i - 1 + (threshold - below) / (above - below))


def wilson_interval(successes: float, trials: int, z: float = WILSON_Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion."""
    if trials <= 0:
        raise ValueError("trials must be positive")
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def summarize(logs: Sequence[EpisodeLog], step_ms: Sequence[float], episode_ms: Sequence[float],
              timing_source: str) -> dict:
    """METRICS of one agent in one condition (JSON-ready).

    ``step_ms`` / ``episode_ms`` are the measured whole-look and whole-episode times (live
    perception when available, else table lookups: ``timing_source`` says which).
    """
    curve = accuracy_by_observations(logs)
    n = len(logs)
    right = sum(log.correct for log in logs)
    return {
        "episodes": n,
        "final_accuracy": right / n,
        "final_accuracy_ci95": list(wilson_interval(right, n)),
        "accuracy_by_observations": curve.tolist(),
        "accuracy_by_observations_ci95": [list(wilson_interval(a * n, n)) for a in curve],
        "steps_to_90": steps_to_threshold(curve),
        "mean_observations": float(np.mean([log.looks for log in logs])),
        "mean_path_length_m": float(np.mean([log.path_length_m for log in logs])),
        "decision_ms_median": _median([d for log in logs for d in log.decision_ms]),
        "step_ms_median": _median(step_ms),
        "episode_ms_median": _median(episode_ms),
        "timing_source": timing_source,
        "ece_final_belief": calibration_error([log.final_confidence for log in logs],
                                                       [log.correct for log in logs]),
    }
