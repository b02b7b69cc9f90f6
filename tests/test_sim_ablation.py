"""The sim-only ablation: every term's switch reaches the renderer (its crops differ from full's,
full reproduces itself), the sonar switches of a synthetic set, row parsing, the paired summary,
and a --quick run on the real data (schema and resume)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from agents.cli import main
from agents.experiments.sim2real_config import QUICK
from agents.experiments.sim_ablation import BY_CLASS, BY_POSE, FULL, ROWS, TERMS, SimAblation, markdown, parse_rows
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import draw_view_source, sample_draw
from models.splits import TEST, TRAIN
from models.train_cnn import FrameSet
from sim.appearance import load_calibration

TINY = SyntheticConfig(per_object=1, frames=2, objects=("glass-bottle",), seed=0,
                       appearance=load_calibration().replace_flat({"glint_steady_fraction": 0.5}))
"""One object with shells and a ladder, every term on (the shipped calibration has no steady glints)."""


def _crop(config: SyntheticConfig) -> np.ndarray:
    """The first look of the first draw of `config`'s object that stands on the turntable in TINY."""
    draw = next(d for d in range(20) if sample_draw(TINY, 0, d).on_platform)
    source, target = draw_view_source(config, sample_draw(config, 0, draw))
    return source.view(target, 30.0, np.random.default_rng([config.seed, 0, draw, 0])).image


@pytest.fixture(scope="module")
def full_crop() -> np.ndarray:
    return _crop(TINY)


def test_full_reproduces_itself_bit_for_bit(full_crop):
    assert np.array_equal(_crop(TINY), full_crop)


@pytest.mark.parametrize("term", TERMS)
def test_every_switch_changes_the_rendered_crop(term, full_crop):
    off = TERMS[term].off(TINY)
    assert off.config_hash != TINY.config_hash
    crop = _crop(off)
    assert crop.shape != full_crop.shape or not np.array_equal(crop, full_crop)


@pytest.mark.parametrize("term", TERMS)
def test_every_switch_sets_what_it_names(term):
    off = TERMS[term].off(TINY)
    sonar = off.sonar_config(off.appearance)
    for name, value in TERMS[term].appearance.items():
        assert off.appearance.to_flat()[name] == value
    for name, value in TERMS[term].sonar.items():
        assert getattr(sonar, name) == value
    for name, value in TERMS[term].randomisation.items():
        assert getattr(off.randomisation, name) == value


def test_sonar_overrides_round_trip_and_leave_old_hashes_alone():
    assert "sonar_overrides" not in SyntheticConfig().to_json()
    config = TERMS["side_lobes"].off(TERMS["coherent_speckle"].off(TINY))
    assert dict(config.sonar_overrides) == {"speckle_model": "incoherent", "sidelobe_level_db": None,
                                            "sidelobe_floor_db": None}
    assert SyntheticConfig.from_json(json.loads(json.dumps(config.to_json()))) == config
    with pytest.raises(ValueError, match="unknown SonarConfig fields"):
        SyntheticConfig(sonar_overrides=(("no_such_field", 1),))
    with pytest.raises(ValueError, match="speckle_model"):
        SyntheticConfig(sonar_overrides=(("speckle_model", "gamma"),))


def test_rows_parse_with_full_first_and_unknown_names_listed():
    assert parse_rows(None) == ROWS
    assert parse_rows("side_lobes,physics_defaults") == (FULL, "physics_defaults", "side_lobes")
    with pytest.raises(ValueError, match="choose from full, physics_defaults, shell_transmission"):
        parse_rows("side_lobes,sidelobes")


def test_an_unknown_term_is_a_one_line_error(tmp_path, capsys):
    assert main(["experiment", "sim-ablation", "--quick", "--out", str(tmp_path / "e"), "--terms", "plate"]) == 2
    error = capsys.readouterr().err
    assert "unknown terms ['plate']" in error and "turntable_plate" in error and error.count("\n") == 1


def test_a_term_already_off_in_full_shares_its_set(tmp_path):
    rows = (FULL, "rician_glints")
    for glint, same in ((0.0, True), (0.5, False)):
        config = QUICK.with_appearance(TINY.appearance.replace_flat({"glint_steady_fraction": glint}))
        ablation = SimAblation(config, rows, tmp_path, tmp_path / "no-data", tmp_path / "no-sim", progress=False)
        assert ablation.same_as_full("rician_glints") is same
        assert not ablation.same_as_full(FULL)


