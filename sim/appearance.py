"""`SimAppearance`: every free parameter of how the simulator's frames look, in one frozen dataclass.

The sensor's geometry (beams, aperture, range bins) is fixed by `sonar_render.SonarConfig`; what a
calibration against real frames may fit lives here instead: per-object acoustics and crop size, the
turntable plate, the seafloor, the image formation's free constants (speckle and point-spread
widths, side lobes, glints) and the display mapping. Defaults are the physics defaults (the
catalogue's material values, the plate fitted to the real ``rotating-platform`` frames, the ARIS
preset's formation constants); `PARAMETER_BOUNDS` gives every parameter a physical range.

Flat view. `to_flat` names every parameter with one string (``plate_side_m``,
``objects.can.reflectivity``, ...) and a float, `bounds` the (low, high) of each name, and
`replace_flat` builds a new appearance from some of them, so an optimiser can work on a plain
vector without knowing the structure. `to_json` / `from_json` round-trip the whole appearance.

Where each part goes: `sonar_config(base)` applies the formation and display parameters to a
`SonarConfig`; `sim.scene.SonarScene(config, appearance=...)` reads the acoustics, the plate and
the multipath terms; `sim.view_source` reads the crop sizes.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sim.catalogue import CATALOGUE, PLATFORM_NAME, debris_spec
from sonar_render import ARIS_EXPLORER_3000, SonarConfig

_ARIS = ARIS_EXPLORER_3000

OBJECT_PARAMETERS = ("reflectivity", "specular", "transmission", "reverberation", "crop_width_beams",
                     "crop_height_beams")
"""Per-object parameters, named ``objects.<name>.<parameter>`` in the flat view. The turntable
(``rotating-platform``) has only its crop size there: its acoustics are the ``plate_*`` fields."""
_PLATFORM_PARAMETERS = ("crop_width_beams", "crop_height_beams")
_INTEGER_PARAMETERS = ("reverberation_echoes", "speckle_looks")


def _object_parameters(name: str) -> tuple[str, ...]:
    return _PLATFORM_PARAMETERS if name == PLATFORM_NAME else OBJECT_PARAMETERS

OBJECT_BOUNDS: dict[str, tuple[float, float]] = {
    "reflectivity": (0.02, 1.0),
    "specular": (0.0, 1.0),
    "transmission": (0.0, 0.95),
    "reverberation": (0.0, 0.8),
    "crop_width_beams": (8.0, 120.0),
    "crop_height_beams": (8.0, 120.0),
}
"""Physical range of each per-object parameter."""


@dataclasses.dataclass(frozen=True)
class ObjectAppearance:
    """How one catalogue object returns sound and how its looks are cropped."""

    reflectivity: float
    """Backscatter of its surfaces (relative, 0..1)."""
    specular: float
    """Share of the reflectivity in the specular lobe (surface smoothness)."""
    transmission: float
    """One-way intensity transmission through one of its walls (0 opaque)."""
    reverberation: float
    """Intensity ratio of one more round trip between its walls (0: no ladder of echoes)."""
    crop_width_beams: float
    """Width of its crop in beam widths at the target's range."""
    crop_height_beams: float
    """Height (along range) of its crop in the same unit (beam widths at the target's range)."""

    @classmethod
    def from_catalogue(cls, name: str) -> ObjectAppearance:
        spec = debris_spec(name)
        return cls(spec.reflectivity, spec.specular, spec.transmission, spec.reverberation, *spec.crop_beams)


def _default_objects() -> tuple[tuple[str, ObjectAppearance], ...]:
    return tuple((spec.name, ObjectAppearance.from_catalogue(spec.name)) for spec in CATALOGUE)


