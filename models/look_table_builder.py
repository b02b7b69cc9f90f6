"""Builds and caches the look table (models/look_table.py) of a trained CNN over the real data.

Which CNN answers for a frame: training-sector frames get the cross-fit CNN that held out their
fold (it never saw them; `models.splits`), and a frame of the cross-fit guard band the one of
its half, which did not fit it either; test frames get the deployed CNN
(`models.cnn.DEPLOY_MODES`: the full CNN, the adjacent cross-fit CNN or the cross-fit mean). The cache file
``<cnn_dir>/looks-<key>.npz`` is keyed by the checkpoint's content (weights and metadata), the data manifest and the
number of perturbed draws, so a retrained CNN or changed data never reuses a stale table.

With ``other_data=True`` the table may be built over a dataset the CNN was not trained on (a
synthetic set for a real CNN, or the real set for a sim-trained CNN): no frame of it was fitted,
so the deployed CNN answers for every frame.
"""

from __future__ import annotations

import hashlib
import json
import warnings
import zipfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from models import augment
from models.calibration import softmax
from models.cnn import DEFAULT_DEPLOY, DEPLOY_MODES, CNNCheckpoint
from models.look_table import LookTable, SequenceLooks
from models.orientation import OrientationEstimator
from models.paths import resolve_data_dir, cnn_checkpoint
from models.preprocess import INPUT_SIZE, preprocess
from models.splits import CROSSFIT_FOLD_COUNTS, TEST, TRAIN, adjacent_crossfit_model, crossfit_fold, sector_partition
from models.train_cnn import predict_logits
from models.turntable import DatasetError, Task, TurntableDataset, read_gray

DEFAULT_PERTURBED_DRAWS = 8
DEFAULT_OCCLUDED_DRAWS = 8
"""Occluded-arc draws per frame (models.augment.occluded_arc_look)."""
PERTURBATION_SEED = 2024


def _table_key(checkpoint: CNNCheckpoint, manifest_hash: str, perturbed_draws: int,
               occluded_draws: int = DEFAULT_OCCLUDED_DRAWS, deploy: str = DEFAULT_DEPLOY) -> str:
    digest = hashlib.sha256(checkpoint.content_hash().encode())
    digest.update(f"{manifest_hash}|{perturbed_draws}|{PERTURBATION_SEED}|occluded:{occluded_draws}".encode())
    if deploy != DEFAULT_DEPLOY:
        digest.update(f"|deploy:{deploy}".encode())
    return digest.hexdigest()[:16]


