"""Evaluation metrics of the GUIDE, computed from per-episode logs (pure functions, no I/O).

Definitions (GUIDE, "Evaluation protocol"):

- ``final_accuracy``: share of episodes whose declared class is right.
- ``accuracy_by_observations[n-1]``, n = 1..8: share right after min(n, looks of that
  episode) looks, so a stopped episode keeps its decision.
- ``steps_to_90``: moves m = looks - 1 at which that curve first reaches 0.90, linearly
  interpolated between whole moves; 0 if the first look already does; None if never.
- 95% intervals are percentile bootstraps over turntable sequences (:func:`sequence_bootstrap`:
  resample sequences with replacement, keep each sequence's episodes), since errors cluster by
  sequence; comparisons of two agents are paired (same episodes, the per-episode difference
  resampled by sequence). ``ece_final_belief`` is the expected calibration error of the
  declaring distribution's top probability at the end of each episode, and
  ``ece_by_observations[n-1]`` the same after min(n, looks) looks (``_ci95``: its percentile
  interval over the same sequence resamples; ECE is biased upwards on few episodes, so the
  interval says how finely the test set can pin it, not that it is centred on the truth).
- ``frontier``: the baselines' accuracy-vs-looks curve (upper envelope of their points, linear
  between them) and each agent's accuracy minus the curve at the agent's mean looks, with a
  paired bootstrap interval over sequences (:func:`frontier_statement`).
- timing medians are over all measured decisions / looks / episodes, in milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from models.protocol import NUM_VIEWPOINTS
from models.calibration import calibrated_ece_floor, calibration_error, confidence_bins, weighted_calibration_errors

WILSON_Z_95 = 1.959963984540054
ACCURACY_THRESHOLD = 0.90
RELIABILITY_AGENT = "all_views"
"""Agent whose episodes give the reliability diagrams and the fused belief's ECE intervals in the
report (it fuses every look, so every n has every episode)."""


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
    sequence: int = -1
    """Turntable sequence of the episode (the bootstrap's resampling unit)."""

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


BOOTSTRAP_RESAMPLES = 2000


def _group_index(groups: np.ndarray) -> tuple[np.ndarray, int]:
    _, inverse = np.unique(np.asarray(groups), return_inverse=True)
    return inverse.reshape(-1), int(inverse.max()) + 1


def sequence_bootstrap_weights(groups: Sequence[int], rng: np.random.Generator,
                               resamples: int = BOOTSTRAP_RESAMPLES) -> np.ndarray:
    """(resamples, episodes) weights: how often each episode's sequence was drawn when the
    sequences are resampled with replacement (each draw keeps all of that sequence's episodes)."""
    inverse, count = _group_index(np.asarray(groups))
    draws = rng.integers(0, count, size=(resamples, count))
    per_group = np.zeros((resamples, count))
    np.add.at(per_group, (np.repeat(np.arange(resamples), count), draws.reshape(-1)), 1.0)
    return per_group[:, inverse]


def sequence_bootstrap(values: Sequence[float], groups: Sequence[int], rng: np.random.Generator,
                       resamples: int = BOOTSTRAP_RESAMPLES, level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the mean of ``values`` under resampling of ``groups``."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0 or values.shape != np.asarray(groups).shape:
        raise ValueError("values and groups must be non-empty and of equal length")
    weights = sequence_bootstrap_weights(groups, rng, resamples)
    means = (weights @ values) / weights.sum(axis=1)
    tail = (1.0 - level) / 2.0
    return float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail))


