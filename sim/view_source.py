"""The simulated view source: a look at a target from a viewpoint angle, as an 8-bit target crop.

It plays the part the real turntable frames play for the recognition stack (GUIDE, "view source
protocol"): given a target, a viewpoint angle and a generator it returns a sonar image and, since
the scene is known, the true aspect. The image is cut out of the rendered fan around the target
like the real dataset's ``object`` crops. By default (``CropSpec.fixed``) the crop has the size the
real crops of that object have, in beam widths at the target's range (`SimAppearance` crop sizes,
measured on the real training sectors), centred on the target's centre: like the real crops, drawn
once per sequence, it does not shrink around the echo of each look, so an object keeps its scale
across a rotation and the plate around it fills the rest. Otherwise the crop box is the target's
fan-label box grown by a margin proportional to its size, at least ``min_crop_px`` on a side.
Either way its centre and sides are jittered from the generator (the real crops were drawn by hand
and are not centred exactly). What happens
next (preprocessing, CNN, orientation, belief) lives in ``models``/``agents``; nothing here knows
of torch.

Where the target returns no echo (edge cases of burial or range), the crop falls back to the
fan around the target's predicted position, so every look still gives an image.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.appearance import SimAppearance
from sim.catalogue import STANDING
from sim.crop import CropSpec
from sim.mount import DEFAULT_STANDOFF_M
from sim.scene import SceneLabel, SonarFrame, SonarScene, TargetLayout
from sonar_render import ARIS_EXPLORER_3000, SonarConfig, label_box

REAL_SLANT_RANGE_M = 2.4
"""Slant range of the real turntable recordings: a 0.6 m car tyre spans about 65 beam widths."""
REAL_TILT_DEG = 40.0
"""Grazing angle of the real recordings: the square plate's range extent is 0.74 of its width."""


@dataclasses.dataclass(frozen=True)
class SimTarget:
    """One target as a scene draw places it (what a real turntable sequence is to the reader)."""

    object_name: str
    """Catalogue (dataset folder) name."""
    pose: str = STANDING
    """``standing`` or ``sideways``."""
    layout: TargetLayout = dataclasses.field(default_factory=lambda: TargetLayout(0.0, (0.0, 0.0), 0.0))
    """Yaw, position offset and altitude change of the draw."""
    distance_m: float = DEFAULT_STANDOFF_M
    """Radius of the viewpoint circle."""
    on_platform: bool = True
    """Stand the object on the turntable disc, as in the real recordings."""
    burial_m: float = 0.0
    """How deep the object sinks below its support (0: resting on it)."""


@dataclasses.dataclass(frozen=True)
class View:
    """One look: the cropped 8-bit image, the true aspect and the render's metadata."""

    image: np.ndarray
    """uint8 (h, w) crop of the fan around the target."""
    aspect_deg: float
    """Viewpoint azimuth minus target yaw, in [0, 360): the side of the object the sonar sees."""
    meta: dict
    """The scene's metadata plus ``crop_box_fan`` (row_start, row_stop, col_start, col_stop)."""


