"""The registry of agents: name -> factory, and ``NAME@VALUE`` variants.

To add an agent, write its class and factory in its own module of ``agents/policies`` and add
one entry to :data:`AGENT_FACTORIES`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

from agents.policies.base import Agent, AgentContext
from agents.policies.heuristics import GreedyEIGAgent, RandomAgent, SweepAgent

THRESHOLD_AGENTS = ("greedy_eig", "random", "sweep")
"""Agents with the confidence stop: ``NAME@C`` (e.g. ``sweep@0.99``) builds NAME stopping at C."""
POLICY_AGENTS = ("proposed", "model_free")
"""Agents that need a trained policy folder."""

AgentFactory = Callable[[AgentContext], Agent]


def _make_ppo(context: AgentContext) -> Agent:
    from agents.policies.ppo import PPOAgent  # local: keeps torch out of the heuristic agents' import

    if context.policy_dir is None:
        raise ValueError("a PPO agent needs a policy folder (train-policy --out DIR)")
    return PPOAgent.load(context.policy_dir)


def _make_pomcp(context: AgentContext) -> Agent:
    from agents.policies.pomcp import make_pomcp_agent  # local: keeps the planner's tables out of other imports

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

def parse_stop_confidence(text: str | float) -> float:
    """A confidence stop in (0, 1]."""
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"a stop confidence must lie in (0, 1], got {text!r}")
    return value


def _with_budget(context: AgentContext, value: str) -> AgentContext:
    from agents.policies.pomcp import PlanningBudget

    PlanningBudget.parse(value)  # a clear error for pomcp@nonsense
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


def check_agent_name(name: str, trained: tuple[str, ...] = ()) -> None:
    """Refuse a name :func:`make_agent` cannot build: not registered, not ``NAME@VALUE`` of an
    agent that takes a value (with a valid value), and not a trained policy in ``trained``."""
    base, sep, value = name.partition("@")
    if name in AGENT_FACTORIES or name in trained:
        return
    if sep and base in AGENT_VARIANTS:
        AGENT_VARIANTS[base](AgentContext(table=None), value)  # validates the value
        return
    known = ", ".join([*AGENT_FACTORIES, *(f"{b}@VALUE" for b in AGENT_VARIANTS)])
    raise ValueError(f"unknown agent {name!r}; known: {known}, or NAME=DIR of a trained policy")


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