def build_look_table(cnn_dir: Path, data_dir: Path | None = None, perturbed_draws: int = DEFAULT_PERTURBED_DRAWS,
                     progress: bool = True, other_data: bool = False, deploy: str = DEFAULT_DEPLOY) -> LookTable:
    if deploy not in DEPLOY_MODES:
        raise ValueError(f"deploy must be one of {DEPLOY_MODES}, got {deploy!r}")
    path = cnn_checkpoint(cnn_dir)
    checkpoint = CNNCheckpoint.load(path)
    task = Task(checkpoint.train_config["grouping"], checkpoint.train_config["crop"])
    dataset = TurntableDataset.open(resolve_data_dir(data_dir), task)
    if dataset.class_names != checkpoint.class_names:
        raise ValueError(f"{path}: class names differ from the dataset's ({dataset.class_names})")
    manifest_hash = dataset.manifest_hash()
    same_data = manifest_hash == checkpoint.data_manifest_hash
    if not same_data and not other_data:
        raise ValueError(f"{path}: trained on other data (manifest {checkpoint.data_manifest_hash}, "
                         f"now {manifest_hash})")
    folds = len(checkpoint.crossfit_state_dicts)
    if same_data and (checkpoint.train_config["split"] != "sector" or folds not in CROSSFIT_FOLD_COUNTS):
        raise ValueError(f"{path}: the look table needs a CNN trained with --split sector (cross-fitted)")
    deployed = checkpoint.deployed_model("full" if deploy == "crossfit_adjacent" else deploy)
    crossfit_models = [checkpoint.model(s) for s in checkpoint.crossfit_state_dicts]
    temperature = checkpoint.temperature
    orientation = OrientationEstimator()
    sequences = []
    for s, (sequence_id, frames) in enumerate(tqdm(dataset.sequences.items(), desc="look table", disable=not progress)):
        azimuth = np.array([f.azimuth_deg for f in frames])
        partition = sector_partition(azimuth)
        draws = 1 + perturbed_draws + DEFAULT_OCCLUDED_DRAWS
        views = np.zeros((len(frames), draws, INPUT_SIZE, INPUT_SIZE), dtype=np.float32)
        for i, frame in enumerate(frames):
            clean = preprocess(read_gray(frame.path))
            rng = np.random.default_rng([PERTURBATION_SEED, s, i])
            views[i, 0] = clean
            for d in range(perturbed_draws):
                views[i, 1 + d] = augment.perturb(clean, rng)
            arc_rng = np.random.default_rng([PERTURBATION_SEED, s, i, 1])
            for d in range(DEFAULT_OCCLUDED_DRAWS):
                views[i, 1 + perturbed_draws + d] = augment.occluded_arc_look(clean, arc_rng)
        # A training frame of fold f was held out by cross-fit model f; a frame of the cross-fit
        # guard band was fitted by no model of its sectors, so the model of its half held it out too.
        model_of_frame = np.full(len(frames), -1)
        if same_data:
            model_of_frame[partition == TRAIN] = crossfit_fold(azimuth[partition == TRAIN], folds)
            if deploy == "crossfit_adjacent":
                model_of_frame[partition == TEST] = adjacent_crossfit_model(azimuth[partition == TEST], folds)
        logits = np.zeros((len(frames), draws, len(dataset.class_names)))
        for m, model in ((-1, deployed), *enumerate(crossfit_models)):
            sel = np.flatnonzero(model_of_frame == m)
            if sel.size:
                logits[sel] = predict_logits(model, views[sel].reshape(-1, INPUT_SIZE, INPUT_SIZE)).reshape(sel.size, draws, -1)
        orientation_deg = np.array([[orientation(v) for v in per_frame] for per_frame in views])
        sequences.append(SequenceLooks(
            sequence_id=sequence_id, label=dataset.label(frames[0]), azimuth_deg=azimuth, partition=partition,
            posterior=softmax(logits, temperature), orientation_deg=orientation_deg,
            frame_paths=tuple(str(f.path) for f in frames), occluded_draws=DEFAULT_OCCLUDED_DRAWS))
    return LookTable(tuple(dataset.class_names), np.asarray(checkpoint.class_prior),
                     np.asarray(checkpoint.heldout_confusion), tuple(sequences),
                     _table_key(checkpoint, manifest_hash, perturbed_draws, deploy=deploy))


def load_or_build_look_table(cnn_dir: Path, data_dir: Path | None = None,
                             perturbed_draws: int = DEFAULT_PERTURBED_DRAWS, progress: bool = True,
                             other_data: bool = False, deploy: str = DEFAULT_DEPLOY) -> LookTable:
    """The cached table of this checkpoint and data, built (and cached atomically) when missing."""
    cnn_dir = Path(cnn_dir)
    checkpoint = CNNCheckpoint.load(cnn_checkpoint(cnn_dir))
    task = Task(checkpoint.train_config["grouping"], checkpoint.train_config["crop"])
    # The data must be there and be what the key says, cached or not (a table also names frames).
    manifest_hash = TurntableDataset.open(resolve_data_dir(data_dir), task).manifest_hash()
    if manifest_hash != checkpoint.data_manifest_hash and not other_data:
        raise DatasetError(f"{resolve_data_dir(data_dir)}: not the data {cnn_checkpoint(cnn_dir)} was trained on "
                           f"(manifest {manifest_hash}, the checkpoint's {checkpoint.data_manifest_hash})")
    key = _table_key(checkpoint, manifest_hash, perturbed_draws, deploy=deploy)
    cache = cnn_dir / f"looks-{key}.npz"
    if cache.is_file():
        try:
            return LookTable.load(cache)
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as error:
            warnings.warn(f"{cache}: unreadable look table cache ({error}); rebuilding it")
    table = build_look_table(cnn_dir, data_dir, perturbed_draws, progress, other_data, deploy)
    table.save(cache)
    return table
