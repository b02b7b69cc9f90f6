"""The realism report's cue probes (`agents.evaluation.domain_cues`): each family sees what it
claims to and nothing else. Two hand-made pairs of domains with a known answer: crops mirrored
across bearing (only where things lie across bearing changes) and crops whose pixels are shuffled
(only the levels survive)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.evaluation.domain_cues import ALL_FAMILIES, CUE_FAMILIES, cue_features, probe_scores
from agents.evaluation.realism import roc_auc

SIZE = 64
PAIRS = 120


def _crops(rng: np.random.Generator) -> np.ndarray:
    """Views with a bright blob left of centre at a random range, a brighter left edge and
    smooth speckle: structure along both axes, none of it symmetric across bearing."""
    rows, columns = np.mgrid[:SIZE, :SIZE]
    views = []
    for _ in range(PAIRS):
        centre_row, centre_column = rng.uniform(20, 44), rng.uniform(14, 26)
        blob = 4.0 * np.exp(-((rows - centre_row) ** 2 + (columns - centre_column) ** 2) / (2 * rng.uniform(4, 8) ** 2))
        speckle = rng.standard_normal((SIZE, SIZE))
        speckle = (speckle + np.roll(speckle, 1, 0) + np.roll(speckle, 1, 1) + np.roll(speckle, (1, 1), (0, 1))) / 2
        views.append(blob + 1.5 * (1 - columns / SIZE) + 0.5 * speckle)
    return np.array(views)


def _probe_aucs(real: np.ndarray, sim: np.ndarray) -> dict[str, float]:
    """Each family's held-out AUC: the first half of the pairs trains, the second half is scored
    (a crop and its counterpart always on the same side)."""
    features = cue_features(list(real) + list(sim))
    is_sim = np.r_[np.zeros(len(real), bool), np.ones(len(sim), bool)]
    half = np.arange(PAIRS) < PAIRS // 2
    train = np.flatnonzero(np.r_[half, half])
    test = np.flatnonzero(np.r_[~half, ~half])
    return {family: roc_auc(probe_scores(f, is_sim, train, test), is_sim[test]) for family, f in features.items()}


def test_mirrored_crops_differ_only_across_bearing():
    real = _crops(np.random.default_rng(0))
    aucs = _probe_aucs(real, real[:, :, ::-1])
    for family in ("bearing_profile", "coarse_layout", ALL_FAMILIES):
        assert aucs[family] > 0.95, (family, aucs)
    # mirroring keeps every level, every row's mean and the spectrum's radial average
    for family in ("level_distribution", "range_profile", "spatial_spectrum", "gradient_distribution",
                   "texture_correlation"):
        assert abs(aucs[family] - 0.5) < 0.05, (family, aucs)


def test_shuffled_pixels_keep_only_the_levels():
    rng = np.random.default_rng(1)
    real = _crops(rng)
    shuffled = np.array([rng.permutation(view.ravel()).reshape(SIZE, SIZE) for view in real])
    aucs = _probe_aucs(real, shuffled)
    for family in ("spatial_spectrum", "texture_correlation", "gradient_distribution", "coarse_layout"):
        assert aucs[family] > 0.95, (family, aucs)
    assert abs(aucs["level_distribution"] - 0.5) < 0.05, aucs


def test_every_family_has_features_for_every_view():
    views = _crops(np.random.default_rng(2))[:5]
    features = cue_features(views)
    assert set(features) == {*CUE_FAMILIES, ALL_FAMILIES}
    assert all(f.shape[0] == 5 and np.all(np.isfinite(f)) for f in features.values())
    assert features[ALL_FAMILIES].shape[1] == sum(features[name].shape[1] for name in CUE_FAMILIES)
    np.testing.assert_allclose(features["range_profile"], views.mean(axis=2))
    np.testing.assert_allclose(features["bearing_profile"], views.mean(axis=1))


@pytest.mark.parametrize("views, token", [
    ([], "no views"),
    ([np.zeros((64, 48))], "squares"),
    ([np.full((64, 64), np.nan)], "NaN"),
])
def test_bad_views_are_refused(views, token):
    with pytest.raises(ValueError, match=token):
        cue_features(views)
