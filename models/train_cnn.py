"""Training, cross-fitting, calibration and the report of the CNN observation model.

Under the ``sector`` split the training sectors are cross-fitted (models/splits.py): for each of
`CNNTrainConfig.crossfit_folds` folds (half-sectors) a CNN is fitted on the other folds and predicts
that one, which gives (a) the best epoch count, (b)
held-out logits at test-like angular distances for the temperature and the confusion matrix,
and (c) out-of-fold posteriors for PPO training beliefs (models/look_table_builder.py). The
deployed CNN is then fitted on all training frames for the mean best epoch count of the folds.
Test frames are touched once, for the report.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from models import augment
from models.io import ensure_writable_dir, write_atomic
from models.paths import CNN_REPORT_NAME, cnn_checkpoint
from models.calibration import (confusion_counts, confusion_probabilities, expected_calibration_error, fit_temperature,
                                nll, softmax)
from models.cnn import CNNCheckpoint, CNNConfig, SonarCNN
from models.preprocess import INPUT_SIZE, preprocess
from models.splits import (DROPPED, TEST, TRAIN, VAL, crossfit_fit_mask, crossfit_member, random_frame_partition,
                           sector_partition)
from models.turntable import Task, TurntableDataset, read_gray
from models.threads import set_torch_threads
from models.cnn_train_config import CNNTrainConfig

EVAL_SEED = 12345
"""Seed of the fixed perturbation and re-crop draws used in the report (not tuned)."""


@dataclass
class FrameSet:
    """Raw images and metadata of every frame of a task, in dataset order."""

    images: list[np.ndarray]
    labels: np.ndarray
    azimuth_deg: np.ndarray
    sequence: np.ndarray  # sequence index per frame
    partition: np.ndarray
    fold: np.ndarray  # 2-fold cross-fit membership (models.splits.crossfit_member: 0, 1 or NO_FOLD)
    paths: list[str] = field(default_factory=list)
    poses: list[str] = field(default_factory=list)
    """Pose of each frame's sequence as its file names say (``sideways``, ``standing``; a synthetic
    set's carry the draw's tag, ``sidewaysaa``)."""


def load_frames(dataset: TurntableDataset, split: str, seed: int, frames_per_sequence: int | None = None) -> FrameSet:
    images, labels, azimuth, sequence, paths, poses = [], [], [], [], [], []
    for s, frames in enumerate(tqdm(list(dataset.sequences.values()), desc="reading sequences", leave=False)):
        if frames_per_sequence:
            frames = frames[:: max(1, len(frames) // frames_per_sequence)]
        for frame in frames:
            images.append(read_gray(frame.path))
            labels.append(dataset.label(frame))
            azimuth.append(frame.azimuth_deg)
            sequence.append(s)
            paths.append(str(frame.path))
            poses.append(frame.pose)
    azimuth = np.array(azimuth)
    if split == "sector":
        partition = sector_partition(azimuth)
    else:
        partition = random_frame_partition(len(images), np.random.default_rng(seed))
    return FrameSet(images, np.array(labels), azimuth, np.array(sequence), partition, crossfit_member(azimuth), paths, poses)


def _train_view(image: np.ndarray, config: CNNTrainConfig, rng: np.random.Generator) -> np.ndarray:
    if rng.random() < config.recrop_probability:
        image = augment.recrop(image, rng, centred=False)
    if config.appearance_probability and rng.random() < config.appearance_probability:  # no draw when off
        image = augment.sonar_appearance(image, rng)
    x = preprocess(image)
    if config.hflip and rng.random() < 0.5:
        x = x[:, ::-1]
    x = x * rng.uniform(0.8, 1.25) + rng.normal(0.0, 0.05, x.shape)
    if rng.random() < config.perturb_probability:
        x = augment.perturb(x.astype(np.float32), rng)
    return np.ascontiguousarray(x, dtype=np.float32)


def _to_tensor(batch: list[np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(np.stack(batch)[:, None])


PREDICT_BATCH = 32
"""Images per forward pass when predicting: a batch's activations stay in the CPU caches (1800
images took 3.1 s in batches of 32 against 6.1 s in batches of 256 on one thread; the logits are
the same bit for bit)."""


def predict_logits(model: SonarCNN, images: list[np.ndarray] | np.ndarray, batch_size: int = PREDICT_BATCH) -> np.ndarray:
    """Logits for already-preprocessed (64 x 64) images."""
    model.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images), batch_size):
            out.append(model(_to_tensor(images[i:i + batch_size])).numpy())
    return np.concatenate(out) if out else np.zeros((0, model.config.num_classes))


@dataclass
class FitResult:
    model: SonarCNN
    best_epoch: int
    history: list[dict]


def fit(frames: FrameSet, train_idx: np.ndarray, val_idx: np.ndarray | None, num_classes: int,
        config: CNNTrainConfig, seed: int, epochs: int | None = None, desc: str = "cnn",
        init_state_dict: dict | None = None) -> FitResult:
    """Train on ``train_idx``; with ``val_idx``, return the weights of the best epoch on
    validation accuracy (then NLL), stopping early after ``config.patience`` epochs without
    improvement when it is set; without, train exactly ``epochs`` epochs.
    ``init_state_dict`` starts from given weights (fine-tuning) instead of a fresh init."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = SonarCNN(CNNConfig(num_classes, config.width, config.dropout, INPUT_SIZE))
    if init_state_dict is not None:
        model.load_state_dict(init_state_dict)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay)
    budget = epochs if epochs is not None else config.max_epochs
    steps_per_epoch = int(np.ceil(len(train_idx) / config.batch_size))
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, config.learning_rate, total_steps=budget * steps_per_epoch)
    averaged = (torch.optim.swa_utils.AveragedModel(
        model, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(config.weight_average_decay), use_buffers=True)
        if config.weight_average_decay > 0 else None)
    scored = model if averaged is None else averaged.module  # what is validated and returned
    val_images = [preprocess(frames.images[i]) for i in val_idx] if val_idx is not None else []
    best = (-1.0, np.inf)
    best_state, best_epoch, history, stale = None, budget, [], 0
    bar = tqdm(range(1, budget + 1), desc=desc, leave=False)
    for epoch in bar:
        model.train()
        order = rng.permutation(train_idx)
        total = 0.0
        for start in range(0, len(order), config.batch_size):
            batch = order[start:start + config.batch_size]
            x = _to_tensor([_train_view(frames.images[i], config, rng) for i in batch])
            loss = F.cross_entropy(model(x), torch.from_numpy(frames.labels[batch]))
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            schedule.step()
            if averaged is not None:
                averaged.update_parameters(model)
            total += loss.item() * len(batch)
        record = {"epoch": epoch, "train_loss": total / len(order)}
        if val_idx is not None:
            probabilities = softmax(predict_logits(scored, val_images))
            labels = frames.labels[val_idx]
            record["val_accuracy"] = float((probabilities.argmax(1) == labels).mean())
            record["val_nll"] = nll(probabilities, labels)
            score = (record["val_accuracy"], record["val_nll"])
            if score[0] > best[0] or (score[0] == best[0] and score[1] < best[1]):
                best, best_epoch, stale = score, epoch, 0
                best_state = {k: v.clone() for k, v in scored.state_dict().items()}
            else:
                stale += 1
            bar.set_postfix(val_acc=f"{record['val_accuracy']:.3f}", best=best_epoch)
        history.append(record)
        if val_idx is not None and config.patience is not None and stale >= config.patience:
            break
    if best_state is not None:
        scored.load_state_dict(best_state)
    return FitResult(scored.eval(), best_epoch, history)