@dataclasses.dataclass(frozen=True)
class SimAppearance:
    """The simulator's free appearance parameters (see the module docstring).

    Multipath and shell terms each have a gain that switches them off at 0, so an ablation is a
    `dataclasses.replace` away.
    """

    objects: tuple[tuple[str, ObjectAppearance], ...] = dataclasses.field(default_factory=_default_objects)
    """Per catalogue object (every one, in catalogue order)."""
    plate_side_m: float = 0.44
    """Side of the square turntable plate. Fitted to the real ``rotating-platform`` frames: its
    second moments give a side of 47 beam widths at about 2.4 m slant range."""
    plate_top_m: float = 0.03
    """Height of the plate's top above the seafloor."""
    plate_reflectivity: float = 0.2
    """Diffuse backscatter of the plate. The real plate is bright (median level 130) but real objects'
    bright parts stand about 70 levels (some 7 dB) above it; the objects' reflectivities are fitted
    to the real crops' levels with this plate (`sim.catalogue`)."""
    plate_texture_db: float = 0.0
    """Standard deviation (dB) of the plate's slow reflectivity texture (`sim.surface_texture`; 0: a
    uniform plate). 2.5 dB with a 2.5 cm correlation length reproduces the real empty plate's
    slow variance (`tests/test_plate_texture.py`), but the 12-draw sim-only CNN scored 0.357 and
    0.310 with it on the real training sectors (seeds 0, 1), against 0.408 and 0.397 uniform
    (docs/sim2real.md), so it is off by default."""
    plate_texture_length_m: float = 0.025
    """Correlation length of that texture."""
    plate_bounce: float = 0.35
    """Specular (coherent) reflection coefficient of the plate's top for the object-support
    double bounce (intensity; 0 turns the double bounce off on the plate)."""
    seafloor_reflectivity: float = 0.06
    """Diffuse backscatter of the seafloor (the real tank floor around the plate is 66 levels darker
    than the plate; 0.03 gave that with every beam equally sensitive, 0.06 with the across-fan
    pattern, which dims the floor beside an off-centre target)."""
    aim_height_fraction: float = 0.15
    """The boresight points at the support plus this share of the target's height: the real
    recordings centre the turntable in the 14 deg elevation beam (the whole plate and the floor
    around it are lit), which aiming at a tall object's mid-height at 40 deg grazing would not."""
    boresight_offset_deg: float = 0.0
    """Elevation angle by which the boresight passes above the aim point (`aim_height_fraction`):
    the aim point sits this far below the beam's axis, so the two-way elevation pattern lights the
    support's far side more than its near side. 0 centres the aim point in the beam. The real empty
    plate's training-sector frames, whose far side is the brighter, fit 4 deg best (mean-view row
    profile, rms 0.18 against 0.69 at 0), but the 12-draw sim-only CNN scored 0.349 and 0.368 with
    it on the real training sectors against 0.405 and 0.394 at 0 (seeds 0, 1; docs/sim2real.md)."""
    heading_offset_deg: float = 5.0
    """How far the sonar's heading is turned to port of its aim point, so the target lies to
    starboard of the fan's centre (to port if negative): at this bearing for a level sonar, at less
    for one looking down (3.8 deg for 5 at 40 deg). With an across-fan beam pattern
    (`azimuth_edge_gain_db`) the target's side nearer the fan's centre is then lit the brighter.
    Real crops are brighter on their port half (16 of 18 objects); fitted with the pattern to the
    real empty plate's training-sector frames (mean-view column profile: rms 0.121 at 5 deg and
    -12 dB, 0.362 centred and flat), the pair gives the other objects' renders about the real
    crops' port-starboard difference (mean over objects 0.28 real, 0.28-0.38 rendered;
    docs/sim2real.md)."""
    azimuth_edge_gain_db: float = _ARIS.azimuth_edge_gain_db
    """Two-way sensitivity of the outermost beams re the centre beam (`SonarConfig`)."""
    seafloor_bounce: float = 0.1
    """Specular reflection coefficient of the seafloor for the double bounce."""
    transmission_gain: float = 0.5
    """Factor on every object's transmission (0 turns returns beyond the first surface off). At the
    catalogue's material values (1) the shells made the sim-only CNN worse on the real training
    sectors (0.301 against 0.316 at 0.5 and 0.334 at 0, 3 seeds, differences within the seeds'
    spread); 0.5 keeps weak back walls and ladders, which real plastic and glass frames show. With
    the halved catalogue reflectivities and 12 draws per object, 1 scored 0.361 against 0.399 at 0.5
    (seed 0)."""
    edge_gain: float = 0.0
    """Path gain of the edge-diffraction echo (`sim.edges`): a target edge crossing a ray cell
    returns this share of the cell's echo from a face of the same material meeting the beam
    square-on (0: no edge echoes)."""
    reverberation_gain: float = 1.0
    """Factor on every object's reverberation (0: back walls only, no ladder)."""
    reverberation_echoes: int = 8
    """How many further round trips between the walls are drawn (real standing glass bottles show
    a ladder of eight or more)."""
    specular_exponent: float = 12.0
    """Sharpness of the specular lobe, cos(i)^p: real objects are not mirrors at the 0.5 mm wavelength,
    so a cylinder's glint covers a broad band of its side rather than a line."""
    noise_intensity: float = _ARIS.noise_intensity
    """Mean intensity of the noise floor."""
    psf_range_bins: float = _ARIS.psf_range_bins
    """Pulse response width along range (amplitude standard deviation, bins)."""
    psf_beams: float = _ARIS.psf_beams
    """Main-lobe width across beams (amplitude standard deviation, beams)."""
    sidelobe_level_db: float = _ARIS.sidelobe_level_db
    """First azimuth side lobe (intensity re main lobe)."""
    sidelobe_floor_db: float = _ARIS.sidelobe_floor_db
    """Far side-lobe pedestal (share of the row's summed echo)."""
    speckle_looks: int = int(_ARIS.speckle_looks)
    """Independent speckle looks averaged per cell (coherent model)."""
    detection_range_bins: float = _ARIS.detection_range_bins
    """Smoothing of the detected intensity along range (bins)."""
    glint_steady_fraction: float = _ARIS.glint_steady_fraction
    """Steady (Rician) share of the glints."""
    gain_db: float = 0.0
    """Receiver gain: lowers the display floor by this much (the window moves, its span does not)."""
    display_floor_db: float = _ARIS.display_floor_db
    """Intensity shown as black, before the gain."""
    display_range_db: float = _ARIS.display_range_db
    """Span from black to white."""
    display_power: float = _ARIS.display_power
    """Display law (0 logarithmic, p > 0 linear in intensity^p)."""

    def __post_init__(self) -> None:
        names = tuple(name for name, _ in self.objects)
        expected = tuple(spec.name for spec in CATALOGUE)
        if names != expected:
            raise ValueError(f"SimAppearance.objects must list every catalogue object in catalogue order "
                             f"{expected}, got {names}")
        for name, value in self.to_flat().items():
            low, high = PARAMETER_BOUNDS[name] if name in PARAMETER_BOUNDS else OBJECT_BOUNDS[name.rsplit(".", 1)[1]]
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low <= value <= high):
                raise ValueError(f"SimAppearance.{name} must lie in [{low}, {high}], got {value!r}")
        for name in _INTEGER_PARAMETERS:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"SimAppearance.{name} must be an integer, got {value!r}")

    # ----- access ----------------------------------------------------------------------------

    def object(self, name: str) -> ObjectAppearance:
        """The appearance of catalogue object `name` (for the turntable only the crop size counts)."""
        debris_spec(name)
        return dict(self.objects)[name]

    def sonar_config(self, base: SonarConfig) -> SonarConfig:
        """`base` with this appearance's formation and display parameters (gain folded into the floor)."""
        return dataclasses.replace(
            base,
            specular_exponent=self.specular_exponent,
            azimuth_edge_gain_db=self.azimuth_edge_gain_db,
            noise_intensity=self.noise_intensity,
            psf_range_bins=self.psf_range_bins,
            psf_beams=self.psf_beams,
            sidelobe_level_db=self.sidelobe_level_db,
            sidelobe_floor_db=self.sidelobe_floor_db,
            glint_steady_fraction=self.glint_steady_fraction,
            detection_range_bins=self.detection_range_bins,
            speckle_looks=float(self.speckle_looks),
            display_floor_db=self.display_floor_db - self.gain_db,
            display_range_db=self.display_range_db,
            display_power=self.display_power,
        )

    # ----- flat view -------------------------------------------------------------------------

    def to_flat(self) -> dict[str, float]:
        """Every parameter by its flat name (see the module docstring)."""
        flat: dict[str, float] = {}
        for name, look in self.objects:
            for parameter in _object_parameters(name):
                flat[f"objects.{name}.{parameter}"] = getattr(look, parameter)
        for field in dataclasses.fields(self):
            if field.name != "objects":
                flat[field.name] = getattr(self, field.name)
        return flat

    @staticmethod
    def bounds() -> dict[str, tuple[float, float]]:
        """(low, high) of every flat parameter, in `to_flat` order."""
        result: dict[str, tuple[float, float]] = {}
        for spec in CATALOGUE:
            for parameter in _object_parameters(spec.name):
                result[f"objects.{spec.name}.{parameter}"] = OBJECT_BOUNDS[parameter]
        result.update(PARAMETER_BOUNDS)
        return result

    def replace_flat(self, values: Mapping[str, float]) -> SimAppearance:
        """A new appearance with the named flat parameters changed (unknown names: ValueError)."""
        known = self.bounds()
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(f"unknown SimAppearance parameters {unknown}")
        objects = dict(self.objects)
        top: dict[str, float] = {}
        for name, value in values.items():
            if name.startswith("objects."):
                _, object_name, parameter = name.split(".")
                objects[object_name] = dataclasses.replace(objects[object_name], **{parameter: float(value)})
            else:
                top[name] = int(value) if name in _INTEGER_PARAMETERS else float(value)
        return dataclasses.replace(self, objects=tuple(objects.items()), **top)

    def randomised(self, rng: np.random.Generator, spread: float = 1.0) -> SimAppearance:
        """A domain-randomised variant: every parameter with a `RANDOMISATION` entry moved by a draw
        from `rng` (multiplicative ``log`` spreads: times exp(U(-s, s)); ``add``: plus U(-s, s)), each
        spread scaled by `spread` (0: unchanged), then clipped to its bounds."""
        if spread <= 0:
            return self
        flat = self.to_flat()
        bounds = self.bounds()
        changed: dict[str, float] = {}
        for name, value in flat.items():
            rule = RANDOMISATION.get(name.rsplit(".", 1)[1] if name.startswith("objects.") else name)
            if rule is None:
                continue
            kind, width = rule
            step = rng.uniform(-width * spread, width * spread)
            moved = value * math.exp(step) if kind == "log" else value + step
            low, high = bounds[name]
            changed[name] = float(min(max(moved, low), high))
        return self.replace_flat(changed)

    def to_json(self) -> dict:
        """The flat parameters as a JSON-ready dict."""
        return self.to_flat()

    def aim_depression_deg(self, tilt_deg: float) -> float:
        """Depression angle of the aim point seen from a sonar tilted down by `tilt_deg` (the look's
        grazing angle at the target): the tilt plus `boresight_offset_deg`."""
        return tilt_deg + self.boresight_offset_deg

    @classmethod
    def from_json(cls, data: Mapping[str, float]) -> SimAppearance:
        """The inverse of `to_json`; names left out keep their defaults."""
        return cls().replace_flat(data)


