"""Metrics on hand-made episode logs."""

import numpy as np
import pytest

from models.calibration import calibrated_ece_floor, calibration_error, weighted_calibration_errors
from agents.evaluation.metrics import (EpisodeLog, accuracy_by_observations, seed_families, seed_spread, steps_to_threshold,
                                      summarize, wilson_interval)


def log(label, predictions, confidence=0.9, path=0.0, decisions=(0.01,)):
    beliefs = np.full((len(predictions), 2), 1 - confidence)
    beliefs[:, 0] = confidence
    return EpisodeLog(label=label, predictions=tuple(predictions), viewpoints=tuple(range(len(predictions))),
                      beliefs=beliefs, path_length_m=path, decision_ms=tuple(decisions), episode_ms=1.0)


def test_accuracy_curve_keeps_a_stopped_episodes_decision():
    logs = [
        log(1, [1]),                 # stops after one look, right
        log(1, [0, 1]),              # right from the second look on
        log(0, [1, 1, 0]),           # right from the third
        log(0, [1, 1, 1, 1, 1, 1, 1, 1]),  # never right
    ]
    curve = accuracy_by_observations(logs)
    np.testing.assert_allclose(curve, [0.25, 0.5, 0.75, 0.75, 0.75, 0.75, 0.75, 0.75])


@pytest.mark.parametrize("curve, expected", [
    ([0.95, 0.97], 0.0),                      # first look already there
    ([0.80, 0.90, 0.99], 1.0),                # exactly at one move
    ([0.80, 0.85, 0.95, 0.99], 1.5),          # halfway between moves 1 and 2
    ([0.50, 0.70, 0.82, 0.86, 0.88, 0.89, 0.895, 0.9], 7.0),
    ([0.5, 0.6, 0.7, 0.8, 0.85, 0.86, 0.87, 0.89], None),  # never
    ([0.80, 0.92, 0.85, 0.95], 0.10 / 0.12),  # the first crossing counts
])
def test_steps_to_90(curve, expected):
    result = steps_to_threshold(curve)
    if expected is None:
        assert result is None
    else:
        assert result == pytest.approx(expected)


