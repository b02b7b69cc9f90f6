"""The settings of one synthetic set (:class:`SyntheticConfig`, :class:`Randomisation`), apart from
the renderer so that reading them (the command line's flags) needs no MuJoCo."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from sim.appearance import SimAppearance
from sim.catalogue import DEBRIS_NAMES, debris_spec, scene_digest
from sim.crop import CropSpec
from sonar_render import PRESETS, SonarConfig

TAG_LETTERS = "abcdefghijklmnopqrstuvwxyz"
MAX_DRAWS = len(TAG_LETTERS) ** 2
"""Scene draws per object that two-letter tags can name."""


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """Ranges of the per-draw domain randomisation (uniform unless said otherwise)."""

    distance_m: tuple[float, float] = (1.5, 2.2)
    """Horizontal distance from the sonar to the target (real frames: about 2.4 m slant range, from
    the beam widths a known object spans)."""
    tilt_deg: tuple[float, float] = (30.0, 60.0)
    """Downward tilt of the sonar head. The real frames pin it only loosely: the square plate's range
    extent is 0.74 of its width (about 42 deg if the fan's pixels are square), while the real lying
    objects' short shadows match renders at about 60 deg. Drawing 30-60 instead of 32-46 scored the
    12-draw sim-only CNN 0.408, 0.397 and 0.399 on the real training sectors at seeds 0-2, against
    0.358, 0.393 (that baseline from another machine) and 0.362; test sectors 0.400, 0.387 and 0.396
    against 0.372, 0.362 and 0.363 (docs/sim2real.md)."""
    gain_db: tuple[float, float] = (-3.0, 3.0)
    """Receiver gain change: shifts the 8-bit display window."""
    noise_factor: tuple[float, float] = (0.3, 3.0)
    """Factor on the noise floor (log-uniform)."""
    speckle_looks: tuple[float, float] = (0.7, 2.0)
    """Speckle looks (1 = Rayleigh amplitude; more looks = weaker speckle); incoherent speckle model
    only (the coherent model's looks are the sonar's, fitted to the real plate's speckle)."""
    seafloor_factor: tuple[float, float] = (0.57, 1.83)
    """Factor on the appearance's seafloor backscatter (log-uniform; at the default 0.03 a
    sediment of 0.017-0.055)."""
    object_scale: tuple[float, float] = (0.85, 1.15)
    """Uniform size factor of the object."""
    burial_fraction: tuple[float, float] = (0.0, 0.25)
    """Share of the object's height sunk into the seafloor (objects on the platform are not buried)."""
    platform_probability: float = 0.6
    """Chance that the object stands on the turntable plate rather than on the seafloor (objects the
    real recordings show without the plate, the valve, never stand on it; drawing the others off it
    often enough keeps a dark floor from becoming a cue for those: 0.6 scored 0.022 above 0.85 on
    the real training sectors, 3 seeds, each higher)."""
    appearance_spread: float = 0.0
    """Scale of the per-draw randomisation of the appearance around `SyntheticConfig.appearance`
    (`sim.appearance.SimAppearance.randomised`; 0 keeps the appearance as given). Off by default:
    at 1 the sim-only CNN scored 0.023 lower on the real training sectors (3 seeds, each lower)."""
    range_window_m: float = 0.75
    """The sonar's range window spans the target's slant range +- this."""

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, tuple) and not (len(value) == 2 and value[0] <= value[1]):
                raise ValueError(f"Randomisation.{field.name} must be (low, high) with low <= high, got {value}")
        if not 0.0 <= self.platform_probability <= 1.0:
            raise ValueError(f"platform_probability must lie in [0, 1], got {self.platform_probability}")


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
    """One synthetic dataset (serialised into the manifest; its hash names the set)."""

    per_object: int = 4
    """Scene draws (sequences) per object."""
    frames: int = 64
    """Looks per sequence, evenly over 360 degrees."""
    objects: tuple[str, ...] = DEBRIS_NAMES
    """Catalogue objects to render."""
    sonar: str = "aris"
    """Sonar preset (sonar_render.PRESETS)."""
    fan_width_px: int = 480
    """Fan image width; with the 1.5 m range window this gives about 3 mm pixels and beams about 2.9 px
    wide, like the real crops (2.75 px)."""
    crop: CropSpec = dataclasses.field(default_factory=CropSpec)
    """How looks are cut out around the target."""
    randomisation: Randomisation = dataclasses.field(default_factory=Randomisation)
    """Domain randomisation ranges."""
    appearance: SimAppearance = dataclasses.field(default_factory=SimAppearance)
    """The simulator's appearance parameters (sim/appearance.py) the draws randomise around."""
    sonar_overrides: tuple[tuple[str, Any], ...] = ()
    """(`sonar_render.SonarConfig` field, value) pairs set on the sonar after the appearance's
    parameters: model switches no appearance parameter holds (``("speckle_model", "incoherent")``,
    ``("sidelobe_level_db", None)``); empty by default, and then left out of the JSON, so the
    hashes of sets made before the field existed stay the same."""
    seed: int = 0
    """Seeds every draw and frame."""

    def __post_init__(self) -> None:
        if not 1 <= self.per_object <= MAX_DRAWS:
            raise ValueError(f"per_object must lie in [1, {MAX_DRAWS}], got {self.per_object}")
        if self.frames < 2:
            raise ValueError(f"frames must be >= 2, got {self.frames}")
        if self.sonar not in PRESETS:
            raise ValueError(f"unknown sonar preset {self.sonar!r}; choose one of {sorted(PRESETS)}")
        for name in self.objects:
            debris_spec(name)
        fields = {field.name for field in dataclasses.fields(SonarConfig)}
        unknown = sorted({name for name, _ in self.sonar_overrides} - fields)
        if unknown:
            raise ValueError(f"sonar_overrides names unknown SonarConfig fields {unknown}")
        self.sonar_config(self.appearance)  # SonarConfig validates the values

    def sonar_config(self, appearance: SimAppearance) -> SonarConfig:
        """The preset with `appearance`'s parameters, then `sonar_overrides`, set (a draw's changes
        come on top)."""
        return dataclasses.replace(appearance.sonar_config(PRESETS[self.sonar]), **dict(self.sonar_overrides))

    def to_json(self) -> dict:
        data = dataclasses.asdict(self)
        data["appearance"] = self.appearance.to_json()  # flat named parameters, as calibration fits them
        if self.sonar_overrides:
            data["sonar_overrides"] = [list(pair) for pair in self.sonar_overrides]
        else:
            del data["sonar_overrides"]
        return data

    @classmethod
    def from_json(cls, data: dict) -> "SyntheticConfig":
        """The config a manifest's ``config`` (:meth:`to_json`) was written from."""
        randomisation = {k: tuple(v) if isinstance(v, list) else v for k, v in data["randomisation"].items()}
        return cls(**{**data, "objects": tuple(data["objects"]), "crop": CropSpec(**data["crop"]),
                      "randomisation": Randomisation(**randomisation),
                      "appearance": SimAppearance.from_json(data["appearance"]),
                      "sonar_overrides": tuple(tuple(pair) for pair in data.get("sonar_overrides", ()))})

    @property
    def config_hash(self) -> str:
        """SHA-256 (16 hex digits) of the canonical JSON of the config and of the scene file's digest
        (`sim.catalogue.scene_digest`): a set rendered before an object's geometry changed is not
        taken for one of the new geometry."""
        keyed = {"config": self.to_json(), "scene": scene_digest()}
        return hashlib.sha256(json.dumps(keyed, sort_keys=True).encode()).hexdigest()[:16]
