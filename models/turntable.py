"""Reader for the real Marine Debris FLS turntable dataset (ARIS Explorer 3000).

Layout: ``<object>/<crop>-<pose>-frame-NNN.png``. One (object, crop, pose) sequence covers one
full turntable rotation; frame i of N is taken to be at azimuth 360*i/N degrees. The reader also
reads synthetic datasets written in the same layout.
"""

from __future__ import annotations

import hashlib
import re
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from models.errors import ActiveFLSError

OBJECTS = (
    "brown-glass-bottle", "can", "drink-carton", "drink-sachet", "glass-bottle", "glass-jar",
    "large-tire", "metal-bottle", "metal-box", "plastic-bidon", "plastic-bottle", "plastic-pipe",
    "plastic-propeller", "potion-glass-bottle", "rotating-platform", "small-tire", "valve", "wrench",
)
EMPTY_PLATFORM = "rotating-platform"
CROPS = ("object", "platform")
REAL_POSES = ("sideways", "standing")
_DRAW_TAGS = tuple(a + b for a in "abcdefghijklmnopqrstuvwxyz" for b in "abcdefghijklmnopqrstuvwxyz")
POSES = tuple(p + d for p in REAL_POSES for d in ("", *_DRAW_TAGS))
"""Poses a file name may carry: the real ones, then synthetic scene draws <pose>aa..zz
(agents/simdata/synthetic.py)."""

# The dataset README's 12 object classes. It lists the bottles as plastic-, metal-, glass- and
# potion-glass-bottle; brown-glass-bottle and glass-jar are not named there and are put with the
# bottles (glass containers of the same size class).
OBJECT_CLASS = {
    "brown-glass-bottle": "bottle", "glass-bottle": "bottle", "glass-jar": "bottle",
    "metal-bottle": "bottle", "plastic-bottle": "bottle", "potion-glass-bottle": "bottle",
    "can": "can", "drink-carton": "carton", "metal-box": "box", "plastic-bidon": "bidon",
    "plastic-pipe": "pipe", "rotating-platform": "platform", "plastic-propeller": "propeller",
    "drink-sachet": "sachet", "large-tire": "tire", "small-tire": "tire", "valve": "valve",
    "wrench": "wrench",
}
MATERIAL = {
    "brown-glass-bottle": "glass", "glass-bottle": "glass", "glass-jar": "glass",
    "potion-glass-bottle": "glass", "metal-bottle": "metal", "can": "metal", "metal-box": "metal",
    "valve": "metal", "wrench": "metal", "plastic-bottle": "plastic", "plastic-bidon": "plastic",
    "plastic-pipe": "plastic", "plastic-propeller": "plastic", "drink-sachet": "plastic",
    "drink-carton": "cardboard", "large-tire": "rubber", "small-tire": "rubber",
    "rotating-platform": "platform",
}
GROUPINGS = ("objects17", "objects18", "classes12", "materials6")
DEFAULT_GROUPING = "objects17"
DEFAULT_CROP = "object"

_FRAME_NAME = re.compile(r"^(?P<crop>[a-z]+)-(?P<pose>[a-z]+)-frame-(?P<index>\d{3,})\.png$")


class DatasetError(ActiveFLSError, ValueError):
    """A problem with the dataset on disk; the message names the file and what is wrong."""


@dataclass(frozen=True)
class Frame:
    path: Path
    object_name: str
    crop: str
    pose: str
    index: int
    count: int  # frames in this sequence

    @property
    def azimuth_deg(self) -> float:
        return 360.0 * self.index / self.count

    @property
    def sequence_id(self) -> str:
        return f"{self.object_name}/{self.crop}-{self.pose}"


def real_pose(pose: str) -> str:
    """The real pose a file name's pose stands for (a synthetic draw's ``sidewaysab`` -> ``sideways``)."""
    for name in REAL_POSES:
        if pose.startswith(name):
            return name
    raise ValueError(f"unknown pose {pose!r} (expected one of {REAL_POSES}, optionally with a draw tag)")


def label_of(object_name: str, grouping: str) -> str:
    if grouping in ("objects17", "objects18"):
        return object_name
    if grouping == "classes12":
        return OBJECT_CLASS[object_name]
    if grouping == "materials6":
        return MATERIAL[object_name]
    raise ValueError(f"unknown grouping {grouping!r}; choose one of {GROUPINGS}")


MAX_PROBLEMS_SHOWN = 10
"""Problems a DatasetError lists before it says how many more there are."""
MIN_SIDE_PX, MAX_SIDE_PX, MAX_ASPECT = 8, 2048, 8.0
"""What can be a sonar crop: real ARIS crops are 48-226 px a side; anything else is refused
before it is decoded (a small PNG can decode to gigabytes)."""
SYNTHETIC_MANIFEST = "manifest.json"
"""A synthetic set's manifest at its root (agents/simdata/synthetic.py); such a set may hold
objects outside OBJECTS."""
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _fail_on(problems: list[str], root: Path) -> None:
    if problems:
        shown = "\n  ".join(problems[:MAX_PROBLEMS_SHOWN])
        more = len(problems) - MAX_PROBLEMS_SHOWN
        raise DatasetError(f"{root}: {len(problems)} problem(s) in the dataset:\n  {shown}"
                           + (f"\n  ... and {more} more" if more > 0 else ""))


