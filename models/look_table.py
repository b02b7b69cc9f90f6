"""Precomputed observations: what the CNN and the orientation estimator say about every frame.

Policy training and evaluation read looks from this table instead of running the CNN, so PPO is
not bound by perception speed. For each frame the table holds draw 0 (the clean image) and
draws 1..D (the GUIDE's perturbed condition: random occlusion and jitter, fixed seeds) and
draws D+1..D+K (the occluded-arc condition's look: a rectangle over 40-60% of the object's box,
and jitter). Train
frames carry out-of-fold posteriors (from cross-fitted CNNs that did not see them), test frames
the deployed CNN's posteriors, so belief dynamics in training match those at test time.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.io import atomic_path
from models.splits import PARTITIONS


@dataclass(frozen=True)
class SequenceLooks:
    """Every frame of one (object, crop, pose) turntable sequence."""

    sequence_id: str
    label: int
    azimuth_deg: np.ndarray  # (N,) turntable azimuth of each frame
    partition: np.ndarray  # (N,) int8 index into PARTITIONS
    posterior: np.ndarray  # (N, 1 + D + K, C) calibrated CNN posterior; draw 0 is clean
    orientation_deg: np.ndarray  # (N, 1 + D + K) Radon orientation in [0, 180)
    frame_paths: tuple[str, ...] = ()  # image file per frame (empty for synthetic tables)
    occluded_draws: int = 0  # K: the last K draws are occluded-arc looks

    @property
    def perturbed_draws(self) -> int:
        return self.posterior.shape[1] - 1 - self.occluded_draws

    @property
    def occluded_draw_indices(self) -> range:
        """Draw indices of the occluded-arc looks."""
        return range(1 + self.perturbed_draws, self.posterior.shape[1])

    def frames_in(self, partition: str) -> np.ndarray:
        return np.flatnonzero(self.partition == PARTITIONS.index(partition))


@dataclass(frozen=True)
class LookTable:
    class_names: tuple[str, ...]
    class_prior: np.ndarray  # (C,) class frequencies of the CNN's training frames
    confusion: np.ndarray  # (C, C) P(CNN predicts z | class x) on frames the CNN did not fit
    sequences: tuple[SequenceLooks, ...]
    key: str  # hash of checkpoint + data manifest + settings the table was built from

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def save(self, path: str | os.PathLike) -> None:
        """Write atomically (temporary file in the same folder, then rename)."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "class_prior": self.class_prior,
            "confusion": self.confusion,
        }
        meta = {"class_names": list(self.class_names), "key": self.key, "sequences": []}
        for i, seq in enumerate(self.sequences):
            meta["sequences"].append({"sequence_id": seq.sequence_id, "label": int(seq.label),
                                      "frame_paths": list(seq.frame_paths),
                                      "occluded_draws": int(seq.occluded_draws)})
            for field in ("azimuth_deg", "partition", "posterior", "orientation_deg"):
                arrays[f"{i}/{field}"] = getattr(seq, field)
        arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
        with atomic_path(path, suffix=".npz") as temporary:
            np.savez_compressed(temporary, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LookTable":
        with np.load(path) as data:
            meta = json.loads(bytes(data["meta"]).decode())
            sequences = tuple(
                SequenceLooks(
                    sequence_id=s["sequence_id"],
                    label=s["label"],
                    frame_paths=tuple(s["frame_paths"]),
                    occluded_draws=int(s.get("occluded_draws", 0)),
                    **{f: data[f"{i}/{f}"] for f in ("azimuth_deg", "partition", "posterior", "orientation_deg")},
                )
                for i, s in enumerate(meta["sequences"])
            )
            return cls(
                class_names=tuple(meta["class_names"]),
                class_prior=data["class_prior"],
                confusion=data["confusion"],
                sequences=sequences,
                key=meta["key"],
            )


def confidence_summary(table: LookTable) -> dict:
    """Single-look accuracy and mean top probability of the table's posteriors, per partition
    (``train``: out-of-fold posteriors of the frames training episodes use, cross-fit guard band
    excluded; ``test``: the deployed CNN's) and kind of draw (clean, perturbed, occluded). The
    beliefs PPO trains on transfer to test when the mean top probabilities agree."""
    from models.splits import NO_FOLD, TEST, TRAIN, crossfit_member

    out: dict = {}
    for name, code in (("train", TRAIN), ("test", TEST)):
        rows: dict[str, list] = {"clean": [], "perturbed": [], "occluded": []}
        labels: dict[str, list] = {"clean": [], "perturbed": [], "occluded": []}
        for seq in table.sequences:
            keep = seq.partition == code
            if code == TRAIN:
                keep &= crossfit_member(seq.azimuth_deg) != NO_FOLD
            frames = np.flatnonzero(keep)
            if frames.size == 0:
                continue
            kinds = {"clean": [0], "perturbed": list(range(1, 1 + seq.perturbed_draws)),
                     "occluded": list(seq.occluded_draw_indices)}
            for kind, draws in kinds.items():
                if draws:
                    block = seq.posterior[frames][:, draws].reshape(-1, seq.posterior.shape[-1])
                    rows[kind].append(block)
                    labels[kind].append(np.full(len(block), seq.label))
        out[name] = {}
        for kind in rows:
            if rows[kind]:
                p = np.concatenate(rows[kind])
                y = np.concatenate(labels[kind])
                out[name][kind] = {"looks": int(len(p)), "accuracy": float((p.argmax(1) == y).mean()),
                                   "mean_top_probability": float(p.max(1).mean())}
    return out
