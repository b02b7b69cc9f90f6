"""The one episode loop: an agent plays one given episode in an env, and what happened.

Evaluation (metrics and timing), recordings and tests all run episodes through
:func:`play_episode`, so they cannot disagree on how an episode goes: the first look is taken at
reset, then the agent chooses (timed alone: ``decision_ms``) and the env looks (timed alone:
``look_ms``) until the agent stops or every viewpoint is seen.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from agents.env import REWARD_PARTS, ActiveFLSEnv, DecisionState, EpisodeSpec
from agents.evaluation.metrics import EpisodeLog
from agents.policies.base import Agent
from models.belief import entropy
from models.protocol import STOP_ACTION


class MaskedActionError(RuntimeError):
    """An agent chose an action its state's mask forbids."""


@dataclass(frozen=True)
class LookRecord:
    """One look of an episode and what followed it."""

    step: int
    """Look index in the episode (0 = the look taken at reset)."""
    viewpoint: int
    """Viewpoint 0..7 the look was taken from."""
    sequence_index: int
    """Index into the look table's sequences."""
    frame: int
    """Frame of that sequence the look showed."""
    draw: int
    """0 = clean image, 1..D = perturbed draw."""
    posterior: np.ndarray
    """(C,) the CNN posterior of this look alone."""
    belief: np.ndarray
    """(C,) the fused belief after this look."""
    declared: np.ndarray
    """(C,) the distribution the declaration is the argmax of (the belief, or for ``model_free``
    this look's posterior)."""
    information_gain_nats: float
    """Entropy reduction of the belief this look brought (0 for the first look)."""
    distance_m: float
    """Arc travelled to reach this look."""
    cumulative_motion_m: float
    """Arc travelled in the episode up to this look."""
    reward_parts: dict[str, float]
    """Reward terms paid for this look (keys of ``REWARD_PARTS``); the decision's class term
    is paid at the last look."""
    action: int | None
    """What the agent chose after this look (None when the last viewpoint ended the episode)."""

    @property
    def prediction(self) -> int:
        """The class the env would declare after this look."""
        return int(np.argmax(self.declared))

    @property
    def entropy_nats(self) -> float:
        """Entropy of the fused belief after this look."""
        return entropy(self.belief)


@dataclass(frozen=True)
class EpisodeRecord:
    """One whole episode: its looks, the decision and the measured times."""

    spec: EpisodeSpec
    label: int
    looks: tuple[LookRecord, ...]
    correct: bool
    decision_ms: tuple[float, ...]
    """Time of each action choice (the agent's ``act`` alone)."""
    look_ms: tuple[float, ...]
    """Time of each look (reset for the first, ``env.step`` for the others)."""
    episode_ms: float
    """Wall time of the whole episode."""

    @property
    def prediction(self) -> int:
        return self.looks[-1].prediction

    @property
    def path_length_m(self) -> float:
        return self.looks[-1].cumulative_motion_m

    @property
    def step_ms(self) -> list[float]:
        """Per look: the look plus the decision that followed it (the GUIDE's ``step_ms``)."""
        decisions = list(self.decision_ms) + [0.0] * (len(self.look_ms) - len(self.decision_ms))
        return [look + decision for look, decision in zip(self.look_ms, decisions)]

    def log(self) -> EpisodeLog:
        """What the metrics need of this episode."""
        return EpisodeLog(label=self.label, predictions=tuple(look.prediction for look in self.looks),
                          viewpoints=tuple(look.viewpoint for look in self.looks),
                          beliefs=np.asarray([look.declared for look in self.looks]),
                          path_length_m=self.path_length_m, decision_ms=self.decision_ms,
                          episode_ms=self.episode_ms, sequence=self.spec.sequence_index)


def play_episode(env: ActiveFLSEnv, agent: Agent, spec: EpisodeSpec, seed: int,
                 clock: Callable[[], float] = time.perf_counter) -> EpisodeRecord:
    """Play ``spec`` with ``agent``; the env is reset with ``seed`` and the agent gets its own
    generator from the same seed, so a replay gives the same episode."""
    start = clock()
    observation, _ = env.reset(seed=seed, options={"episode": spec})
    agent.reset(np.random.default_rng(seed))
    look_ms = [(clock() - start) * 1e3]
    decision_ms: list[float] = []
    looks: list[dict] = []

    def add_look(state: DecisionState, distance_m: float, gain: float, parts: dict[str, float]) -> None:
        sequence_index, frame, draw = env.current_frame
        motion = (looks[-1]["cumulative_motion_m"] if looks else 0.0) + distance_m
        looks.append(dict(step=len(looks), viewpoint=state.viewpoint, sequence_index=sequence_index, frame=frame,
                          draw=draw, posterior=state.posterior.copy(), belief=state.belief.copy(),
                          declared=env.declared_distribution().copy(), information_gain_nats=gain,
                          distance_m=distance_m, cumulative_motion_m=motion,
                          reward_parts={p: parts.get(p, 0.0) for p in REWARD_PARTS}, action=None))

    state = env.decision_state(observation)
    add_look(state, 0.0, 0.0, {})
    while True:
        t0 = clock()
        action = int(agent.act(state))
        decision_ms.append((clock() - t0) * 1e3)
        if not state.action_mask[action]:
            raise MaskedActionError(f"agent {agent.name} chose masked action {action}")
        looks[-1]["action"] = action
        t0 = clock()
        observation, _, terminated, _, info = env.step(action)
        elapsed_ms = (clock() - t0) * 1e3
        parts = {p: float(info[p]) for p in REWARD_PARTS}
        if action == STOP_ACTION:
            for part, value in parts.items():
                looks[-1]["reward_parts"][part] += value
        else:
            look_ms.append(elapsed_ms)
            state = env.decision_state(observation)
            add_look(state, float(info["distance_m"]), float(info["entropy_reduction"]), parts)
        if terminated:
            break
    return EpisodeRecord(spec=spec, label=env.label, looks=tuple(LookRecord(**look) for look in looks),
                         correct=bool(info["correct"]), decision_ms=tuple(decision_ms), look_ms=tuple(look_ms),
                         episode_ms=(clock() - start) * 1e3)
