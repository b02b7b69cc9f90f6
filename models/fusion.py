"""Multi-look fusion that knows the looks of one episode are not independent.

The looks of one episode come from one turntable sequence and their errors are correlated (a
sequence the CNN finds hard stays hard from every side), so the naive product of surrogate
likelihoods, ``b_n(x) ~ prod_i l_i(x)``, is over-confident after two or more looks. The models
here keep the log evidence ``S_n(x) = sum_{i<=n} log l_i(x)`` (``l_i`` as in
:func:`models.belief.update_belief`: posterior over class prior, scaled to a maximum of 1, floored)
and map it to a belief with one exponent per number of looks::

    b_n(x) = softmax(alpha_n * S_n(x))

``alpha_n = 1`` for every n is the naive product. A tempered product with ``alpha_n < 1`` for
n >= 2 says that n looks carry the evidence of fewer independent ones; this is the exact
posterior of a Gaussian model of log-likelihoods with a shared per-sequence component (an
exchangeable equicorrelated model), where ``alpha_n = 1 / (1 + (n - 1) rho)``.

Candidates (:data:`FUSION_KINDS`) are fitted by minimising the NLL of the fused belief on
training-sector episodes built from out-of-fold posteriors, and chosen by the held-out NLL of a
two-fold split over sequences (:func:`select_fusion`): nothing here sees a test frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import numpy as np

from models.belief import LIKELIHOOD_FLOOR, TINY
from models.calibration import calibration_error, fit_temperature, golden_section_minimum
from models.protocol import NUM_VIEWPOINTS

FUSION_KINDS = ("naive", "tempered_single", "equicorrelated", "tempered_per_n")
"""``naive``: alpha_n = 1. ``tempered_single``: alpha_1 = 1, one alpha for every n >= 2.
``equicorrelated``: alpha_n = 1 / (1 + (n - 1) rho), one rho. ``tempered_per_n``: one alpha
per n (8 parameters)."""


def log_likelihood(posterior: np.ndarray, class_prior: np.ndarray | None = None,
                   floor: float = LIKELIHOOD_FLOOR) -> np.ndarray:
    """log l(x) of one look (or of rows of looks): log max(p(x|o) / p_train(x) / max, floor).

    Same surrogate likelihood as :func:`models.belief.update_belief`; an all-zero posterior is
    uninformative (log l = 0 everywhere)."""
    posterior = np.asarray(posterior, dtype=np.float64)
    if not np.all(np.isfinite(posterior)) or posterior.min(initial=0.0) < 0:
        raise ValueError("posterior must be finite and non-negative")
    likelihood = np.where(posterior.sum(axis=-1, keepdims=True) > 0, posterior, 1.0)
    if class_prior is not None:
        prior = np.asarray(class_prior, dtype=np.float64)
        if prior.shape[-1] != posterior.shape[-1] or not prior.min() > 0:
            raise ValueError(f"class_prior must be {posterior.shape[-1]} positive values")
        likelihood = likelihood / prior
    likelihood = likelihood / likelihood.max(axis=-1, keepdims=True)
    return np.log(np.maximum(likelihood, floor))


@dataclass(frozen=True)
class FusionModel:
    """``b_n = softmax(exponents[n - 1] * S_n)``; see the module docstring."""

    kind: str = "naive"
    exponents: tuple[float, ...] = (1.0,) * NUM_VIEWPOINTS
    """alpha_n for n = 1..8."""
    outcome_repeat: float = 0.0
    """Generative side of the same dependence, for planners that simulate looks: the probability
    that a look's predicted class repeats the previous look's instead of being drawn afresh
    (:func:`outcome_repeat_probability`)."""

    def __post_init__(self) -> None:
        if self.kind not in FUSION_KINDS:
            raise ValueError(f"unknown fusion kind {self.kind!r}; known: {FUSION_KINDS}")
        if len(self.exponents) != NUM_VIEWPOINTS:
            raise ValueError(f"a fusion model needs {NUM_VIEWPOINTS} exponents, got {len(self.exponents)}")
        if not 0.0 <= self.outcome_repeat < 1.0:
            raise ValueError(f"outcome_repeat must lie in [0, 1), got {self.outcome_repeat}")
        if not all(np.isfinite(a) and a > 0 for a in self.exponents):
            raise ValueError(f"fusion exponents must be positive and finite, got {self.exponents}")

    def exponent(self, looks: int) -> float:
        if not 1 <= looks <= NUM_VIEWPOINTS:
            raise ValueError(f"looks must lie in 1..{NUM_VIEWPOINTS}, got {looks}")
        return self.exponents[looks - 1]

    def belief(self, log_evidence: np.ndarray, looks: int) -> np.ndarray:
        """The fused belief after ``looks`` looks whose log likelihoods sum to ``log_evidence``."""
        z = self.exponent(looks) * np.asarray(log_evidence, dtype=np.float64)
        z = np.exp(z - z.max(axis=-1, keepdims=True))
        return z / z.sum(axis=-1, keepdims=True)

    def log_evidence_of(self, belief: np.ndarray, looks: int) -> np.ndarray:
        """Inverse of :meth:`belief` up to a constant (what a planner continues from)."""
        return np.log(np.maximum(np.asarray(belief, dtype=np.float64), TINY)) / self.exponent(looks)

    def to_json(self) -> dict:
        return {"kind": self.kind, "exponents": list(self.exponents), "outcome_repeat": self.outcome_repeat}

    @classmethod
    def from_json(cls, data: dict) -> "FusionModel":
        return cls(kind=data["kind"], exponents=tuple(float(a) for a in data["exponents"]),
                   outcome_repeat=float(data.get("outcome_repeat", 0.0)))


NAIVE_FUSION = FusionModel()


def cumulative_evidence(log_likelihoods: np.ndarray) -> np.ndarray:
    """(E, 8, C) log likelihoods of 8 looks per episode -> (E, 8, C) S_n after n = 1..8 looks."""
    looks = np.asarray(log_likelihoods, dtype=np.float64)
    if looks.ndim != 3 or looks.shape[1] != NUM_VIEWPOINTS:
        raise ValueError(f"expected (episodes, {NUM_VIEWPOINTS}, classes), got {looks.shape}")
    return np.cumsum(looks, axis=1)


def _nll_at(evidence: np.ndarray, labels: np.ndarray, alpha: float) -> float:
    z = alpha * evidence
    z = z - z.max(axis=-1, keepdims=True)
    log_norm = np.log(np.exp(z).sum(axis=-1))
    return float(np.mean(log_norm - z[np.arange(len(labels)), labels]))


def fit_fusion(kind: str, log_likelihoods: np.ndarray, labels: np.ndarray) -> FusionModel:
    """Fit the exponents of ``kind`` by minimising the mean NLL over n = 1..8 of the fused belief."""
    evidence = cumulative_evidence(log_likelihoods)
    labels = np.asarray(labels)
    if kind == "naive":
        return NAIVE_FUSION
    if kind == "tempered_per_n":
        # fit_temperature(logits, labels) minimises NLL of softmax(logits / T): alpha = 1 / T
        return FusionModel(kind, tuple(1.0 / fit_temperature(evidence[:, n], labels) for n in range(NUM_VIEWPOINTS)))
    if kind == "tempered_single":
        def loss(log_alpha: float) -> float:
            return sum(_nll_at(evidence[:, n], labels, float(np.exp(log_alpha))) for n in range(1, NUM_VIEWPOINTS))
        alpha = float(np.exp(golden_section_minimum(loss, np.log(0.05), np.log(2.0))))
        return FusionModel(kind, (1.0,) + (alpha,) * (NUM_VIEWPOINTS - 1))
    if kind == "equicorrelated":
        def exponents(rho: float) -> tuple[float, ...]:
            return tuple(1.0 / (1.0 + n * rho) for n in range(NUM_VIEWPOINTS))

        def loss(rho: float) -> float:
            return sum(_nll_at(evidence[:, n], labels, a) for n, a in enumerate(exponents(rho)))
        return FusionModel(kind, exponents(golden_section_minimum(loss, 0.0, 1.0)))
    raise ValueError(f"unknown fusion kind {kind!r}; known: {FUSION_KINDS}")


def fusion_nll_by_looks(model: FusionModel, log_likelihoods: np.ndarray, labels: np.ndarray) -> list[float]:
    evidence = cumulative_evidence(log_likelihoods)
    return [_nll_at(evidence[:, n], np.asarray(labels), model.exponents[n]) for n in range(NUM_VIEWPOINTS)]


def fusion_ece_by_looks(model: FusionModel, log_likelihoods: np.ndarray, labels: np.ndarray) -> list[float]:
    evidence = cumulative_evidence(log_likelihoods)
    out = []
    for n in range(NUM_VIEWPOINTS):
        belief = model.belief(evidence[:, n], n + 1)
        out.append(calibration_error(belief.max(axis=1), belief.argmax(axis=1) == np.asarray(labels)))
    return out


def outcome_repeat_probability(log_likelihoods: np.ndarray, labels: np.ndarray) -> float:
    """rho with P(look i wrong | look i-1 wrong) = rho + (1 - rho) P(wrong): the share of a
    repeated-outcome mixture that reproduces the observed run of errors (0 if errors are
    independent or rarer after an error)."""
    wrong = np.asarray(log_likelihoods).argmax(axis=-1) != np.asarray(labels)[:, None]
    p_wrong = float(wrong.mean())
    after = wrong[:, :-1]
    if p_wrong <= 0 or p_wrong >= 1 or not after.any():
        return 0.0
    conditional = float(wrong[:, 1:][after].mean())
    return float(np.clip((conditional - p_wrong) / (1.0 - p_wrong), 0.0, 0.99))


def select_fusion(log_likelihoods: np.ndarray, labels: np.ndarray, groups: np.ndarray,
                  kinds: tuple[str, ...] = FUSION_KINDS) -> tuple[FusionModel, dict]:
    """Choose among ``kinds`` by held-out NLL (two folds over ``groups``, e.g. sequences: fit on
    the episodes of one half of the sequences, score on the other, both ways), then refit the
    chosen kind on every episode. Returns the model and a JSON-ready record of the choice."""
    log_likelihoods = np.asarray(log_likelihoods, dtype=np.float64)
    labels = np.asarray(labels)
    groups = np.asarray(groups)
    if not (len(log_likelihoods) == len(labels) == len(groups)) or len(labels) == 0:
        raise ValueError("log_likelihoods, labels and groups must be non-empty and of equal length")
    unique = np.unique(groups)
    if unique.size < 2:
        raise ValueError("select_fusion needs episodes of at least two groups")
    half = np.isin(groups, unique[::2])
    scores: dict[str, dict] = {}
    for kind in kinds:
        nll_by_n = np.zeros(NUM_VIEWPOINTS)
        for fit_part in (half, ~half):
            model = fit_fusion(kind, log_likelihoods[fit_part], labels[fit_part])
            held = ~fit_part
            nll_by_n += np.array(fusion_nll_by_looks(model, log_likelihoods[held], labels[held])) * held.sum()
        nll_by_n /= len(labels)
        scores[kind] = {"heldout_nll_mean": float(nll_by_n.mean()), "heldout_nll_by_looks": nll_by_n.tolist()}
    best = min(kinds, key=lambda k: scores[k]["heldout_nll_mean"])
    model = replace(fit_fusion(best, log_likelihoods, labels),
                    outcome_repeat=outcome_repeat_probability(log_likelihoods, labels))
    record = {
        "chosen": best, "model": model.to_json(), "candidates": scores,
        "episodes": int(len(labels)), "groups": int(unique.size),
        "ece_by_looks_in_sample": {k: fusion_ece_by_looks(fit_fusion(k, log_likelihoods, labels), log_likelihoods,
                                                          labels) for k in kinds},
    }
    return model, json.loads(json.dumps(record))


__all__ = ["FUSION_KINDS", "FusionModel", "NAIVE_FUSION", "log_likelihood", "fit_fusion", "select_fusion",
           "fusion_nll_by_looks", "fusion_ece_by_looks", "cumulative_evidence"]
