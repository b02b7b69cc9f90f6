"""Agents: heuristic baselines' behaviour, the registry, and a tiny PPO training run."""

import json
from dataclasses import replace

import numpy as np
import pytest

from models.protocol import NUM_VIEWPOINTS, STOP_ACTION
from agents.env import ActiveFLSEnv, DecisionState, RewardWeights
from agents.policies.registry import AGENT_FACTORIES, make_agent, variant_names
from agents.policies.base import AgentContext
from agents.policies.heuristics import GreedyEIGAgent, RandomAgent, SweepAgent, expected_accuracy_gain
from agents.policies.ppo import LOG_FLOOR, PPOAgent, log_belief_features
from agents.training.config import TrainConfig
from agents.training.ppo import latest_checkpoint, train_policy
from tests.fixtures import synthetic_look_table


@pytest.fixture(scope="module")
def table():
    return synthetic_look_table(np.random.default_rng(1), num_classes=4, sequences_per_class=2)


def state(belief, viewpoint=0, visited=(0,)):
    mask = np.zeros(NUM_VIEWPOINTS, dtype=bool)
    mask[list(visited)] = True
    belief = np.asarray(belief, dtype=float)
    return DecisionState(observation=np.zeros(4), action_mask=np.append(~mask, True), belief=belief,
                         posterior=belief, viewpoint=viewpoint, visited=mask, looks_taken=int(mask.sum()))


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


def test_greedy_stop_is_a_one_step_lookahead_on_the_reward():
    """Hand computation, 2 classes, a weak sensor C = [[0.6, 0.4], [0.4, 0.6]], b = (0.55, 0.45).

    After z = 0: b ~ (0.33, 0.18), after z = 1: b ~ (0.22, 0.27), so E[max b'] = 0.33 + 0.27 = 0.60
    and dP = 0.05: worth 0.05 * (1 - (-1)) = 0.1. EIG = H(Z) - H(Z | X) with p(z) = (0.51, 0.49).
    The cost of an adjacent look is 0.01 + 0.004 * 3 m * pi / 4 = 0.0194: information alone (w * EIG
    = 0.002) would stop; counting what a wrong declaration costs, the agent looks.
    """
    confusion = np.array([[0.6, 0.4], [0.4, 0.6]])
    belief = np.array([0.55, 0.45])
    h = lambda *p: -sum(x * np.log(x) for x in p)  # noqa: E731
    eig = h(0.51, 0.49) - h(0.6, 0.4)
    assert expected_accuracy_gain(belief, confusion) == pytest.approx(0.05)
    weights = RewardWeights(wrong=-1.0, look=0.01, move_per_m=0.004, info=0.1)  # the values worked above
    agent = GreedyEIGAgent(confusion, radius_m=3.0, reward=weights, stop_confidence=0.99)
    assert agent.look_gain(belief) == pytest.approx(2 * 0.05 + 0.1 * eig)
    assert agent.look_cost(0, 1) == pytest.approx(0.01 + 0.004 * 3.0 * np.pi / 4)
    assert 0.1 * eig < agent.look_cost(0, 1) < agent.look_gain(belief)
    two = lambda b, visited=(0,): DecisionState(  # noqa: E731
        observation=np.zeros(2), action_mask=np.append(~np.isin(np.arange(8), visited), True),
        belief=np.asarray(b), posterior=np.asarray(b), viewpoint=0, visited=np.isin(np.arange(8), visited),
        looks_taken=len(visited))
    assert agent.act(two(belief)) == 1
    # a look that cannot flip the argmax (b = 0.7: after z = 1, 0.28 > 0.18) is worth information only
    assert expected_accuracy_gain(np.array([0.7, 0.3]), confusion) == pytest.approx(0.0)
    assert agent.act(two([0.7, 0.3])) == STOP_ACTION
    # a wrong declaration that costs nothing more than a right one: nothing to gain but information
    indifferent = GreedyEIGAgent(confusion, 3.0, RewardWeights(correct=0.0, wrong=0.0), stop_confidence=0.99)
    assert indifferent.act(two(belief)) == STOP_ACTION
    # the confidence stop still caps it
    assert GreedyEIGAgent(confusion, 3.0, weights, stop_confidence=0.5).act(two(belief)) == STOP_ACTION


