"""The active-recognition env: checkers, protocol, invariants, reward parts, determinism."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from agents.env import ActiveFLSEnv, ENV_ID, EpisodeSpec, RewardWeights, arc_length_m, aspect_features
from models.protocol import NUM_VIEWPOINTS, STOP_ACTION
from models.belief import entropy, uniform_belief, update_belief
from models.splits import PARTITIONS
from tests.fixtures import synthetic_look_table

VARIANTS = [dict(), dict(observation_mode="model_free"), dict(orientation_features=False),
            dict(perturbed_probability=1.0, partition="test")]


@pytest.fixture(scope="module")
def table():
    return synthetic_look_table(np.random.default_rng(0), num_classes=5, sequences_per_class=2, perturbed_draws=3)


def rollout(env, seed, policy_seed, episodes=5):
    """Random allowed actions; returns everything observable."""
    rng = np.random.default_rng(policy_seed)
    trace = []
    obs, info = env.reset(seed=seed)
    for _ in range(episodes):
        terminated = False
        while not terminated:
            mask = env.action_masks()
            action = int(rng.choice(np.flatnonzero(mask)))
            obs, reward, terminated, truncated, info = env.step(action)
            trace.append((action, reward, obs.copy(), info["belief"].copy()))
        obs, info = env.reset()
    return trace


@pytest.mark.parametrize("options", VARIANTS)
def test_checkers(table, options):
    env = ActiveFLSEnv(table, **options)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(ActiveFLSEnv(table, **options), warn=True)


def test_registered(table):
    env = gym.make(ENV_ID, table=table)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.action_space.n == NUM_VIEWPOINTS + 1


def test_observation_layout(table):
    c = table.num_classes
    assert ActiveFLSEnv(table).observation_space.shape == (c + 18,)
    assert ActiveFLSEnv(table, orientation_features=False).observation_space.shape == (c + 16,)
    assert ActiveFLSEnv(table, observation_mode="model_free").observation_space.shape == (c + 16,)
    env = ActiveFLSEnv(table)
    obs, info = env.reset(seed=3)
    v = info["viewpoint"]
    np.testing.assert_allclose(obs[:c], info["belief"], rtol=1e-6)
    assert obs[c + v] == 1 and obs[c:c + 8].sum() == 1
    assert obs[c + 8 + v] == 1 and obs[c + 8:c + 16].sum() == 1
    np.testing.assert_array_equal(obs[-2:], [1.0, 0.0])  # no aspect change after the first look


@pytest.mark.parametrize("options", VARIANTS)
def test_determinism(table, options):
    a = rollout(ActiveFLSEnv(table, **options), seed=7, policy_seed=1)
    b = rollout(ActiveFLSEnv(table, **options), seed=7, policy_seed=1)
    assert [x[0] for x in a] == [x[0] for x in b]
    assert [x[1] for x in a] == [x[1] for x in b]
    for (_, _, obs_a, bel_a), (_, _, obs_b, bel_b) in zip(a, b):
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(bel_a, bel_b)
    c = rollout(ActiveFLSEnv(table, **options), seed=8, policy_seed=1)
    assert [x[1] for x in a] != [x[1] for x in c]


@pytest.mark.parametrize("partition", ["train", "test"])
def test_episode_invariants_and_sector_protocol(table, partition):
    env = ActiveFLSEnv(table, partition=partition, perturbed_probability=0.5)
    rng = np.random.default_rng(0)
    code = PARTITIONS.index(partition)
    env.reset(seed=0)
    for _ in range(60):
        spec = env.episode
        sequence = table.sequences[spec.sequence_index]
        sector = int(spec.phi_deg // 22.5)
        assert sector % 2 == (0 if partition == "test" else 1)
        assert set(spec.draws) <= {0} or min(spec.draws) >= 1
        looks, terminated = 1, False
        while not terminated:
            seq_index, frame, draw = env.current_frame
            assert sequence.partition[frame] == code
            target = (spec.phi_deg + 45.0 * env.decision_state().viewpoint) % 360
            gap = abs((sequence.azimuth_deg[frame] - target + 180) % 360 - 180)
            assert gap <= 360 / len(sequence.azimuth_deg)  # nearest frame of the partition
            assert draw == spec.draws[env.decision_state().viewpoint]
            mask = env.action_masks()
            assert mask[STOP_ACTION] and mask.sum() == NUM_VIEWPOINTS - looks + 1
            action = int(rng.choice(np.flatnonzero(mask))) if rng.random() < 0.8 else STOP_ACTION
            assert mask[action]
            obs, _, terminated, truncated, info = env.step(action)
            assert not truncated and env.observation_space.contains(obs)
            assert np.isclose(info["belief"].sum(), 1.0) and np.all(info["belief"] >= 0)
            looks = info["observations"]
            assert looks <= NUM_VIEWPOINTS
        assert action == STOP_ACTION or looks == NUM_VIEWPOINTS
        env.reset()


def test_reward_parts_by_hand(table):
    weights = RewardWeights(correct=2.0, wrong=-3.0, move_per_m=0.5, look=0.25, info=0.7)
    env = ActiveFLSEnv(table, partition="test", radius_m=4.0, reward=weights)
    spec = EpisodeSpec(sequence_index=1, phi_deg=10.0, start_viewpoint=0, draws=(0,) * 8)
    sequence = table.sequences[1]

    def frame_at(azimuth):
        test = sequence.frames_in("test")
        gaps = np.abs((sequence.azimuth_deg[test] - azimuth + 180) % 360 - 180)
        return test[np.argmin(gaps)]

    _, info = env.reset(seed=0, options={"episode": spec})
    belief = update_belief(uniform_belief(table.num_classes), sequence.posterior[frame_at(10.0), 0], table.class_prior)
    np.testing.assert_allclose(info["belief"], belief)
    assert "reward_class" not in info  # no reward at reset

    _, reward, terminated, _, info = env.step(3)  # three viewpoints away: 135 degrees of arc
    after = update_belief(belief, sequence.posterior[frame_at(10.0 + 135.0), 0], table.class_prior)
    distance = 4.0 * np.deg2rad(135.0)
    assert not terminated
    assert info["distance_m"] == pytest.approx(distance)
    assert info["reward_move"] == pytest.approx(-0.5 * distance)
    assert info["reward_look"] == pytest.approx(-0.25)
    assert info["reward_info"] == pytest.approx(0.7 * (entropy(belief) - entropy(after)))
    assert info["reward_class"] == 0.0
    assert reward == pytest.approx(info["reward_move"] + info["reward_look"] + info["reward_info"])

    _, reward, terminated, _, info = env.step(7)  # 7 -> shortest way from 3 is 4 steps = 180 deg
    assert info["distance_m"] == pytest.approx(4.0 * np.pi)
    _, reward, terminated, _, info = env.step(STOP_ACTION)
    assert terminated
    expected = 2.0 if info["prediction"] == sequence.label else -3.0
    assert reward == pytest.approx(expected) and info["reward_class"] == expected
    assert info["correct"] == (info["prediction"] == sequence.label)
    assert info["distance_m"] == 0.0 and info["reward_look"] == 0.0


def test_all_eight_looks_end_with_declaration(table):
    env = ActiveFLSEnv(table)
    env.reset(seed=5)
    start = env.decision_state().viewpoint
    for step in range(1, 8):
        _, reward, terminated, _, info = env.step((start + step) % 8)
        assert terminated == (step == 7)
    assert info["reward_class"] in (1.0, -1.0) and "correct" in info


def test_invalid_action_ends_with_penalty(table):
    env = ActiveFLSEnv(table)
    env.reset(seed=2)
    _, reward, terminated, _, info = env.step(env.decision_state().viewpoint)
    assert terminated and info["invalid_action"] and info["reward_invalid"] == -1.0
    assert reward == pytest.approx(info["reward_class"] - 1.0)


def test_model_free_sees_and_declares_latest_posterior(table):
    env = ActiveFLSEnv(table, observation_mode="model_free")
    obs, _ = env.reset(seed=4)
    env.step((env.decision_state().viewpoint + 1) % 8)
    state = env.decision_state()
    c = table.num_classes
    np.testing.assert_allclose(state.observation[:c], state.posterior, rtol=1e-6)
    assert env.prediction() == int(np.argmax(state.posterior))
    assert state.observation.shape == (c + 16,)


def test_aspect_features_ignore_the_radon_flip():
    for theta, previous in [(10.0, 170.0), (90.0, 0.0), (45.0, 44.0)]:
        np.testing.assert_allclose(aspect_features(theta, previous), aspect_features(theta + 180.0, previous), atol=1e-12)
        np.testing.assert_allclose(aspect_features(theta, previous), aspect_features(theta, previous - 180.0), atol=1e-12)
    assert aspect_features(10.0, 10.0) == pytest.approx((1.0, 0.0))


def test_arc_length():
    assert arc_length_m(0, 1, 2.0) == pytest.approx(2.0 * np.pi / 4)
    assert arc_length_m(0, 7, 2.0) == pytest.approx(2.0 * np.pi / 4)
    assert arc_length_m(2, 6, 1.0) == pytest.approx(np.pi)


def test_rejects_bad_arguments(table):
    with pytest.raises(ValueError):
        ActiveFLSEnv(table, partition="dropped")
    with pytest.raises(ValueError):
        ActiveFLSEnv(table, observation_mode="pixels")
    with pytest.raises(ValueError):
        ActiveFLSEnv(table, radius_m=0.0)
