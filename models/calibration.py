"""Confidence calibration: temperature scaling and expected calibration error."""

from __future__ import annotations

import numpy as np

ECE_BINS = 15
CALIBRATED_FLOOR_DRAWS = 200
"""Label draws `calibrated_ece_floor` averages over."""


def softmax(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    z = np.asarray(logits, dtype=np.float64) / temperature
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def nll(probabilities: np.ndarray, labels: np.ndarray) -> float:
    picked = probabilities[np.arange(len(labels)), labels]
    return float(-np.mean(np.log(np.maximum(picked, 1e-12))))


def _checked(confidence, correct) -> tuple[np.ndarray, np.ndarray]:
    confidence = np.asarray(confidence, dtype=np.float64)
    correct = np.asarray(correct, dtype=np.float64)
    if confidence.size == 0 or confidence.shape != correct.shape:
        raise ValueError("confidence and correct must be non-empty and of equal length")
    return confidence, correct


def confidence_bins(confidence: np.ndarray, bins: int) -> np.ndarray:
    """Index of each confidence's equal-width bin (confidence 1 falls in the top one)."""
    return np.minimum((confidence * bins).astype(int), bins - 1)


def calibration_error(confidence, correct, bins: int = ECE_BINS) -> float:
    """Expected calibration error: over equal-width confidence bins, the bin share times
    |accuracy - mean confidence|."""
    confidence, correct = _checked(confidence, correct)
    index = confidence_bins(confidence, bins)
    ece = 0.0
    for b in range(bins):
        members = index == b
        if members.any():
            ece += members.mean() * abs(correct[members].mean() - confidence[members].mean())
    return float(ece)


def weighted_calibration_errors(confidence, correct, weights: np.ndarray, bins: int = ECE_BINS) -> np.ndarray:
    """`calibration_error` once per row of ``weights`` (rows, samples): sample i counted
    ``weights[r, i]`` times, as a bootstrap resample does (a bin's share times its gap is
    |sum of w (correct - confidence)| over its members, divided by the row's total weight)."""
    confidence, correct = _checked(confidence, correct)
    weights = np.asarray(weights, dtype=np.float64)
    if weights.ndim != 2 or weights.shape[1] != confidence.size or np.any(weights < 0) or np.any(weights.sum(axis=1) <= 0):
        raise ValueError(f"weights must be (rows, {confidence.size}), non-negative, every row with a positive sum")
    index = confidence_bins(confidence, bins)
    gap = correct - confidence
    total = np.zeros(weights.shape[0])
    for b in np.unique(index):
        members = index == b
        total += np.abs(weights[:, members] @ gap[members])
    return total / weights.sum(axis=1)


def calibrated_ece_floor(confidence, rng: np.random.Generator, draws: int = CALIBRATED_FLOOR_DRAWS,
                         bins: int = ECE_BINS) -> float:
    """Mean `calibration_error` of a belief that is calibrated by construction: the same
    confidences, each sample's correctness drawn as Bernoulli(confidence), ``draws`` times. Binned
    ECE is biased upwards on a finite sample, so this is the value an observed ECE has to be read
    against. Samples are drawn independently; samples that share their looks (or their turntable
    sequence) would raise it, so it is a lower bound on that bias."""
    confidence = np.asarray(confidence, dtype=np.float64)
    if confidence.ndim != 1 or confidence.size == 0 or not np.all((confidence >= 0) & (confidence <= 1)):
        raise ValueError("confidence must be a non-empty 1-D array of values in [0, 1]")
    if draws < 1:
        raise ValueError(f"draws must be >= 1, got {draws}")
    gap = (rng.random((draws, confidence.size)) < confidence).astype(np.float64) - confidence
    members = np.eye(bins)[confidence_bins(confidence, bins)]  # (samples, bins) one-hot
    return float(np.abs(gap @ members).sum(axis=1).mean() / confidence.size)


def expected_calibration_error(probabilities: np.ndarray, labels: np.ndarray, bins: int = ECE_BINS) -> float:
    """Top-label ECE of class probabilities (rows) against true labels."""
    probabilities = np.asarray(probabilities)
    return calibration_error(probabilities.max(axis=1), probabilities.argmax(axis=1) == np.asarray(labels), bins)


def fit_temperature(logits: np.ndarray, labels: np.ndarray) -> float:
    """Temperature minimising held-out NLL: golden-section search on log T in [log 0.05, log 20]."""
    labels = np.asarray(labels)

    def loss(log_t: float) -> float:
        return nll(softmax(logits, float(np.exp(log_t))), labels)

    return float(np.exp(golden_section_minimum(loss, np.log(0.05), np.log(20.0))))


def golden_section_minimum(loss, lo: float, hi: float, iterations: int = 60) -> float:
    """The minimiser of a unimodal ``loss`` on [lo, hi] by golden-section search."""
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    for _ in range(iterations):
        if loss(a) < loss(b):
            hi, b = b, a
            a = hi - ratio * (hi - lo)
        else:
            lo, a = a, b
            b = lo + ratio * (hi - lo)
    return (lo + hi) / 2.0


def confusion_counts(labels: np.ndarray, predicted: np.ndarray, num_classes: int) -> np.ndarray:
    matrix = np.zeros((num_classes, num_classes), dtype=np.int64)
    np.add.at(matrix, (labels, predicted), 1)
    return matrix


def confusion_probabilities(counts: np.ndarray, pseudo_count: float = 0.5) -> np.ndarray:
    """P(predicted z | true x), with ``pseudo_count`` frames per row spread evenly over the
    outcomes so that no outcome is impossible. (Half a frame per cell would add 8.5 frames to
    rows of 40-100 and pull the diagonal from about 0.92 to about 0.8.)"""
    smoothed = counts + pseudo_count / counts.shape[1]
    return smoothed / smoothed.sum(axis=1, keepdims=True)
