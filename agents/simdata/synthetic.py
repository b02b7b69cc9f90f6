"""Synthetic turntable datasets rendered by the MuJoCo sonar simulator, in the real dataset's layout.

``DIR/<object>/object-<pose><draw>-frame-NNN.png``: one sequence per object and scene draw, ``frames``
looks over a full circle (frame i at azimuth 360 i / frames, as the reader assumes), each the
target crop of `sim.view_source.SimViewSource`. A draw is a domain-randomised scene (`Randomisation`:
range, tilt, gain, noise and speckle strength, seafloor reflectivity, object scale, burial, on the
turntable or on the seafloor) and gets a two-letter tag (``aa``, ``ab``, ...) after the pose, which
`models.turntable.POSES` lists, so `models.turntable.TurntableDataset` reads the set unchanged.

Determinism and resumption: draw d of object o is drawn from ``default_rng([seed, o, d])`` and the
speckle and crop jitter of its frame i from ``default_rng([seed, o, d, i])``, so a frame's pixels do
not depend on what was rendered before it, nor on which worker rendered it: a set made in one
process and one made on N Ray workers are byte-identical. An interrupted run is resumed by
running it again: the frames already on disk are skipped, every image is written to a temporary
file and renamed into place (never a half-written PNG), ``manifest.json`` (the config, its hash,
every draw's parameters, ``complete``) refuses a folder made with another config, and
``.lock`` keeps a second run out of a folder while one is writing it.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np
from agents.executors import Executor, LocalExecutor
from agents.simdata.config import MAX_DRAWS, TAG_LETTERS, SyntheticConfig
from models.io import LOCK_NAME, exclusive_lock, write_atomic
from sim.catalogue import debris_spec, scene_digest
from sim.scene import SonarScene, TargetLayout
from sim.view_source import SimTarget, SimViewSource

MANIFEST_NAME = "manifest.json"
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
    seafloor_factor: float
    """Factor on the appearance's seafloor backscatter."""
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
    return TAG_LETTERS[index // len(TAG_LETTERS)] + TAG_LETTERS[index % len(TAG_LETTERS)]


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
        seafloor_factor=float(np.exp(rng.uniform(*np.log(r.seafloor_factor)))),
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
    appearance = config.appearance.randomised(np.random.default_rng(draw.appearance_seed),
                                              config.randomisation.appearance_spread)
    slant_m = draw.distance_m / math.cos(math.radians(appearance.aim_depression_deg(draw.tilt_deg)))
    base = config.sonar_config(appearance)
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
                       seafloor_reflectivity=min(appearance.seafloor_reflectivity * draw.seafloor_factor, 1.0),
                       object_scale=draw.object_scale)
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
        "scene_digest": scene_digest(),
        "layout": "<object>/object-<pose><draw tag>-frame-NNN.png; frame i of N at azimuth 360 i / N",
        "sequences": [dataclasses.asdict(d) for d in draws],
        "complete": complete,
    }


def read_manifest(out_dir: Path) -> dict | None:
    path = Path(out_dir) / MANIFEST_NAME
    return json.loads(path.read_text()) if path.is_file() else None


def _missing_frames(config: SyntheticConfig, out_dir: Path, draw: SceneDraw) -> list[int]:
    return [i for i in range(config.frames) if not frame_path(out_dir, draw, i).is_file()]


def render_sequence(shared: tuple[SyntheticConfig, str], key: tuple[int, int]) -> int:
    """The task of one sequence (executor seam): render the frames of draw ``key = (object, draw)``
    that are not on disk yet, each written atomically; returns how many it wrote.

    Idempotent, and its pixels depend only on the config and ``key`` (never on the worker), so a
    task that is retried after its worker died, or run twice, writes the same bytes."""
    config, out_dir = shared
    out_dir = Path(out_dir)
    o, d = key
    draw = sample_draw(config, o, d)
    missing = _missing_frames(config, out_dir, draw)
    if missing:
        # One task is one core (Ray books num_cpus=1 per task): OpenCV's own thread pool would
        # only oversubscribe the machine when tasks run side by side, and does not speed one up.
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            source, target = draw_view_source(config, draw)
            for index in missing:
                view = source.view(target, 360.0 * index / config.frames, np.random.default_rng([config.seed, o, d, index]))
                write_atomic(frame_path(out_dir, draw, index), _png(view.image))
        finally:
            cv2.setNumThreads(threads)
    return len(missing)


def _remove_partial_files(out_dir: Path) -> None:
    """Temporary files of writes that never finished (a worker killed mid-write)."""
    for partial in out_dir.glob("*/.*.tmp"):
        partial.unlink(missing_ok=True)


def _complete(config: SyntheticConfig, out_dir: Path, draws: list) -> bool:
    """Whether `out_dir` holds every frame of `config`'s set under a finished manifest (ValueError
    if its manifest is another config's)."""
    existing = read_manifest(out_dir)
    if existing is not None and existing["config_hash"] != config.config_hash:
        raise ValueError(f"{out_dir} holds a synthetic set of another config (hash {existing['config_hash']}, "
                         f"asked for {config.config_hash}); choose another --out")
    return (existing is not None and existing["complete"]
            and not any(_missing_frames(config, out_dir, draw) for draw in draws))


def generate(config: SyntheticConfig, out_dir: Path, progress: bool = True, executor: Executor | None = None) -> Path:
    """Render (or finish rendering) the dataset into `out_dir`; returns `out_dir`.

    One task per sequence (:func:`render_sequence`) on ``executor`` (default: this process).
    A run that writes holds ``out_dir/.lock`` (`models.io.exclusive_lock`) throughout, so a second
    run into the same folder fails at once instead of mixing its outputs with this one's; a run
    that finds the set complete only reads it and takes no lock.
    Completeness is read from the files, not from the manifest's flag, so a deleted frame is
    rendered again.

    Raises ValueError when `out_dir` holds a manifest of another config, files that are not a
    synthetic set (a real dataset, say: no frames are mixed into it), or another run holds it.
    """
    out_dir = Path(out_dir)
    if (read_manifest(out_dir) is None and out_dir.is_dir()
            and any(p.name != LOCK_NAME for p in out_dir.iterdir())):
        raise ValueError(f"{out_dir} is not empty and holds no synthetic-set {MANIFEST_NAME}; choose an empty "
                         "or new --out")
    keys = [(o, d) for o in range(len(config.objects)) for d in range(config.per_object)]
    draws = [sample_draw(config, o, d) for o, d in keys]
    if _complete(config, out_dir, draws):
        return out_dir  # reading needs no lock: runs that share a finished set may start together
    with exclusive_lock(out_dir / LOCK_NAME):
        if _complete(config, out_dir, draws):
            return out_dir
        _remove_partial_files(out_dir)
        left = [len(_missing_frames(config, out_dir, draw)) for draw in draws]
        write_atomic(out_dir / MANIFEST_NAME, json.dumps(_manifest(config, draws, False), indent=2).encode())
        tasks = [key for key, n in zip(keys, left) if n]
        executor = executor or LocalExecutor()
        executor.map(render_sequence, tasks, shared=(config, str(out_dir)), desc="synthetic frames",
                     weights=[n for n in left if n], unit="frame", initial=len(draws) * config.frames - sum(left),
                     progress=progress)
        _remove_partial_files(out_dir)
        still = sum(len(_missing_frames(config, out_dir, draw)) for draw in draws)
        if still:
            raise RuntimeError(f"{still} frames of {out_dir} were not written; rerun to finish the set")
        write_atomic(out_dir / MANIFEST_NAME, json.dumps(_manifest(config, draws, True), indent=2).encode())
    return out_dir
