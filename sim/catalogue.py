"""The debris catalogue: every object of the real turntable dataset, with its acoustic reflectivity.

Names are the dataset's folder names. The geometry of each object lives in
``sim/assets/fls_scene.xml`` as the body ``debris/<name>``; this table is the one place that says
how strongly each object scatters sound and which poses the real data shows it in.

Reflectivity is the relative backscatter of the surface (0..1, the same unit as
`sonar_render.SonarConfig`'s intensity). The order follows the acoustic impedance contrast with
water: metal highest, glass next, rubber with its steel belts, then thin plastics and cartons.
The overall level is fitted to the real training-sector object crops: at twice these values (the
first release's) rendered objects were brighter and more contrasted than real ones (mean
`sim.crop_statistics` ``object_level`` 0.786 against 0.745, contrast 0.395 against 0.342, median
crop standard deviation 44.8 against 38.2 levels); half brings them to 0.709, 0.328 and 40.6.
The sim-only CNN cannot tell 0.4, 0.5 and 0.6 times the first release's values apart beyond its
fit-to-fit spread; 0.5 is kept because its statistics sit near the real ones and it scored above
the first release's values in every fit (docs/sim2real.md). The plate they stand on is
`sim.appearance.SimAppearance.plate_reflectivity`; the turntable's own entry below is unused.

Transmission is the share of the incident intensity that passes one wall of a hollow object, one
way (so a back wall's echo is weaker by transmission^2 and what lies behind the object by
transmission^4). A wall much thinner than the wavelength (0.5 mm in water at 3 MHz) of a material
close to water's impedance lets most sound through (PET, HDPE, PVC, carton); thin aluminium (a
can's 0.1 mm) passes about a quarter; glass a third; steel walls, cast iron, solid steel and
steel-belted rubber nothing. Reverberation is the intensity ratio of one more round trip between
the walls (the inner reflections of the two walls), which draws the ladder of echoes behind a
glass bottle or a can; it is small where the walls reflect little (plastics).

Specular share: the smoother the surface at the 0.5 mm wavelength, the more of its echo is a glint
from faces that meet the beam square-on and the less a diffuse return from faces seen obliquely.
Real objects' bodies look like the plate they stand on or darker, their edges, ribs and
reverberation ladders bright: mostly specular (0.85 for glass and rigid plastic); the can, the
metal box, forged and cast metal (the wrench, the valve) are rougher and bright all over (a
rougher can took it from 0.0 to 0.65 of its real training-sector frames).

Crop size: the real ``object`` crops are drawn once per sequence; measured over the training
(odd) sectors of each object's real sequences, their width and height in beam widths (pixels
divided by `REAL_BEAM_WIDTH_PX`, the width of ARIS's beam blocks), averaged over poses.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from pathlib import Path

SCENE_PATH = Path(__file__).resolve().parent / "assets" / "fls_scene.xml"
"""The MJCF scene: seafloor, turntable plate, UUV and the geometry of every catalogue object."""


@functools.lru_cache(maxsize=None)
def scene_digest(path: Path = SCENE_PATH) -> str:
    """SHA-256 (16 hex digits) of the scene file: what renders depend on besides their settings, so
    every cache of rendered frames (synthetic sets, calibration trials) is keyed by it too."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


STANDING = "standing"
SIDEWAYS = "sideways"
POSES = (STANDING, SIDEWAYS)
"""The dataset's two poses: standing is the pose modelled in the MJCF; sideways is it rolled 90 deg."""

PLATFORM_NAME = "rotating-platform"
"""The turntable the real data was recorded on; also an object of its own (the empty disc)."""

REAL_BEAM_WIDTH_PX = 2.75
"""Width of one ARIS beam block in the real crops, in pixels (about 65% of horizontally adjacent
pixels are exactly equal, `sonar_render.fan`): the unit of `DebrisSpec.crop_beams`."""

SAND_REFLECTIVITY = 0.2
"""Default seafloor (sandy sediment) reflectivity."""


