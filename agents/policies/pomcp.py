"""POMCP / PO-UCT over exact histogram beliefs: the model-based baseline.

## The POMDP

| element | definition |
| --- | --- |
| hidden state | the target's class x in {0..C-1}; constant over the episode |
| agent state (known) | current viewpoint v in 0..7 and the visited set M (8-bit mask) |
| actions | ``k`` in 0..7 with k not in M: move the shortest arc to viewpoint k and look; ``8`` (``STOP_ACTION``): stop and declare argmax_x b(x) |
| observation | after a look, z = the CNN's predicted class (argmax of its posterior), with P(z \\| x) = ``LookTable.confusion[x, z]`` (estimated on held-out cross-fitted frames, additively smoothed, so no z is impossible) |
| belief | the env's fusion model (:mod:`models.fusion`): a node keeps the log evidence S and the number of looks n, b = softmax(alpha_n S); a look with outcome z adds log C[:, z] to S. With the naive fusion (alpha = 1) this is the exact histogram update b'(x) = b(x) C[x, z] / sum_y b(y) C[y, z] |
| termination | at stop, or after the look that completes M (all 8 seen), exactly as in the env |
| discount | ``discount`` (default 1: the env's return and PPO's ``gamma`` are undiscounted) |

Rewards are the env's (:class:`agents.env.RewardWeights`, ``radius_m``), term by term:

| term | in the planner |
| --- | --- |
| ``reward_move`` + ``reward_look`` | ``-(move_per_m * arc_length_m(v, k, radius_m) + look)`` per look |
| ``reward_info`` | ``info * (H(b) - H(b'))`` per look, entropy in nats of the belief before and after |
| ``reward_class`` | at stop or after the 8th look: ``correct * max_x b(x) + wrong * (1 - max_x b(x))`` |

The class term is the env's R_class in expectation over the hidden class under the node's
belief: the planner scores the declaration of argmax b exactly instead of sampling a class and
scoring the sample (the same expectation, without its variance). ``reward_invalid`` cannot
arise (the planner only picks allowed actions).

The observation model does not depend on the viewpoint, and per-viewpoint tables would add
nothing. The marginal cannot depend on it under the sector protocol: viewpoint k sits at
azimuth phi + 45 k with phi uniform over the test sectors, a set that a 45-degree rotation maps
onto itself, so every k (and every offset from the start) sees the same frames.
What an offset could carry is the dependence *between* the looks of one episode. Errors are
correlated, but mostly per sequence rather than per offset (README, "What these numbers say"):
a model of that needs a hidden nuisance (a "hard sequence" state), not a confusion matrix per
offset. The planner's beliefs carry the dependence the env's fusion model learnt (the tempered
exponents discount agreeing looks exactly as the env does), so planning cannot exploit an
over-confidence the env does not have; and the simulated outcomes carry the dependence too:
with the fusion model's ``outcome_repeat`` probability (fitted on training-sector episodes as
(P(wrong | previous wrong) - P(wrong)) / (1 - P(wrong))) a simulated look repeats the previous
one's outcome, so a wrong outcome tends to be followed by the same wrong outcome.

The root belief is the env's real belief (``DecisionState.belief``, the shared update of
:func:`models.belief.update_belief` over the CNN's soft posteriors). Inside the tree beliefs
move through the confusion model above. The tree is rebuilt at every decision: the real
observation is a soft posterior, not a tree branch, so no subtree would match the new root.

## The planner

PO-UCT (Silver and Veness 2010, POMCP with the particle filter replaced by the exact belief each
node stores). A simulation samples a class x ~ b_root and descends: at a node, UCB1 picks among
allowed actions, ``Q(a) + exploration * sqrt(ln N / N(a))``, untried actions first (nearest
first); a look draws z ~ C[x, :] and follows or creates the child node (h, a, z) with its belief,
entropy and stop value. One node is added per simulation; from it a rollout plays the default
policy (stop once max b >= ``rollout_confidence``, else look at the nearest unvisited
viewpoint) to the end, and the return is backed up as running means. The stop action's value is
exact at creation and needs no child. After the budget (``simulations`` per decision, or
``time_ms`` of wall clock) the root action with the highest Q is taken.

Variance reduction: the i-th simulation through each root action replays the same random
stream (class x and look outcomes), so root actions are compared on common random numbers;
their Q differences (mostly motion costs, ~0.01 per 45 degrees) would otherwise drown in the
spread of returns (~0.3). ``common_random_numbers=False`` gives plain POMCP sampling.

Speed: node tables are flat Python lists (per node: belief, entropy, stop value, viewpoint,
visited mask, visit count, per-action visits and Q), children sit in one dict keyed by
(node, action, z), allowed actions per (viewpoint, mask) are precomputed, and all random numbers
are drawn 64 streams at a time in one vectorised call on the agent's ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass

import numpy as np

from models.protocol import NUM_VIEWPOINTS, STOP_ACTION
from agents.env import DecisionState, RewardWeights, arc_length_m
from agents.policies.base import AgentContext, DEFAULT_STOP_CONFIDENCE, nearest_unvisited
from models.belief import TINY
from models.fusion import NAIVE_FUSION, FusionModel

NUM_ACTIONS = NUM_VIEWPOINTS + 1
FULL_MASK = (1 << NUM_VIEWPOINTS) - 1
DEFAULT_SIMULATIONS = 200
"""Simulations per decision when no budget is named."""
DEFAULT_EXPLORATION = 1.0
"""UCB constant; returns span about correct - wrong = 2, rewards per look are ~0.02."""
_BATCH = 64
"""Random streams drawn per vectorised call."""


@dataclass(frozen=True)
class PlanningBudget:
    """What the planner may spend per decision: a number of simulations or of milliseconds."""

    simulations: int | None = DEFAULT_SIMULATIONS
    """Simulations per decision (None: limited by ``time_ms`` only)."""
    time_ms: float | None = None
    """Wall-clock milliseconds per decision (None: limited by ``simulations`` only)."""

    def __post_init__(self) -> None:
        if (self.simulations is None) == (self.time_ms is None):
            raise ValueError("a planning budget names exactly one of simulations or time_ms")
        if self.simulations is not None and self.simulations < 1:
            raise ValueError(f"simulations must be >= 1, got {self.simulations}")
        if self.time_ms is not None and not self.time_ms > 0:
            raise ValueError(f"time_ms must be positive, got {self.time_ms}")

    @classmethod
    def parse(cls, text: str) -> "PlanningBudget":
        """``"200"`` = 200 simulations, ``"20ms"`` = 20 milliseconds."""
        match = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*(ms)?\s*", text)
        if match is None:
            raise ValueError(f"a planning budget is N (simulations) or Tms (milliseconds), got {text!r}")
        if match.group(2):
            return cls(simulations=None, time_ms=float(match.group(1)))
        if "." in match.group(1):
            raise ValueError(f"a number of simulations is a whole number, got {text!r}")
        return cls(simulations=int(match.group(1)))

    @property
    def label(self) -> str:
        """The text :meth:`parse` reads back."""
        return str(self.simulations) if self.simulations is not None else f"{self.time_ms:g}ms"


class POMCPPlanner:
    """PO-UCT with exact beliefs on the POMDP of the module docstring.

    Arguments: ``confusion`` (C, C) observation model P(z | x); ``radius_m`` and ``reward``
    the env's circle and reward weights; ``budget`` per decision; ``exploration`` the UCB
    constant; ``rollout_confidence`` the default policy's stop threshold on max b;
    ``discount`` per step.
    """

    def __init__(self, confusion: np.ndarray, radius_m: float, reward: RewardWeights,
                 budget: PlanningBudget, exploration: float = DEFAULT_EXPLORATION,
                 rollout_confidence: float = DEFAULT_STOP_CONFIDENCE, discount: float = 1.0,
                 common_random_numbers: bool = True, fusion: FusionModel | None = None) -> None:
        confusion = np.asarray(confusion, dtype=np.float64)
        if confusion.ndim != 2 or confusion.shape[0] != confusion.shape[1] or not np.all(np.isfinite(confusion)):
            raise ValueError(f"confusion must be a finite square matrix, got shape {confusion.shape}")
        if confusion.min() < 0 or not np.allclose(confusion.sum(axis=1), 1.0):
            raise ValueError("confusion rows must be probability distributions")
        if exploration < 0:
            raise ValueError(f"exploration must be >= 0, got {exploration}")
        if not 0 < discount <= 1:
            raise ValueError(f"discount must lie in (0, 1], got {discount}")
        if not 0 < rollout_confidence <= 1:
            raise ValueError(f"rollout_confidence must lie in (0, 1], got {rollout_confidence}")
        self.confusion = confusion
        self.radius_m = float(radius_m)
        self.reward = reward
        self.budget = budget
        self.exploration = float(exploration)
        self.rollout_confidence = float(rollout_confidence)
        self.discount = float(discount)
        self.common_random_numbers = bool(common_random_numbers)
        self.fusion = fusion if fusion is not None else NAIVE_FUSION
        self._alpha = (1.0,) + tuple(self.fusion.exponents)  # index = looks taken
        self.num_classes = confusion.shape[0]
        self._likelihood_t = np.ascontiguousarray(confusion.T)  # [z] -> C[:, z]
        self._log_c = np.log(np.maximum(self._likelihood_t, TINY))  # [z] -> log C[:, z]
        self._cumulative = np.cumsum(confusion, axis=1)
        self._cumulative[:, -1] = 1.0
        # -(lambda_1 * arc + lambda_2) of a look from viewpoint i to j
        self._look_reward = [[-(reward.move_per_m * arc_length_m(i, j, radius_m) + reward.look)
                              for j in range(NUM_VIEWPOINTS)] for i in range(NUM_VIEWPOINTS)]
        masks = range(1 << NUM_VIEWPOINTS)
        visited = [np.array([(m >> k) & 1 for k in range(NUM_VIEWPOINTS)], dtype=bool) for m in masks]
        self._actions = [[(STOP_ACTION,) + self._by_distance(v, visited[m]) for m in masks]
                         for v in range(NUM_VIEWPOINTS)]
        self._reset_tree()
        self.last_simulations = 0
        """Simulations run by the latest :meth:`plan` call."""
        self.last_root_q = np.zeros(NUM_ACTIONS)
        """Q of each root action after the latest :meth:`plan` (0 where untried)."""
        self.last_root_visits = np.zeros(NUM_ACTIONS)
        """Simulations that started with each root action in the latest :meth:`plan`."""

    # ----------------------------------------------------------------- tables
    @staticmethod
    def _by_distance(viewpoint: int, visited: np.ndarray) -> tuple[int, ...]:
        """Unvisited viewpoints, nearest to ``viewpoint`` first (the rollout's tie rule)."""
        visited, order = visited.copy(), []
        while (nearest := nearest_unvisited(viewpoint, visited)) != STOP_ACTION:
            order.append(nearest)
            visited[nearest] = True
        return tuple(order)

    def _reset_tree(self) -> None:
        """Empty node tables: per node its belief, entropy, stop value, viewpoint, visited mask,
        visit count, and per action its visit count and Q; children keyed by (node, action, z)."""
        self._beliefs: list[np.ndarray] = []
        self._evidence: list[np.ndarray] = []
        self._looks: list[int] = []
        self._entropy: list[float] = []
        self._stop_value: list[float] = []
        self._viewpoint: list[int] = []
        self._mask: list[int] = []
        self._visits: list[float] = []
        self._action_visits: list[list[float]] = []
        self._q: list[list[float]] = []
        self._children: dict[int, int] = {}

    @staticmethod
    def _entropy_of(belief: np.ndarray) -> float:
        return -float(np.dot(belief, np.log(np.maximum(belief, TINY))))

    def _class_value(self, confidence: float) -> float:
        return self.reward.correct * confidence + self.reward.wrong * (1.0 - confidence)

    def _fused(self, evidence: np.ndarray, looks: int) -> np.ndarray:
        z = self._alpha[min(looks, NUM_VIEWPOINTS)] * evidence
        z = np.exp(z - z.max())
        return z / z.sum()

    def _new_node(self, belief: np.ndarray, viewpoint: int, mask: int, evidence: np.ndarray | None = None) -> int:
        looks = bin(mask).count("1")
        self._evidence.append(self.fusion.log_evidence_of(belief, max(looks, 1)) if evidence is None else evidence)
        self._looks.append(looks)
        self._beliefs.append(belief)
        self._entropy.append(self._entropy_of(belief))
        self._stop_value.append(self._class_value(float(belief.max())))
        self._viewpoint.append(viewpoint)
        self._mask.append(mask)
        self._visits.append(0.0)
        self._action_visits.append([0.0] * NUM_ACTIONS)
        self._q.append([0.0] * NUM_ACTIONS)
        return len(self._beliefs) - 1

    # ----------------------------------------------------------------- search
    def plan(self, belief: np.ndarray, viewpoint: int, visited: np.ndarray, rng: np.random.Generator) -> int:
        """The action to take from the real belief at ``viewpoint`` with ``visited`` (8,) bool."""
        belief = np.asarray(belief, dtype=np.float64)
        if belief.shape != (self.num_classes,):
            raise ValueError(f"belief has shape {belief.shape}, expected ({self.num_classes},)")
        mask = int(np.dot(np.asarray(visited, dtype=np.int64), 1 << np.arange(NUM_VIEWPOINTS)))
        if mask == FULL_MASK:
            return STOP_ACTION
        self._reset_tree()
        root = self._new_node(belief / belief.sum(), int(viewpoint), mask)
        cumulative_belief = np.cumsum(self._beliefs[root])
        root_visits = self._action_visits[root]
        streams: list[list[int]] = []
        limit = self.budget.simulations
        deadline = None if self.budget.time_ms is None else time.perf_counter() + self.budget.time_ms / 1e3
        done = 0
        while (limit is None or done < limit) and (deadline is None or time.perf_counter() < deadline):
            action = self._select(root)
            index = int(root_visits[action]) if self.common_random_numbers else done
            if index >= len(streams):
                streams.extend(self._draw_streams(cumulative_belief, rng))
            self._simulate(root, action, streams[index])
            done += 1
        self.last_simulations = done
        self.last_root_q = np.array(self._q[root])
        self.last_root_visits = np.array(root_visits)
        tried = [a for a in self._actions[int(viewpoint)][mask] if root_visits[a]]
        return max(tried, key=self._q[root].__getitem__) if tried else STOP_ACTION

    def _draw_streams(self, cumulative_belief: np.ndarray, rng: np.random.Generator) -> list[list[int]]:
        """``_BATCH`` random streams: a class x ~ b_root each, and the outcome z ~ C[x, :] of
        every look a simulation can take; with the fusion model's ``outcome_repeat``
        probability a look repeats the previous look's outcome instead (each outcome's marginal
        stays C[x, :], but errors come in runs, as they do within one sequence)."""
        states = np.minimum(np.searchsorted(cumulative_belief, rng.random(_BATCH), side="right"),
                            self.num_classes - 1)
        draws = rng.random((_BATCH, NUM_VIEWPOINTS - 1))
        outcomes = (draws[:, :, None] > self._cumulative[states][:, None, :]).sum(axis=2)
        if self.fusion.outcome_repeat > 0:
            repeat = rng.random((_BATCH, NUM_VIEWPOINTS - 1)) < self.fusion.outcome_repeat
            for i in range(1, NUM_VIEWPOINTS - 1):
                outcomes[:, i] = np.where(repeat[:, i], outcomes[:, i - 1], outcomes[:, i])
        return outcomes.tolist()

    def _simulate(self, root: int, action: int, looks: list[int]) -> None:
        """One simulation that starts with ``action`` at the root; ``looks[i]`` is the outcome
        of its i-th look."""
        path: list[tuple[int, int, float]] = []
        node, depth = root, 0
        leaf_value = 0.0
        while True:
            if depth:
                if self._mask[node] == FULL_MASK:  # the 8th look ended the episode: R_class
                    leaf_value = self._stop_value[node]
                    break
                action = self._select(node)
            if action == STOP_ACTION:
                path.append((node, action, self._stop_value[node]))
                break
            key = (node * NUM_ACTIONS + action) * self.num_classes + looks[depth]
            child = self._children.get(key)
            expand = child is None
            if expand:
                evidence = self._evidence[node] + self._log_c[looks[depth]]
                child_mask = self._mask[node] | (1 << action)
                child = self._new_node(self._fused(evidence, self._looks[node] + 1), action, child_mask, evidence)
                self._children[key] = child
            reward = (self._look_reward[self._viewpoint[node]][action]
                      + self.reward.info * (self._entropy[node] - self._entropy[child]))
            path.append((node, action, reward))
            node, depth = child, depth + 1
            if expand:  # one new node per simulation, valued by a rollout
                leaf_value = self._rollout(node, looks[depth:])
                break
        value = leaf_value
        for node, action, reward in reversed(path):
            value = reward + self.discount * value
            self._visits[node] += 1.0
            counts = self._action_visits[node]
            counts[action] += 1.0
            q = self._q[node]
            q[action] += (value - q[action]) / counts[action]

    def _select(self, node: int) -> int:
        """UCB1 over the allowed actions; untried ones first (stop, then nearest first)."""
        actions = self._actions[self._viewpoint[node]][self._mask[node]]
        counts = self._action_visits[node]
        for action in actions:
            if not counts[action]:
                return action
        q = self._q[node]
        scale = self.exploration * math.sqrt(math.log(self._visits[node]))
        best, best_score = STOP_ACTION, -math.inf
        for action in actions:
            score = q[action] + scale / math.sqrt(counts[action])
            if score > best_score:
                best, best_score = action, score
        return best

    def _rollout(self, node: int, looks: list[int]) -> float:
        """Return of the default policy from ``node`` (nearest unvisited viewpoint until confident)."""
        evidence = self._evidence[node]
        looks_taken = self._looks[node]
        entropy = self._entropy[node]
        viewpoint, mask = self._viewpoint[node], self._mask[node]
        confidence = float(self._beliefs[node].max())
        value, scale = 0.0, 1.0
        for outcome in looks:
            if mask == FULL_MASK or confidence >= self.rollout_confidence:
                break
            target = self._actions[viewpoint][mask][1]  # the nearest unvisited viewpoint
            evidence = evidence + self._log_c[outcome]
            looks_taken += 1
            belief = self._fused(evidence, looks_taken)
            after = self._entropy_of(belief)
            value += scale * (self._look_reward[viewpoint][target] + self.reward.info * (entropy - after))
            scale *= self.discount
            entropy, viewpoint, mask = after, target, mask | (1 << target)
            confidence = float(belief.max())
        return value + scale * self._class_value(confidence)


class POMCPAgent:
    """The planner behind the Agent interface of :mod:`agents.policies`."""

    env_options: dict = {}

    def __init__(self, planner: POMCPPlanner, name: str = "pomcp") -> None:
        self.planner = planner
        self.name = name
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def act(self, state: DecisionState) -> int:
        return self.planner.plan(state.belief, state.viewpoint, state.visited, self._rng)


def make_pomcp_agent(context: AgentContext) -> POMCPAgent:
    """``pomcp`` (or ``pomcp@BUDGET``): the table's confusion, the env's reward and circle, the
    shared confidence threshold in the rollout, and ``context.planning_budget``."""
    budget = (PlanningBudget() if context.planning_budget is None
              else PlanningBudget.parse(context.planning_budget))
    planner = POMCPPlanner(context.table.confusion, context.radius_m, context.reward, budget,
                           rollout_confidence=context.stop_confidence, fusion=context.fusion)
    return POMCPAgent(planner)
