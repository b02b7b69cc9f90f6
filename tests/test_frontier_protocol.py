"""Hand-computed pins of the protocol (guard bands, episode azimuths, cross-fit geometry), the
occluded arc, the fusion model on correlated looks, and the sequence bootstrap."""

import numpy as np
import pytest

from agents.env import ActiveFLSEnv
from agents.evaluation.metrics import curve_value, frontier_statement, paired_difference, sequence_bootstrap
from models import augment
from models.fusion import NAIVE_FUSION, FusionModel, fit_fusion, fusion_nll_by_looks, select_fusion
from models.protocol import CONDITIONS, viewpoints_in_arc
from models.splits import (DROPPED, NO_FOLD, TEST, TRAIN, adjacent_crossfit_model, crossfit_fit_mask,
                           crossfit_member, sector_partition)
from tests.fixtures import synthetic_look_table


# ----------------------------------------------------------------- split geometry (hand values)
def test_guard_band_hand_cases():
    # sector 0 = [0, 22.5) test, sector 1 = [22.5, 45) train; 2 degrees dropped at each edge
    azimuth = np.array([1.9, 2.1, 20.4, 20.6, 24.4, 24.6, 42.9, 43.1, 359.0])
    expected = [DROPPED, TEST, TEST, DROPPED, DROPPED, TRAIN, TRAIN, DROPPED, DROPPED]
    assert sector_partition(azimuth).tolist() == expected


def test_test_and_training_frames_at_least_four_degrees_apart():
    azimuth = np.arange(0.0, 360.0, 0.05)
    codes = sector_partition(azimuth)
    train, test = azimuth[codes == TRAIN], azimuth[codes == TEST]
    gap = np.abs(test[:, None] - train[None, :]) % 360
    closest = np.minimum(gap, 360 - gap).min()
    assert 3.9 <= closest <= 4.0 + 1e-9  # 4 degrees, not 2 x whatever the constant says


def test_crossfit_guard_band_hand_cases():
    # training sector [22.5, 45): middle at 33.75, guard 5 degrees wide -> [31.25, 36.25)
    azimuth = np.array([25.0, 31.0, 31.5, 33.75, 36.0, 36.5, 42.0, 10.0])
    assert crossfit_member(azimuth).tolist() == [0, 0, NO_FOLD, NO_FOLD, NO_FOLD, 1, 1, NO_FOLD]


def test_four_fold_cross_fit_hand_cases():
    # sectors 1 [22.5, 45) and 5 [112.5, 135) are group 0, sector 3 [67.5, 90) group 1;
    # sector 3's guard band is [76.25, 81.25); 50 and 65 lie in test sector 2 [45, 67.5)
    azimuth = np.array([25.0, 33.75, 42.0, 70.0, 78.75, 88.0, 115.0, 50.0])
    assert crossfit_member(azimuth, 4).tolist() == [0, NO_FOLD, 1, 2, NO_FOLD, 3, 0, NO_FOLD]
    # model 2 holds out the first halves of group 1 and the guard bands of those sectors
    assert crossfit_fit_mask(azimuth, 2, 4).tolist() == [True, True, True, False, False, True, True, False]
    # model 1 holds out the second halves of group 0 and sector 1's guard band
    assert crossfit_fit_mask(azimuth, 1, 4).tolist() == [True, False, False, True, True, True, True, False]
    # 2 folds: model 0 fits the second halves only, no guard band anywhere
    assert crossfit_fit_mask(azimuth, 0, 2).tolist() == [False, False, True, False, False, True, False, False]
    # test frames: 50 is nearest sector 1's second half (fitted by model 0), 65 sector 3's first
    # half (model 3), 95 sector 3's second half (model 2), 110 sector 5's first half (model 1)
    assert adjacent_crossfit_model(np.array([50.0, 65.0, 95.0, 110.0]), 4).tolist() == [0, 3, 2, 1]
    assert adjacent_crossfit_model(np.array([50.0, 65.0]), 2).tolist() == [0, 1]
    with pytest.raises(ValueError, match="folds"):
        crossfit_member(azimuth, 3)