def paired_difference(a: Sequence[float], b: Sequence[float], groups: Sequence[int], rng: np.random.Generator,
                      resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """mean(a - b) over the same episodes and its paired sequence-bootstrap 95% interval."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError("a paired comparison needs the same episodes for both agents")
    lo, hi = sequence_bootstrap(a - b, groups, rng, resamples)
    return {"difference": float(np.mean(a - b)), "ci": [lo, hi]}


def curve_value(points: Sequence[tuple[float, float]], looks: np.ndarray) -> np.ndarray:
    """The baselines' curve at ``looks``: the upper envelope of (mean looks, accuracy) points
    (best accuracy reached with at most that many looks), linear between its corners and flat
    beyond the last; below the fewest looks it is extrapolated flat from the first corner."""
    pts = sorted(points)
    corners: list[tuple[float, float]] = []
    for x, y in pts:
        if corners and y <= corners[-1][1]:
            continue  # dominated: more looks, no better
        corners.append((x, y))
    xs = np.array([c[0] for c in corners])
    ys = np.array([c[1] for c in corners])
    return np.interp(np.asarray(looks, dtype=np.float64), xs, ys)


def frontier_statement(correct: dict[str, np.ndarray], looks: dict[str, np.ndarray], groups: np.ndarray,
                       baselines: Sequence[str], rng: np.random.Generator,
                       resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """Per agent not in ``baselines``: accuracy minus the baselines' curve at its mean looks
    (``accuracy_minus_curve``), with a paired sequence-bootstrap 95% interval (every resample
    recomputes every agent's accuracy and looks on the same resampled episodes, then the curve).
    Also the curve itself (``curve``: the baseline points) and, for each agent, the baseline
    with the fewest looks at least as accurate on the full sample (``matched_baseline``)."""
    baselines = [b for b in baselines if b in correct]
    if not baselines:
        raise ValueError("a frontier needs at least one baseline")
    weights = sequence_bootstrap_weights(groups, rng, resamples)
    totals = weights.sum(axis=1)

    def stats(name: str, w: np.ndarray, total):
        return (w @ np.asarray(correct[name], dtype=np.float64)) / total, (w @ np.asarray(looks[name], dtype=np.float64)) / total

    full = np.ones((1, len(groups)))
    base_full = {b: tuple(float(v[0]) for v in stats(b, full, np.array([len(groups)]))) for b in baselines}
    base_boot = {b: stats(b, weights, totals) for b in baselines}
    out = {"curve": {b: {"accuracy": base_full[b][0], "mean_observations": base_full[b][1]} for b in baselines},
           "agents": {}}
    for name in correct:
        if name in baselines:
            continue
        acc, mean_looks = (float(v[0]) for v in stats(name, full, np.array([len(groups)])))
        point = float(curve_value([(l, a) for a, l in base_full.values()], np.array([mean_looks]))[0])
        boot_acc, boot_looks = stats(name, weights, totals)
        diffs = np.array([boot_acc[r] - curve_value([(base_boot[b][1][r], base_boot[b][0][r]) for b in baselines],
                                                    np.array([boot_looks[r]]))[0] for r in range(resamples)])
        at_least = [b for b in baselines if base_full[b][0] >= acc]
        matched = min(at_least, key=lambda b: base_full[b][1]) if at_least else None
        out["agents"][name] = {
            "accuracy": acc, "mean_observations": mean_looks, "curve_at_mean_observations": point,
            "accuracy_minus_curve": acc - point,
            "ci": [float(np.quantile(diffs, 0.025)), float(np.quantile(diffs, 0.975))],
            "matched_baseline": matched,
            "matched_baseline_mean_observations": None if matched is None else base_full[matched][1],
        }
    return out


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def _beliefs_after(logs: Sequence[EpisodeLog], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Top probability of the declaring distribution after min(n, looks) looks, and whether its class is right."""
    beliefs = [log.beliefs[min(n, log.looks) - 1] for log in logs]
    return (np.array([float(np.max(b)) for b in beliefs]),
            np.array([int(np.argmax(b)) == log.label for b, log in zip(beliefs, logs)], dtype=np.float64))


def ece_by_observations(logs: Sequence[EpisodeLog], max_looks: int = NUM_VIEWPOINTS) -> list[float]:
    """ECE of the declaring distribution after min(n, looks) looks, n = 1..max_looks."""
    return [calibration_error(*_beliefs_after(logs, n)) for n in range(1, max_looks + 1)]


def ece_by_observations_interval(logs: Sequence[EpisodeLog], weights: np.ndarray,
                                 max_looks: int = NUM_VIEWPOINTS) -> list[list[float]]:
    """Percentile 95% interval of each `ece_by_observations` value over the bootstrap resamples
    ``weights`` (`sequence_bootstrap_weights`): how far the test set's sequences pin the ECE."""
    out = []
    for n in range(1, max_looks + 1):
        errors = weighted_calibration_errors(*_beliefs_after(logs, n), weights)
        out.append([float(np.quantile(errors, 0.025)), float(np.quantile(errors, 0.975))])
    return out


def ece_floor_by_observations(logs: Sequence[EpisodeLog], rng: np.random.Generator,
                              max_looks: int = NUM_VIEWPOINTS) -> list[float]:
    """`models.calibration.calibrated_ece_floor` of each `ece_by_observations` value: what a
    calibrated belief with the same confidences would score on these episodes."""
    return [calibrated_ece_floor(_beliefs_after(logs, n)[0], rng) for n in range(1, max_looks + 1)]


def reliability_by_observations(logs: Sequence[EpisodeLog], bins: int = 10,
                                max_looks: int = NUM_VIEWPOINTS) -> list[list[list[float]]]:
    """Per n = 1..max_looks: (mean confidence, accuracy, looks) of each non-empty equal-width
    confidence bin of the declaring distribution after min(n, looks) looks."""
    out = []
    for n in range(1, max_looks + 1):
        confidence, right = _beliefs_after(logs, n)
        index = confidence_bins(confidence, bins)
        out.append([[float(confidence[index == b].mean()), float(right[index == b].mean()), int((index == b).sum())]
                    for b in range(bins) if (index == b).any()])
    return out


def summarize(logs: Sequence[EpisodeLog], step_ms: Sequence[float], episode_ms: Sequence[float],
              timing_source: str, rng: np.random.Generator | None = None) -> dict:
    """METRICS of one agent in one condition (JSON-ready).

    ``step_ms`` / ``episode_ms`` are the measured whole-look and whole-episode times (live
    perception when available, else table lookups: ``timing_source`` says which).
    """
    curve = accuracy_by_observations(logs)
    n = len(logs)
    right = sum(log.correct for log in logs)
    rng = rng if rng is not None else np.random.default_rng(0)
    groups = np.array([log.sequence for log in logs])
    right_after = np.array([[log.predictions[min(k, log.looks) - 1] == log.label for k in range(1, NUM_VIEWPOINTS + 1)]
                            for log in logs], dtype=np.float64)
    weights = sequence_bootstrap_weights(groups, rng)
    boot = (weights @ right_after) / weights.sum(axis=1)[:, None]  # (resamples, 8)
    lo, hi = np.quantile(boot, 0.025, axis=0), np.quantile(boot, 0.975, axis=0)
    final_right = np.array([log.correct for log in logs], dtype=np.float64)
    summary = {
        "episodes": n,
        "sequences": int(np.unique(groups).size),
        "final_accuracy": right / n,
        "final_accuracy_ci95": list(sequence_bootstrap(final_right, groups, np.random.default_rng(rng.integers(2**31)))),
        "final_accuracy_ci95_method": "bootstrap over sequences",
        "final_accuracy_wilson_ci95": list(wilson_interval(right, n)),
        "accuracy_by_observations": curve.tolist(),
        "accuracy_by_observations_ci95": [[float(a), float(b)] for a, b in zip(lo, hi)],
        "ece_by_observations": ece_by_observations(logs),
        "ece_by_observations_ci95": ece_by_observations_interval(logs, weights),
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
    # drawn last, so the intervals above stay what they were for this rng
    summary["ece_by_observations_calibrated_floor"] = ece_floor_by_observations(
        logs, np.random.default_rng(rng.integers(2**31)))
    return summary


def seed_families(agents: dict[str, dict]) -> dict[str, list[str]]:
    """Trained policies grouped by their training settings apart from the seed (a report's
    ``protocol.agents``): first member's name -> member names in seed order. A policy without
    seed siblings is a family of one."""
    families: dict[str, list[tuple[int, str]]] = {}
    keys: dict[str, str] = {}
    for name, spec in agents.items():
        training = spec.get("training")
        if not training:
            continue
        key = repr(sorted((k, repr(v)) for k, v in training.items() if k != "seed"))
        keys.setdefault(key, name)
        families.setdefault(keys[key], []).append((training.get("seed", 0), name))
    return {keys_name: [n for _, n in sorted(members)] for keys_name, members in families.items()}


def seed_spread(report: dict) -> dict:
    """Per condition and family of two or more seeds: each member's final accuracy, mean looks and
    frontier D, and their mean and sample standard deviation across seeds."""
    families = {k: v for k, v in seed_families(report["protocol"]["agents"]).items() if len(v) > 1}
    spread: dict = {}
    for condition, block in report["conditions"].items():
        frontier = (report.get("frontier") or {}).get(condition, {})
        for family, members in families.items():
            values = {"final_accuracy": [block["agents"][m]["final_accuracy"] for m in members],
                      "mean_observations": [block["agents"][m]["mean_observations"] for m in members]}
            if all(m in frontier for m in members):
                values["accuracy_minus_curve"] = [frontier[m]["accuracy_minus_curve"] for m in members]
            spread.setdefault(condition, {})[family] = {"members": members, **{
                metric: {"values": v, "mean": float(np.mean(v)), "std": float(np.std(v, ddof=1))}
                for metric, v in values.items()}}
    return spread
