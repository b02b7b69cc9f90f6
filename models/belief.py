"""Bayesian belief over the target's class, fed by CNN posteriors as surrogate likelihoods.

The CNN gives p(x | o). By Bayes, p(o | x) is proportional to p(x | o) / p_train(x), where
p_train is the class prior of the CNN's training set, so the update multiplies the belief by the
posterior divided by that prior. Everything runs in log space with a floor on the likelihood so
that no class ever reaches exactly zero (one overconfident look must not be irreversible) and no
NaN can appear.
"""

from __future__ import annotations

import numpy as np

LIKELIHOOD_FLOOR = 1e-6
"""Smallest surrogate likelihood a class can get from one look (relative, before normalising)."""
TINY = np.finfo(np.float64).tiny


def uniform_belief(num_classes: int) -> np.ndarray:
    if num_classes < 1:
        raise ValueError(f"num_classes must be >= 1, got {num_classes}")
    return np.full(num_classes, 1.0 / num_classes)


def _check_distribution(name: str, values: np.ndarray, num_classes: int | None = None) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {values.shape}")
    if num_classes is not None and values.size != num_classes:
        raise ValueError(f"{name} has {values.size} classes, expected {num_classes}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} contains NaN or infinite values: {values}")
    if np.any(values < 0):
        raise ValueError(f"{name} contains negative values: {values}")
    return values


def update_belief(
    belief: np.ndarray,
    posterior: np.ndarray,
    class_prior: np.ndarray | None = None,
    floor: float = LIKELIHOOD_FLOOR,
) -> np.ndarray:
    """One look: log b'(x) = log b(x) + log max(l(x), floor), normalised, where
    l(x) = p(x|o) / p_train(x) scaled so that its largest entry is 1.

    ``class_prior`` is the CNN's training class prior (None means uniform). Inputs with NaN,
    infinities or negative entries raise ValueError; an all-zero posterior is treated as
    uninformative rather than as evidence against every class. Kept to a handful of numpy calls:
    it runs once per look inside the policy loop.
    """
    belief = np.asarray(belief, dtype=np.float64)
    posterior = np.asarray(posterior, dtype=np.float64)
    if belief.ndim != 1 or belief.size == 0:
        raise ValueError(f"belief must be a non-empty 1-D array, got shape {belief.shape}")
    if posterior.shape != belief.shape:
        raise ValueError(f"posterior has shape {posterior.shape}, expected {belief.shape}")
    total = posterior.sum()
    if not np.isfinite(total) or not np.isfinite(belief.sum()):
        raise ValueError(f"belief or posterior contains NaN or infinite values: {belief}, {posterior}")
    if posterior.min() < 0 or belief.min() < 0:
        raise ValueError(f"belief or posterior contains negative values: {belief}, {posterior}")
    if belief.sum() <= 0:
        raise ValueError("belief sums to zero")
    likelihood = posterior if total > 0 else np.ones_like(posterior)
    if class_prior is not None:
        prior = np.asarray(class_prior, dtype=np.float64)
        if prior.shape != belief.shape or not prior.min() > 0 or not np.isfinite(prior.sum()):
            raise ValueError(f"class_prior must be {belief.size} positive finite values, got {prior}")
        likelihood = likelihood / prior
    log_b = np.log(np.maximum(belief, TINY)) + np.log(np.maximum(likelihood / likelihood.max(), floor))
    updated = np.exp(log_b - log_b.max())
    return updated / updated.sum()


def entropy(distribution: np.ndarray) -> float:
    """Shannon entropy in nats."""
    p = np.asarray(distribution, dtype=np.float64)
    nz = p[p > 0]
    return float(-(nz * np.log(nz)).sum())


def expected_information_gain(belief: np.ndarray, confusion: np.ndarray) -> float:
    """Expected entropy reduction of one more look whose outcome is the CNN's predicted class.

    ``confusion[x, z]`` = P(CNN predicts z | true class x), estimated on held-out frames (rows
    sum to 1). Returns H(b) - E_z[H(b | z)] in nats, which is the mutual information I(X; Z).
    """
    belief = _check_distribution("belief", belief)
    confusion = np.asarray(confusion, dtype=np.float64)
    if confusion.shape != (belief.size, belief.size) or not np.all(np.isfinite(confusion)):
        raise ValueError(f"confusion must be a finite {belief.size}x{belief.size} matrix")
    belief = belief / belief.sum()
    joint = belief[:, None] * confusion  # P(x, z)
    p_z = joint.sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(joint > 0, joint / (belief[:, None] * p_z[None, :]), 1.0)
    return float(np.sum(np.where(joint > 0, joint * np.log(ratio), 0.0)))