def _size_shortcut_accuracy(frames: FrameSet, train_idx: np.ndarray, test_idx: np.ndarray) -> float:
    """1-nearest-neighbour on (crop height, crop width) alone: how much the crop size gives away."""
    sizes = np.array([im.shape for im in frames.images], dtype=np.float64)
    distances = ((sizes[test_idx, None, :] - sizes[None, train_idx, :]) ** 2).sum(-1)
    predicted = frames.labels[train_idx][distances.argmin(1)]
    return float((predicted == frames.labels[test_idx]).mean())


def _nearest_training_distance(frames: FrameSet, query: np.ndarray, pool: np.ndarray) -> np.ndarray:
    """Angular distance (deg) from each query frame to the nearest pool frame of its sequence."""
    out = np.full(len(query), np.nan)
    for k, i in enumerate(query):
        same = pool[frames.sequence[pool] == frames.sequence[i]]
        if same.size:
            d = np.abs(frames.azimuth_deg[same] - frames.azimuth_deg[i]) % 360.0
            out[k] = np.minimum(d, 360.0 - d).min()
    return out


def _evaluation_views(frames: FrameSet, idx: np.ndarray, kind: str) -> list[np.ndarray]:
    """Preprocessed test images: clean, perturbed (GUIDE condition) or re-cropped (fixed seed)."""
    views = []
    for i in idx:
        rng = np.random.default_rng([EVAL_SEED, int(i)])
        if kind == "clean":
            views.append(preprocess(frames.images[i]))
        elif kind == "perturbed":
            views.append(augment.perturb(preprocess(frames.images[i]), rng))
        elif kind == "recropped":
            views.append(preprocess(augment.recrop(frames.images[i], rng, centred=True)))
        else:
            raise ValueError(kind)
    return views


