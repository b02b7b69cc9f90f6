"""calibrate-sim: it recovers a known appearance, reads only training-sector frames, resumes, and
its calibration file drives make-synthetic."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from agents.simdata.calibrate import CalibrationConfig, calibrate
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate
from models.splits import TRAIN, sector_partition
from models.turntable import scan_sequences
from sim.appearance import SimAppearance, load_calibration
from sim.catalogue import debris_spec

OBJECTS = ("can", "wrench")
START_REFLECTIVITY = debris_spec("can").reflectivity
"""Where the calibration starts: the catalogue's value."""
TRUE_REFLECTIVITY = START_REFLECTIVITY / 3
"""The can's reflectivity in the stand-in "real" set, about 5 dB below the catalogue's."""


@pytest.fixture(scope="module")
def stand_in_real(tmp_path_factory):
    """A rendered set in the real layout whose can is much darker than the catalogue's, standing
    in for real frames (rendered with other seeds than the calibration's own looks)."""
    truth = SimAppearance().replace_flat({"objects.can.reflectivity": TRUE_REFLECTIVITY})
    root = tmp_path_factory.mktemp("real")
    generate(SyntheticConfig(per_object=2, frames=32, objects=OBJECTS, appearance=truth, seed=7), root, progress=False)
    return root


def _config(**changes) -> CalibrationConfig:
    settings = dict(objects=OBJECTS, draws=2, looks=2, global_trials=0, object_trials=14, rounds=1,
                    parameters=("reflectivity",))
    return CalibrationConfig(**{**settings, **changes})


def test_recovers_a_known_reflectivity(stand_in_real, tmp_path):
    result = calibrate(_config(), stand_in_real, tmp_path / "cal.json", progress=False)
    fitted = load_calibration(tmp_path / "cal.json").object("can").reflectivity
    assert abs(fitted - TRUE_REFLECTIVITY) < abs(START_REFLECTIVITY - TRUE_REFLECTIVITY) / 2
    assert result["misfit"]["can"]["fitted"] < result["misfit"]["can"]["start"]
    # only the named parameter moved
    start, after = SimAppearance().to_flat(), load_calibration(tmp_path / "cal.json").to_flat()
    moved = {name for name in start if start[name] != after[name]}
    assert moved <= {"objects.can.reflectivity", "objects.wrench.reflectivity"}


def test_recovers_the_side_of_the_fan_the_target_lies_on(tmp_path):
    """The physics default turns the sonar 5 degrees to port (the target to starboard of the fan's
    centre, its port side lit the brighter); a stand-in real set turned 5 degrees to starboard
    lights the other side, and a fit of the heading alone finds the turn's sign from the crops'
    `port_balance`."""
    truth_deg = -SimAppearance().heading_offset_deg
    real = tmp_path / "real"
    generate(SyntheticConfig(per_object=2, frames=32, objects=("can",), seed=7,
                             appearance=SimAppearance(heading_offset_deg=truth_deg)), real, progress=False)
    config = _config(objects=("can",), global_trials=12, object_trials=0, parameters=("heading_offset_deg",))
    result = calibrate(config, real, tmp_path / "cal.json", progress=False)
    fitted = load_calibration(tmp_path / "cal.json").heading_offset_deg
    assert fitted < -1.0, fitted
    assert result["statistics"]["can"]["real"]["port_balance"]["mean"] < 0 < \
        result["statistics"]["can"]["start"]["port_balance"]["mean"]


def test_never_opens_a_test_sector_frame(stand_in_real, tmp_path):
    real = tmp_path / "real"
    shutil.copytree(stand_in_real, real)
    frames = [f for frames in scan_sequences(real).values() for f in frames]
    held_out = [f for f, code in zip(frames, sector_partition(np.array([f.azimuth_deg for f in frames]))) if code != TRAIN]
    assert held_out
    for frame in held_out:  # reading any of these would raise a DatasetError
        frame.path.write_bytes(b"not a png")
    config = _config(object_trials=2)
    scrambled = calibrate(config, real, tmp_path / "a.json", progress=False)
    intact = calibrate(config, stand_in_real, tmp_path / "b.json", progress=False)
    assert scrambled["appearance"] == intact["appearance"]
    assert scrambled["statistics"] == intact["statistics"]


def _trials(journal) -> int:
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(journal)))
    return sum(len(optuna.load_study(study_name=s.study_name, storage=storage).trials)
               for s in optuna.get_all_study_summaries(storage))


def test_resumes_from_its_journal(stand_in_real, tmp_path):
    out = tmp_path / "cal.json"
    journal = out.with_name("cal.json.journal")
    first = calibrate(_config(object_trials=3), stand_in_real, out, progress=False)
    assert _trials(journal) == 2 * 3
    again = calibrate(_config(object_trials=3), stand_in_real, out, progress=False)
    assert again == first and _trials(journal) == 2 * 3  # nothing re-run
    longer = calibrate(_config(object_trials=5), stand_in_real, out, progress=False)
    assert _trials(journal) == 2 * 5  # more trials extend the same studies
    assert longer["misfit"]["can"]["fitted"] <= first["misfit"]["can"]["fitted"]
    calibrate(_config(object_trials=5, rounds=2), stand_in_real, out, progress=False)
    assert _trials(journal) == 2 * 5 * 2  # another round: its own studies
    calibrate(_config(object_trials=3, seed=1), stand_in_real, out, progress=False)
    assert _trials(journal) == 2 * 5 * 2 + 2 * 3  # another search: its own studies


def test_calibration_file_drives_make_synthetic(stand_in_real, tmp_path):
    from agents.cli import main

    calibrate(_config(object_trials=2), stand_in_real, tmp_path / "cal.json", progress=False)
    out = tmp_path / "set"
    assert main(["make-synthetic", "--per-object", "1", "--frames", "2", "--out", str(out),
                 "--calibration", str(tmp_path / "cal.json")]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["appearance"] == load_calibration(tmp_path / "cal.json").to_json()


@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    ("{not json", "not readable JSON"),
    ('{"other": 1}', 'no "appearance"'),
    ('{"appearance": {"objects.can.colour": 1}}', "unknown SimAppearance parameters"),
    ('{"appearance": {"gain_db": 99}}', "gain_db must lie in"),
])
def test_bad_calibration_files_are_named(tmp_path, content, message):
    path = tmp_path / "cal.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ValueError, match=message) as error:
        load_calibration(path)
    assert str(path) in str(error.value)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unknown parameters"):
        CalibrationConfig(parameters=("colour",))
    with pytest.raises(ValueError, match="draws must be"):
        CalibrationConfig(draws=0)
