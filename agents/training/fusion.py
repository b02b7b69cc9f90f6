"""Fitting the multi-look fusion model (models/fusion.py) on training-sector episodes.

Episodes are drawn by the env's own protocol on the ``train`` partition (odd sectors, cross-fit
guard bands skipped, out-of-fold posteriors) under :data:`models.protocol.TRAINING_CONDITION`,
and every one is played through all 8 viewpoints in a random order; the fusion kind is then
chosen by the held-out NLL of a two-fold split over sequences (``models.fusion.select_fusion``).
No test frame enters. The result is cached next to the look table as
``fusion-<table key>.json`` (written atomically) with the record of the choice.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.env import ActiveFLSEnv
from models.fusion import FusionModel, log_likelihood, select_fusion
from models.io import write_atomic
from models.look_table import LookTable
from models.protocol import NUM_VIEWPOINTS, TRAINING_CONDITION, Condition

FUSION_EPISODES = 4000
FUSION_SEED = 7


def training_looks(table: LookTable, episodes: int, rng: np.random.Generator,
                   condition: Condition = TRAINING_CONDITION,
                   partition: str = "train") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(E, 8, C) log surrogate likelihoods of 8 looks per episode in a random viewpoint order,
    (E,) labels and (E,) sequence indices, on ``partition``'s episodes."""
    env = ActiveFLSEnv(table, partition=partition, perturbed_probability=condition.perturbed_probability,
                       arc_probability=condition.arc_probability)
    looks = np.zeros((episodes, NUM_VIEWPOINTS, table.num_classes))
    labels = np.zeros(episodes, dtype=int)
    groups = np.zeros(episodes, dtype=int)
    prior = np.asarray(table.class_prior, dtype=np.float64)
    for e in range(episodes):
        spec = env.sample_episode(rng)
        order = rng.permutation(NUM_VIEWPOINTS)
        sequence = table.sequences[spec.sequence_index]
        frames = env._nearest_frames(spec.sequence_index, spec.phi_deg)
        for i, viewpoint in enumerate(order):
            posterior = sequence.posterior[frames[viewpoint], spec.draws[viewpoint]]
            looks[e, i] = log_likelihood(posterior, prior)
        labels[e] = sequence.label
        groups[e] = spec.sequence_index
    return looks, labels, groups


def fusion_path(cnn_dir: Path, table: LookTable) -> Path:
    return Path(cnn_dir) / f"fusion-{table.key}.json"


def fit_fusion_for_table(table: LookTable, episodes: int = FUSION_EPISODES,
                         seed: int = FUSION_SEED) -> tuple[FusionModel, dict]:
    looks, labels, groups = training_looks(table, episodes, np.random.default_rng(seed))
    model, record = select_fusion(looks, labels, groups)
    record.update(partition="train", condition=TRAINING_CONDITION.__dict__, seed=seed, table_key=table.key)
    return model, record


def load_or_fit_fusion(table: LookTable, cnn_dir: Path | None) -> tuple[FusionModel, dict]:
    """The cached fusion model of ``table`` (fitted and cached when missing; not cached
    without ``cnn_dir``)."""
    path = None if cnn_dir is None else fusion_path(cnn_dir, table)
    if path is not None and path.is_file():
        record = json.loads(path.read_text())
        if record.get("table_key") == table.key:
            return FusionModel.from_json(record["model"]), record
    model, record = fit_fusion_for_table(table)
    if path is not None:
        write_atomic(path, json.dumps(record, indent=2).encode())
    return model, record
