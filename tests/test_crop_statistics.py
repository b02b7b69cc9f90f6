"""sim.crop_statistics on hand-made crops whose statistics are known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from sim.crop_statistics import CENTRE_SHARE, STATISTICS, crop_statistics


def _crop_with_centre(centre_level: int, background_level: int = 100, side: int = 50) -> np.ndarray:
    crop = np.full((side, side), background_level, dtype=np.uint8)
    margin = round(0.5 * (1.0 - CENTRE_SHARE) * side)  # 15 px: the centre box is rows and columns 15..34
    crop[margin : side - margin, margin : side - margin] = centre_level
    return crop


def test_a_body_brighter_than_its_support_has_positive_centre_contrast():
    stats = crop_statistics(_crop_with_centre(200))
    assert set(stats) == set(STATISTICS)
    assert stats["background_level"] == pytest.approx(100 / 255)
    assert stats["centre_contrast"] == pytest.approx(100 / 255)
    # The bright tenth (250 of 2500 px) lies inside the 400 px centre box.
    assert stats["object_level"] == pytest.approx(200 / 255)


def test_a_dark_body_over_a_bright_support_has_negative_centre_contrast():
    stats = crop_statistics(_crop_with_centre(20, background_level=120))
    assert stats["centre_contrast"] == pytest.approx(-100 / 255)
    assert stats["dark_fraction"] == pytest.approx(400 / 2500)  # only the centre box is below 0.2 * 255


def test_a_bright_line_leaves_the_centre_at_background_level():
    # A glint line outside the centre box brightens the crop's brightest tenth, not its centre.
    crop = np.full((50, 50), 100, dtype=np.uint8)
    crop[40:45] = 250
    stats = crop_statistics(crop)
    assert stats["centre_contrast"] == pytest.approx(0.0, abs=1e-6)
    assert stats["object_level"] == pytest.approx(250 / 255)


def test_port_balance_is_the_left_half_minus_the_right_half():
    crop = np.full((40, 41), 100, dtype=np.uint8)
    crop[:, :20] = 151  # the left (port) 20 columns; the middle column counts in neither half
    crop[:, 20] = 250
    stats = crop_statistics(crop)
    assert stats["port_balance"] == pytest.approx(51 / 255)
    assert crop_statistics(crop[:, ::-1])["port_balance"] == pytest.approx(-51 / 255)
