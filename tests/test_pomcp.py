"""POMCP planner: known best actions on tiny POMDPs, stopping, determinism, budgets, evaluation."""

import math
import time

import numpy as np
import pytest

from models.protocol import NUM_VIEWPOINTS, STOP_ACTION
from agents.env import DecisionState, RewardWeights, arc_length_m
from agents.evaluation.evaluate import EvaluateConfig, evaluate
from agents.policies.base import AgentContext
from agents.policies.registry import make_agent
from agents.policies.pomcp import POMCPAgent, POMCPPlanner, PlanningBudget
from tests.fixtures import synthetic_look_table

PERFECT = np.eye(2)


def visited_mask(*viewpoints):
    mask = np.zeros(NUM_VIEWPOINTS, dtype=bool)
    mask[list(viewpoints)] = True
    return mask


def planner(confusion, simulations=200, reward=None, **kwargs):
    return POMCPPlanner(confusion, 3.0, reward or RewardWeights(), PlanningBudget(simulations=simulations), **kwargs)


def test_first_rollout_scores_the_env_reward_exactly():
    # sim 1 tries stop (exact), sim 2 the nearest untried look, whose child is certain: the rollout stops
    p = planner(PERFECT, simulations=2)
    assert p.plan(np.array([0.5, 0.5]), 0, visited_mask(0, 7), np.random.default_rng(0)) == 1
    w = RewardWeights()
    assert p.last_root_q[STOP_ACTION] == pytest.approx(w.correct * 0.5 + w.wrong * 0.5)
    expected = -(w.move_per_m * arc_length_m(0, 1, 3.0) + w.look) + w.info * math.log(2) + w.correct
    assert p.last_root_q[1] == pytest.approx(expected)


def test_picks_the_cheapest_informative_look():
    # a perfect sensor: every look settles the class, so the nearest unvisited viewpoint (1) is best
    p = planner(PERFECT, simulations=400)
    assert p.plan(np.array([0.5, 0.5]), 0, visited_mask(0, 7), np.random.default_rng(0)) == 1
    assert p.plan(np.array([0.5, 0.5]), 4, visited_mask(0, 4, 5), np.random.default_rng(0)) == 3


def test_looks_ahead_where_one_step_would_stop():
    # prior 0.8/0.2, sensor 70% right: one look can never change the declaration (no one-step
    # value), two looks can (accuracy 0.800 -> 0.826): worth two looks at 0.005 each
    confusion = np.array([[0.7, 0.3], [0.3, 0.7]])
    reward = RewardWeights(move_per_m=0.0, look=0.005, info=0.0)
    p = planner(confusion, simulations=3000, reward=reward, exploration=0.5)
    assert p.plan(np.array([0.8, 0.2]), 0, visited_mask(0), np.random.default_rng(0)) != STOP_ACTION
    # the same with a useless sensor: stop
    useless = planner(np.full((2, 2), 0.5), simulations=500, reward=reward)
    assert useless.plan(np.array([0.8, 0.2]), 0, visited_mask(0), np.random.default_rng(0)) == STOP_ACTION


@pytest.mark.parametrize("simulations", [1, 50, 800])
def test_stops_when_the_belief_is_certain(simulations):
    table = synthetic_look_table(np.random.default_rng(0), num_classes=4)
    p = planner(table.confusion, simulations=simulations)
    assert p.plan(np.array([1.0, 0.0, 0.0, 0.0]), 2, visited_mask(2), np.random.default_rng(0)) == STOP_ACTION
    assert p.plan(np.full(4, 0.25), 2, visited_mask(*range(8)), np.random.default_rng(0)) == STOP_ACTION


def test_deterministic_under_a_seed():
    table = synthetic_look_table(np.random.default_rng(0), num_classes=4)
    belief = np.array([0.4, 0.3, 0.2, 0.1])
    runs = []
    for _ in range(2):
        p = planner(table.confusion, simulations=300)
        rng = np.random.default_rng(7)
        actions = [p.plan(belief, v, visited_mask(v), rng) for v in range(NUM_VIEWPOINTS)]
        runs.append((actions, p.last_root_q.copy(), p.last_root_visits.copy()))
    assert runs[0][0] == runs[1][0]
    assert np.array_equal(runs[0][1], runs[1][1]) and np.array_equal(runs[0][2], runs[1][2])


def test_budgets_are_honoured():
    table = synthetic_look_table(np.random.default_rng(0), num_classes=4)
    belief = np.array([0.4, 0.3, 0.2, 0.1])
    for simulations in (1, 37, 500):
        p = planner(table.confusion, simulations=simulations)
        p.plan(belief, 0, visited_mask(0), np.random.default_rng(0))
        assert p.last_simulations == simulations == p.last_root_visits.sum()
    timed = POMCPPlanner(table.confusion, 3.0, RewardWeights(), PlanningBudget(simulations=None, time_ms=20.0))
    start = time.perf_counter()
    timed.plan(belief, 0, visited_mask(0), np.random.default_rng(0))
    elapsed_ms = (time.perf_counter() - start) * 1e3
    assert 20.0 <= elapsed_ms < 60.0 and timed.last_simulations > 10


def test_budget_parsing_and_registry():
    assert PlanningBudget.parse("200") == PlanningBudget(simulations=200)
    assert PlanningBudget.parse("2.5ms") == PlanningBudget(simulations=None, time_ms=2.5)
    assert PlanningBudget.parse("20ms").label == "20ms" and PlanningBudget.parse("50").label == "50"
    for bad in ("", "-3", "0", "1.5", "ten", "5 s"):
        with pytest.raises(ValueError):
            PlanningBudget.parse(bad)
    table = synthetic_look_table(np.random.default_rng(0), num_classes=4)
    agent = make_agent("pomcp@30", AgentContext(table=table))
    assert isinstance(agent, POMCPAgent) and agent.name == "pomcp@30"
    assert agent.planner.budget == PlanningBudget(simulations=30)
    assert make_agent("pomcp", AgentContext(table=table)).planner.budget == PlanningBudget()
    state = DecisionState(observation=np.zeros(4), action_mask=np.append(~visited_mask(3), True),
                          belief=np.full(4, 0.25), posterior=np.full(4, 0.25), viewpoint=3,
                          visited=visited_mask(3), looks_taken=1)
    agent.reset(np.random.default_rng(0))
    assert state.action_mask[agent.act(state)]


def test_runs_inside_evaluate(tmp_path):
    table = synthetic_look_table(np.random.default_rng(2), num_classes=4, sequences_per_class=2)
    config = EvaluateConfig(agents=("greedy_eig",), pomcp_budgets=("20", "2ms"), out_dir=tmp_path, episodes=12,
                            live_timing_episodes=0, warmup_episodes=1)
    report = evaluate(config, table=table)
    for block in report["conditions"].values():
        assert {"greedy_eig", "pomcp@20", "pomcp@2ms"} <= set(block["agents"])
        for name in ("pomcp@20", "pomcp@2ms"):
            metrics = block["agents"][name]
            assert 1 <= metrics["mean_observations"] <= 8 and metrics["decision_ms_median"] > 0
    assert "pomcp@20" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "pomcp_budget.png").stat().st_size > 0
    with pytest.raises(ValueError):
        EvaluateConfig(pomcp_budgets=("lots",))
