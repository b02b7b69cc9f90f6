"""Agents that pick the next viewpoint or stop, behind one interface, and the registry of them.

Agent interface (what evaluation calls; a new agent such as POMCP, issue 5, implements it)::

    class Agent(Protocol):
        name: str
        env_options: dict     # env constructor flags the agent's observation needs, e.g.
                              # {"observation_mode": "model_free"}; {} for the defaults
        def reset(self, rng: np.random.Generator) -> None   # new episode; the agent's own randomness
        def act(self, state: DecisionState) -> int          # 0..7 = move to viewpoint, 8 = stop

``act`` must return an action allowed by ``state.action_mask``; its running time is what
``decision_ms_median`` measures, so it must not do anything but choose. Agents are built by a
factory ``(AgentContext) -> Agent`` listed in :data:`AGENT_FACTORIES`; to add one, write the
factory in its own module and add one entry there (issue 5: ``"pomcp": make_pomcp_agent``).

This module owns the interface, the registry and the heuristic baselines (``greedy_eig``,
``random``, ``sweep``, ``all_views``). The PPO agents live in :mod:`agents.ppo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from agents.env import (DEFAULT_RADIUS_M, NUM_VIEWPOINTS, STOP_ACTION, DecisionState,
                        RewardWeights, arc_length_m)
from models.belief import expected_information_gain
from models.look_table import LookTable

DEFAULT_STOP_CONFIDENCE = 0.95
"""Shared confidence stop of the heuristic agents: stop once max_x b(x) reaches this."""
THRESHOLD_AGENTS = ("greedy_eig", "random", "sweep")
"""Agents with the confidence stop: ``NAME@C`` (e.g. ``sweep@0.99``) builds NAME stopping at C."""


class Agent(Protocol):
    name: str
    env_options: dict

    def reset(self, rng: np.random.Generator) -> None: ...

    def act(self, state: DecisionState) -> int: ...


@dataclass(frozen=True)
class AgentContext:
    """What a factory may use to build an agent."""

    table: LookTable
    """The look table (class prior, confusion matrix) of the CNN in use."""
    radius_m: float = DEFAULT_RADIUS_M
    """Radius of the viewpoint circle (motion costs)."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    """Reward weights; greedy EIG uses lambda_1, lambda_2 and w from here."""
    stop_confidence: float = DEFAULT_STOP_CONFIDENCE
    """Confidence stop of the heuristic agents."""
    policy_dir: Path | None = None
    """Trained policy folder (PPO agents)."""
    planning_budget: str | None = None
    """Planner budget per decision, ``"N"`` simulations or ``"Tms"`` milliseconds (None: the
    planner's default); ``make_agent("pomcp@200", ...)`` sets it from the name."""


def _nearest_unvisited(viewpoint: int, visited: np.ndarray) -> int:
    """The closest unvisited viewpoint; ties go to the next one counter-clockwise (k + 1)."""
    for step in range(1, NUM_VIEWPOINTS // 2 + 1):
        for candidate in ((viewpoint + step) % NUM_VIEWPOINTS, (viewpoint - step) % NUM_VIEWPOINTS):
            if not visited[candidate]:
                return candidate
    return STOP_ACTION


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
        target = _nearest_unvisited(state.viewpoint, state.visited)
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


AgentFactory = Callable[[AgentContext], Agent]


def _make_ppo(context: AgentContext) -> Agent:
    from agents.ppo import PPOAgent  # local: keeps torch out of the heuristic agents' import

    if context.policy_dir is None:
        raise ValueError("a PPO agent needs a policy folder (train-policy --out DIR)")
    return PPOAgent.load(context.policy_dir)


def _make_pomcp(context: AgentContext) -> Agent:
    from agents.pomcp import make_pomcp_agent  # local: agents.pomcp imports this module

    return make_pomcp_agent(context)


AGENT_FACTORIES: dict[str, AgentFactory] = {
    "proposed": _make_ppo,
    "model_free": _make_ppo,
    "greedy_eig": lambda c: GreedyEIGAgent(c.table.confusion, c.radius_m, c.reward, c.stop_confidence),
    "random": lambda c: RandomAgent(c.stop_confidence),
    "sweep": lambda c: SweepAgent(c.stop_confidence),
    "all_views": lambda c: SweepAgent(None, name="all_views"),
    "pomcp": _make_pomcp,
}
"""Agent name -> factory. Names of trained policies (``proposed``, ``model_free`` and any
ablation name evaluated with ``--policy NAME=DIR``) go through the PPO factory."""

POLICY_AGENTS = ("proposed", "model_free")
"""Agents that need a trained policy folder."""


def parse_stop_confidence(text: str | float) -> float:
    """A confidence stop in (0, 1]."""
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"a stop confidence must lie in (0, 1], got {text!r}")
    return value


def _with_budget(context: AgentContext, value: str) -> AgentContext:
    return replace(context, planning_budget=value)


def _with_stop_confidence(context: AgentContext, value: str) -> AgentContext:
    return replace(context, stop_confidence=parse_stop_confidence(value))


AGENT_VARIANTS: dict[str, Callable[[AgentContext, str], AgentContext]] = {
    "pomcp": _with_budget,
    **{name: _with_stop_confidence for name in THRESHOLD_AGENTS},
}
"""Agents with a parameter in their name, ``NAME@VALUE``: how VALUE sets the context
(``pomcp@200``: planning budget; ``sweep@0.99``: confidence stop)."""


def variant_names(base: str, values) -> tuple[str, ...]:
    """``NAME@VALUE`` per value (floats written with ``:g``: 0.99 -> ``sweep@0.99``)."""
    if base not in AGENT_VARIANTS:
        raise ValueError(f"{base!r} takes no @ parameter; those that do: {', '.join(AGENT_VARIANTS)}")
    return tuple(f"{base}@{v:g}" if isinstance(v, float) else f"{base}@{v}" for v in values)


def make_agent(name: str, context: AgentContext) -> Agent:
    """Build a registered agent; a name with a ``policy_dir`` but no entry is a PPO policy.
    ``NAME@VALUE`` builds NAME with the parameter of :data:`AGENT_VARIANTS` (``pomcp@200``:
    ``planning_budget="200"``; ``sweep@0.99``: ``stop_confidence=0.99``)."""
    base, sep, value = name.partition("@")
    if sep and base in AGENT_VARIANTS:
        context = AGENT_VARIANTS[base](context, value)
    else:
        base = name
    factory = AGENT_FACTORIES.get(base)
    if factory is None:
        if context.policy_dir is None:
            raise ValueError(f"unknown agent {name!r}; known: {', '.join(AGENT_FACTORIES)}")
        factory = _make_ppo
    agent = factory(context)
    agent.name = name
    return agent
