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


class GreedyEIGAgent:
    """One-step lookahead: move to argmax_k [w * EIG(b) - lambda_1 * arc(k) - lambda_2].

    EIG is the expected entropy reduction of one more look under the table's confusion matrix
    (``models.belief.expected_information_gain``). That observation model does not depend on
    the viewpoint, so the information term decides *whether* to look and the motion cost
    decides *where* (the nearest unvisited viewpoint). The agent stops when the belief reaches
    the confidence stop or when no move has a positive expected net gain (value of information
    below the cost of a look).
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
        gain = self.reward.info * expected_information_gain(state.belief, self.confusion)
        cost = self.reward.move_per_m * arc_length_m(state.viewpoint, target, self.radius_m) + self.reward.look
        return target if gain > cost else STOP_ACTION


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


def make_agent(name: str, context: AgentContext) -> Agent:
    """Build a registered agent; a name with a ``policy_dir`` but no entry is a PPO policy.
    ``NAME@BUDGET`` (e.g. ``pomcp@200``) builds NAME with ``planning_budget=BUDGET``."""
    base, sep, budget = name.partition("@")
    if sep and base in AGENT_FACTORIES:
        context = replace(context, planning_budget=budget)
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