def test_threshold_variants_set_the_stop_confidence(table):
    assert variant_names("sweep", (0.99, 0.999)) == ("sweep@0.99", "sweep@0.999")
    assert variant_names("pomcp", ("200", "20ms")) == ("pomcp@200", "pomcp@20ms")
    for name in ("greedy_eig", "random", "sweep"):
        agent = make_agent(f"{name}@0.999", AgentContext(table=table, stop_confidence=0.5))
        assert agent.name == f"{name}@0.999" and agent.stop_confidence == 0.999
    assert make_agent("sweep", AgentContext(table=table, stop_confidence=0.5)).stop_confidence == 0.5
    with pytest.raises(ValueError, match="stop confidence"):
        make_agent("sweep@1.5", AgentContext(table=table))
    with pytest.raises(ValueError, match="no @ parameter"):
        variant_names("all_views", (0.9,))


def test_log_belief_features_numpy_matches_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    belief = rng.dirichlet(np.full(5, 0.1), size=50)
    belief[0] = [1.0, 0, 0, 0, 0]  # floors: log(0) and 1 - max b = 0
    obs = np.concatenate([belief, rng.random((50, 3))], axis=1).astype(np.float32)
    ours = log_belief_features(obs, 5)
    theirs = log_belief_features(torch.from_numpy(obs), 5, xp=torch).numpy()
    assert ours.shape == (50, 8 + 5 + 2)
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(ours[:, :8], obs)
    assert ours[0, 8] == pytest.approx(1.0) and ours[0, 9] == pytest.approx(0.0)  # s(1) = 1, s(0) = s(floor) = 0
    assert ours[0, 13] == pytest.approx(0.0) and ours[0, 14] == pytest.approx(1.0)  # error at the floor, max margin
    assert np.all(ours[:, 8:] >= -1e-6) and np.all(ours[:, 8:] <= 1 + 1e-6)
    assert LOG_FLOOR == 1e-6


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
                                            ("proposed", {"orientation_features": False, "info_reward": False}),
                                            ("proposed", {"log_belief_features": False})])
def test_ppo_smoke_train_resume_and_deploy(table, tmp_path, agent, changes):
    out = train_policy(tiny(agent, tmp_path / "policy", **changes), table=table)
    for name in ("policy.zip", "config.json", "training_curve.json", "training_curve.png"):
        assert (out / name).is_file()
    summary = json.loads((out / "config.json").read_text())
    assert summary["env_steps_per_s"] > 0 and summary["timesteps_done"] >= 256
    assert latest_checkpoint(out).name == "ppo_000000256.zip"

    finished = (out / "policy.zip").read_bytes()
    train_policy(tiny(agent, out, **changes), table=table)  # same budget again: nothing changes
    assert (out / "policy.zip").read_bytes() == finished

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
    # the numpy actor's features (extractor included) are the torch policy's, not just its argmax
    torch = pytest.importorskip("torch")
    extractor = policy.model.policy.pi_features_extractor
    assert type(extractor).__name__ == ("LogBeliefFeatures" if changes.get("log_belief_features", True)
                                        else "FlattenExtractor")
    obs_batch = np.stack([env.reset(seed=seed)[0] for seed in range(5)])
    with torch.no_grad():
        logits = policy.model.policy.action_net(policy.model.policy.mlp_extractor.forward_actor(
            policy.model.policy.extract_features(torch.from_numpy(obs_batch), extractor))).numpy()
    x = obs_batch if policy._actor.log_features_classes is None else log_belief_features(obs_batch, table.num_classes)
    for (weight, bias), activation in zip(policy._actor.layers, policy._actor.activations):
        x = x @ weight + bias
        x = activation(x) if activation is not None else x
    np.testing.assert_allclose(x, logits, rtol=1e-4, atol=1e-5)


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


@pytest.mark.slow
def test_an_interrupted_run_refuses_other_settings(table, tmp_path, monkeypatch):
    """The settings are on disk before the first step, so a crash mid-training still guards them."""
    from sb3_contrib import MaskablePPO

    def crash(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(MaskablePPO, "learn", crash)
    with pytest.raises(KeyboardInterrupt):
        train_policy(tiny("proposed", tmp_path / "p", timesteps=128), table=table)
    assert not (tmp_path / "p" / "policy.zip").exists()
    assert json.loads((tmp_path / "p" / "config.json").read_text())["config"]["seed"] == 0
    monkeypatch.undo()
    with pytest.raises(ValueError, match="other settings.*seed"):
        train_policy(tiny("proposed", tmp_path / "p", timesteps=128, seed=1), table=table)