@pytest.mark.parametrize("folds", [2, 4])
def test_every_training_frame_is_held_out_once_five_degrees_from_its_fit(folds):
    azimuth = np.arange(0.0, 360.0, 0.05)
    member = crossfit_member(azimuth, folds)
    held_count = np.zeros(len(azimuth), dtype=int)
    for model in range(folds):
        fitted = crossfit_fit_mask(azimuth, model, folds)
        held = member == model
        held_count += held
        gap = np.abs(azimuth[held][:, None] - azimuth[fitted][None, :]) % 360
        assert 4.95 <= np.minimum(gap, 360 - gap).min() <= 5.0 + 1e-9  # the 5-degree guard band
        share = fitted.sum() / (sector_partition(azimuth) == TRAIN).sum()
        assert share == pytest.approx({2: 0.365, 4: 0.682}[folds], abs=0.01)
    assert np.all(held_count[member != NO_FOLD] == 1)
    # adjacent models fitted the training frame nearest each test frame
    test = np.flatnonzero(sector_partition(azimuth) == TEST)[::37]
    adjacent = adjacent_crossfit_model(azimuth[test], folds)
    train = np.flatnonzero(sector_partition(azimuth) == TRAIN)
    for i, model in zip(test, adjacent):
        gap = np.abs(azimuth[train] - azimuth[i]) % 360
        nearest = train[np.argmin(np.minimum(gap, 360 - gap))]
        assert crossfit_fit_mask(azimuth[nearest:nearest + 1], int(model), folds)[0]


@pytest.mark.parametrize("partition,parity", [("test", 0), ("train", 1)])
def test_episode_azimuths_avoid_guard_bands(partition, parity):
    table = synthetic_look_table(np.random.default_rng(0))
    env = ActiveFLSEnv(table, partition=partition)
    rng = np.random.default_rng(1)
    phis = np.array([env.sample_episode(rng).phi_deg for _ in range(3000)])
    sector = np.floor(phis / 22.5).astype(int)
    offset = phis - 22.5 * sector
    assert np.all(sector % 2 == parity)
    assert offset.min() >= 2.0 and offset.max() <= 20.5
    assert offset.min() < 2.2 and offset.max() > 20.3  # the whole usable range is drawn


def test_training_episodes_skip_crossfit_guard_frames():
    table = synthetic_look_table(np.random.default_rng(0))
    env = ActiveFLSEnv(table, partition="train")
    rng = np.random.default_rng(2)
    for _ in range(200):
        spec = env.sample_episode(rng)
        frames = env._nearest_frames(spec.sequence_index, spec.phi_deg)
        members = crossfit_member(table.sequences[spec.sequence_index].azimuth_deg[frames])
        assert np.all(members != NO_FOLD)


# ----------------------------------------------------------------- occluded arc
def test_viewpoints_in_arc_hand_cases():
    assert viewpoints_in_arc(350.0, 90.0) == (True, True, False, False, False, False, False, False)
    assert viewpoints_in_arc(10.0, 90.0) == (False, True, True, False, False, False, False, False)
    assert viewpoints_in_arc(100.0, 135.0) == (False, False, False, True, True, True, False, False)
    with pytest.raises(ValueError):
        viewpoints_in_arc(0.0, 0.0)


def test_occluder_covers_40_to_60_percent_of_the_object_inside_its_box():
    image = np.full((64, 64), 0.1, dtype=np.float32)
    image[20:40, 10:50] = 1.0  # object box 20 x 40
    assert augment.object_box(image) == (20, 10, 20, 40)
    rng = np.random.default_rng(0)
    for _ in range(50):
        out = augment.occlude_object(image, rng, (0.40, 0.60))
        covered = (out != image)
        assert covered[:20].sum() == 0 and covered[40:].sum() == 0  # inside the box
        assert covered[:, :10].sum() == 0 and covered[:, 50:].sum() == 0
        assert 0.37 <= covered.sum() / (20 * 40) <= 0.63  # rounding of the rectangle's sides
        assert np.all(out[covered] == augment.background_level(image))


def test_occluded_arc_is_persistent_within_an_episode():
    table = synthetic_look_table(np.random.default_rng(0))
    condition = CONDITIONS["occluded_arc"]
    env = ActiveFLSEnv(table, partition="test", arc_probability=1.0)
    rng = np.random.default_rng(3)
    for _ in range(100):
        spec = env.sample_episode(rng)
        start, width = spec.arc_deg
        assert 0.0 <= start < 360.0 and 90.0 <= width <= 135.0
        inside = viewpoints_in_arc(start, width)
        assert 2 <= sum(inside) <= 3
        occluded = table.sequences[spec.sequence_index].occluded_draw_indices
        for k in range(8):
            assert (spec.draws[k] in occluded) if inside[k] else spec.draws[k] == 0
        # two different visiting orders see the same draw at every viewpoint
        seen = []
        for order in (range(8), reversed(range(8))):
            env.reset(seed=0, options={"episode": spec})
            draws = {env.current_frame[0:1] + (spec.start_viewpoint,): env.current_frame[2]}
            for k in order:
                if not env.action_masks()[k]:
                    continue
                env.step(k)
                draws[(k,)] = env.current_frame[2]
            seen.append({key[-1]: d for key, d in draws.items()})
        assert seen[0] == seen[1] == {k: spec.draws[k] for k in range(8)}
    shares = [env.sample_episode(rng).arc_deg is not None
              for env in [ActiveFLSEnv(table, partition="test", arc_probability=condition.arc_probability)]
              for _ in range(2000)]
    assert 0.45 < np.mean(shares) < 0.55