@dataclass
class _Fitted:
    """The deployed CNN and what the frames it did not fit say about it (calibration inputs)."""

    final: FitResult
    final_epochs: int
    crossfit_states: list[dict]
    heldout_idx: np.ndarray
    heldout_logits: np.ndarray
    heldout_logits_perturbed: np.ndarray
    heldout_distance: np.ndarray


def _fit_crossfitted(frames: FrameSet, train_idx: np.ndarray, num_classes: int, config: CNNTrainConfig) -> _Fitted:
    """Sector split: `config.crossfit_folds` cross-fit CNNs give held-out outputs and the epoch
    budget; the deployed CNN fits every training frame for their mean best epoch."""
    best_epochs, states, held, logits, logits_perturbed, distance = [], [], [], [], [], []
    member = crossfit_member(frames.azimuth_deg, config.crossfit_folds)
    for model in range(config.crossfit_folds):
        # model k holds out fold k and fits the rest but the guard bands of fold k's sectors, so
        # held-out frames sit as far from the model's training frames as test frames sit from
        # the training sectors (models.splits)
        fit_idx = train_idx[crossfit_fit_mask(frames.azimuth_deg[train_idx], model, config.crossfit_folds)]
        held_idx = train_idx[member[train_idx] == model]
        if held_idx.size == 0 or fit_idx.size == 0:
            raise ValueError(f"cross-fit model {model} of {config.crossfit_folds} has {fit_idx.size} frames to fit and "
                             f"{held_idx.size} to hold out: too few training-sector frames for this many folds")
        result = fit(frames, fit_idx, held_idx, num_classes, config, config.seed * 10 + model,
                     desc=f"cross-fit {model}")
        best_epochs.append(result.best_epoch)
        states.append(result.model.state_dict())
        held.append(held_idx)
        logits.append(predict_logits(result.model, _evaluation_views(frames, held_idx, "clean")))
        logits_perturbed.append(predict_logits(result.model, _evaluation_views(frames, held_idx, "perturbed")))
        distance.append(_nearest_training_distance(frames, held_idx, fit_idx))
    final_epochs = int(round(np.mean(best_epochs)))
    final = fit(frames, train_idx, None, num_classes, config, config.seed * 10 + 7, epochs=final_epochs, desc="deployed cnn")
    return _Fitted(final, final_epochs, states, np.concatenate(held), np.concatenate(logits),
                   np.concatenate(logits_perturbed), np.concatenate(distance))


def _fit_with_validation(frames: FrameSet, train_idx: np.ndarray, num_classes: int, config: CNNTrainConfig) -> _Fitted:
    """Legacy random split: one CNN, early-stopped and calibrated on the validation frames."""
    val_idx = np.flatnonzero(frames.partition == VAL)
    final = fit(frames, train_idx, val_idx, num_classes, config, config.seed * 10 + 7, desc="cnn")
    return _Fitted(final, final.best_epoch, [], val_idx,
                   predict_logits(final.model, _evaluation_views(frames, val_idx, "clean")),
                   predict_logits(final.model, _evaluation_views(frames, val_idx, "perturbed")),
                   _nearest_training_distance(frames, val_idx, train_idx))


