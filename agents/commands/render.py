"""`active-fls render` (one simulated look, or a sim-versus-real gallery) and `active-fls bench render`.

render   --object can --viewpoint 3 --distance-m 3 --yaw-deg 0 --seed 0 --out DIR
         writes polar.png, fan.png, polar.npy (float32), labels.npy and meta.json, each atomically.
render   --gallery --out DIR
         writes gallery.png: every catalogue object at several viewpoints beside real turntable
         frames of the same object.
bench render --json FILE
         frames per second of the full render (ray cast, image formation with speckle, fan) for the
         ARIS, wide and DAVE-sized sonars on one thread, and the bare mj_multiRay time for ARIS.
"""

from __future__ import annotations

import argparse
import io
import itertools
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from sim.catalogue import CATALOGUE, DEBRIS_NAMES, POSES, STANDING
from sim.scene import NUM_VIEWPOINTS, SceneLabel, SonarFrame, SonarScene, viewpoint_angle_deg
from sonar_render import PRESETS, label_box

GALLERY_VIEWPOINTS = (0, 2, 4, 6)
GALLERY_REAL_FRAMES = 2
GALLERY_CROP_MARGIN_PX = 12
BENCH_OBJECT = "can"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("render", help="render simulated sonar frames (one look, or a gallery)")
    parser.add_argument("--object", choices=DEBRIS_NAMES, default="can", help="catalogue object to render")
    parser.add_argument("--viewpoint", type=int, default=0, help=f"viewpoint index 0..{NUM_VIEWPOINTS - 1}")
    parser.add_argument("--distance-m", type=float, default=3.0, help="radius of the viewpoint circle")
    parser.add_argument("--yaw-deg", type=float, default=0.0, help="the object's yaw")
    parser.add_argument("--pose", choices=POSES, default=STANDING)
    parser.add_argument("--on-platform", action="store_true", help="stand the object on the turntable disc")
    parser.add_argument("--sonar", choices=sorted(PRESETS), default="aris", help="sonar preset")
    parser.add_argument("--tilt-deg", type=float, default=20.0, help="downward tilt of the sonar head")
    parser.add_argument("--seed", type=int, default=0, help="seed of the speckle generator")
    parser.add_argument("--gallery", action="store_true", help="write gallery.png (sim beside real) instead")
    parser.add_argument("--data-dir", default=None, help="real turntable dataset (for --gallery)")
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.set_defaults(func=run_render)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    parser = bench_subparsers.add_parser("render", help="sonar simulator frames per second (one thread)")
    parser.add_argument("--json", required=True, type=Path, help="where to write the figures")
    parser.add_argument("--frames", type=int, default=100, help="timed frames per sonar preset")
    parser.add_argument("--warmup", type=int, default=10, help="untimed frames first")
    parser.set_defaults(func=run_bench)


# ----- writing files -------------------------------------------------------------------------


def write_atomically(path: Path, payload: bytes) -> None:
    """Write to a temporary file in the same folder, then rename over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(payload)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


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
    write_atomically(out_dir / "polar.png", _png_bytes(frame.polar_u8))
    write_atomically(out_dir / "fan.png", _png_bytes(frame.fan))
    write_atomically(out_dir / "polar.npy", _npy_bytes(frame.polar.astype(np.float32)))
    write_atomically(out_dir / "labels.npy", _npy_bytes(frame.labels))
    write_atomically(out_dir / "meta.json", json.dumps(frame.meta, indent=2).encode())


# ----- render --------------------------------------------------------------------------------


def run_render(args: argparse.Namespace) -> int:
    config = PRESETS[args.sonar]
    scene = SonarScene(config, sonar_tilt_deg=args.tilt_deg)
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
    write_frame(frame, args.out)
    print(f"wrote {args.out}/{{polar.png, fan.png, polar.npy, labels.npy, meta.json}}")
    return 0


def _target_crop(frame: SonarFrame) -> np.ndarray:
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

    columns = len(GALLERY_VIEWPOINTS) + GALLERY_REAL_FRAMES
    figure, axes = plt.subplots(len(CATALOGUE), columns, figsize=(1.6 * columns, 1.6 * len(CATALOGUE)))
    for row, spec in enumerate(CATALOGUE):
        pose = spec.real_poses[0]
        for column, viewpoint in enumerate(GALLERY_VIEWPOINTS):
            frame = scene.render(spec.name, viewpoint_angle_deg(viewpoint), 3.0, 0.0, rng, pose=pose)
            axes[row, column].imshow(_target_crop(frame), cmap="gray", vmin=0, vmax=255)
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
    write_atomically(path, buffer.getvalue())
    return path


# ----- bench ---------------------------------------------------------------------------------


def _median_ms(action, frames: int, warmup: int) -> float:
    for _ in range(warmup):
        action()
    times = []
    for _ in range(frames):
        start = time.perf_counter()
        action()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def _frame_ms(scene: SonarScene, frames: int, warmup: int) -> float:
    rng = np.random.default_rng(0)
    looks = itertools.count()

    def render_one() -> None:
        k = next(looks)
        scene.render(BENCH_OBJECT, viewpoint_angle_deg(k % NUM_VIEWPOINTS), 3.0, 0.0, rng)

    return _median_ms(render_one, frames, warmup)


def run_bench(args: argparse.Namespace) -> int:
    cv2.setNumThreads(1)
    results: dict[str, float | int | str] = {"object": BENCH_OBJECT, "frames": args.frames}
    for name in ("aris", "wide", "heavy"):
        scene = SonarScene(PRESETS[name])
        frame_ms = _frame_ms(scene, args.frames, args.warmup)
        results[f"{name}_fps"] = round(1e3 / frame_ms, 1)
        results[f"{name}_frame_ms_median"] = round(frame_ms, 3)
        results[f"{name}_rays"] = PRESETS[name].num_rays
        if name == "aris":
            scene.place(BENCH_OBJECT, viewpoint_angle_deg(0), 3.0, 0.0)
            target = scene.target_model(BENCH_OBJECT, on_platform=False)
            target.caster.aim(target.physics.sonar_position, target.physics.sonar_rotation)
            raycast_ms = _median_ms(target.caster.intersect, args.frames, args.warmup)
            results["raycast_ms_median"] = round(raycast_ms, 3)
            results["render_to_raycast_ratio"] = round(frame_ms / raycast_ms, 2)
    write_atomically(args.json, json.dumps(results, indent=2).encode())
    print(json.dumps(results, indent=2))
    return 0
