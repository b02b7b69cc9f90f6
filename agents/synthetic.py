"""Synthetic turntable datasets rendered by the MuJoCo sonar simulator, in the real dataset's layout.

``DIR/<object>/object-<pose><draw>-frame-NNN.png``: one sequence per object and scene draw, ``frames``
looks over a full circle (frame i at azimuth 360 i / frames, as the reader assumes), each the
target crop of `sim.view_source.SimViewSource`. A draw is a domain-randomised scene (`Randomisation`:
range, tilt, gain, noise and speckle strength, seafloor reflectivity, object scale, burial, on the
turntable or on the seafloor) and gets a two-letter tag (``aa``, ``ab``, ...) after the pose, which
`models.turntable.POSES` lists, so `models.turntable.TurntableDataset` reads the set unchanged.

Determinism and resumption: draw d of object o is drawn from ``default_rng([seed, o, d])`` and the
speckle and crop jitter of its frame i from ``default_rng([seed, o, d, i])``, so a frame's pixels do
not depend on what was rendered before it. An interrupted run is resumed by running it again: the
frames already on disk are skipped, every image is written to a temporary file and renamed into
place (never a half-written PNG), and ``manifest.json`` (the config, its hash, every draw's
parameters, ``complete``) refuses a folder made with another config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from models.atomic_file import write_atomic
from sim.appearance import SimAppearance
from sim.catalogue import DEBRIS_NAMES, debris_spec
from sim.scene import SonarScene, TargetLayout
from sim.view_source import CropSpec, SimTarget, SimViewSource
from sonar_render import PRESETS

MANIFEST_NAME = "manifest.json"
_TAG_LETTERS = "abcdefghijklmnopqrstuvwxyz"
MAX_DRAWS = len(_TAG_LETTERS) ** 2
"""Scene draws per object that two-letter tags can name."""


@dataclasses.dataclass(frozen=True)
class Randomisation:
    """Ranges of the per-draw domain randomisation (uniform unless said otherwise)."""

    distance_m: tuple[float, float] = (1.5, 2.2)
    """Horizontal distance from the sonar to the target (real frames: about 2.4 m slant range, from
    the beam widths a known object spans)."""
    tilt_deg: tuple[float, float] = (32.0, 46.0)
    """Downward tilt of the sonar head (real frames: the square plate's range extent is 0.74 of its
    width, a grazing angle of about 42 deg)."""
    gain_db: tuple[float, float] = (-3.0, 3.0)
    """Receiver gain change: shifts the 8-bit display window."""
    noise_factor: tuple[float, float] = (0.3, 3.0)
    """Factor on the noise floor (log-uniform)."""
    speckle_looks: tuple[float, float] = (0.7, 2.0)
    """Speckle looks (1 = Rayleigh amplitude; more looks = weaker speckle); incoherent speckle model
    only (the coherent model's looks are the sonar's, fitted to the real plate's speckle)."""
    seafloor_reflectivity: tuple[float, float] = (0.017, 0.055)
    """Backscatter of the sediment."""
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

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @property
    def config_hash(self) -> str:
        """SHA-256 (16 hex digits) of the canonical JSON of the config."""
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode()).hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class SceneDraw:
    """The randomised scene of one sequence."""

    object_name: str
    pose: str
    """The object's pose (standing or sideways)."""
    tag: str
    """Two-letter draw tag appended to the pose in file names."""
    distance_m: float
    tilt_deg: float
    gain_db: float
    noise_factor: float
    speckle_looks: float
    seafloor_reflectivity: float
    object_scale: float
    burial_fraction: float
    on_platform: bool
    yaw_deg: float
    target_offset_m: tuple[float, float]
    altitude_change_m: float
    appearance_seed: int = 0
    """Seeds the draw's randomised appearance."""

    @property
    def file_pose(self) -> str:
        return f"{self.pose}{self.tag}"