def _test_figures(frames: FrameSet, fitted: _Fitted, train_idx: np.ndarray, test_idx: np.ndarray,
                  temperature: float, class_names: tuple[str, ...]) -> dict:
    """Single-look figures on the test frames (clean, perturbed, re-cropped), reported, never tuned on."""
    test_labels = frames.labels[test_idx]
    logits = {kind: predict_logits(fitted.final.model, _evaluation_views(frames, test_idx, kind))
              for kind in ("clean", "perturbed", "recropped")}
    calibrated = {kind: softmax(v, temperature) for kind, v in logits.items()}
    accuracy = {kind: float((p.argmax(1) == test_labels).mean()) for kind, p in calibrated.items()}
    confusion = confusion_counts(test_labels, calibrated["clean"].argmax(1), len(class_names))
    test_distance = _nearest_training_distance(frames, test_idx, train_idx)
    correct = calibrated["clean"].argmax(1) == test_labels
    by_distance = {}
    for lo, hi in ((0, 4), (4, 8), (8, 12), (12, 16), (16, 25), (25, 50)):
        sel = (test_distance >= lo) & (test_distance < hi)
        if sel.any():
            by_distance[f"{lo}-{hi}"] = {"frames": int(sel.sum()), "accuracy": float(correct[sel].mean())}
    return {
        "test_accuracy": accuracy["clean"],
        "test_accuracy_perturbed": accuracy["perturbed"],
        "test_accuracy_recropped": accuracy["recropped"],
        "shortcut_size_only_accuracy": _size_shortcut_accuracy(frames, train_idx, test_idx),
        "test_nll": nll(calibrated["clean"], test_labels),
        "test_nll_perturbed": nll(calibrated["perturbed"], test_labels),
        "ece_before": expected_calibration_error(softmax(logits["clean"]), test_labels),
        "ece_after": expected_calibration_error(calibrated["clean"], test_labels),
        "ece_perturbed_before": expected_calibration_error(softmax(logits["perturbed"]), test_labels),
        "ece_perturbed_after": expected_calibration_error(calibrated["perturbed"], test_labels),
        "temperature": temperature,
        "angular_distance_to_training_deg": {
            "test_median": float(np.nanmedian(test_distance)),
            "heldout_median": float(np.nanmedian(fitted.heldout_distance)),
            "test_p10_p90": [float(v) for v in np.nanpercentile(test_distance, [10, 90])],
            "heldout_p10_p90": [float(v) for v in np.nanpercentile(fitted.heldout_distance, [10, 90])],
        },
        "test_accuracy_by_distance_deg": by_distance,
        "per_class_accuracy": {name: float(confusion[c, c] / max(1, confusion[c].sum()))
                               for c, name in enumerate(class_names)},
        "confusion": confusion.tolist(),
    }


def train_cnn(config: CNNTrainConfig, data_dir: Path, out_dir: Path) -> dict:
    """Train, calibrate and evaluate; write ``out_dir/cnn.pt`` and ``out_dir/cnn_report.json``."""
    started = time.perf_counter()
    set_torch_threads(config.threads)
    out_dir = ensure_writable_dir(out_dir, "the CNN")
    dataset = TurntableDataset.open(data_dir, Task(config.grouping, config.crop))
    frames = load_frames(dataset, config.split, config.seed, config.frames_per_sequence)
    num_classes = len(dataset.class_names)
    train_idx = np.flatnonzero(frames.partition == TRAIN)
    test_idx = np.flatnonzero(frames.partition == TEST)
    fitted = (_fit_crossfitted if config.split == "sector" else _fit_with_validation)(
        frames, train_idx, num_classes, config)

    # One temperature for both conditions: at deployment a look's perturbation is unknown.
    heldout_labels = frames.labels[fitted.heldout_idx]
    temperature = fit_temperature(np.concatenate([fitted.heldout_logits, fitted.heldout_logits_perturbed]),
                                  np.concatenate([heldout_labels, heldout_labels]))
    heldout_predicted = softmax(fitted.heldout_logits).argmax(1)
    heldout_confusion = confusion_probabilities(confusion_counts(heldout_labels, heldout_predicted, num_classes))
    class_prior = np.bincount(frames.labels[train_idx], minlength=num_classes) / len(train_idx)
    manifest_hash = dataset.manifest_hash()
    report = {
        "split": config.split,
        "split_leaks": config.split == "random_frames_leaky",
        "task": {"grouping": config.grouping, "crop": config.crop, "classes": list(dataset.class_names)},
        "frames": {"train": int(train_idx.size), "heldout": int(fitted.heldout_idx.size), "test": int(test_idx.size),
                   "dropped": int((frames.partition == DROPPED).sum())},
        **_test_figures(frames, fitted, train_idx, test_idx, temperature, dataset.class_names),
        "heldout_accuracy": float((heldout_predicted == heldout_labels).mean()),
        "epochs": {"deployed": fitted.final_epochs, "history": fitted.final.history},
        "config": asdict(config),
        "data_manifest_hash": manifest_hash,
        "train_seconds": round(time.perf_counter() - started, 1),
    }
    CNNCheckpoint(cnn_config=asdict(fitted.final.model.config), state_dict=fitted.final.model.state_dict(),
                  class_names=tuple(dataset.class_names), class_prior=class_prior, temperature=temperature,
                  heldout_confusion=heldout_confusion, data_manifest_hash=manifest_hash, train_config=asdict(config),
                  crossfit_state_dicts=tuple(fitted.crossfit_states)).save(cnn_checkpoint(out_dir))
    write_atomic(out_dir / CNN_REPORT_NAME, json.dumps(report, indent=2).encode())
    return report
