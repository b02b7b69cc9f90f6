"""The active-recognition environment: a UUV on a circle of viewpoints around one debris object.

This module owns the episode mechanics (which frame a viewpoint shows, the belief update after a
look, the reward, the action mask) and the episode protocol of the GUIDE (sector split, clean or
perturbed draws). It knows nothing of agents, training or reports. Looks come from a
:class:`~models.look_table.LookTable` (precomputed CNN posteriors and Radon orientations) through
a :class:`LookSource`; the default reads the table, and evaluation may inject a live source that
runs perception on the frame image instead (the env itself never touches files).

Registered with gymnasium as ``ActiveFLS-v0`` (``gymnasium.make("ActiveFLS-v0", table=...)``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from models.belief import entropy, uniform_belief
from models.fusion import NAIVE_FUSION, FusionModel, log_likelihood
from models.look_table import LookTable, SequenceLooks
from models.protocol import (NUM_VIEWPOINTS, OCCLUDED_ARC_DEG, STOP_ACTION, VIEWPOINT_RADIUS_M,
                             VIEWPOINT_SPACING_DEG, viewpoints_in_arc)
from models.splits import NO_FOLD, PARTITIONS, SECTOR_COUNT, TRAIN, crossfit_member, usable_sector_range

ENV_ID = "ActiveFLS-v0"
OBSERVATION_MODES = ("belief", "model_free")
REWARD_PARTS = ("reward_class", "reward_move", "reward_look", "reward_info", "reward_invalid")
"""The reward terms every step reports in ``info`` (their sum is the reward)."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (units in the env docstring).

    ``wrong`` and ``look`` were chosen on training-sector episodes by ``active-fls choose-reward``
    (agents/training/reward_search.py; grid look 0.003-0.1 x wrong -1, -3, three seeds each) on
    the demo's channels-last CNN (0.921 single look): the eligible candidate with the largest mean
    frontier D, +0.009 (look 0.1 gave more but fell over 0.5 points below all_views' accuracy in
    some condition; the earlier look 0.03, wrong -1 did in perturbed, 0.985 against 0.991).
    """

    correct: float = 1.0
    """R_class when the declared class is right."""
    wrong: float = -3.0
    """R_class when the declared class is wrong."""
    move_per_m: float = 0.004
    """lambda_1: cost per metre of arc travelled on the viewpoint circle."""
    look: float = 0.05
    """lambda_2: cost of taking one more look."""
    info: float = 0.1
    """w: reward per nat of realised belief-entropy reduction."""
    invalid_action: float = 1.0
    """Extra penalty for choosing an already visited viewpoint (only reachable without masks)."""


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything random about one episode, so several agents can replay the same episode."""

    sequence_index: int
    """Index into ``table.sequences`` of the target."""
    phi_deg: float
    """Azimuth of viewpoint 0; viewpoint k sits at phi + 45 k degrees."""
    start_viewpoint: int
    """Viewpoint of the first look, taken at reset."""
    draws: tuple[int, ...] = field(default=(0,) * NUM_VIEWPOINTS)
    """Draw index per viewpoint: 0 = clean image, 1..D = a precomputed perturbed draw,
    D+1..D+K = an occluded-arc draw."""
    arc_deg: tuple[float, float] | None = None
    """(start, width) of the episode's occluded arc on the viewpoint circle (angles relative to
    viewpoint 0), or None; the viewpoints inside it show occluded-arc draws."""


@dataclass(frozen=True)
class DecisionState:
    """What an agent may see when it chooses an action (the agents' side of the env)."""

    observation: np.ndarray
    """The env's observation vector (layout depends on the env's flags)."""
    action_mask: np.ndarray
    """(9,) bool: True where the action is allowed."""
    belief: np.ndarray
    """(C,) fused belief after every look so far."""
    posterior: np.ndarray
    """(C,) CNN posterior of the latest look alone."""
    viewpoint: int
    """Current viewpoint 0..7."""
    visited: np.ndarray
    """(8,) bool: viewpoints looked from."""
    looks_taken: int
    """Looks taken so far (1..8)."""


