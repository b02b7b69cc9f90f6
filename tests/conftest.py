"""Shared fixtures: small datasets written by the tests themselves, and the real dataset."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from models.paths import resolve_data_dir


def write_fake_turntable(root: Path, objects: tuple[str, ...] = ("can", "wrench", "valve"),
                         frames: int = 48, seed: int = 0) -> Path:
    """A tiny dataset in the real layout: one object-crop sequence per object, a bright
    elongated blob whose shape differs per object and whose angle follows the azimuth."""
    rng = np.random.default_rng(seed)
    for k, name in enumerate(objects):
        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        height, width = 60 + 10 * k, 70 + 5 * k
        for i in range(frames):
            image = rng.rayleigh(12.0, (height, width)).astype(np.float32)
            angle = 360.0 * i / frames
            axes = (8 + 7 * k, 4 + 2 * k)
            cv2.ellipse(image, (width // 2, height // 2), axes, angle, 0, 360, 180.0, -1)
            png = np.clip(image, 0, 255).astype(np.uint8)
            cv2.imwrite(str(folder / f"object-sideways-frame-{i:03d}.png"), np.dstack([png] * 3))
    return root


@pytest.fixture
def fake_turntable(tmp_path: Path) -> Path:
    return write_fake_turntable(tmp_path / "turntable")


@pytest.fixture(scope="session")
def real_data_dir() -> Path:
    """The real dataset. Fails (never skips) when it cannot be found: CI always has it."""
    try:
        return resolve_data_dir()
    except FileNotFoundError as error:
        pytest.fail(f"real dataset required: {error}")