def scan_sequences(root: Path, crop: str = DEFAULT_CROP) -> dict[str, list[Frame]]:
    """Every sequence of one crop, frames in order. Every problem is collected first (an unknown
    object folder, a malformed file name, an unknown pose, two files with one frame number, a
    gap in the numbers) and reported together in one DatasetError (the first few, then a count)."""
    root = Path(root)
    if crop not in CROPS:
        raise ValueError(f"unknown crop {crop!r}; choose one of {CROPS}")
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder does not exist")
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    if not folders:
        raise DatasetError(f"{root}: no object folders found")
    synthetic = (root / SYNTHETIC_MANIFEST).is_file()
    problems: list[str] = []
    indices: dict[tuple[str, str], dict[int, Path]] = defaultdict(dict)
    for folder in folders:
        if folder.name not in OBJECTS and not synthetic:
            problems.append(f"{folder.name}/: not an object of the dataset (known: {', '.join(OBJECTS)})")
            continue
        for path in sorted(folder.glob("*.png")):
            match = _FRAME_NAME.match(path.name)
            if match is None:
                problems.append(f"{folder.name}/{path.name}: file name is not <crop>-<pose>-frame-NNN.png")
                continue
            if match["crop"] != crop:
                continue
            if match["pose"] not in POSES:
                problems.append(f"{folder.name}/{path.name}: unknown pose {match['pose']!r} (expected sideways or "
                                "standing, in synthetic sets followed by a two-letter draw tag)")
                continue
            seen = indices[(folder.name, match["pose"])]
            index = int(match["index"])
            if index in seen:
                problems.append(f"{folder.name}/{path.name}: frame {index} also in {seen[index].name}")
                continue
            seen[index] = path
    sequences: dict[str, list[Frame]] = {}
    for (object_name, pose), by_index in sorted(indices.items()):
        count = len(by_index)
        missing = sorted(set(range(count)) - set(by_index))
        if missing:
            problems.append(f"{object_name}/: {crop}-{pose} has a gap in frame numbers "
                            f"(frame {missing[0]:03d} missing of 0..{max(by_index):03d})")
            continue
        frames = [Frame(by_index[i], object_name, crop, pose, i, count) for i in range(count)]
        sequences[frames[0].sequence_id] = frames
    _fail_on(problems, root)
    if not sequences:
        raise DatasetError(f"{root}: no {crop}-crop frames found")
    return sequences


def _check_png_size(path: Path, header: bytes) -> None:
    """Refuse a PNG whose declared size cannot be a sonar crop, before decoding it."""
    if len(header) < 24 or header[12:16] != b"IHDR":
        raise DatasetError(f"{path}: not a readable PNG (no image header)")
    width, height = int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")
    _check_shape(path, height, width)


def _check_shape(path: Path, height: int, width: int) -> None:
    if not (MIN_SIDE_PX <= min(height, width) and max(height, width) <= MAX_SIDE_PX
            and max(height, width) <= MAX_ASPECT * min(height, width)):
        raise DatasetError(f"{path}: {width} x {height} px cannot be a sonar crop (sides {MIN_SIDE_PX}-{MAX_SIDE_PX} "
                           f"px, aspect at most {MAX_ASPECT:g})")


def read_gray(path: Path) -> np.ndarray:
    """Read an image as 8-bit grayscale; DatasetError naming the file when it is missing, empty,
    corrupt, or of a size no sonar crop has (checked on the PNG header, before decoding)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: image file does not exist")
    if path.stat().st_size == 0:
        raise DatasetError(f"{path}: image file is empty (0 bytes)")
    with path.open("rb") as handle:
        header = handle.read(24)
    if header.startswith(_PNG_SIGNATURE):
        _check_png_size(path, header)
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise DatasetError(f"{path}: not a readable image (corrupt or not a PNG)")
    _check_shape(path, *image.shape[:2])
    return image


@dataclass(frozen=True)
class Task:
    """Which frames and labels a model is trained on: a grouping of objects and a crop."""

    grouping: str = DEFAULT_GROUPING
    crop: str = DEFAULT_CROP

    def __post_init__(self) -> None:
        if self.grouping not in GROUPINGS:
            raise ValueError(f"unknown grouping {self.grouping!r}; choose one of {GROUPINGS}")
        if self.crop not in CROPS:
            raise ValueError(f"unknown crop {self.crop!r}; choose one of {CROPS}")

    def includes(self, object_name: str) -> bool:
        return not (self.grouping == "objects17" and object_name == EMPTY_PLATFORM)


@dataclass(frozen=True)
class TurntableDataset:
    root: Path
    task: Task
    sequences: dict[str, list[Frame]]
    class_names: tuple[str, ...]

    @classmethod
    def open(cls, root: Path, task: Task | None = None) -> "TurntableDataset":
        task = task if task is not None else Task()
        sequences = {sid: frames for sid, frames in scan_sequences(root, task.crop).items()
                     if task.includes(frames[0].object_name)}
        names = sorted({label_of(f[0].object_name, task.grouping) for f in sequences.values()})
        return cls(Path(root), task, sequences, tuple(names))

    def label(self, frame: Frame) -> int:
        return self.class_names.index(label_of(frame.object_name, self.task.grouping))

    @property
    def frames(self) -> list[Frame]:
        return [f for frames in self.sequences.values() for f in frames]

    def manifest_hash(self) -> str:
        """SHA-256 over the task and every frame's relative path and bytes (identifies the data a
        checkpoint was trained on)."""
        digest = hashlib.sha256(f"{self.task.grouping}|{self.task.crop}".encode())
        for frame in self.frames:
            digest.update(str(frame.path.relative_to(self.root)).encode())
            digest.update(frame.path.read_bytes())
        return digest.hexdigest()[:16]