@dataclasses.dataclass(frozen=True)
class DebrisSpec:
    name: str
    """Dataset folder name; the MJCF body is ``debris/<name>``."""
    material: str
    reflectivity: float
    """Relative acoustic backscatter (0..1)."""
    real_poses: tuple[str, ...]
    """Poses the real dataset has frames of."""
    transmission: float = 0.0
    """One-way intensity transmission through one wall (0: opaque, solid or thick)."""
    reverberation: float = 0.0
    """Intensity ratio of each further round trip between the walls (0: none)."""
    crop_beams: tuple[float, float] = (28.0, 27.0)
    """(width, height) of the real object crops in beam widths (mean over the real poses)."""
    specular: float = 0.7
    """Share of the reflectivity in the specular lobe: smooth metal, glass and plastic high, carton and
    rubber lower (the supports, plate and seafloor, are rough: 0)."""
    on_plate: bool = True
    """The real recordings show the turntable plate under it (the valve's show a dark floor only)."""

    @property
    def body_name(self) -> str:
        return f"debris/{self.name}"


CATALOGUE: tuple[DebrisSpec, ...] = (
    DebrisSpec("brown-glass-bottle", "glass", 0.35, (SIDEWAYS,), 0.35, 0.4, (25.7, 27.5), 0.85),
    DebrisSpec("can", "aluminium", 0.40, (SIDEWAYS, STANDING), 0.25, 0.65, (24.0, 21.0), 0.5),
    DebrisSpec("drink-carton", "laminated carton", 0.225, (SIDEWAYS, STANDING), 0.60, 0.20, (26.5, 24.2), 0.6),
    DebrisSpec("drink-sachet", "plastic foil", 0.25, (SIDEWAYS,), 0.50, 0.20, (21.8, 20.0), 0.6),
    DebrisSpec("glass-bottle", "glass", 0.35, (SIDEWAYS, STANDING), 0.35, 0.4, (29.2, 31.8), 0.85),
    DebrisSpec("glass-jar", "glass", 0.35, (SIDEWAYS, STANDING), 0.35, 0.4, (22.7, 22.2), 0.85),
    DebrisSpec("large-tire", "steel-belted rubber", 0.30, (SIDEWAYS,), 0.0, 0.0, (73.1, 63.6), 0.5),
    DebrisSpec("metal-bottle", "steel", 0.425, (SIDEWAYS,), 0.0, 0.0, (31.1, 26.3), 0.85),
    DebrisSpec("metal-box", "steel", 0.425, (STANDING,), 0.0, 0.0, (30.9, 29.8), 0.6),
    DebrisSpec("plastic-bidon", "HDPE", 0.25, (SIDEWAYS,), 0.60, 0.25, (29.2, 25.6), 0.7),
    DebrisSpec("plastic-bottle", "PET", 0.25, (SIDEWAYS, STANDING), 0.65, 0.3, (30.8, 29.3), 0.85),
    DebrisSpec("plastic-pipe", "PVC", 0.275, (SIDEWAYS,), 0.55, 0.3, (35.5, 34.1), 0.85),
    DebrisSpec("plastic-propeller", "plastic", 0.175, (STANDING,), 0.30, 0.0, (30.4, 29.7), 0.7),
    DebrisSpec("potion-glass-bottle", "glass", 0.35, (SIDEWAYS,), 0.35, 0.4, (25.6, 25.9), 0.85),
    DebrisSpec(PLATFORM_NAME, "aluminium and plastic", 0.60, (STANDING,), 0.0, 0.0, (26.7, 24.6), 0.0),
    DebrisSpec("small-tire", "rubber", 0.25, (STANDING,), 0.0, 0.0, (29.4, 27.6), 0.5),
    DebrisSpec("valve", "cast iron", 0.425, (STANDING,), 0.0, 0.0, (37.6, 38.7), 0.4, False),
    DebrisSpec("wrench", "forged steel", 0.425, (STANDING,), 0.0, 0.0, (38.9, 34.2), 0.3),
)

DEBRIS_NAMES: tuple[str, ...] = tuple(spec.name for spec in CATALOGUE)
_BY_NAME = {spec.name: spec for spec in CATALOGUE}


def debris_spec(name: str) -> DebrisSpec:
    """The catalogue entry for `name`; ValueError listing the valid names otherwise."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown debris object {name!r}; known: {', '.join(DEBRIS_NAMES)}") from None