def draw_tag(index: int) -> str:
    """Two-letter tag of draw `index` (0 -> aa, 1 -> ab, ...)."""
    if not 0 <= index < MAX_DRAWS:
        raise ValueError(f"draw index must lie in [0, {MAX_DRAWS}), got {index}")
    return _TAG_LETTERS[index // len(_TAG_LETTERS)] + _TAG_LETTERS[index % len(_TAG_LETTERS)]


def sample_draw(config: SyntheticConfig, object_index: int, draw: int) -> SceneDraw:
    """Draw `draw` of object `object_index`, from ``default_rng([seed, object_index, draw])``."""
    rng = np.random.default_rng([config.seed, object_index, draw])
    r = config.randomisation
    name = config.objects[object_index]
    spec = debris_spec(name)
    uniform = lambda bounds: float(rng.uniform(*bounds))  # noqa: E731 - local shorthand
    pose = spec.real_poses[int(rng.integers(len(spec.real_poses)))]
    on_platform = bool(rng.random() < r.platform_probability) and spec.on_plate
    return SceneDraw(
        object_name=name,
        pose=pose,
        tag=draw_tag(draw),
        distance_m=uniform(r.distance_m),
        tilt_deg=uniform(r.tilt_deg),
        gain_db=uniform(r.gain_db),
        noise_factor=float(np.exp(rng.uniform(*np.log(r.noise_factor)))),
        speckle_looks=uniform(r.speckle_looks),
        seafloor_reflectivity=uniform(r.seafloor_reflectivity),
        object_scale=uniform(r.object_scale),
        burial_fraction=0.0 if on_platform else uniform(r.burial_fraction),
        on_platform=on_platform,
        yaw_deg=uniform((0.0, 360.0)),
        target_offset_m=(float(rng.normal(0.0, 0.03)), float(rng.normal(0.0, 0.03))),
        altitude_change_m=uniform((-0.05, 0.05)),
        appearance_seed=int(rng.integers(2**31)),
    )


def draw_view_source(config: SyntheticConfig, draw: SceneDraw) -> tuple[SimViewSource, SimTarget]:
    """The view source (sonar and scene of the draw) and the target it looks at."""
    slant_m = draw.distance_m / math.cos(math.radians(draw.tilt_deg))
    appearance = config.appearance.randomised(np.random.default_rng(draw.appearance_seed),
                                              config.randomisation.appearance_spread)
    base = appearance.sonar_config(PRESETS[config.sonar])
    window = config.randomisation.range_window_m
    sonar = dataclasses.replace(
        base,
        range_min_m=max(slant_m - window, 0.1),
        range_max_m=slant_m + window,
        fan_width_px=config.fan_width_px,
        display_floor_db=base.display_floor_db - draw.gain_db,
        noise_intensity=base.noise_intensity * draw.noise_factor,
        speckle_looks=draw.speckle_looks if base.speckle_model == "incoherent" else base.speckle_looks,
    )
    scene = SonarScene(sonar, appearance=appearance, sonar_tilt_deg=draw.tilt_deg,
                       seafloor_reflectivity=draw.seafloor_reflectivity, object_scale=draw.object_scale)
    physics = scene.target_model(draw.object_name, draw.on_platform).physics
    burial_m = draw.burial_fraction * physics.debris_height_m(draw.object_name, draw.pose)
    target = SimTarget(draw.object_name, draw.pose,
                       TargetLayout(draw.yaw_deg, draw.target_offset_m, draw.altitude_change_m),
                       distance_m=draw.distance_m, on_platform=draw.on_platform, burial_m=burial_m)
    return SimViewSource(scene, config.crop), target


def frame_path(out_dir: Path, draw: SceneDraw, index: int) -> Path:
    return Path(out_dir) / draw.object_name / f"object-{draw.file_pose}-frame-{index:03d}.png"


def _png(image: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("PNG encoding failed")
    return encoded.tobytes()


def _manifest(config: SyntheticConfig, draws: list[SceneDraw], complete: bool) -> dict:
    return {
        "config": config.to_json(),
        "config_hash": config.config_hash,
        "layout": "<object>/object-<pose><draw tag>-frame-NNN.png; frame i of N at azimuth 360 i / N",
        "sequences": [dataclasses.asdict(d) for d in draws],
        "complete": complete,
    }


def read_manifest(out_dir: Path) -> dict | None:
    path = Path(out_dir) / MANIFEST_NAME
    return json.loads(path.read_text()) if path.is_file() else None


def generate(config: SyntheticConfig, out_dir: Path, progress: bool = True) -> Path:
    """Render (or finish rendering) the dataset into `out_dir`; returns `out_dir`.

    Raises ValueError when `out_dir` holds a manifest of another config.
    """
    out_dir = Path(out_dir)
    existing = read_manifest(out_dir)
    if existing is not None and existing["config_hash"] != config.config_hash:
        raise ValueError(f"{out_dir} holds a synthetic set of another config (hash {existing['config_hash']}, "
                         f"asked for {config.config_hash}); choose another --out")
    if existing is not None and existing["complete"]:
        return out_dir
    keys = [(o, d) for o in range(len(config.objects)) for d in range(config.per_object)]
    draws = [sample_draw(config, o, d) for o, d in keys]
    write_atomic(out_dir / MANIFEST_NAME, json.dumps(_manifest(config, draws, False), indent=2).encode())
    total = len(draws) * config.frames
    with tqdm(total=total, desc="synthetic frames", disable=not progress) as bar:
        for (o, d), draw in zip(keys, draws):
            missing = [i for i in range(config.frames) if not frame_path(out_dir, draw, i).is_file()]
            bar.update(config.frames - len(missing))
            if not missing:
                continue
            source, target = draw_view_source(config, draw)
            for index in missing:
                view = source.view(target, 360.0 * index / config.frames, np.random.default_rng([config.seed, o, d, index]))
                write_atomic(frame_path(out_dir, draw, index), _png(view.image))
                bar.update(1)
    write_atomic(out_dir / MANIFEST_NAME, json.dumps(_manifest(config, draws, True), indent=2).encode())
    return out_dir
