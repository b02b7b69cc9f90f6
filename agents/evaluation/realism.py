"""The realism report: how far a synthetic set's crops are from the real ones, per object.

Views of one question (``active-fls realism``), written to ``realism.json``, ``realism.png`` and
``realism_views.png``:

- crop statistics (`sim.crop_statistics`): per object, the mean and spread of each statistic over
  the real training-sector crops and over the synthetic set's crops, side by side, and their
  standardised distance (in units of the real spread); crop sizes also in beam widths
  (`sim.catalogue.REAL_BEAM_WIDTH_PX`, the real crops' beam; the synthetic fan's beams are made
  about as wide, `agents.simdata.config.SyntheticConfig.fan_width_px`).
- a domain classifier: the recogniser's CNN architecture (`models.cnn.SonarCNN`, narrower),
  trained to tell real from synthetic crops after the recogniser's own
  `models.preprocess.preprocess`, scored by its held-out ROC AUC (0.5: it cannot tell them
  apart; 1: it always can). No re-crop or occlusion augmentation, so any difference it can find
  counts against the simulator. Beside it, a linear probe per cue family
  (`agents.evaluation.domain_cues`: levels, spectrum, speckle grain, edges, range and bearing
  profiles, coarse layout) on the same parts says by what the domains differ.
- per object, the mean view of each domain (:func:`mean_views`): where the crops are bright or
  dark on average.
- optionally (``--recogniser``), a recogniser trained on real frames labelling the synthetic crops
  (:func:`recogniser_transfer`): which rendered objects carry the cues it learnt from the real
  sonar, and what the others look like to it.

Honesty of the held-out AUC: both domains are split in two parts by runs of neighbouring frames,
never by single frames (neighbours look nearly identical). Real: the training sectors of every
sequence alternate between the parts (sectors 1, 5, 9, 13 and 3, 7, 11, 15 of
`models.splits`), so a held-out frame is at least a test sector (22.5 degrees) from any training
frame. Synthetic: whole rendered sequences (scene draws) alternate between the parts. A classifier
is fitted on each part and scores the other; each AUC is the mean over the two folds. Every fold
trains on the same number of crops per object from each domain (the larger side subsampled,
seeded), so neither the domains' sizes nor their object mix is a cue, and the overall AUC weights
every object equally on each side. Only real training-sector frames are ever read
(`models.splits.sector_partition`): the test sectors stay untouched for evaluation.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from agents.evaluation.domain_cues import FAMILY_DESCRIPTIONS, cue_features, probe_scores
from agents.evaluation.realism_config import RealismConfig
from models.calibration import softmax
from models.cnn import CNNCheckpoint
from models.cnn_train_config import CNNTrainConfig
from models.io import ensure_writable_dir, write_atomic
from models.paths import cnn_checkpoint
from models.preprocess import preprocess
from models.splits import TRAIN, sector_index, sector_partition
from models.threads import set_torch_threads
from models.train_cnn import FrameSet, fit, predict_logits
from models.turntable import (SYNTHETIC_MANIFEST, DatasetError, Frame, Task, TurntableDataset, label_of, read_gray,
                              real_pose)
from sim.catalogue import REAL_BEAM_WIDTH_PX
from sim.crop_statistics import STATISTICS, crop_statistics, standardised_distance, summarise

REPORT_NAME = "realism.json"
FIGURE_NAME = "realism.png"
VIEWS_FIGURE_NAME = "realism_views.png"
GROUPING = "objects18"
"""Every object folder, the empty turntable included (the synthetic set renders it too)."""
REAL, SIM = 0, 1
"""Domain labels of the classifier; its score is the evidence for SIM."""
PARTS = 2
"""Held-out parts (folds) of each domain."""
BEAM_SIZES = {"width_beams": "width_px", "height_beams": "height_px"}
"""Crop sizes in beam widths, derived from the pixel sizes of `sim.crop_statistics`."""
REPORTED_STATISTICS = (*(name for name in STATISTICS if name not in BEAM_SIZES.values()), *BEAM_SIZES)
"""What the figure shows per object: the crop statistics, crop sizes in beams."""
AUC_TARGET = 0.80
"""Held-out AUC the simulator should stay at or under to count as realistic enough."""


def _read(frames: list[Frame], parts: list[int], sequences: list[int], objects: list[str], desc: str) -> FrameSet:
    """Decode ``frames`` (and only those), with a progress bar. Labels index ``objects``; ``fold``
    is the held-out part; every crop is used (partition TRAIN)."""
    images = [read_gray(frame.path) for frame in tqdm(frames, desc=desc, unit="crop", leave=False)]
    return FrameSet(images, np.array([objects.index(f.object_name) for f in frames], dtype=np.int64),
                    np.array([f.azimuth_deg for f in frames], dtype=np.float64), np.array(sequences, dtype=np.int64),
                    np.full(len(frames), TRAIN, dtype=np.int8), np.array(parts, dtype=np.int8),
                    [str(f.path) for f in frames], [real_pose(f.pose) for f in frames])


def read_synthetic_manifest(sim_dir: Path) -> dict:
    """The manifest of a finished synthetic set; DatasetError saying what is wrong otherwise."""
    sim_dir = Path(sim_dir)
    if not sim_dir.is_dir():
        raise DatasetError(f"{sim_dir}: synthetic set folder does not exist")
    path = sim_dir / SYNTHETIC_MANIFEST
    if not path.is_file():
        raise DatasetError(f"{sim_dir}: not a synthetic set (no {SYNTHETIC_MANIFEST}; make one with "
                           "`active-fls make-synthetic`)")
    try:
        manifest = json.loads(path.read_text())
    except ValueError as error:
        raise DatasetError(f"{path}: not a readable synthetic-set manifest ({error})") from None
    if not isinstance(manifest, dict) or not {"config_hash", "complete"} <= set(manifest):
        raise DatasetError(f"{path}: not a synthetic-set manifest (no config_hash and complete)")
    if not manifest["complete"]:
        raise DatasetError(f"{sim_dir}: the synthetic set is unfinished; rerun the same `active-fls make-synthetic` "
                           "to finish it")
    return manifest


def read_synthetic_crops(sim_dir: Path) -> tuple[FrameSet, list[str], str]:
    """Every crop of the synthetic set, the sequences of each object alternating between the
    parts; its objects (sorted; the crops' labels index them); and the set's manifest hash
    (`models.turntable.TurntableDataset.manifest_hash`)."""
    dataset = TurntableDataset.open(sim_dir, Task(GROUPING))
    objects = sorted({run[0].object_name for run in dataset.sequences.values()})
    frames, parts, sequences, runs = [], [], [], Counter()
    for s, run in enumerate(dataset.sequences.values()):
        frames += run
        parts += [runs[run[0].object_name] % PARTS] * len(run)
        sequences += [s] * len(run)
        runs[run[0].object_name] += 1
    too_few = sorted(name for name, count in runs.items() if count < PARTS)
    if too_few:
        raise DatasetError(f"{sim_dir}: {', '.join(too_few)} rendered in fewer than {PARTS} sequences; the domain "
                           f"classifier holds out whole sequences (make-synthetic --per-object {PARTS} or more)")
    return _read(frames, parts, sequences, objects, "synthetic crops"), objects, dataset.manifest_hash()


def read_real_training_crops(data_dir: Path, objects: list[str]) -> FrameSet:
    """The real crops of ``objects`` in the training sectors, and no others: a frame outside them
    is never opened. Alternate training sectors of each sequence form the two parts."""
    data_dir = Path(data_dir)
    if (data_dir / SYNTHETIC_MANIFEST).is_file():
        raise DatasetError(f"{data_dir}: holds a synthetic set ({SYNTHETIC_MANIFEST}), not the real dataset")
    dataset = TurntableDataset.open(data_dir, Task(GROUPING))
    missing = sorted(set(objects) - {run[0].object_name for run in dataset.sequences.values()})
    if missing:
        raise DatasetError(f"{data_dir}: no real frames of {', '.join(missing)}, which the synthetic set renders")
    frames, parts, sequences = [], [], []
    for s, run in enumerate(dataset.sequences.values()):
        if run[0].object_name not in objects:
            continue
        azimuth = np.array([f.azimuth_deg for f in run])
        training = sector_partition(azimuth) == TRAIN
        part = (sector_index(azimuth) // 2) % PARTS  # odd sectors 1, 3, 5, ... -> parts 0, 1, 0, ...
        frames += [f for f, keep in zip(run, training) if keep]
        parts += [int(p) for p, keep in zip(part, training) if keep]
        sequences += [s] * int(training.sum())
    crops = _read(frames, parts, sequences, objects, "real training-sector crops")
    thin = [name for k, name in enumerate(objects) if len(set(crops.fold[crops.labels == k])) < PARTS]
    if thin:
        raise DatasetError(f"{data_dir}: {', '.join(thin)} has real training-sector frames in fewer than {PARTS} "
                           "alternate sectors (sequences too short to hold any out)")
    return crops


def _summary(rows: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    summary = summarise(rows)
    for beams, px in BEAM_SIZES.items():
        summary[beams] = {**summary[px], "mean": summary[px]["mean"] / REAL_BEAM_WIDTH_PX,
                          "std": summary[px]["std"] / REAL_BEAM_WIDTH_PX}
    return summary


def compare_statistics(real: FrameSet, sim: FrameSet, objects: list[str]) -> dict[str, dict]:
    """Per object: the real and the synthetic summaries, and the synthetic one's standardised
    distance from the real one per statistic."""
    rows = {}
    for name, crops in (("real", real), ("sim", sim)):
        rows[name] = [crop_statistics(image) for image in tqdm(crops.images, desc=f"{name} statistics",
                                                                unit="crop", leave=False)]
    statistics = {}
    for k, object_name in enumerate(objects):
        summaries = {name: _summary([row for row, label in zip(rows[name], crops.labels) if label == k])
                     for name, crops in (("real", real), ("sim", sim))}
        distance = standardised_distance(summaries["sim"], summaries["real"])
        distance.update({beams: distance[px] for beams, px in BEAM_SIZES.items()})  # the same ratio in either unit
        statistics[object_name] = {**summaries, "standardised_distance": distance}
    return statistics


def largest_gaps(statistics: dict[str, dict]) -> list[dict]:
    """Statistics by their mean standardised distance over objects, largest first, with the
    object where the distance is largest."""
    gaps = []
    for name in STATISTICS:
        distance = {o: s["standardised_distance"][name] for o, s in statistics.items()}
        worst = max(distance, key=distance.get)
        gaps.append({"statistic": name, "mean_distance": float(np.mean(list(distance.values()))),
                     "worst_object": worst, "worst_distance": distance[worst]})
    return sorted(gaps, key=lambda gap: -gap["mean_distance"])


def roc_auc(scores: np.ndarray, positive: np.ndarray, weights: np.ndarray | None = None) -> float:
    """Area under the ROC curve of ``scores`` for telling ``positive`` items from the others: the
    (weighted) share of positive-negative pairs in which the positive one scores higher, ties
    counting half (the Mann-Whitney rank formula)."""
    scores = np.asarray(scores, dtype=np.float64)
    positive = np.asarray(positive, dtype=bool)
    weights = np.ones(len(scores)) if weights is None else np.asarray(weights, dtype=np.float64)
    positive_weight = np.where(positive, weights, 0.0)
    negative_weight = np.where(positive, 0.0, weights)
    if positive_weight.sum() <= 0 or negative_weight.sum() <= 0:
        raise ValueError("an AUC needs items of both kinds")
    _, level = np.unique(scores, return_inverse=True)  # tied scores share a level
    positive_at = np.bincount(level, positive_weight)
    negative_at = np.bincount(level, negative_weight)
    negative_below = np.cumsum(negative_at) - negative_at
    pairs = positive_at * (negative_below + 0.5 * negative_at)
    return float(pairs.sum() / (positive_weight.sum() * negative_weight.sum()))


def _balanced(objects: np.ndarray, domains: np.ndarray, pool: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices from ``pool`` with, per object, as many crops of each domain as the smaller side has."""
    chosen = []
    for k in np.unique(objects[pool]):
        sides = [pool[(objects[pool] == k) & (domains[pool] == domain)] for domain in (REAL, SIM)]
        n = min(len(side) for side in sides)
        chosen += [np.sort(rng.choice(side, n, replace=False)) for side in sides]
    return np.sort(np.concatenate(chosen))


def _per_domain_weights(objects: np.ndarray, domains: np.ndarray) -> np.ndarray:
    """1 / (crops of the same object and domain): every object weighs the same on each side."""
    keys = list(zip(objects, domains))
    counts = Counter(keys)
    return np.array([1.0 / counts[key] for key in keys])


def _evidence(model, frames: FrameSet, idx: np.ndarray) -> np.ndarray:
    """The classifier's score for SIM (logit difference) of crops ``idx``."""
    logits = predict_logits(model, [preprocess(frames.images[i]) for i in idx])
    return logits[:, SIM] - logits[:, REAL]


def domain_classifier(real: FrameSet, sim: FrameSet, objects: list[str], config: RealismConfig) -> dict:
    """Fit a classifier on each part of both domains, score the other part; AUCs overall (objects
    weighted equally) and per object, each the mean over the folds. ``cues`` holds the same AUC
    for a linear probe on each cue family of `agents.evaluation.domain_cues` (same parts, same
    weights): by what the two domains differ."""
    set_torch_threads(config.threads)
    domains = np.concatenate([np.full(len(real.images), REAL), np.full(len(sim.images), SIM)]).astype(np.int64)
    crop_objects = np.concatenate([real.labels, sim.labels])
    both = FrameSet(real.images + sim.images, domains, np.concatenate([real.azimuth_deg, sim.azimuth_deg]),
                    np.concatenate([real.sequence, sim.sequence + real.sequence.max() + 1]),
                    np.concatenate([real.partition, sim.partition]), np.concatenate([real.fold, sim.fold]),
                    real.paths + sim.paths)
    train_config = CNNTrainConfig(width=config.width, max_epochs=config.epochs, batch_size=config.batch_size,
                                  learning_rate=config.learning_rate, perturb_probability=0.0, recrop_probability=0.0,
                                  seed=config.seed, threads=config.threads)
    is_sim = domains == SIM
    cues = cue_features(preprocess(image) for image in
                        tqdm(both.images, desc="cue features", unit="crop", leave=False))
    folds, named = [], list(enumerate(objects))
    for held in range(PARTS):
        train_idx = _balanced(crop_objects, domains, np.flatnonzero(both.fold != held),
                              np.random.default_rng([config.seed, held]))
        model = fit(both, train_idx, None, 2, train_config, config.seed * PARTS + held, epochs=config.epochs,
                    desc=f"domain classifier {held + 1}/{PARTS}").model
        test_idx = np.flatnonzero(both.fold == held)
        score, held_sim, held_objects = _evidence(model, both, test_idx), is_sim[test_idx], crop_objects[test_idx]
        weights = _per_domain_weights(held_objects, domains[test_idx])
        folds.append({
            "held_out_part": held,
            "auc": roc_auc(score, held_sim, weights),
            "per_object": {o: roc_auc(score[held_objects == k], held_sim[held_objects == k]) for k, o in named},
            "cue_auc": {family: roc_auc(probe_scores(features, is_sim, train_idx, test_idx), held_sim, weights)
                        for family, features in cues.items()},
            "train_crops_per_domain": {o: int(np.sum(crop_objects[train_idx] == k)) // 2 for k, o in named},
            "held_out_crops": {"real": int((~held_sim).sum()), "sim": int(held_sim.sum())},
            "train_auc": roc_auc(_evidence(model, both, train_idx), domains[train_idx] == SIM),
        })
    return {
        "auc": float(np.mean([fold["auc"] for fold in folds])),
        "per_object": {o: float(np.mean([fold["per_object"][o] for fold in folds])) for o in objects},
        "cues": {
            "auc": {family: float(np.mean([fold["cue_auc"][family] for fold in folds])) for family in cues},
            "what": FAMILY_DESCRIPTIONS,
            "probe": "ridge logistic regression on one family's features of the recogniser's 64 x 64 view, "
                     "fitted and scored on the same parts as the CNN (agents.evaluation.domain_cues)",
        },
        "target_auc": AUC_TARGET,
        "folds": folds,
        "held_out": "real: alternate training sectors of each sequence; sim: alternate sequences of each object; "
                    "fitted on one part, scored on the other, mean over both folds",
        "config": asdict(config),
    }


MEAN_VIEW_SIZE = 16
"""Side of the per-object mean views in the report (block means of the recogniser's 64 x 64 view)."""


def mean_views(real: FrameSet, sim: FrameSet, objects: list[str]) -> dict[str, dict[str, list]]:
    """Per object and domain, the mean of the recogniser's views of its crops, block-averaged to
    ``MEAN_VIEW_SIZE`` (rows along range, far range first as in the crops; columns along bearing):
    where a domain's crops are bright or dark on average, e.g. shadows behind the object."""
    means: dict[str, dict[str, list]] = {}
    for k, name in enumerate(objects):
        means[name] = {}
        for side, crops in (("real", real), ("sim", sim)):
            views = [preprocess(crops.images[i]) for i in np.flatnonzero(crops.labels == k)]
            block = cv2.resize(np.mean(views, axis=0), (MEAN_VIEW_SIZE, MEAN_VIEW_SIZE), interpolation=cv2.INTER_AREA)
            means[name][side] = np.round(block, 3).tolist()
    return means


def recogniser_transfer(sim: FrameSet, objects: list[str], checkpoint: CNNCheckpoint, source: str,
                        threads: int = 1) -> dict:
    """How a recogniser trained on real frames labels the synthetic crops.

    `checkpoint`'s deployed CNN (read from `source`, which the report names; temperature
    included) classifies every crop of the set after the same `models.preprocess.preprocess`. A
    crop counts as recognised when the CNN's top class is its object's label under the
    checkpoint's grouping. If the simulator draws the cues the real
    sonar shows, a CNN that learnt them from real frames finds them in the renders; where it does
    not, ``taken_for`` says what the rendered object looks like to it instead. Unlike the sim-only
    CNN of the sim-to-real experiment, no network is trained here, so two appearances rendered from
    the same draws compare paired and in seconds. Objects outside the checkpoint's classes (the
    empty turntable for a 17-object CNN) are listed and left out.
    """
    set_torch_threads(threads)
    grouping = checkpoint.train_config.get("grouping", Task().grouping)
    labels = {name: label_of(name, grouping) for name in objects}
    scored = [name for name in objects if labels[name] in checkpoint.class_names]
    if not scored:
        raise DatasetError(f"{source}: its classes ({', '.join(checkpoint.class_names)}) hold none of the "
                           f"synthetic set's objects ({', '.join(objects)})")
    keep = np.flatnonzero(np.isin(sim.labels, [objects.index(name) for name in scored]))
    views = [preprocess(sim.images[i]) for i in tqdm(keep, desc="recogniser views", unit="crop", leave=False)]
    probabilities = softmax(predict_logits(checkpoint.model(), views), checkpoint.temperature)
    predicted = probabilities.argmax(axis=1)
    target = np.array([checkpoint.class_names.index(labels[objects[sim.labels[i]]]) for i in keep])
    correct = predicted == target
    crop_object = sim.labels[keep]
    poses = np.asarray(sim.poses)[keep]
    per_object = {}
    for name in scored:
        mine = crop_object == objects.index(name)
        counts = np.bincount(predicted[mine], minlength=len(checkpoint.class_names))
        top = int(np.argmax(counts))
        per_object[name] = {"accuracy": float(correct[mine].mean()), "crops": int(mine.sum()),
                            "taken_for": [checkpoint.class_names[top], float(counts[top] / mine.sum())]}
    shares = np.bincount(predicted, minlength=len(checkpoint.class_names)) / len(predicted)
    return {
        "accuracy": float(np.mean([entry["accuracy"] for entry in per_object.values()])),
        "chance": 1.0 / len(checkpoint.class_names),
        "mean_true_class_probability": float(probabilities[np.arange(len(target)), target].mean()),
        "per_object": per_object,
        "by_pose": {pose: float(correct[poses == pose].mean()) for pose in sorted(set(poses))},
        "prediction_shares": {name: float(share) for name, share in zip(checkpoint.class_names, shares)},
        "objects_left_out": [name for name in objects if name not in scored],
        "checkpoint": {"path": source, "content_hash": checkpoint.content_hash(),
                       "data_manifest_hash": checkpoint.data_manifest_hash, "grouping": grouping},
        "averaging": "accuracy: mean over objects of each object's share of crops recognised; by_pose and "
                     "prediction_shares: over crops",
    }


def realism_report(sim_dir: Path, data_dir: Path, config: RealismConfig, recogniser: Path | None = None) -> dict:
    """Statistics and domain classifier of the synthetic set against the real training sectors;
    with `recogniser` (a CNN checkpoint trained on real frames, or the `train-cnn` folder holding
    it), also :func:`recogniser_transfer`."""
    started = time.perf_counter()
    if recogniser is not None and Path(recogniser).is_dir():
        recogniser = cnn_checkpoint(recogniser)  # a `train-cnn` folder names its cnn.pt
    checkpoint = CNNCheckpoint.load(recogniser) if recogniser is not None else None  # a bad file fails first
    manifest = read_synthetic_manifest(sim_dir)
    sim, objects, sim_hash = read_synthetic_crops(sim_dir)
    transfer = (recogniser_transfer(sim, objects, checkpoint, str(recogniser), config.threads)
                if checkpoint is not None else None)
    real = read_real_training_crops(data_dir, objects)
    statistics = compare_statistics(real, sim, objects)
    report = {
        "domain_classifier": domain_classifier(real, sim, objects, config),
        "statistics": statistics,
        "largest_gaps": largest_gaps(statistics),
        "mean_views": mean_views(real, sim, objects),
        "crops": {name: {o: int(np.sum(crops.labels == k)) for k, o in enumerate(objects)}
                  for name, crops in (("real", real), ("sim", sim))},
        "synthetic_set": {"path": str(sim_dir), "config_hash": manifest["config_hash"], "manifest_hash": sim_hash},
        "real_data": {"path": str(data_dir), "frames": "training sectors only (models.splits.sector_partition)"},
        "beam_width_px": REAL_BEAM_WIDTH_PX,
        "seed": config.seed,
    }
    if transfer is not None:
        report["real_recogniser"] = transfer
    report["seconds"] = round(time.perf_counter() - started, 1)
    return report


def write_realism(report: dict, out_dir: Path) -> tuple[Path, Path, Path]:
    """``realism.json``, ``realism.png`` and ``realism_views.png`` in ``out_dir``, each written
    atomically."""
    from agents.evaluation.plots import plot_mean_views, plot_realism  # local: matplotlib only when writing

    out_dir = ensure_writable_dir(out_dir, "the realism report")
    write_atomic(out_dir / REPORT_NAME, (json.dumps(report, indent=2) + "\n").encode())
    plot_realism(report, REPORTED_STATISTICS, out_dir / FIGURE_NAME)
    plot_mean_views(report["mean_views"], out_dir / VIEWS_FIGURE_NAME)
    return out_dir / REPORT_NAME, out_dir / FIGURE_NAME, out_dir / VIEWS_FIGURE_NAME