class LookSource(Protocol):
    """Where a look's CNN posterior and orientation come from."""

    def look(self, sequence: SequenceLooks, frame: int, draw: int,
             rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Posterior (C,) and Radon orientation in degrees [0, 180) of one frame and draw."""
        ...


class TableLookSource:
    """Reads the precomputed table (the default; no I/O, no CNN)."""

    def look(self, sequence: SequenceLooks, frame: int, draw: int,
             rng: np.random.Generator) -> tuple[np.ndarray, float]:
        return sequence.posterior[frame, draw], float(sequence.orientation_deg[frame, draw])


def arc_length_m(from_viewpoint: int, to_viewpoint: int, radius_m: float) -> float:
    """Shortest arc between two viewpoints on the circle, in metres."""
    steps = abs(to_viewpoint - from_viewpoint) % NUM_VIEWPOINTS
    steps = min(steps, NUM_VIEWPOINTS - steps)
    return float(radius_m * np.deg2rad(steps * VIEWPOINT_SPACING_DEG))


def aspect_features(orientation_deg: float, previous_deg: float) -> tuple[float, float]:
    """(cos, sin) of twice the change of the Radon orientation (see the env docstring)."""
    doubled = np.deg2rad(2.0 * (orientation_deg - previous_deg))
    return float(np.cos(doubled)), float(np.sin(doubled))


class ActiveFLSEnv(gym.Env):
    """Active multi-view recognition of one target from 8 viewpoints on a circle.

    At reset the episode draws a target sequence, an azimuth offset ``phi`` inside a sector of
    the requested partition (even sectors for ``test``, odd for ``train``/``val``; guard bands
    excluded) and a starting viewpoint, and takes the first look there. Viewpoint ``k`` sits at
    turntable azimuth ``phi + 45 k``; since 45 degrees is two sectors, every viewpoint lands in
    a sector of the same partition, and a look shows the nearest frame of that partition. With
    ``perturbed_probability`` p, an episode is perturbed with probability p: each viewpoint then
    shows a random precomputed perturbed draw 1..D (occlusion + jitter) instead of draw 0.
    Otherwise, with ``arc_probability``, the episode has a persistent occluded arc of
    ``OCCLUDED_ARC_DEG`` (90-135 degrees, placed uniformly on the viewpoint circle): every look
    from a viewpoint inside it shows an occluded-arc draw (40-60% of the object's box at the
    background level, plus jitter), the other looks are clean. Training-partition episodes use
    the training frames of every cross-fit fold (frames of the cross-fit guard band are skipped,
    so an out-of-fold posterior is as far from its CNN's training frames as a test look is).

    The belief after n looks is ``fusion.belief(S_n, n)`` with S_n the summed log surrogate
    likelihoods (:mod:`models.fusion`; the default is the naive product).

    ## Action space: ``Discrete(9)``

    | action | meaning |
    | --- | --- |
    | 0..7 | move along the circle (shortest arc) to viewpoint k and look |
    | 8 | stop and declare the class |

    ``action_masks()`` marks visited viewpoints False; stop is always allowed. Choosing a visited
    viewpoint anyway (possible only without masks, e.g. under the env checkers) ends the episode
    as a stop with the extra penalty ``reward.invalid_action`` and ``info["invalid_action"]``.

    ## Observation space: ``Box(float32)``

    | slice | ``observation_mode="belief"`` (default) | bounds |
    | --- | --- | --- |
    | ``[0, C)`` | fused belief b_t(x) | [0, 1] |
    | ``[C, C+8)`` | one-hot current viewpoint | {0, 1} |
    | ``[C+8, C+16)`` | visited mask | {0, 1} |
    | ``[C+16, C+18)`` | cos(2 dtheta), sin(2 dtheta) (only if ``orientation_features``) | [-1, 1] |

    ``dtheta`` is the change of the Radon orientation estimate between the latest look and the
    previous one (0 after the first look). The Radon angle is defined modulo 180 degrees while
    viewpoints span 360, so an estimate of theta and one of theta + 180 are the same; doubling
    the angle makes the features invariant to that flip (they depend on dtheta mod 180 only).

    With ``observation_mode="model_free"`` the first C entries are the latest look's CNN
    posterior alone (no fusion) and the orientation features are absent: the model-free
    baseline sees [posterior, one-hot viewpoint, visited mask]. It also *declares* the argmax of
    that latest posterior, not of the fused belief: a policy that never fuses cannot be credited
    with fusion. The env still keeps the fused belief in ``info`` for analysis.

    ## Rewards (``RewardWeights``)

    | term | value | unit of the weight |
    | --- | --- | --- |
    | ``reward_class`` | ``correct`` (+1) if the declaration is right, ``wrong`` (-1) if not; given at stop and when all 8 viewpoints have been seen | per episode |
    | ``reward_move`` | ``-move_per_m * arc`` where arc = radius x angle (shortest way round) of the move | per metre |
    | ``reward_look`` | ``-look`` for every look after the first | per look |
    | ``reward_info`` | ``info * (H(b_{t-1}) - H(b_t))``, entropy in nats of the fused belief | per nat |
    | ``reward_invalid`` | ``-invalid_action`` when a visited viewpoint is chosen | per action |

    ``info`` carries every term plus ``distance_m``, ``entropy_reduction``, ``belief``,
    ``prediction``, ``label``, ``observations``, ``viewpoint`` and, when the episode ends,
    ``correct``. Over an episode the information term telescopes to
    ``info * (H(b_1) - H(b_T))``: a dense shaping signal that also pays, at the end, for a
    low-entropy final belief (it is not a policy-invariant potential shaping, since the
    terminal potential is not zero).

    Defaults: with right/wrong = +1/-1 and a 3 m radius, an adjacent look costs
    0.01 + 0.004 x 2.36 m = 0.019, so stopping pays once one more look would cut the error
    rate by less than about 1%, which matches the target of >= 0.99 final accuracy.

    ## Episode end

    Terminated at stop or after the 8th look; never truncated (at most 8 steps).

    ## Arguments

    - ``table``: the look table (required).
    - ``partition``: ``"train"`` (PPO training, out-of-fold posteriors) or ``"test"``.
    - ``perturbed_probability``: share of perturbed episodes (0 clean, 1 perturbed condition).
    - ``arc_probability``: share of the other episodes with an occluded arc.
    - ``fusion``: the multi-look fusion model (None: naive product).
    - ``radius_m``: radius of the viewpoint circle in metres.
    - ``reward``: ``RewardWeights`` (None means the defaults).
    - ``observation_mode``: ``"belief"`` or ``"model_free"``.
    - ``orientation_features``: include cos/sin of the aspect change (ablation: False).
    - ``look_source``: where looks come from (None means the table).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        table: LookTable,
        partition: str = "train",
        perturbed_probability: float = 0.0,
        radius_m: float = VIEWPOINT_RADIUS_M,
        reward: RewardWeights | None = None,
        observation_mode: str = "belief",
        orientation_features: bool = True,
        look_source: LookSource | None = None,
        arc_probability: float = 0.0,
        fusion: FusionModel | None = None,
    ) -> None:
        if partition not in PARTITIONS or partition == "dropped":
            raise ValueError(f"partition must be one of train/val/test, got {partition!r}")
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}")
        if not 0.0 <= perturbed_probability <= 1.0:
            raise ValueError(f"perturbed_probability must lie in [0, 1], got {perturbed_probability}")
        if perturbed_probability > 0 and min(s.perturbed_draws for s in table.sequences) < 1:
            raise ValueError("perturbed episodes need a table with perturbed draws")
        if not 0.0 <= arc_probability <= 1.0:
            raise ValueError(f"arc_probability must lie in [0, 1], got {arc_probability}")
        if arc_probability > 0 and min(s.occluded_draws for s in table.sequences) < 1:
            raise ValueError("occluded-arc episodes need a table with occluded draws")
        if radius_m <= 0:
            raise ValueError(f"radius_m must be positive, got {radius_m}")
        self.table = table
        self.partition = partition
        self.perturbed_probability = float(perturbed_probability)
        self.radius_m = float(radius_m)
        self.reward_weights = reward if reward is not None else RewardWeights()
        self.observation_mode = observation_mode
        self.orientation_features = bool(orientation_features) and observation_mode == "belief"
        self.look_source = look_source if look_source is not None else TableLookSource()
        self.arc_probability = float(arc_probability)
        self.fusion = fusion if fusion is not None else NAIVE_FUSION

        code = PARTITIONS.index(partition)
        self._frames = [self._episode_frames(s, code) for s in table.sequences]
        self._sequences = [i for i, f in enumerate(self._frames) if f.size > 0]
        if not self._sequences:
            raise ValueError(f"no sequence has frames in partition {partition!r}")
        self._azimuths = [np.mod(s.azimuth_deg[f], 360.0) for s, f in zip(table.sequences, self._frames)]
        self._sector_parity = 0 if partition == "test" else 1
        self._class_prior = np.asarray(table.class_prior, dtype=np.float64)

        c = table.num_classes
        size = c + 2 * NUM_VIEWPOINTS + (2 if self.orientation_features else 0)
        low = np.zeros(size, dtype=np.float32)
        high = np.ones(size, dtype=np.float32)
        if self.orientation_features:
            low[-2:] = -1.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Discrete(NUM_VIEWPOINTS + 1)

        self._spec: EpisodeSpec | None = None
        self._label = 0
        self._view_frames = np.zeros(NUM_VIEWPOINTS, dtype=int)
        self._belief = uniform_belief(c)
        self._log_evidence = np.zeros(c)
        self._posterior = self._belief
        self._viewpoint = 0
        self._visited = np.zeros(NUM_VIEWPOINTS, dtype=bool)
        self._orientation = 0.0
        self._aspect = (1.0, 0.0)
        self._done = True

    @staticmethod
    def _episode_frames(sequence: SequenceLooks, code: int) -> np.ndarray:
        """Frames of ``sequence`` in the partition ``code`` that episodes may show: training
        episodes skip the cross-fit guard band, unless that would leave the sequence without
        frames (sparse synthetic sets whose training frames all sit mid-sector)."""
        frames = np.flatnonzero(sequence.partition == code)
        if code == TRAIN:
            outside = frames[crossfit_member(sequence.azimuth_deg[frames]) != NO_FOLD]
            if outside.size:
                return outside
        return frames

    # ----------------------------------------------------------------- episode protocol
    def sample_episode(self, rng: np.random.Generator) -> EpisodeSpec:
        """Draw an episode under the sector protocol from ``rng``."""
        sequence_index = int(self._sequences[rng.integers(len(self._sequences))])
        sector = self._sector_parity + 2 * int(rng.integers(SECTOR_COUNT // 2))
        low, high = usable_sector_range(sector)
        phi = float(rng.uniform(low, high))
        start = int(rng.integers(NUM_VIEWPOINTS))
        draws = (0,) * NUM_VIEWPOINTS
        arc = None
        sequence = self.table.sequences[sequence_index]
        if self.perturbed_probability > 0 and rng.random() < self.perturbed_probability:
            d = sequence.perturbed_draws
            draws = tuple(int(x) for x in rng.integers(1, d + 1, NUM_VIEWPOINTS))
        elif self.arc_probability > 0 and rng.random() < self.arc_probability:
            arc = (float(rng.uniform(0.0, 360.0)), float(rng.uniform(*OCCLUDED_ARC_DEG)))
            occluded = sequence.occluded_draw_indices
            picks = rng.integers(occluded.start, occluded.stop, NUM_VIEWPOINTS)
            draws = tuple(int(p) if inside else 0 for p, inside in zip(picks, viewpoints_in_arc(*arc)))
        return EpisodeSpec(sequence_index, phi, start, draws, arc)

    def _nearest_frames(self, sequence_index: int, phi_deg: float) -> np.ndarray:
        targets = np.mod(phi_deg + VIEWPOINT_SPACING_DEG * np.arange(NUM_VIEWPOINTS), 360.0)
        delta = np.abs(self._azimuths[sequence_index][None, :] - targets[:, None])
        delta = np.minimum(delta, 360.0 - delta)
        return self._frames[sequence_index][np.argmin(delta, axis=1)]

    # ----------------------------------------------------------------- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options={"episode": EpisodeSpec}`` replays a given one."""
        super().reset(seed=seed)
        spec = (options or {}).get("episode")
        if spec is None:
            spec = self.sample_episode(self.np_random)
        elif not 0 <= spec.sequence_index < len(self.table.sequences):
            raise ValueError(f"episode sequence_index {spec.sequence_index} out of range")
        self._spec = spec
        self._label = int(self.table.sequences[spec.sequence_index].label)
        self._view_frames = self._nearest_frames(spec.sequence_index, spec.phi_deg)
        self._belief = uniform_belief(self.table.num_classes)
        self._log_evidence = np.zeros(self.table.num_classes)
        self._visited[:] = False
        self._done = False
        self._look(spec.start_viewpoint, first=True)
        return self._observation(), self._info()

    def step(self, action):
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset()")
        action = int(action)
        if not 0 <= action <= STOP_ACTION:
            raise ValueError(f"action must lie in 0..{STOP_ACTION}, got {action}")
        w = self.reward_weights
        parts = dict.fromkeys(REWARD_PARTS, 0.0)
        distance = 0.0
        entropy_reduction = 0.0
        invalid = action != STOP_ACTION and bool(self._visited[action])
        if action == STOP_ACTION or invalid:
            terminated = True
            if invalid:
                parts["reward_invalid"] = -w.invalid_action
        else:
            distance = arc_length_m(self._viewpoint, action, self.radius_m)
            before = entropy(self._belief)
            self._look(action, first=False)
            entropy_reduction = before - entropy(self._belief)
            parts["reward_move"] = -w.move_per_m * distance
            parts["reward_look"] = -w.look
            parts["reward_info"] = w.info * entropy_reduction
            terminated = bool(self._visited.all())
        correct = None
        if terminated:
            self._done = True
            correct = self.prediction() == self._label
            parts["reward_class"] = w.correct if correct else w.wrong
        info = self._info()
        info.update(parts, distance_m=distance, entropy_reduction=entropy_reduction, invalid_action=invalid)
        if correct is not None:
            info["correct"] = bool(correct)
        return self._observation(), float(sum(parts.values())), terminated, False, info

    def action_masks(self) -> np.ndarray:
        """(9,) bool: unvisited viewpoints and stop."""
        return np.append(~self._visited, True)

    # ----------------------------------------------------------------- readouts
    def declared_distribution(self) -> np.ndarray:
        """What the declaration is the argmax of: the fused belief, or for ``model_free`` the
        latest look's posterior."""
        return self._posterior if self.observation_mode == "model_free" else self._belief

    def prediction(self) -> int:
        """The class the env would declare now."""
        return int(np.argmax(self.declared_distribution()))

    def decision_state(self, observation: np.ndarray | None = None) -> DecisionState:
        """The agents' view of the current state (``observation`` saves recomputing it)."""
        return DecisionState(
            observation=self._observation() if observation is None else observation,
            action_mask=self.action_masks(),
            belief=self._belief,
            posterior=self._posterior,
            viewpoint=self._viewpoint,
            visited=self._visited.copy(),
            looks_taken=int(self._visited.sum()),
        )

    @property
    def episode(self) -> EpisodeSpec | None:
        """The current episode's spec."""
        return self._spec

    @property
    def label(self) -> int:
        return self._label

    @property
    def current_frame(self) -> tuple[int, int, int]:
        """(sequence index, frame index, draw) of the latest look."""
        if self._spec is None:
            raise RuntimeError("no episode yet: call reset() first")
        return (self._spec.sequence_index, int(self._view_frames[self._viewpoint]),
                self._spec.draws[self._viewpoint])

    # ----------------------------------------------------------------- internals
    def _look(self, viewpoint: int, first: bool) -> None:
        if self._spec is None:
            raise RuntimeError("no episode yet: call reset() first")
        sequence = self.table.sequences[self._spec.sequence_index]
        posterior, orientation = self.look_source.look(
            sequence, int(self._view_frames[viewpoint]), self._spec.draws[viewpoint], self.np_random)
        self._posterior = np.asarray(posterior, dtype=np.float64)
        self._log_evidence = self._log_evidence + log_likelihood(self._posterior, self._class_prior)
        self._belief = self.fusion.belief(self._log_evidence, int(self._visited.sum()) + 1)
        self._aspect = (1.0, 0.0) if first else aspect_features(orientation, self._orientation)
        self._orientation = orientation
        self._viewpoint = viewpoint
        self._visited[viewpoint] = True

    def _observation(self) -> np.ndarray:
        first = self._posterior if self.observation_mode == "model_free" else self._belief
        size = self.observation_space.shape[0]
        obs = np.zeros(size, dtype=np.float32)
        c = first.size
        obs[:c] = first
        obs[c + self._viewpoint] = 1.0
        obs[c + NUM_VIEWPOINTS:c + 2 * NUM_VIEWPOINTS] = self._visited
        if self.orientation_features:
            obs[-2:] = self._aspect
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _info(self) -> dict[str, Any]:
        return {
            "belief": self._belief.copy(),
            "prediction": self.prediction(),
            "label": self._label,
            "observations": int(self._visited.sum()),
            "viewpoint": self._viewpoint,
        }


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="agents.env:ActiveFLSEnv")