# ----------------------------------------------------------------- fusion
def test_fusion_belief_hand_case():
    model = FusionModel("tempered_per_n", (1.0, 0.5, 1, 1, 1, 1, 1, 1))
    belief = model.belief(np.log([1.0, 0.25]), looks=2)  # softmax(0.5 * log [1, 1/4]) = [1, 1/2] / 1.5
    assert np.allclose(belief, [2 / 3, 1 / 3])
    assert np.allclose(NAIVE_FUSION.belief(np.log([1.0, 0.25]), looks=2), [0.8, 0.2])
    with pytest.raises(ValueError):
        FusionModel("tempered_per_n", (1.0,) * 7)
    with pytest.raises(ValueError):
        FusionModel("tempered_per_n", (1.0, -0.5, 1, 1, 1, 1, 1, 1))


def _correlated_looks(rng, episodes=3000, classes=4, hard_share=0.15):
    """Hard episodes (a whole sequence) point every look at one wrong class; easy ones mostly
    at the truth: the looks of one episode are far from independent."""
    labels = rng.integers(0, classes, episodes)
    groups = rng.integers(0, 30, episodes)
    hard = rng.random(episodes) < hard_share
    wrong = (labels + rng.integers(1, classes, episodes)) % classes
    # off-peak likelihood chosen so one look is calibrated: P(peak right) = 0.85 + 0.15 * 0.2
    # = 0.88 = 1 / (1 + 3 r)
    looks = np.full((episodes, 8, classes), np.log((1 / 0.88 - 1) / 3))
    for e in range(episodes):
        for i in range(8):
            peak = wrong[e] if hard[e] and rng.random() < 0.8 else labels[e]
            looks[e, i, peak] = 0.0
    return looks, labels, groups


def test_fusion_on_correlated_looks_is_less_confident_than_the_naive_product():
    looks, labels, groups = _correlated_looks(np.random.default_rng(0))
    model, record = select_fusion(looks, labels, groups)
    assert record["chosen"] != "naive"
    assert record["candidates"][record["chosen"]]["heldout_nll_mean"] < record["candidates"]["naive"]["heldout_nll_mean"]
    assert all(a < 1.0 for a in model.exponents[1:])  # n looks count as fewer independent ones
    evidence = np.cumsum(looks, axis=1)
    for n in range(2, 9):
        fused = model.belief(evidence[:, n - 1], n).max(axis=1)
        naive = NAIVE_FUSION.belief(evidence[:, n - 1], n).max(axis=1)
        assert np.all(fused <= naive + 1e-12) and fused.mean() < naive.mean() - 0.01


def test_fusion_on_independent_looks_stays_near_the_product():
    rng = np.random.default_rng(1)
    labels = rng.integers(0, 4, 3000)
    peaks = np.where(rng.random((3000, 8)) < 0.7, labels[:, None], rng.integers(0, 4, (3000, 8)))
    looks = np.full((3000, 8, 4), np.log(0.3))
    np.put_along_axis(looks, peaks[..., None], 0.0, axis=-1)
    model = fit_fusion("tempered_per_n", looks, labels)
    # a look peaks on the truth with P 0.7 + 0.3 / 4 = 0.775 and on a given wrong class with
    # 0.075: likelihood ratio 10.33, not 1 / 0.3; independent looks need the same exponent at
    # every n, log(10.33) / log(1 / 0.3) = 1.94
    expected = np.log(0.775 / 0.075) / np.log(1.0 / 0.3)
    assert np.allclose(model.exponents[:5], expected, atol=0.1)
    assert fusion_nll_by_looks(model, looks, labels)[7] <= fusion_nll_by_looks(NAIVE_FUSION, looks, labels)[7]