PARAMETER_BOUNDS: dict[str, tuple[float, float]] = {
    "plate_side_m": (0.2, 1.0),
    "plate_top_m": (0.005, 0.3),
    "plate_reflectivity": (0.02, 1.0),
    "plate_texture_db": (0.0, 10.0),
    "plate_texture_length_m": (0.005, 0.2),
    "plate_bounce": (0.0, 1.0),
    "seafloor_reflectivity": (0.005, 1.0),
    "seafloor_bounce": (0.0, 1.0),
    "aim_height_fraction": (0.0, 1.0),
    "boresight_offset_deg": (-7.0, 7.0),
    "heading_offset_deg": (-8.0, 8.0),
    "azimuth_edge_gain_db": (-20.0, 0.0),
    "transmission_gain": (0.0, 1.5),
    "reverberation_gain": (0.0, 1.5),
    "edge_gain": (0.0, 2.0),
    "reverberation_echoes": (0, 16),
    "specular_exponent": (1.0, 400.0),
    "noise_intensity": (0.0, 1e-2),
    "psf_range_bins": (0.0, 3.0),
    "psf_beams": (0.0, 3.0),
    "sidelobe_level_db": (-45.0, -6.0),
    "sidelobe_floor_db": (-60.0, -15.0),
    "speckle_looks": (1, 8),
    "detection_range_bins": (0.0, 3.0),
    "glint_steady_fraction": (0.0, 1.0),
    "gain_db": (-20.0, 20.0),
    "display_floor_db": (-90.0, 0.0),
    "display_range_db": (5.0, 90.0),
    "display_power": (0.0, 1.0),
}
"""Physical range of each scene-wide parameter (the per-object ones are in `OBJECT_BOUNDS`)."""


