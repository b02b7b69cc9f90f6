"""Choosing the reward weights on training-sector episodes (agents/training/reward_search.py)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from agents.env import RewardWeights
from agents.training.reward_search import RESULT_NAME, candidate_name, choose, reward_grid, search_rewards
from agents.training.config import TrainConfig
from models.splits import TEST
from tests.fixtures import synthetic_look_table


def test_choose_takes_the_largest_mean_d_among_accurate_enough_candidates():
    # a: mean (0.05 - 0.07) / 2 = -0.01; b: 0.0; c: 0.0 (tie with b, listed later); d: +0.04 but
    # 0.006 below all_views in one condition, over the 0.005 margin
    scores = {"a": {"clean": 0.05, "perturbed": -0.07}, "b": {"clean": 0.01, "perturbed": -0.01},
              "c": {"clean": 0.0, "perturbed": 0.0}, "d": {"clean": 0.04, "perturbed": 0.04}}
    shortfall = {"a": {"clean": 0.0, "perturbed": 0.0}, "b": {"clean": 0.005, "perturbed": 0.0},
                 "c": {"clean": 0.0, "perturbed": 0.0}, "d": {"clean": 0.0, "perturbed": 0.006}}
    assert choose(scores, shortfall, margin=0.005) == "b"
    assert choose(scores, shortfall, margin=0.01) == "d"
    # none eligible: the smallest worst shortfall
    assert choose(scores, {n: {"clean": 0.1, "perturbed": 0.1 + i / 100} for i, n in enumerate(scores)},
                  margin=0.005) == "a"
    with pytest.raises(ValueError, match="no candidate"):
        choose({}, {})


def test_reward_grid_keeps_the_other_weights():
    base = RewardWeights(info=0.3)
    grid = reward_grid((0.002, 0.02), (-1.0, -2.0, -4.0), base)
    assert [(w.look, w.wrong) for w in grid] == [(0.002, -1.0), (0.002, -2.0), (0.002, -4.0),
                                                (0.02, -1.0), (0.02, -2.0), (0.02, -4.0)]
    assert {w.info for w in grid} == {0.3} and {w.move_per_m for w in grid} == {base.move_per_m}
    assert candidate_name(grid[1]) == "look0.002_wrong-2"


def _tiny_template(tmp_path):
    return TrainConfig(agent="proposed", cnn_dir=tmp_path / "no-cnn", timesteps=256, n_envs=2, n_steps=64,
                       batch_size=64, n_epochs=2, checkpoint_every=128, bench_steps=200, arc_probability=0.5)


def _scramble_test_sectors(table, rng):
    """The same table with every test-sector posterior replaced by noise."""
    sequences = []
    for s in table.sequences:
        posterior = s.posterior.copy()
        test = s.partition == TEST
        posterior[test] = rng.dirichlet(np.ones(posterior.shape[-1]), posterior[test].shape[:-1])
        sequences.append(dataclasses.replace(s, posterior=posterior))
    return dataclasses.replace(table, sequences=tuple(sequences))


@pytest.mark.slow
def test_search_trains_each_candidate_scores_it_on_training_sectors_only(tmp_path):
    table = synthetic_look_table(np.random.default_rng(0))
    candidates = reward_grid((0.01, 0.05), (-1.0,))
    result = search_rewards(tmp_path / "a", _tiny_template(tmp_path), candidates, seeds=(0,), episodes=40,
                            conditions=("clean", "occluded_arc"), table=table)
    assert json.loads((tmp_path / "a" / RESULT_NAME).read_text()) == result
    assert result["partition"] == "train" and result["chosen"] in result["candidates"]
    report = json.loads((tmp_path / "a" / "validation" / "report.json").read_text())
    assert report["protocol"]["partition"] == "train"
    for weights in candidates:
        name = candidate_name(weights)
        trained = json.loads((tmp_path / "a" / "candidates" / name / "config.json").read_text())
        assert trained["config"]["reward"] == dataclasses.asdict(weights)  # each policy saw its own reward
        for condition, row in result["candidates"][name]["conditions"].items():
            assert row["accuracy_minus_curve"] == [report["frontier"][condition][name]["accuracy_minus_curve"]]
    means = result["mean_accuracy_minus_curve"]
    if result["eligible"]:
        assert result["chosen"] in result["eligible"]
        assert means[result["chosen"]] == max(means[n] for n in result["eligible"])
    # the choice never reads a test-sector look: noise there changes nothing
    scrambled = search_rewards(tmp_path / "b", _tiny_template(tmp_path), candidates, seeds=(0,), episodes=40,
                               conditions=("clean", "occluded_arc"),
                               table=_scramble_test_sectors(table, np.random.default_rng(1)))
    assert scrambled["candidates"] == result["candidates"] and scrambled["chosen"] == result["chosen"]
    # a second seed: seed 0's policies are reused, each candidate's D is the mean over both seeds
    two = search_rewards(tmp_path / "a", _tiny_template(tmp_path), candidates, seeds=(0, 1), episodes=40,
                         conditions=("clean", "occluded_arc"), table=table)
    assert (tmp_path / "a" / "candidates" / "look0.01_wrong-1_seed1" / "policy.zip").is_file()
    for name, row in two["candidates"].items():
        clean = row["conditions"]["clean"]["accuracy_minus_curve"]
        assert len(clean) == 2 and clean[0] == result["candidates"][name]["conditions"]["clean"]["accuracy_minus_curve"][0]
        mean = np.mean([np.mean(v["accuracy_minus_curve"]) for v in row["conditions"].values()])
        assert two["mean_accuracy_minus_curve"][name] == pytest.approx(mean)
