"""The debris catalogue: every object of the real turntable dataset, with its acoustic reflectivity.

Names are the dataset's folder names. The geometry of each object lives in
``sim/assets/fls_scene.xml`` as the body ``debris/<name>``; this table is the one place that says
how strongly each object scatters sound and which poses the real data shows it in.

Reflectivity is the relative backscatter of the surface (0..1, the same unit as
`sonar_render.SonarConfig`'s intensity). Values follow the acoustic impedance contrast with water:
metal highest, glass next, rubber with its steel belts, then thin plastics and cartons; the
sediment of the seafloor is weaker than any object.
"""

from __future__ import annotations

import dataclasses

STANDING = "standing"
SIDEWAYS = "sideways"
POSES = (STANDING, SIDEWAYS)
"""The dataset's two poses: standing is the pose modelled in the MJCF; sideways is it rolled 90 deg."""

PLATFORM_NAME = "rotating-platform"
"""The turntable the real data was recorded on; also an object of its own (the empty disc)."""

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

    @property
    def body_name(self) -> str:
        return f"debris/{self.name}"


CATALOGUE: tuple[DebrisSpec, ...] = (
    DebrisSpec("brown-glass-bottle", "glass", 0.70, (SIDEWAYS,)),
    DebrisSpec("can", "aluminium", 0.85, (SIDEWAYS, STANDING)),
    DebrisSpec("drink-carton", "laminated carton", 0.40, (SIDEWAYS, STANDING)),
    DebrisSpec("drink-sachet", "plastic foil", 0.35, (SIDEWAYS,)),
    DebrisSpec("glass-bottle", "glass", 0.70, (SIDEWAYS, STANDING)),
    DebrisSpec("glass-jar", "glass", 0.70, (SIDEWAYS, STANDING)),
    DebrisSpec("large-tire", "steel-belted rubber", 0.60, (SIDEWAYS,)),
    DebrisSpec("metal-bottle", "steel", 0.90, (SIDEWAYS,)),
    DebrisSpec("metal-box", "steel", 0.90, (STANDING,)),
    DebrisSpec("plastic-bidon", "HDPE", 0.35, (SIDEWAYS,)),
    DebrisSpec("plastic-bottle", "PET", 0.30, (SIDEWAYS, STANDING)),
    DebrisSpec("plastic-pipe", "PVC", 0.40, (SIDEWAYS,)),
    DebrisSpec("plastic-propeller", "plastic", 0.40, (STANDING,)),
    DebrisSpec("potion-glass-bottle", "glass", 0.70, (SIDEWAYS,)),
    DebrisSpec(PLATFORM_NAME, "aluminium and plastic", 0.60, (STANDING,)),
    DebrisSpec("small-tire", "rubber", 0.50, (STANDING,)),
    DebrisSpec("valve", "cast iron", 0.90, (STANDING,)),
    DebrisSpec("wrench", "steel", 0.90, (STANDING,)),
)

DEBRIS_NAMES: tuple[str, ...] = tuple(spec.name for spec in CATALOGUE)
_BY_NAME = {spec.name: spec for spec in CATALOGUE}


def debris_spec(name: str) -> DebrisSpec:
    """The catalogue entry for `name`; ValueError listing the valid names otherwise."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown debris object {name!r}; known: {', '.join(DEBRIS_NAMES)}") from None
