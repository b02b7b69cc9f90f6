"""`active-fls render` (one simulated look, or a sim-versus-real gallery) and `active-fls bench render`.

render   --object can --viewpoint 3 --distance-m 3 --yaw-deg 0 --seed 0 --out DIR
         writes polar.png, fan.png, polar.npy (float32), labels.npy and meta.json, each atomically.
render   --gallery --out DIR
         writes gallery.png: every catalogue object at several viewpoints (on the turntable plate,
         in the real recordings' geometry, cropped like the real crops) beside real turntable
         frames of the same object.
bench render --json FILE
         frames per second of the full render (ray cast, image formation with speckle, fan) for the
         ARIS (with the shipped calibration), wide and DAVE-sized sonars on one thread, and the bare mj_multiRay time for the same
         looks' rays. Runs with OMP/OpenBLAS/MKL thread counts of 1 (it re-runs itself so).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from models.io import write_atomic
from sim.catalogue import CATALOGUE, DEBRIS_NAMES, POSES, STANDING
from agents.commands.common import COUNT, POSITIVE, SEED, SHIPPED, add_calibration, calibrated_appearance, number
from models.protocol import NUM_VIEWPOINTS, VIEWPOINT_RADIUS_M, viewpoint_angle_deg
from sim.mount import DEFAULT_SONAR_TILT_DEG

if TYPE_CHECKING:  # the simulator (MuJoCo) is imported where it renders, so --help stays fast
    from sim.scene import SonarFrame, SonarScene
from sonar_render import PRESETS, label_box

GALLERY_VIEWPOINTS = (0, 2, 4, 6)
GALLERY_REAL_FRAMES = 2
GALLERY_CROP_MARGIN_PX = 12
BENCH_OBJECT = "can"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("render", help="render simulated sonar frames (one look, or a gallery)")
    parser.add_argument("--object", choices=DEBRIS_NAMES, default="can", help="catalogue object to render")
    parser.add_argument("--viewpoint", type=number(int, 0, NUM_VIEWPOINTS - 1), default=0, help="viewpoint index")
    parser.add_argument("--distance-m", type=POSITIVE, default=VIEWPOINT_RADIUS_M,
                        help="radius of the viewpoint circle (the target must fall in the sonar's range window)")
    parser.add_argument("--yaw-deg", type=number(float), default=0.0, help="the object's yaw")
    parser.add_argument("--pose", choices=POSES, default=STANDING)
    parser.add_argument("--on-platform", action="store_true", help="stand the object on the turntable disc")
    parser.add_argument("--sonar", choices=sorted(PRESETS), default="aris", help="sonar preset")
    parser.add_argument("--tilt-deg", type=number(float, 0.0, 90.0, low_open=True, high_open=True),
                        default=DEFAULT_SONAR_TILT_DEG, help="downward tilt of the sonar head")
    parser.add_argument("--seed", type=SEED, default=0, help="seed of the speckle generator")
    add_calibration(parser, what="render the ARIS with (other presets render their own physics defaults)")
    parser.add_argument("--gallery", action="store_true", help="write gallery.png (sim beside real) instead")
    parser.add_argument("--data-dir", default=None, help="real turntable dataset (for --gallery)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.set_defaults(func=run_render)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    parser = bench_subparsers.add_parser("render", help="sonar simulator frames per second (one thread)")
    parser.add_argument("--json", required=True, type=Path, help="where to write the figures")
    parser.add_argument("--frames", type=COUNT, default=100, help="timed frames per sonar preset")
    parser.add_argument("--warmup", type=number(int, 0), default=10, help="untimed frames first")
    parser.add_argument("--repeats", type=COUNT, default=5, help="rounds of --frames timed frames (their medians give the spread)")
    parser.set_defaults(func=run_bench)


# ----- writing files -------------------------------------------------------------------------


def _png_bytes(image: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise ValueError("PNG encoding failed")
    return encoded.tobytes()


def _npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array)
    return buffer.getvalue()


def write_frame(frame: SonarFrame, out_dir: Path) -> None:
    write_atomic(out_dir / "polar.png", _png_bytes(frame.polar_u8))
    write_atomic(out_dir / "fan.png", _png_bytes(frame.fan))
    write_atomic(out_dir / "polar.npy", _npy_bytes(frame.polar.astype(np.float32)))
    write_atomic(out_dir / "labels.npy", _npy_bytes(frame.labels))
    write_atomic(out_dir / "meta.json", json.dumps(frame.meta, indent=2).encode())


# ----- render --------------------------------------------------------------------------------


def run_render(args: argparse.Namespace) -> int:
    from sim.scene import SceneLabel, SonarScene

    config = PRESETS[args.sonar]
    if args.sonar == "aris":
        appearance = calibrated_appearance(args)
        config = appearance.sonar_config(config)
    elif args.calibration in (SHIPPED, "none"):
        appearance = None
    else:
        raise ValueError(f"--calibration {args.calibration}: calibrations are fitted to the ARIS preset, "
                         f"not to --sonar {args.sonar}")
    scene = SonarScene(config, appearance=appearance, sonar_tilt_deg=args.tilt_deg)
    if args.gallery:
        from models.paths import resolve_data_dir

        path = write_gallery(scene, resolve_data_dir(args.data_dir), args.out, np.random.default_rng(args.seed))
        print(f"wrote {path}")
        return 0
    frame = scene.render(
        args.object,
        viewpoint_angle_deg(args.viewpoint),
        args.distance_m,
        args.yaw_deg,
        np.random.default_rng(args.seed),
        pose=args.pose,
        on_platform=args.on_platform,
    )
    if not (frame.labels == SceneLabel.TARGET).any():
        raise ValueError(f"--distance-m {args.distance_m:g} with --tilt-deg {args.tilt_deg:g} puts the {args.object} "
                         f"outside the {args.sonar} sonar's view (range window {config.range_min_m:g}-"
                         f"{config.range_max_m:g} m): nothing of it would be rendered")
    write_frame(frame, args.out)
    print(f"wrote {args.out}/{{polar.png, fan.png, polar.npy, labels.npy, meta.json}}")
    return 0


def _target_crop(frame: SonarFrame) -> np.ndarray:
    from sim.scene import SceneLabel

    """The fan around the target (like the real dataset's object crops), or the whole fan."""
    box = label_box(frame.fan_labels, SceneLabel.TARGET)
    if box is None:
        return frame.fan
    height, width = frame.fan.shape
    m = GALLERY_CROP_MARGIN_PX
    return frame.fan[max(box.row_start - m, 0) : min(box.row_stop + m, height),
                     max(box.col_start - m, 0) : min(box.col_stop + m, width)]


def _real_frames(data_dir: Path, object_name: str, pose: str) -> list[np.ndarray]:
    paths = sorted((data_dir / object_name).glob(f"object-{pose}-frame-*.png"))
    picks = [paths[i * len(paths) // GALLERY_REAL_FRAMES] for i in range(GALLERY_REAL_FRAMES)] if paths else []
    return [cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) for path in picks]


def write_gallery(scene: SonarScene, data_dir: Path, out_dir: Path, rng: np.random.Generator) -> Path:
    """One figure: a row per object, simulated target crops at several viewpoints, then real frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.view_source import SimTarget, turntable_view_source

    columns = len(GALLERY_VIEWPOINTS) + GALLERY_REAL_FRAMES
    figure, axes = plt.subplots(len(CATALOGUE), columns, figsize=(1.6 * columns, 1.6 * len(CATALOGUE)))
    # Sim crops in the real recordings' geometry (on the plate, 2.4 m, 40 deg), cut like the real ones.
    source, distance_m = turntable_view_source(scene.appearance, scene.config)
    for row, spec in enumerate(CATALOGUE):
        pose = spec.real_poses[0]
        for column, viewpoint in enumerate(GALLERY_VIEWPOINTS):
            target = SimTarget(spec.name, pose, distance_m=distance_m, on_platform=True)
            crop = source.view(target, viewpoint_angle_deg(viewpoint), rng).image
            axes[row, column].imshow(crop, cmap="gray", vmin=0, vmax=255)
            if row == 0:
                axes[row, column].set_title(f"sim k={viewpoint}", fontsize=8)
        for offset, real in enumerate(_real_frames(data_dir, spec.name, pose)):
            axes[row, len(GALLERY_VIEWPOINTS) + offset].imshow(real, cmap="gray", vmin=0, vmax=255)
            if row == 0:
                axes[row, len(GALLERY_VIEWPOINTS) + offset].set_title("real", fontsize=8)
        axes[row, 0].set_ylabel(f"{spec.name}\n({pose})", fontsize=7)
    for axis in axes.ravel():
        axis.set_xticks([])
        axis.set_yticks([])
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    path = out_dir / "gallery.png"
    write_atomic(path, buffer.getvalue())
    return path


# ----- bench ---------------------------------------------------------------------------------

BENCH_THREAD_ENV = {
    name: "1"
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                 "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
}
"""Thread-pool sizes the bench runs under. BLAS pools read them once, when numpy loads, so the
bench re-runs itself in a child process with them set unless they already are."""


def _threads_limited() -> bool:
    return all(os.environ.get(name) == value for name, value in BENCH_THREAD_ENV.items())


def _bench_looks(scene: SonarScene, frames: int, warmup: int, clock) -> tuple[list[float], list[float]]:
    """Per look (viewpoints in turn): the full render's seconds, then bare mj_multiRay's for its rays.

    The render aims the caster, so `intersect` right after it casts exactly that look's rays
    (same directions, origin, geom group and excluded body), with the frame's cache state.
    """
    rng = np.random.default_rng(0)
    caster = scene.target_model(BENCH_OBJECT, on_platform=False).caster
    render_s, raycast_s = [], []
    for look in range(warmup + frames):
        viewpoint = viewpoint_angle_deg(look % NUM_VIEWPOINTS)
        start = clock()
        frame = scene.render(BENCH_OBJECT, viewpoint, 3.0, 0.0, rng)
        middle = clock()
        caster.intersect()
        stop = clock()
        if frame.fan.size == 0:
            raise RuntimeError("empty fan")
        if look >= warmup:
            render_s.append(middle - start)
            raycast_s.append(stop - middle)
    return render_s, raycast_s


def run_bench(args: argparse.Namespace) -> int:
    from sim.scene import SonarScene

    """Frames per second per preset, and the ARIS frame time over the bare ray cast of its rays.

    One thread throughout: OpenCV's pool is set to 1 and BLAS pools by the environment (see
    BENCH_THREAD_ENV; the command re-runs itself with them when the caller did not set them).
    Each preset renders `warmup` untimed looks, then `repeats` rounds of `frames` timed looks;
    figures are medians over all timed looks, with the per-round medians beside them as the
    spread. Render and ray cast are timed look by look, interleaved, so a busy machine slows
    both alike. The headline figures are wall-clock; the ``*_cpu`` figures repeat them on this
    thread's CPU clock, which leaves out the time a shared machine's scheduler takes the core
    away (they still include the cache misses a neighbour causes).
    """
    if not _threads_limited():
        command = [sys.executable, "-m", "agents.cli", "bench", "render", "--json", str(args.json),
                   "--frames", str(args.frames), "--warmup", str(args.warmup), "--repeats", str(args.repeats)]
        return subprocess.run(command, env={**os.environ, **BENCH_THREAD_ENV}, check=False).returncode
    cv2.setNumThreads(1)
    results: dict[str, object] = {
        "object": BENCH_OBJECT,
        "frames": args.frames,
        "repeats": args.repeats,
        "threads": {"opencv": cv2.getNumThreads(), **{name: os.environ[name] for name in BENCH_THREAD_ENV}},
    }
    from sim.appearance import load_calibration

    calibrated = load_calibration()  # the ARIS renders as make-synthetic renders it
    for name in ("aris", "wide", "heavy"):
        if name == "aris":
            scene = SonarScene(calibrated.sonar_config(PRESETS[name]), appearance=calibrated)
        else:
            scene = SonarScene(PRESETS[name])
        for clock, suffix in ((time.perf_counter, ""), (time.thread_time, "_cpu")):
            render_s, raycast_s = [], []
            rounds_fps, rounds_ratio = [], []
            for repeat in range(args.repeats):
                frame_times, cast_times = _bench_looks(scene, args.frames, args.warmup if repeat == 0 else 0, clock)
                render_s += frame_times
                raycast_s += cast_times
                rounds_fps.append(round(1.0 / float(np.median(frame_times)), 1))
                rounds_ratio.append(round(float(np.median(frame_times) / np.median(cast_times)), 2))
            frame_ms = 1e3 * float(np.median(render_s))
            raycast_ms = 1e3 * float(np.median(raycast_s))
            results[f"{name}_fps{suffix}"] = round(1e3 / frame_ms, 1)
            results[f"{name}_fps_rounds{suffix}"] = rounds_fps
            results[f"{name}_frame_ms_median{suffix}"] = round(frame_ms, 3)
            results[f"{name}_raycast_ms_median{suffix}"] = round(raycast_ms, 3)
            results[f"{name}_render_to_raycast_ratio{suffix}"] = round(frame_ms / raycast_ms, 2)
            results[f"{name}_render_to_raycast_ratio_rounds{suffix}"] = rounds_ratio
            if name == "aris":
                results[f"raycast_ms_median{suffix}"] = round(raycast_ms, 3)
                results[f"render_to_raycast_ratio{suffix}"] = round(frame_ms / raycast_ms, 2)
        results[f"{name}_rays"] = PRESETS[name].num_rays
    write_atomic(args.json, json.dumps(results, indent=2).encode())
    print(json.dumps(results, indent=2))
    return 0
