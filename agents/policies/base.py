"""The agent interface and what every agent may use.

An agent (what the episode loop calls)::

    class Agent(Protocol):
        name: str
        env_options: dict     # env constructor flags the agent's observation needs, e.g.
                              # {"observation_mode": "model_free"}; {} for the defaults
        def reset(self, rng: np.random.Generator) -> None   # new episode; the agent's own randomness
        def act(self, state: DecisionState) -> int          # 0..7 = move to viewpoint, 8 = stop

``act`` must return an action allowed by ``state.action_mask``; its running time is what
``decision_ms_median`` measures, so it must not do anything but choose. Agents are built by a
factory ``(AgentContext) -> Agent`` listed in :mod:`agents.policies.registry`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from agents.env import DecisionState, RewardWeights
from models.fusion import FusionModel
from models.look_table import LookTable
from models.protocol import NUM_VIEWPOINTS, STOP_ACTION, VIEWPOINT_RADIUS_M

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
    radius_m: float = VIEWPOINT_RADIUS_M
    """Radius of the viewpoint circle (motion costs)."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    """Reward weights; greedy EIG uses lambda_1, lambda_2 and w from here."""
    stop_confidence: float = DEFAULT_STOP_CONFIDENCE
    """Confidence stop of the heuristic agents."""
    policy_dir: Path | None = None
    """Trained policy folder (PPO agents)."""
    fusion: FusionModel | None = None
    """The multi-look fusion model the env uses (None: naive product); POMCP plans with it."""
    planning_budget: str | None = None
    """Planner budget per decision, ``"N"`` simulations or ``"Tms"`` milliseconds (None: the
    planner's default); ``make_agent("pomcp@200", ...)`` sets it from the name."""


def nearest_unvisited(viewpoint: int, visited: np.ndarray) -> int:
    """The closest unvisited viewpoint; ties go to the next one counter-clockwise (k + 1)."""
    for step in range(1, NUM_VIEWPOINTS // 2 + 1):
        for candidate in ((viewpoint + step) % NUM_VIEWPOINTS, (viewpoint - step) % NUM_VIEWPOINTS):
            if not visited[candidate]:
                return candidate
    return STOP_ACTION
