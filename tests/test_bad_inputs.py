"""Bad input, as a careless user or an attacker gives it, to every command: each is refused with
exit code 2 (1 for a data check that finds problems) and a message naming the input, never a
traceback, never a silent result. Runs the real command line in a subprocess."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

from tests.conftest import write_fake_turntable


def _png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))


CRAFTED_CHECKPOINT = """
import os, sys, torch
class RunsCode:
    def __reduce__(self):
        return os.system, ("touch " + sys.argv[2],)
torch.save({"format": 1, "payload": RunsCode()}, sys.argv[1])
"""


def build_workspace(root: Path) -> dict[str, Path]:
    """Files and folders the bad inputs point at, under ``root``."""
    paths = {"root": root, "dataset": write_fake_turntable(root / "dataset", frames=8)}
    for name, damage in {
        "malformed": lambda d: (d / "can" / "IMG_0001.png").write_bytes(b""),
        "unknown_object": lambda d: (d / "mystery").mkdir(),
        "duplicate": lambda d: (d / "can" / "object-sideways-frame-0003.png").write_bytes(
            (d / "can" / "object-sideways-frame-003.png").read_bytes()),
        "bomb": lambda d: (d / "can" / "object-sideways-frame-002.png").write_bytes(_png_header(60000, 60000)),
        "sliver": lambda d: (d / "can" / "object-sideways-frame-002.png").write_bytes(_png_header(10000, 10)),
    }.items():
        paths[name] = write_fake_turntable(root / name, frames=8)
        damage(paths[name])
    paths["a_file"] = root / "a-file"
    paths["a_file"].write_text("not a folder")
    paths["corrupt_pt"] = root / "corrupt.pt"
    paths["corrupt_pt"].write_bytes(os.urandom(512))
    paths["crafted_pt"] = root / "crafted.pt"
    paths["marker"] = root / "code-ran"
    subprocess.run([sys.executable, "-c", CRAFTED_CHECKPOINT, str(paths["crafted_pt"]), str(paths["marker"])],
                   check=True)
    paths["image"] = paths["dataset"] / "can" / "object-sideways-frame-000.png"
    return paths


@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> dict[str, Path]:
    return build_workspace(tmp_path_factory.mktemp("bad_inputs"))


CASES = [
    # (id, argv with {placeholders} from ws, expected exit code, text the message must hold)
    ("classify-crafted-checkpoint", "classify --checkpoint {crafted_pt} {image}", 2, "crafted.pt"),
    ("classify-corrupt-checkpoint", "classify --checkpoint {corrupt_pt} {image}", 2, "corrupt.pt"),
    ("classify-missing-checkpoint", "classify --checkpoint {root}/none.pt {image}", 2, "none.pt"),
    ("evaluate-stop-confidence-2", "evaluate --out {root}/r --stop-confidence 2", 2, "--stop-confidence"),
    ("evaluate-episodes-0", "evaluate --out {root}/r --episodes 0", 2, "--episodes"),
    ("evaluate-seed-negative", "evaluate --out {root}/r --seed -5", 2, "--seed"),
    ("evaluate-unknown-condition", "evaluate --out {root}/r --cnn {root}/nocnn --conditions sunny", 2, "sunny"),
    ("evaluate-unknown-agent", "evaluate --out {root}/r --cnn {root}/nocnn --agents wizard", 2, "wizard"),
    ("evaluate-out-is-a-file", "evaluate --out {a_file} --cnn {root}/nocnn", 2, "a-file"),
    ("evaluate-rerun-dir-is-a-file", "evaluate --out {root}/r --cnn {root}/nocnn --rerun-dir {a_file}", 2, "a-file"),
    ("episode-radius-nan", "episode --agent sweep --radius-m nan", 2, "--radius-m"),
    ("episode-unknown-agent", "episode --agent wizard --cnn {root}/nocnn", 2, "wizard"),
    ("train-cnn-probability-7", "train-cnn --out {root}/c --perturb-probability 7", 2, "--perturb-probability"),
    ("train-cnn-threads-0", "train-cnn --out {root}/c --threads 0", 2, "--threads"),
    ("train-cnn-missing-data", "train-cnn --out {root}/c --data-dir {root}/nowhere", 2, "nowhere"),
    ("train-cnn-out-is-a-file", "train-cnn --out {a_file} --data-dir {dataset}", 2, "a-file"),
    ("train-policy-timesteps-negative", "train-policy --out {root}/p --timesteps -1", 2, "--timesteps"),
    ("train-policy-out-is-a-file", "train-policy --out {a_file} --cnn {root}/nocnn", 2, "a-file"),
    ("make-synthetic-frames-1", "make-synthetic --frames 1 --out {root}/s", 2, "--frames"),
    ("make-synthetic-per-object-0", "make-synthetic --per-object 0 --out {root}/s", 2, "--per-object"),
    ("make-synthetic-into-real-data", "make-synthetic --per-object 1 --frames 2 --out {dataset}", 2, "manifest"),
    ("make-synthetic-out-is-a-file", "make-synthetic --per-object 1 --frames 2 --out {a_file}", 2, "a-file"),
    ("data-check-missing-folder", "data check --data-dir {root}/nowhere", 2, "nowhere"),
    ("data-check-malformed-name", "data check --data-dir {malformed}", 1, "IMG_0001.png"),
    ("data-check-unknown-object", "data check --data-dir {unknown_object}", 1, "mystery"),
    ("data-check-duplicate-frame", "data check --data-dir {duplicate}", 1, "frame-0003.png"),
    ("data-check-decompression-bomb", "data check --data-dir {bomb}", 1, "60000 x 60000"),
    ("data-check-absurd-shape", "data check --data-dir {sliver}", 1, "10000 x 10"),
    ("render-viewpoint-9", "render --viewpoint 9 --out {root}/v", 2, "--viewpoint"),
    ("render-tilt-95", "render --tilt-deg 95 --out {root}/v", 2, "--tilt-deg"),
    ("render-distance-100", "render --distance-m 100 --out {root}/v", 2, "--distance-m"),
    ("render-out-is-a-file", "render --out {a_file}", 2, "a-file"),
    ("realism-epochs-0", "realism --synthetic {dataset} --out {root}/q --epochs 0", 2, "--epochs"),
    ("realism-missing-synthetic", "realism --synthetic {root}/nowhere --out {root}/q --data-dir {dataset}", 2,
     "nowhere"),
    ("realism-real-data-as-synthetic", "realism --synthetic {dataset} --out {root}/q --data-dir {dataset}", 2,
     "manifest.json"),
    ("realism-out-is-a-file", "realism --synthetic {dataset} --out {a_file} --data-dir {dataset}", 2, "a-file"),
    ("calibrate-sim-unknown-object", "calibrate-sim --out {root}/c.json --objects can,banana --data-dir {dataset}", 2,
     "banana"),
    ("calibrate-sim-unknown-parameter", "calibrate-sim --out {root}/c.json --parameters colour --data-dir {dataset}", 2,
     "colour"),
    ("calibrate-sim-out-under-a-file", "calibrate-sim --out {a_file}/c.json --data-dir {dataset}", 2, "a-file"),
    ("calibrate-sim-draws-0", "calibrate-sim --out {root}/c.json --draws 0", 2, "--draws"),
    ("make-synthetic-bad-calibration", "make-synthetic --per-object 1 --frames 2 --out {root}/s --calibration {a_file}", 2,
     "calibration file"),
    ("experiment-seeds-0", "experiment sim2real --out {root}/e --seeds 0", 2, "--seeds"),
    ("experiment-calibration-not-json", "experiment sim2real --out {root}/e --calibration {a_file}", 2, "a-file"),
    ("demo-seed-negative", "demo --seed -1", 2, "--seed"),
    ("choose-reward-negative-penalty", "choose-reward --out {root}/r --wrong-penalties -1", 2, "--wrong-penalties"),
    ("choose-reward-look-cost-nan", "choose-reward --out {root}/r --look-costs 0.01,nan", 2, "--look-costs"),
    ("choose-reward-unknown-condition", "choose-reward --out {root}/r --conditions clean,foggy", 2, "foggy"),
    ("choose-reward-no-cnn", "choose-reward --out {root}/r --cnn {root}/nowhere --data-dir {dataset}", 2, "nowhere"),
    ("bench-perception-repeats-0", "bench perception --repeats 0", 2, "--repeats"),
]


@pytest.mark.parametrize("argv, code, token", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_refused_with_a_clear_message(ws, argv, code, token):
    args = [part.format(**ws) for part in argv.split()]
    result = subprocess.run([sys.executable, "-m", "agents.cli", *args], capture_output=True, text=True,
                            timeout=120, env={**os.environ, "MPLBACKEND": "Agg"})
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    assert result.returncode == code, (result.returncode, result.stdout[-500:], result.stderr[-1000:])
    assert token in result.stderr, result.stderr[-1000:]
    assert not ws["marker"].exists(), "loading a checkpoint ran code"
