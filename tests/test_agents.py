"""Agents: heuristic baselines' behaviour, the registry, and a tiny PPO training run."""

import json
from dataclasses import replace

import numpy as np
import pytest

from agents.env import NUM_VIEWPOINTS, STOP_ACTION, ActiveFLSEnv, DecisionState, RewardWeights
from agents.policies import AGENT_FACTORIES, AgentContext, GreedyEIGAgent, RandomAgent, SweepAgent, make_agent
from agents.ppo import PPOAgent, TrainConfig, latest_checkpoint, train_policy
from models.look_table import synthetic_look_table


@pytest.fixture(scope="module")
def table():
    return synthetic_look_table(np.random.default_rng(1), num_classes=4, sequences_per_class=2)


def state(belief, viewpoint=0, visited=(0,)):
    mask = np.zeros(NUM_VIEWPOINTS, dtype=bool)
    mask[list(visited)] = True
    belief = np.asarray(belief, dtype=float)
    return DecisionState(observation=np.zeros(4), action_mask=np.append(~mask, True), belief=belief,
                         posterior=belief, viewpoint=viewpoint, visited=mask, observations=int(mask.sum()))


def play(env, agent, seed):
    obs, _ = env.reset(seed=seed)
    agent.reset(np.random.default_rng(seed))
    actions, terminated = [], False
    while not terminated:
        s = env.decision_state(obs)
        action = agent.act(s)
        assert s.action_mask[action]
        actions.append(action)
        obs, _, terminated, _, _ = env.step(action)
    return actions


def test_confidence_stop_is_shared():
    confident = state([0.96, 0.02, 0.01, 0.01])
    unsure = state([0.4, 0.3, 0.2, 0.1])
    for agent in (RandomAgent(0.95), SweepAgent(0.95)):
        agent.reset(np.random.default_rng(0))
        assert agent.act(confident) == STOP_ACTION
        assert agent.act(unsure) != STOP_ACTION
    assert SweepAgent(None).act(confident) != STOP_ACTION  # all_views never stops


def test_sweep_goes_to_adjacent_viewpoints():
    agent = SweepAgent(0.99)
    assert agent.act(state([0.25] * 4, viewpoint=6, visited=(6,))) == 7
    assert agent.act(state([0.25] * 4, viewpoint=7, visited=(6, 7, 0))) == 1


def test_greedy_eig_moves_to_nearest_and_stops_when_not_worth_it(table):
    agent = GreedyEIGAgent(table.confusion, radius_m=3.0, reward=RewardWeights(), stop_confidence=0.99)
    assert agent.act(state([0.25] * 4, viewpoint=3, visited=(3, 4))) == 2
    costly = GreedyEIGAgent(table.confusion, radius_m=3.0, reward=RewardWeights(look=10.0), stop_confidence=0.99)
    assert costly.act(state([0.25] * 4, viewpoint=3, visited=(3,))) == STOP_ACTION
    assert agent.act(state([0.995, 0.003, 0.001, 0.001])) == STOP_ACTION


@pytest.mark.parametrize("name", ["greedy_eig", "random", "sweep", "all_views"])
def test_heuristics_play_valid_episodes(table, name):
    agent = make_agent(name, AgentContext(table=table))
    env = ActiveFLSEnv(table, partition="test", **agent.env_options)
    for seed in range(20):
        actions = play(env, agent, seed)
        assert len(actions) <= NUM_VIEWPOINTS
        if name == "all_views":
            assert STOP_ACTION not in actions and len(actions) == NUM_VIEWPOINTS - 1
    assert play(env, agent, 3) == play(env, agent, 3)


def test_registry_names_and_errors(table):
    assert {"proposed", "model_free", "greedy_eig", "random", "sweep", "all_views"} <= set(AGENT_FACTORIES)
    with pytest.raises(ValueError, match="unknown agent"):
        make_agent("nope", AgentContext(table=table))
    with pytest.raises(ValueError, match="policy folder"):
        make_agent("proposed", AgentContext(table=table))


def tiny(agent, out_dir, **changes):
    config = TrainConfig(agent=agent, out_dir=out_dir, timesteps=256, n_envs=2, n_steps=64, batch_size=64,
                         n_epochs=2, checkpoint_every=128, bench_steps=200)
    return replace(config, **changes)


@pytest.mark.slow
@pytest.mark.parametrize("agent, changes", [("proposed", {}), ("model_free", {}),
                                            ("proposed", {"orientation_features": False, "info_reward": False})])
def test_ppo_smoke_train_resume_and_deploy(table, tmp_path, agent, changes):
    out = train_policy(tiny(agent, tmp_path / "policy", **changes), table=table)
    for name in ("policy.zip", "config.json", "training_curve.json", "training_curve.png"):
        assert (out / name).is_file()
    summary = json.loads((out / "config.json").read_text())
    assert summary["env_steps_per_s"] > 0 and summary["timesteps_done"] >= 256
    assert latest_checkpoint(out).name == "ppo_000000256.zip"

    resumed = train_policy(tiny(agent, out, **changes, timesteps=384), table=table)
    summary = json.loads((resumed / "config.json").read_text())
    assert summary["resumed_from"] == "ppo_000000256.zip" and summary["timesteps_done"] >= 384

    policy = PPOAgent.load(out)
    env = ActiveFLSEnv(table, partition="test", **policy.env_options)
    assert env.observation_space.shape == policy.model.observation_space.shape
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        terminated = False
        while not terminated:
            s = env.decision_state(obs)
            action = policy.act(s)
            expected, _ = policy.model.predict(obs, action_masks=s.action_mask, deterministic=True)
            assert action == int(expected) and s.action_mask[action]
            obs, _, terminated, _, _ = env.step(action)


@pytest.mark.slow
def test_ppo_training_is_deterministic(table, tmp_path):
    a = train_policy(tiny("proposed", tmp_path / "a", timesteps=128), table=table)
    b = train_policy(tiny("proposed", tmp_path / "b", timesteps=128), table=table)
    pa, pb = PPOAgent.load(a), PPOAgent.load(b)
    for (wa, ba), (wb, bb) in zip(pa._actor.layers, pb._actor.layers):
        np.testing.assert_array_equal(wa, wb)
        np.testing.assert_array_equal(ba, bb)


@pytest.mark.slow
def test_resume_refuses_changed_settings(table, tmp_path):
    out = train_policy(tiny("proposed", tmp_path / "p", timesteps=128), table=table)
    with pytest.raises(ValueError, match="other settings"):
        train_policy(tiny("proposed", out, timesteps=256, seed=1), table=table)