CALIBRATION_FILE = Path(__file__).parent / "assets" / "aris_calibration.json"
"""The appearance `active-fls calibrate-sim` fitted to the real ARIS training sectors (shipped with
the package; ``active-fls calibrate-sim --out sim/assets/aris_calibration.json`` regenerates it)."""


def load_calibration(path: Path | str = CALIBRATION_FILE) -> SimAppearance:
    """The appearance of a calibration file (``{"appearance": {flat name: value}, ...}``, as
    `calibrate-sim` writes it); every problem is a ValueError naming the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"calibration file {path} does not exist (make one with `active-fls calibrate-sim`)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"calibration file {path} is not readable JSON: {error}") from None
    flat = data.get("appearance") if isinstance(data, dict) else None
    if not isinstance(flat, dict):
        raise ValueError(f"calibration file {path} has no \"appearance\" object")
    try:
        return SimAppearance.from_json(flat)
    except (TypeError, ValueError) as error:
        raise ValueError(f"calibration file {path}: {error}") from None


RANDOMISATION: dict[str, tuple[str, float]] = {
    "reflectivity": ("log", 0.35),
    "specular": ("add", 0.15),
    "transmission": ("log", 0.4),
    "reverberation": ("log", 0.5),
    "crop_width_beams": ("log", 0.1),
    "crop_height_beams": ("log", 0.1),
    "plate_reflectivity": ("log", 0.3),
    "plate_bounce": ("log", 0.5),
    "seafloor_bounce": ("log", 0.5),
    "specular_exponent": ("log", 0.6),
    "psf_range_bins": ("log", 0.3),
    "psf_beams": ("log", 0.25),
    "sidelobe_level_db": ("add", 4.0),
    "sidelobe_floor_db": ("add", 5.0),
    "detection_range_bins": ("log", 0.3),
    "glint_steady_fraction": ("add", 0.3),
    "display_range_db": ("log", 0.15),
    "display_power": ("add", 0.1),
}
"""Domain-randomisation spreads of `SimAppearance.randomised`, by parameter (per-object ones by
their last name part): multiplicative ``log`` (exp(U(-s, s)): 0.35 is about +-3 dB) or additive."""
