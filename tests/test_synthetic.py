"""Synthetic datasets: the real layout, resumption after an interruption, the manifest hash."""

from __future__ import annotations

import dataclasses
import os

import pytest

from models import io as model_io
from agents.cli import main
from agents.simdata import config as synthetic_config
from agents.simdata.config import Randomisation, SyntheticConfig
from agents.simdata.synthetic import MANIFEST_NAME, generate, read_manifest
from sim.catalogue import scene_digest
from models.turntable import Task, TurntableDataset

TINY = SyntheticConfig(per_object=2, frames=6, objects=("can", "wrench"), seed=3)


def _pngs(root):
    return sorted(p.relative_to(root) for p in root.rglob("*.png"))


def test_reader_reads_the_synthetic_set(tmp_path):
    generate(TINY, tmp_path, progress=False)
    dataset = TurntableDataset.open(tmp_path, Task("objects18", "object"))
    assert dataset.class_names == ("can", "wrench")
    assert len(dataset.sequences) == 4
    for frames in dataset.sequences.values():
        assert [f.azimuth_deg for f in frames] == [60.0 * i for i in range(6)]
    manifest = read_manifest(tmp_path)
    assert manifest["complete"] and manifest["config_hash"] == TINY.config_hash
    assert len(manifest["sequences"]) == 4


def test_interrupted_run_resumes_and_leaves_no_partial_file(tmp_path, monkeypatch):
    reference = tmp_path / "reference"
    generate(TINY, reference, progress=False)
    interrupted = tmp_path / "interrupted"
    real_replace = os.replace
    calls = {"n": 0}

    def failing_replace(src, dst):
        calls["n"] += 1
        if calls["n"] > 1 + 5:  # the manifest, then 5 images
            raise KeyboardInterrupt("simulated interruption")
        real_replace(src, dst)

    monkeypatch.setattr(model_io.os, "replace", failing_replace)
    with pytest.raises(KeyboardInterrupt):
        generate(TINY, interrupted, progress=False)
    monkeypatch.setattr(model_io.os, "replace", real_replace)
    assert len(_pngs(interrupted)) == 5
    assert not [p for p in interrupted.rglob("*") if p.name.endswith(".tmp")]
    assert not read_manifest(interrupted)["complete"]

    generate(TINY, interrupted, progress=False)
    assert _pngs(interrupted) == _pngs(reference)
    for path in _pngs(reference):
        assert (interrupted / path).read_bytes() == (reference / path).read_bytes()
    assert read_manifest(interrupted)["complete"]


def test_manifest_hash_changes_with_the_config():
    hashes = {
        TINY.config_hash,
        dataclasses.replace(TINY, seed=4).config_hash,
        dataclasses.replace(TINY, frames=7).config_hash,
        dataclasses.replace(TINY, randomisation=Randomisation(tilt_deg=(10.0, 20.0))).config_hash,
    }
    assert len(hashes) == 4
    assert dataclasses.replace(TINY).config_hash == TINY.config_hash


def test_the_hash_follows_the_scene_geometry(tmp_path, monkeypatch):
    """A set rendered from another version of the MJCF scene (an object's geometry changed) must not
    be resumed or reused as this one."""
    from sim.catalogue import SCENE_PATH

    edited = tmp_path / "scene.xml"
    edited.write_bytes(SCENE_PATH.read_bytes().replace(b"</mujoco>", b"<!-- one geom moved -->\n</mujoco>"))
    assert scene_digest(edited) != scene_digest(SCENE_PATH)
    before = TINY.config_hash
    monkeypatch.setattr(synthetic_config, "scene_digest", lambda: scene_digest(edited))
    assert TINY.config_hash != before


def test_a_folder_of_another_config_is_refused(tmp_path):
    generate(TINY, tmp_path, progress=False)
    with pytest.raises(ValueError, match="another config"):
        generate(dataclasses.replace(TINY, seed=9), tmp_path, progress=False)


def test_make_synthetic_command(tmp_path):
    assert main(["make-synthetic", "--per-object", "1", "--frames", "2", "--out", str(tmp_path)]) == 0
    assert (tmp_path / MANIFEST_NAME).is_file()
    assert len(_pngs(tmp_path)) == 18 * 2


def test_a_deleted_frame_is_rendered_again(tmp_path):
    out = generate(TINY, tmp_path / "set", progress=False)
    frames = sorted(out.rglob("*.png"))
    original = frames[1].read_bytes()
    frames[1].unlink()
    generate(TINY, out, progress=False)
    assert frames[1].read_bytes() == original


def test_refuses_to_write_into_a_folder_that_is_not_a_synthetic_set(fake_turntable):
    before = sorted(p.name for p in fake_turntable.rglob("*"))
    with pytest.raises(ValueError, match="holds no synthetic-set manifest.json"):
        generate(TINY, fake_turntable, progress=False)
    assert sorted(p.name for p in fake_turntable.rglob("*")) == before
    assert main(["make-synthetic", "--per-object", "1", "--frames", "2", "--out", str(fake_turntable)]) == 2


def test_data_check_accepts_a_synthetic_set(tmp_path, capsys):
    out = generate(TINY, tmp_path / "set", progress=False)
    assert main(["data", "check", "--data-dir", str(out)]) == 0
    assert "(synthetic set)" in capsys.readouterr().out
    sorted(out.rglob("*-frame-001.png"))[0].unlink()  # a gap in a sequence is still a problem
    assert main(["data", "check", "--data-dir", str(out)]) == 1