def test_wilson_interval():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    lo, hi = wilson_interval(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(0.7225, abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(0, 0)


def test_calibration_error():
    assert calibration_error([0.95, 0.95], [True, True]) == pytest.approx(0.05)
    # two bins: (0.9 conf, 1/2 right) and (0.55 conf, 1/2 right), each half the episodes
    ece = calibration_error([0.9, 0.9, 0.55, 0.55], [True, False, True, False])
    assert ece == pytest.approx(0.5 * 0.4 + 0.5 * 0.05)
    assert calibration_error([1.0], [True]) == 0.0  # confidence 1 falls in the top bin


def test_weighted_calibration_errors_count_each_sample_its_weight():
    confidence = [0.9, 0.9, 0.55, 0.55, 0.97]
    correct = [True, False, True, False, True]
    weights = np.array([[1, 1, 1, 1, 1], [2, 0, 1, 1, 3], [0, 0, 0, 0, 1]])
    errors = weighted_calibration_errors(confidence, correct, weights)
    expanded = [np.repeat(np.asarray(values), row) for values in (confidence, correct) for row in [weights[1]]]
    assert errors[0] == pytest.approx(calibration_error(confidence, correct))
    assert errors[1] == pytest.approx(calibration_error(*expanded))
    assert errors[2] == pytest.approx(0.03)  # one episode at 0.97, right


@pytest.mark.parametrize("weights", [np.ones(5), np.ones((2, 4)), -np.ones((1, 5)), np.zeros((1, 5))])
def test_weighted_calibration_errors_refuse_bad_weights(weights):
    with pytest.raises(ValueError, match="weights must be"):
        weighted_calibration_errors([0.9] * 5, [True] * 5, weights)


def test_calibrated_ece_floor_has_the_binomial_answer():
    # four samples at confidence 0.5 share one bin: ECE = |k/4 - 1/2| with k ~ Binomial(4, 1/2),
    # whose mean is (2 * 1/16 * 1/2 + 2 * 4/16 * 1/4) = 3/16
    floor = calibrated_ece_floor([0.5] * 4, np.random.default_rng(0), draws=20000)
    assert floor == pytest.approx(3 / 16, abs=0.005)
    # one sample at 0.5: right or wrong, the gap is always 1/2
    assert calibrated_ece_floor([0.5], np.random.default_rng(1), draws=50) == pytest.approx(0.5)
    # certain beliefs are never wrong or right by chance
    assert calibrated_ece_floor([1.0, 0.0], np.random.default_rng(2)) == 0.0


def test_calibrated_ece_floor_is_what_a_calibrated_sample_scores():
    rng = np.random.default_rng(3)
    confidence = rng.uniform(0.3, 1.0, 500)
    observed = [calibration_error(confidence, rng.random(500) < confidence) for _ in range(400)]
    floor = calibrated_ece_floor(confidence, np.random.default_rng(4), draws=400)
    assert floor == pytest.approx(np.mean(observed), rel=0.05)
    assert floor > 0.02  # well above 0 on 500 samples: the bias it measures
    assert calibrated_ece_floor(confidence.repeat(20), np.random.default_rng(5)) < floor / 3


@pytest.mark.parametrize("confidence, draws", [([], 10), ([1.2], 10), ([[0.5]], 10), ([0.5], 0)])
def test_calibrated_ece_floor_refuses_bad_input(confidence, draws):
    with pytest.raises(ValueError, match="confidence must be|draws must be"):
        calibrated_ece_floor(confidence, np.random.default_rng(0), draws=draws)


def test_summarize():
    logs = [log(1, [1], path=0.0, decisions=(0.02,)), log(1, [0, 1], path=2.0, decisions=(0.01, 0.03)),
            log(0, [1, 1, 0], path=4.0, decisions=(0.01, 0.01, 0.01)), log(0, [1] * 8, path=10.0)]
    from dataclasses import replace
    one_sequence = summarize(logs, step_ms=[1.0], episode_ms=[1.0], timing_source="table")
    assert one_sequence["final_accuracy_ci95"] == [0.75, 0.75]  # one sequence: nothing to resample
    logs = [replace(entry, sequence=i) for i, entry in enumerate(logs)]
    m = summarize(logs, step_ms=[1.0, 2.0, 3.0], episode_ms=[5.0, 7.0], timing_source="table")
    assert m["sequences"] == 4
    assert m["final_accuracy"] == 0.75 and m["episodes"] == 4
    assert m["steps_to_90"] is None
    assert m["mean_observations"] == pytest.approx(14 / 4)
    assert m["mean_path_length_m"] == pytest.approx(4.0)
    assert m["decision_ms_median"] == pytest.approx(0.01)
    assert m["step_ms_median"] == 2.0 and m["episode_ms_median"] == 6.0
    assert len(m["accuracy_by_observations"]) == 8 and len(m["accuracy_by_observations_ci95"]) == 8
    lo, hi = m["final_accuracy_ci95"]
    assert lo < 0.75 < hi
    assert 0.0 <= m["ece_final_belief"] <= 1.0
    # Every belief puts 0.9 on class 0, so an episode is right iff its label is 0 (the last two) and a
    # resample of the four one-episode sequences has ECE |k/4 - 0.9|, k the draws of those two:
    # k = 4 and k = 0 (each 1/16 of resamples) are the 2.5% and 97.5% quantiles.
    assert m["ece_by_observations"] == pytest.approx([0.4] * 8)
    assert np.allclose(m["ece_by_observations_ci95"], [[0.1, 0.9]] * 8)


def _trained(seed, **changes):
    return {"training": {"agent": "proposed", "info_reward": True, "seed": seed, **changes}, "policy_dir": "x"}


def test_seed_families_group_by_training_settings_apart_from_the_seed():
    agents = {"proposed_seed2": _trained(2), "proposed": _trained(0), "sweep": {"training": None, "policy_dir": None},
              "proposed_seed1": _trained(1), "no_info": _trained(0, info_reward=False), "no_info_s1": _trained(1, info_reward=False)}
    assert seed_families(agents) == {"proposed_seed2": ["proposed", "proposed_seed1", "proposed_seed2"],
                                     "no_info": ["no_info", "no_info_s1"]}


def test_seed_spread_mean_and_sample_std_by_hand():
    agents = {"proposed": _trained(0), "proposed_seed1": _trained(1), "lonely": _trained(0, info_reward=False)}
    metrics = {"proposed": (0.90, 1.5), "proposed_seed1": (0.96, 2.5), "lonely": (0.5, 1.0)}
    report = {"protocol": {"agents": agents},
              "conditions": {"clean": {"agents": {n: {"final_accuracy": a, "mean_observations": m}
                                                  for n, (a, m) in metrics.items()}}},
              "frontier": {"clean": {"proposed": {"accuracy_minus_curve": 0.01},
                                     "proposed_seed1": {"accuracy_minus_curve": -0.03}}}}
    spread = seed_spread(report)["clean"]
    assert list(spread) == ["proposed"]  # a family of one has no spread
    s = spread["proposed"]
    assert s["members"] == ["proposed", "proposed_seed1"]
    assert s["final_accuracy"]["mean"] == pytest.approx(0.93)
    assert s["final_accuracy"]["std"] == pytest.approx(0.06 / np.sqrt(2))  # |a - b| / sqrt(2) for two values
    assert s["mean_observations"]["values"] == [1.5, 2.5]
    assert s["accuracy_minus_curve"]["mean"] == pytest.approx(-0.01)
