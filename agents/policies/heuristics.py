"""The heuristic baselines: ``random``, ``sweep``, ``all_views`` and ``greedy_eig``."""

from __future__ import annotations

import numpy as np

from agents.env import DecisionState, RewardWeights, arc_length_m
from agents.policies.base import nearest_unvisited
from models.belief import expected_information_gain
from models.protocol import NUM_VIEWPOINTS, STOP_ACTION


class RandomAgent:
    """A uniformly random unvisited viewpoint, with the confidence stop."""

    name = "random"
    env_options: dict = {}

    def __init__(self, stop_confidence: float) -> None:
        self.stop_confidence = stop_confidence
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def act(self, state: DecisionState) -> int:
        if state.belief.max() >= self.stop_confidence:
            return STOP_ACTION
        allowed = np.flatnonzero(state.action_mask[:NUM_VIEWPOINTS])
        return int(self._rng.choice(allowed)) if allowed.size else STOP_ACTION


class SweepAgent:
    """Adjacent viewpoints in order (k + 1, k + 2, ...), with the confidence stop.

    ``stop_confidence=None`` never stops early: that is ``all_views`` (looks from all 8, the
    upper bound on what fusion of this CNN can give).
    """

    env_options: dict = {}

    def __init__(self, stop_confidence: float | None, name: str = "sweep") -> None:
        self.stop_confidence = stop_confidence
        self.name = name

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def act(self, state: DecisionState) -> int:
        if self.stop_confidence is not None and state.belief.max() >= self.stop_confidence:
            return STOP_ACTION
        for step in range(1, NUM_VIEWPOINTS):
            candidate = (state.viewpoint + step) % NUM_VIEWPOINTS
            if state.action_mask[candidate]:
                return candidate
        return STOP_ACTION


def expected_accuracy_gain(belief: np.ndarray, confusion: np.ndarray) -> float:
    """E_z[max_x b(x | z)] - max_x b(x): how much one more look raises the chance that the
    declared class (the argmax) is right, when the look's outcome z is the CNN's predicted class
    with P(z | x) = ``confusion[x, z]``. Never negative: E_z[max b(.|z)] = sum_z max_x b(x) C[x, z]."""
    joint = np.asarray(belief, dtype=np.float64)[:, None] * confusion
    return float(joint.max(axis=0).sum() / joint.sum() - belief.max() / belief.sum())


class GreedyEIGAgent:
    """One-step lookahead on the env's reward: look once more (at the nearest unvisited
    viewpoint) when the expected reward of "look, then declare" beats "declare now".

    Declaring now is worth ``R_wrong + max b * (R_correct - R_wrong)`` in expectation; one more
    look first changes that by ``dP * (R_correct - R_wrong)`` with ``dP`` =
    :func:`expected_accuracy_gain`, earns ``w * EIG(b)`` of information reward
    (``models.belief.expected_information_gain``) and costs ``lambda_2 + lambda_1 * arc``::

        look  iff  max b < stop_confidence  and
                   dP * (R_correct - R_wrong) + w * EIG  >  lambda_2 + lambda_1 * arc(nearest)

    Both expectations use the table's confusion matrix as the observation model (outcome = the
    CNN's predicted class). That model does not depend on the viewpoint, so the gain decides
    *whether* to look and the motion cost decides *where* (the nearest unvisited viewpoint).
    It is pessimistic: the env fuses the whole posterior, which carries more than its argmax,
    and it is myopic (a look that only pays together with a second one is not taken), so the
    confidence stop stays as an upper bound on confidence worth paying for. A wrong declaration
    costing ``R_correct - R_wrong`` (2 with the defaults) is what keeps the agent looking while
    the belief is unsure; an expected-information-only rule ignores that and stops too early.
    """

    name = "greedy_eig"
    env_options: dict = {}

    def __init__(self, confusion: np.ndarray, radius_m: float, reward: RewardWeights,
                 stop_confidence: float) -> None:
        self.confusion = np.asarray(confusion, dtype=np.float64)
        self.radius_m = radius_m
        self.reward = reward
        self.stop_confidence = stop_confidence

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def act(self, state: DecisionState) -> int:
        if state.belief.max() >= self.stop_confidence:
            return STOP_ACTION
        target = nearest_unvisited(state.viewpoint, state.visited)
        if target == STOP_ACTION:
            return STOP_ACTION
        return target if self.look_gain(state.belief) > self.look_cost(state.viewpoint, target) else STOP_ACTION

    def look_gain(self, belief: np.ndarray) -> float:
        """Expected reward of one more look before declaring, before its cost."""
        w = self.reward
        return ((w.correct - w.wrong) * expected_accuracy_gain(belief, self.confusion)
                + w.info * expected_information_gain(belief, self.confusion))

    def look_cost(self, viewpoint: int, target: int) -> float:
        """lambda_2 + lambda_1 * arc of the move."""
        return self.reward.look + self.reward.move_per_m * arc_length_m(viewpoint, target, self.radius_m)