def test_the_summary_pairs_seeds_with_full(tmp_path):
    ablation = SimAblation(QUICK, (FULL, "side_lobes"), tmp_path, tmp_path / "no-data", tmp_path / "no-sim",
                           progress=False)
    partition = np.array([TEST, TEST, TRAIN, TRAIN, TRAIN])
    ablation.experiment._real = FrameSet([np.zeros((4, 4), np.uint8)] * 5, np.zeros(5, int), np.zeros(5),
                                         np.zeros(5, int), partition, np.zeros(5, int))
    ablation.experiment._class_names = ("a", "b")

    def result(row, seed, test, train):
        return {"row": row, "seed": seed, "test_accuracy": test, "training_sector_accuracy": train, "fit_seconds": 1.0,
                BY_POSE: {"sideways": train - 0.1, "standing": train + 0.1},
                BY_CLASS: {"accuracy": {"a": train}, "taken_for": {"a": ["b", 1 - train]},
                           "prediction_share": {"a": 0.5 - seed / 10, "b": 0.5 + seed / 10}}}

    results = {FULL: [result(FULL, 0, 0.30, 0.40), result(FULL, 1, 0.20, 0.30)],
               "side_lobes": [result("side_lobes", 0, 0.35, 0.38), result("side_lobes", 1, 0.30, 0.31)]}
    summary = ablation.summary(results, {})
    block = summary["rows"]["side_lobes"]
    assert block["test_accuracy"]["mean"] == pytest.approx(0.325)
    assert block["test_accuracy"]["diff_vs_full"]["per_seed"] == pytest.approx([0.05, 0.10])
    assert block["training_sector_accuracy"]["diff_vs_full"]["mean"] == pytest.approx(-0.005)
    assert summary["test_frames"] == 2 and summary["training_sector_frames"] == 3 and summary["chance"] == 0.5
    assert block[BY_POSE] == pytest.approx({"sideways": 0.245, "standing": 0.445})
    table = markdown(summary)
    assert "| side_lobes | 0.325 (0.350, 0.300) | +0.075 (+0.050, +0.100) |" in table
    assert "| sideways 0.245, standing 0.445 |" in table
    # full's frames per class: accuracy and shares averaged over the seeds, 'taken for' per seed;
    # every training-sector frame of the stand-in data is class a
    assert summary["training_sector_frames_by_class"] == {"a": 1.0, "b": 0.0}
    assert "| a | 0.350 | b 0.60, b 0.70 | 0.450 | 1.000 |" in table


def test_accuracy_by_class_counts_where_each_class_goes(tmp_path, monkeypatch):
    """Hand-made predictions: a's frames go 1 of 3 to a, 2 to b; b's 1 of 2 to b; c's one frame to
    b; d's one frame to d, so it is taken for nothing."""
    import agents.experiments.sim2real as sim2real_module

    experiment = SimAblation(QUICK, (FULL,), tmp_path, tmp_path / "no-data", tmp_path / "no-sim",
                             progress=False).experiment
    labels = np.array([0, 0, 0, 1, 1, 2, 3, 0])
    partition = np.array([TRAIN] * 7 + [TEST])
    experiment._real = FrameSet([np.zeros((8, 8), np.uint8)] * 8, labels, np.zeros(8), np.zeros(8, int), partition,
                                np.zeros(8, int))
    experiment._class_names = ("a", "b", "c", "d")
    predicted = np.array([0, 1, 1, 1, 0, 1, 3])
    monkeypatch.setattr(sim2real_module, "predict_logits", lambda model, views: np.eye(4)[predicted[:len(views)]])
    out = experiment.accuracy_by_class(None, TRAIN)
    assert out["accuracy"] == pytest.approx({"a": 1 / 3, "b": 0.5, "c": 0.0, "d": 1.0})
    assert out["taken_for"] == {"a": ["b", pytest.approx(2 / 3)], "b": ["a", 0.5], "c": ["b", 1.0], "d": None}
    assert out["prediction_share"] == pytest.approx({"a": 2 / 7, "b": 4 / 7, "c": 0.0, "d": 1 / 7})


def test_quick_run_writes_the_table_and_resumes(tmp_path, real_data_dir):
    argv = ["experiment", "sim-ablation", "--quick", "--out", str(tmp_path), "--data-dir", str(real_data_dir),
            "--terms", "side_lobes,rician_glints", "--sim-per-object", "2", "--realism"]
    assert main(argv) == 0
    summary = json.loads((tmp_path / "ablation.json").read_text())
    assert list(summary["rows"]) == [FULL, "side_lobes", "rician_glints"]
    glints = summary["rows"]["rician_glints"]  # the shipped calibration has no steady glints: full's set
    assert glints["same_as_full"] and glints["test_accuracy"] == summary["rows"][FULL]["test_accuracy"]
    assert not (tmp_path / "results" / "rician_glints-seed0.json").exists()
    assert [r["row"] for r in summary["per_seed"]] == [FULL, "side_lobes"]
    for block in summary["rows"].values():
        for figure in ("test_accuracy", "training_sector_accuracy"):
            assert 0.0 <= block[figure]["mean"] <= 1.0 and len(block[figure]["per_seed"]) == 1
        assert 0.0 <= block["realism_auc"] <= 1.0
        assert set(block[BY_POSE]) == {"sideways", "standing"}  # the real data's two poses
        assert 0.0 <= min(block[BY_CLASS]["accuracy"].values()) <= max(block[BY_CLASS]["accuracy"].values()) <= 1.0
        assert sum(block[BY_CLASS]["prediction_share"].values()) == pytest.approx(1.0)
    assert summary["rows"][FULL]["test_accuracy"]["diff_vs_full"]["per_seed"] == [0.0]
    assert "| side_lobes |" in (tmp_path / "ablation.md").read_text()
    cached = sorted((tmp_path / "results").iterdir())
    stamps = {p: p.stat().st_mtime_ns for p in cached}
    assert main(argv) == 0  # resumes: every row/seed result and AUC is reused
    assert {p: p.stat().st_mtime_ns for p in cached} == stamps
    assert json.loads((tmp_path / "ablation.json").read_text())["rows"] == summary["rows"]