# ----------------------------------------------------------------- bootstrap and frontier
def test_sequence_bootstrap_known_answer():
    # 20 sequences of 50 episodes, every episode of a sequence right or every one wrong, half
    # and half: the resampled mean is Binomial(20, 1/2) / 20, whose 2.5% and 97.5% quantiles
    # are 6/20 and 14/20; an episode-level interval would be about +-0.03
    groups = np.repeat(np.arange(20), 50)
    values = (groups % 2).astype(float)
    lo, hi = sequence_bootstrap(values, groups, np.random.default_rng(0), resamples=4000)
    assert lo == pytest.approx(0.30, abs=0.051) and hi == pytest.approx(0.70, abs=0.051)


def test_paired_difference_removes_the_shared_sequence_effect():
    groups = np.repeat(np.arange(20), 50)
    a = (groups % 2).astype(float)
    b = a.copy()
    b[::10] = 0.0  # b is wrong on 10% of the episodes where... plus a's sequence effect
    diff = paired_difference(a, b, groups, np.random.default_rng(0))
    assert diff["difference"] == pytest.approx(0.05)
    assert 0.0 < diff["ci"][0] <= 0.05 <= diff["ci"][1] < 0.1
    same = paired_difference(a, a, groups, np.random.default_rng(0))
    assert same == {"difference": 0.0, "ci": [0.0, 0.0]}
    with pytest.raises(ValueError, match="same episodes"):
        paired_difference(a, a[:-1], groups, np.random.default_rng(0))


def test_frontier_hand_case():
    assert curve_value([(1, 0.9), (2, 0.95), (3, 0.94)], np.array([1.5, 3.0, 0.5])).tolist() == \
        pytest.approx([0.925, 0.95, 0.9])
    groups = np.repeat(np.arange(10), 20)
    n = groups.size
    correct = {"cheap": (np.arange(n) % 10 != 0).astype(float),          # 0.90 with 1 look
               "dear": (np.arange(n) % 20 != 0).astype(float),           # 0.95 with 2 looks
               "agent": (np.arange(n) % 20 != 0).astype(float)}          # 0.95 with 1.5 looks
    looks = {"cheap": np.ones(n), "dear": np.full(n, 2.0), "agent": np.where(np.arange(n) % 2 == 0, 1.0, 2.0)}
    out = frontier_statement(correct, looks, groups, ["cheap", "dear"], np.random.default_rng(0))
    entry = out["agents"]["agent"]
    assert entry["accuracy_minus_curve"] == pytest.approx(0.025)
    assert entry["ci"][0] - 1e-9 <= 0.025 <= entry["ci"][1] + 1e-9
    assert entry["matched_baseline"] == "dear"
    assert set(out["agents"]) == {"agent"}


def test_outcome_repeat_hand_case_and_pomcp_streams():
    from agents.env import RewardWeights
    from agents.policies.pomcp import PlanningBudget, POMCPPlanner
    from models.fusion import outcome_repeat_probability

    # 4 episodes x 3 looks, classes 2, label 0: wrong looks marked 1
    wrong = np.array([[1, 1, 0], [0, 0, 0], [0, 1, 1], [0, 0, 0]])
    looks = np.zeros((4, 3, 2))
    looks[..., 1] = np.where(wrong == 1, 1.0, -1.0)
    # P(wrong) = 4/12 = 1/3; three wrong looks have a successor (episode 0 looks 0 and 1,
    # episode 2 look 1), two of those successors are wrong: rho = (2/3 - 1/3) / (2/3) = 1/2
    assert outcome_repeat_probability(looks, np.zeros(4, dtype=int)) == pytest.approx(0.5)
    confusion = np.array([[0.9, 0.1], [0.1, 0.9]])
    belief = np.array([1.0, 0.0])
    def streams(repeat):
        planner = POMCPPlanner(confusion, 3.0, RewardWeights(), PlanningBudget(simulations=10),
                               fusion=FusionModel("naive", (1.0,) * 8, outcome_repeat=repeat))
        z = np.array(planner._draw_streams(np.cumsum(belief), np.random.default_rng(0))
                     + planner._draw_streams(np.cumsum(belief), np.random.default_rng(1)))
        first_wrong = z[:, :-1] == 1
        return z.mean(), (z[:, 1:][first_wrong] == 1).mean()
    p_ind, cond_ind = streams(0.0)
    p_rep, cond_rep = streams(0.6)
    assert abs(p_ind - 0.1) < 0.04 and abs(p_rep - 0.1) < 0.04  # marginal unchanged
    assert cond_ind < 0.25 and cond_rep > 0.5  # errors come in runs