class SimViewSource:
    """Renders looks of simulated targets and crops them like the real ``object`` crops.

    Args:
        scene: the scene (sonar, tilt, seafloor) that renders the frames.
        crop: crop margin, minimum size and jitter.
    """

    def __init__(self, scene: SonarScene, crop: CropSpec | None = None) -> None:
        self.scene = scene
        self.crop = crop if crop is not None else CropSpec()

    def render(self, target: SimTarget, viewpoint_deg: float, rng: np.random.Generator) -> SonarFrame:
        """The full frame of one look (speckle from `rng`)."""
        altitude = self.scene.boresight_altitude_m(
            target.object_name, target.distance_m, target.pose, target.on_platform
        ) + target.layout.altitude_change_m
        return self.scene.render(
            target.object_name,
            viewpoint_deg,
            target.distance_m,
            target.layout.yaw_deg,
            rng,
            pose=target.pose,
            on_platform=target.on_platform,
            target_offset_m=target.layout.target_offset_m,
            sonar_altitude_m=altitude,
            burial_m=target.burial_m,
        )

    def view(self, target: SimTarget, viewpoint_deg: float, rng: np.random.Generator) -> View:
        """Render the look at `viewpoint_deg` and crop it around the target (jitter from `rng`)."""
        frame = self.render(target, viewpoint_deg, rng)
        box = self._crop_box(frame, rng)
        row_start, row_stop, col_start, col_stop = box
        meta = dict(frame.meta, crop_box_fan=list(box))
        return View(
            image=np.ascontiguousarray(frame.fan[row_start:row_stop, col_start:col_stop]),
            aspect_deg=float(frame.meta["aspect_deg"]),
            meta=meta,
        )

    def _target_extent(self, frame: SonarFrame) -> tuple[float, float, float, float]:
        """Centre (row, col) and size (rows, cols) of the target in the fan, in pixels."""
        box = label_box(frame.fan_labels, SceneLabel.TARGET)
        if box is not None:
            return (
                0.5 * (box.row_start + box.row_stop),
                0.5 * (box.col_start + box.col_stop),
                float(box.row_stop - box.row_start),
                float(box.col_stop - box.col_start),
            )
        # No echo from the target: centre on where it should be, at the minimum crop size.
        fan = self.scene.fan
        col, row = fan.range_azimuth_to_pixel(np.asarray(frame.meta["target_centre_range_m"]),
                                                 np.asarray(frame.meta["target_centre_azimuth_deg"]))
        return float(row), float(col), 0.0, 0.0

    def _fixed_extent(self, frame: SonarFrame) -> tuple[float, float, float, float]:
        """Centre (row, col) of the target's centre in the fan and the object's real crop size (px)."""
        fan = self.scene.fan
        range_m = float(frame.meta["target_centre_range_m"])
        col, row = fan.range_azimuth_to_pixel(np.asarray(range_m), np.asarray(frame.meta["target_centre_azimuth_deg"]))
        look = self.scene.appearance.object(frame.meta["object"])
        beam_px = range_m * math.radians(self.scene.config.beam_spacing_deg) / fan.metres_per_px
        return float(row), float(col), look.crop_height_beams * beam_px, look.crop_width_beams * beam_px

    def _crop_box(self, frame: SonarFrame, rng: np.random.Generator) -> tuple[int, int, int, int]:
        spec = self.crop
        if spec.fixed:
            centre_row, centre_col, rows, cols = self._fixed_extent(frame)
            margin = 0.0
        else:
            centre_row, centre_col, rows, cols = self._target_extent(frame)
            margin = spec.margin_fraction
        height, width = frame.fan.shape
        sides = []
        for size, limit in ((rows, height), (cols, width)):
            side = max(size * (1.0 + 2.0 * margin), float(spec.min_crop_px))
            side *= 1.0 + rng.uniform(-spec.jitter_fraction, spec.jitter_fraction)
            sides.append(int(min(max(round(side), 2), limit)))
        box = []
        for centre, side, limit in ((centre_row, sides[0], height), (centre_col, sides[1], width)):
            centre += rng.uniform(-spec.jitter_fraction, spec.jitter_fraction) * side
            start = int(np.clip(math.floor(centre - 0.5 * side), 0, limit - side))
            box += [start, start + side]
        return tuple(box)


def turntable_view_source(
    appearance: SimAppearance | None = None,
    sonar: SonarConfig = ARIS_EXPLORER_3000,
    slant_range_m: float = REAL_SLANT_RANGE_M,
    tilt_deg: float = REAL_TILT_DEG,
    window_m: float = 0.75,
    fan_width_px: int = 480,
    crop: CropSpec | None = None,
) -> tuple[SimViewSource, float]:
    """A view source in the real recordings' geometry, and the viewpoint circle's radius.

    The sonar (with the appearance's formation and display parameters) looks down at `tilt_deg`
    from `slant_range_m`, its range window `window_m` either side of the target and its fan
    `fan_width_px` wide (about 3 mm pixels, beams about 2.9 px, like the real crops).
    """
    appearance = appearance if appearance is not None else SimAppearance()
    config = dataclasses.replace(appearance.sonar_config(sonar), range_min_m=max(slant_range_m - window_m, 0.1),
                                 range_max_m=slant_range_m + window_m, fan_width_px=fan_width_px)
    scene = SonarScene(config, appearance=appearance, sonar_tilt_deg=tilt_deg)
    return SimViewSource(scene, crop), slant_range_m * math.cos(math.radians(scene.aim_depression_deg))
