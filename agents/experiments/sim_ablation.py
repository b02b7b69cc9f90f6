"""The sim-only ablation: which simulator term moves the real-data accuracy of a CNN trained on
rendered crops alone.

Rows, each a synthetic training set with the settings of the sim2real experiment's ``sim_only``
arm (`Sim2RealConfig.synthetic`):

- ``full``: the given appearance (the command's ``--calibration``, by default the shipped
  sim/assets/aris_calibration.json) with every term on;
- ``physics_defaults``: the physics-default appearance (``SimAppearance()``), every term on;
- one row per model term of `TERMS`, switched off from ``full`` by its named settings.

Each row and seed gets the CNN of `Sim2RealExperiment.fit_sim`, the ``sim_only`` fit (early
stopping on the real validation frames, fit seed 1000 + seed, so seed s starts from the same
draws in every row), scored once on the real test sectors and once on the real training sectors
(the figure to choose terms by; the test sectors steer nothing). The difference to ``full`` is
taken per seed (paired). A term already off in ``full`` (its switch leaves the set's settings as
they are) would render the very set of ``full``: its row takes ``full``'s results and is marked
``same_as_full``.
Optionally (``realism``) each row's set also gets the realism report's domain-classifier AUC
(`agents.evaluation.realism.domain_classifier`, seed-independent).

Caching: each (row, seed) result is ``DIR/results/<row>-seed<s>.json`` (with the fits hash and
the set's hash), each AUC ``DIR/results/<row>-realism.json``, the CNNs ``DIR/models`` and the
sets ``SIM_ROOT/synthetic-<hash>``, so a rerun resumes. Outputs: ``DIR/ablation.json`` and
``DIR/ablation.md`` (the table).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from agents.evaluation.realism_config import RealismConfig
from agents.executors import Executor, LocalExecutor
from agents.experiments.sim2real import REAL_VALIDATION, Sim2RealExperiment
from agents.experiments.sim2real_config import Sim2RealConfig
from agents.simdata.config import SyntheticConfig
from models.io import write_atomic
from models.splits import TEST, TRAIN
from models.threads import set_torch_threads


@dataclasses.dataclass(frozen=True)
class Term:
    """A model term of the simulator and the settings that switch it off."""

    what: str
    """What the term renders (and what its row renders instead)."""
    appearance: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """Flat `SimAppearance` parameters set."""
    sonar: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """`SonarConfig` fields set (`SyntheticConfig.sonar_overrides`)."""
    randomisation: Mapping[str, float] = dataclasses.field(default_factory=dict)
    """`Randomisation` fields set."""

    def off(self, synthetic: SyntheticConfig) -> SyntheticConfig:
        """`synthetic` with this term switched off."""
        overrides = {**dict(synthetic.sonar_overrides), **self.sonar}
        return dataclasses.replace(
            synthetic, appearance=synthetic.appearance.replace_flat(self.appearance),
            sonar_overrides=tuple(sorted(overrides.items())),
            randomisation=dataclasses.replace(synthetic.randomisation, **self.randomisation))

    @property
    def settings(self) -> dict[str, Any]:
        """Every setting the switch makes, by name."""
        return {**self.appearance, **self.sonar, **{f"randomisation.{k}": v for k, v in self.randomisation.items()}}


TERMS: dict[str, Term] = {
    "shell_transmission": Term("thin shells: back walls, the ladder inside and the support seen through an "
                               "object (sim.multipath.shell_paths)", appearance={"transmission_gain": 0.0}),
    "reverberation": Term("the reverberation ladder between an object's walls (back walls kept)",
                          appearance={"reverberation_gain": 0.0}),
    "double_bounce": Term("the object-support double bounce off the plate and the seafloor "
                          "(sim.multipath.bounce_paths)", appearance={"plate_bounce": 0.0, "seafloor_bounce": 0.0}),
    "coherent_speckle": Term("coherent speckle (complex echoes through the point-spread function, then "
                             "detected); off: the incoherent model, a Gamma(looks) draw per cell",
                             sonar={"speckle_model": "incoherent"}),
    "point_spread": Term("the coherent model's beam and pulse point-spread function",
                         appearance={"psf_range_bins": 0.0, "psf_beams": 0.0}),
    "detection_smoothing": Term("the smoothing of the detected intensity along range",
                                appearance={"detection_range_bins": 0.0}),
    "side_lobes": Term("azimuth side lobes and the far side-lobe pedestal",
                       sonar={"sidelobe_level_db": None, "sidelobe_floor_db": None}),
    "rician_glints": Term("the steady (Rician) share of glints; off: fully diffuse glints",
                          appearance={"glint_steady_fraction": 0.0}),
    "elevation_jitter": Term("per-frame jitter of every ray inside its elevation slice",
                             sonar={"elevation_jitter": False}),
    "elevation_pattern": Term("the elevation beam pattern (weaker echoes towards the aperture's edges); off: flat",
                              sonar={"elevation_edge_gain_db": 0.0}),
    "across_fan_pattern": Term("the across-fan beam pattern with the target off the fan's centre (its port side the "
                               "brighter); off: every beam equally sensitive, the target centred",
                               appearance={"azimuth_edge_gain_db": 0.0, "heading_offset_deg": 0.0}),
    "beam_blocks": Term("each beam drawn as a block of constant value in the fan; off: interpolated across beams",
                        sonar={"beam_blocks": False}),
    "turntable_plate": Term("the turntable plate under the objects; off: every object on the seafloor",
                            randomisation={"platform_probability": 0.0}),
}
"""The switchable model terms, by row name."""
FULL, PHYSICS_DEFAULTS = "full", "physics_defaults"
ROWS = (FULL, PHYSICS_DEFAULTS, *TERMS)
"""Every row, in table order."""


def parse_rows(text: str | None) -> tuple[str, ...]:
    """The rows a comma-separated list names (None: every row), ``full`` first and always; an
    unknown name is a ValueError listing the valid ones."""
    if text is None:
        return ROWS
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in ROWS]
    if unknown or not names:
        raise ValueError(f"unknown terms {unknown or [text]}; choose from {', '.join(ROWS)}")
    return tuple(row for row in ROWS if row == FULL or row in names)


class SimAblation:
    """Runs (or resumes) the ablation of `rows` into `out_dir` (module docstring).

    `config` is the sim2real config whose ``synthetic`` holds the ``full`` appearance; its
    ``seeds``, ``cnn`` and ``epoch_views`` are the fits'.
    """

    def __init__(self, config: Sim2RealConfig, rows: tuple[str, ...], out_dir: Path, data_dir: Path,
                 sim_root: Path, realism: RealismConfig | None = None, progress: bool = True) -> None:
        unknown = set(rows) - set(ROWS)
        if unknown or FULL not in rows:
            raise ValueError(f"rows must include {FULL!r} and come from {ROWS}, got {rows}")
        self.config = config
        self.rows = tuple(row for row in ROWS if row in rows)
        self.out_dir = Path(out_dir)
        self.realism = realism
        self.progress = progress
        self.experiment = Sim2RealExperiment(config, out_dir, data_dir, sim_root, progress=progress)
        self._real_crops = None

    def synthetic(self, row: str) -> SyntheticConfig:
        """The synthetic training set of `row`."""
        if row == FULL:
            return self.config.synthetic
        if row == PHYSICS_DEFAULTS:
            return self.config.uncalibrated_synthetic
        return TERMS[row].off(self.config.synthetic)

    def same_as_full(self, row: str) -> bool:
        return row != FULL and self.synthetic(row).config_hash == self.config.synthetic.config_hash

    @staticmethod
    def _cached(path: Path, synthetic: SyntheticConfig, key: str, value: Any) -> dict | None:
        """The result cached at `path` if it was made from `synthetic` with ``key == value``."""
        if path.is_file():
            cached = json.loads(path.read_text())
            if cached.get("synthetic_hash") == synthetic.config_hash and cached.get(key) == value:
                return cached
        return None

    def run_row(self, row: str, seed: int) -> dict:
        """The cached or freshly fitted result of `row` and `seed`."""
        synthetic = self.synthetic(row)
        path = self.out_dir / "results" / f"{row}-seed{seed}.json"
        cached = self._cached(path, synthetic, "fits_hash", self.config.fits_hash)
        if cached is not None and BY_POSE in cached and BY_CLASS in cached:
            return cached
        started = time.perf_counter()
        experiment = self.experiment
        model, record = experiment.fit_sim(synthetic, REAL_VALIDATION, seed, desc=f"{row} seed {seed}")
        result = {"row": row, "seed": seed, "train_images": len(experiment.synthetic(synthetic).labels), **record,
                  "test_accuracy": experiment.accuracy(model, TEST),
                  "training_sector_accuracy": experiment.accuracy(model, TRAIN),
                  BY_POSE: experiment.accuracy_by_pose(model, TRAIN),
                  BY_CLASS: experiment.accuracy_by_class(model, TRAIN),
                  "seconds": round(time.perf_counter() - started, 1),
                  "synthetic_hash": synthetic.config_hash, "fits_hash": self.config.fits_hash}
        write_atomic(path, json.dumps(result, indent=2).encode())
        return result

    def realism_auc(self, row: str) -> dict:
        """The domain classifier's held-out AUC of `row`'s set against the real training sectors (cached)."""
        from agents.evaluation.realism import domain_classifier, read_real_training_crops, read_synthetic_crops

        synthetic = self.synthetic(row)
        path = self.out_dir / "results" / f"{row}-realism.json"
        cached = self._cached(path, synthetic, "realism", dataclasses.asdict(self.realism))
        if cached is not None:
            return cached
        started = time.perf_counter()
        sim, objects, _ = read_synthetic_crops(self.experiment.sim_dir(synthetic))
        if self._real_crops is None:
            self._real_crops = read_real_training_crops(self.experiment.data_dir, objects)
        report = domain_classifier(self._real_crops, sim, objects, self.realism)
        result = {"row": row, "auc": report["auc"], "per_object": report["per_object"],
                  "seconds": round(time.perf_counter() - started, 1), "synthetic_hash": synthetic.config_hash,
                  "realism": dataclasses.asdict(self.realism)}
        write_atomic(path, json.dumps(result, indent=2).encode())
        return result

    def run(self, executor: Executor | None = None) -> dict:
        """Every row's set rendered where missing (on ``executor``), then every row and seed as one
        task (:func:`_row_task`; seed 0 of every row first), then the AUCs where asked. The
        ablation, with its real and synthetic frames loaded here, is the tasks' shared input."""
        set_torch_threads(self.config.cnn.threads)
        executor = executor or LocalExecutor()
        self.experiment.real()
        for row in self.rows:
            self.experiment.synthetic(self.synthetic(row), executor)
        fitted = [row for row in self.rows if not self.same_as_full(row)]
        jobs = [(row, s) for s in range(self.config.seeds) for row in fitted]
        done = executor.map(_row_task, jobs, shared=self, desc="sim ablation fits", unit="fit", progress=self.progress)
        results = {row: [r for r in done if r["row"] == (row if row in fitted else FULL)] for row in self.rows}
        aucs = {row: self.realism_auc(row if row in fitted else FULL)
                for row in tqdm(self.rows if self.realism is not None else (), desc="realism AUCs", unit="row",
                                disable=not self.progress)}
        summary = self.summary(results, aucs)
        write_atomic(self.out_dir / "ablation.json", json.dumps(summary, indent=2).encode())
        write_atomic(self.out_dir / "ablation.md", markdown(summary).encode())
        return summary

    def summary(self, results: dict[str, list[dict]], aucs: dict[str, dict]) -> dict:
        """Per row: means, per-seed values and paired differences to ``full``."""
        real = self.experiment.real()
        full = {r["seed"]: r for r in results[FULL]}
        rows = {}
        for row, runs in results.items():
            block: dict = {"switched_off": _switched_off(row), "same_as_full": self.same_as_full(row),
                           "synthetic_hash": self.synthetic(row).config_hash,
                           "fit_seconds": [r["fit_seconds"] for r in runs]}
            for figure in FIGURES:
                values = [r[figure] for r in runs]
                diffs = [r[figure] - full[r["seed"]][figure] for r in runs if r["seed"] in full]
                block[figure] = {"mean": float(np.mean(values)), "std": float(np.std(values)), "per_seed": values,
                                 "diff_vs_full": {"mean": float(np.mean(diffs)), "per_seed": diffs}}
            poses = sorted({pose for r in runs for pose in r.get(BY_POSE, {})})
            block[BY_POSE] = {pose: float(np.mean([r[BY_POSE][pose] for r in runs])) for pose in poses}
            names = [name for name in self.experiment.class_names if name in runs[0][BY_CLASS]["accuracy"]]
            block[BY_CLASS] = {
                "accuracy": {n: float(np.mean([r[BY_CLASS]["accuracy"][n] for r in runs])) for n in names},
                "prediction_share": {n: float(np.mean([r[BY_CLASS]["prediction_share"][n] for r in runs]))
                                     for n in self.experiment.class_names},
                "taken_for_per_seed": {n: [r[BY_CLASS]["taken_for"][n] for r in runs] for n in names}}
            block["realism_auc"] = aucs[row]["auc"] if row in aucs else None
            rows[row] = block
        return {
            "rows": rows,
            "seeds": self.config.seeds,
            "chance": 1.0 / len(self.experiment.class_names),
            "test_frames": int((real.partition == TEST).sum()),
            "training_sector_frames": int((real.partition == TRAIN).sum()),
            "training_sector_frames_by_class": {
                name: float(np.mean(real.labels[real.partition == TRAIN] == c))
                for c, name in enumerate(self.experiment.class_names)},
            "stopped_on": REAL_VALIDATION,
            "calibrated": self.config.calibrated,
            "config": self.config.to_json(),
            "per_seed": [r for row, runs in results.items() if not self.same_as_full(row) for r in runs],
            "realism": {row: auc for row, auc in aucs.items()},
        }


FIGURES = ("test_accuracy", "training_sector_accuracy")
"""What each fit is scored by."""
BY_POSE = "training_sector_accuracy_by_pose"
"""Each fit's training-sector accuracy per real pose (a diagnostic: which pose the set fails on)."""
BY_CLASS = "training_sector_by_class"
"""Each fit's training-sector frames per real class (`Sim2RealExperiment.accuracy_by_class`: accuracy,
the class most taken for, share of the predictions): which objects the set fails on, and which of its
objects' crops absorb the real frames of others."""


def _switched_off(row: str) -> str:
    if row == FULL:
        return "nothing (every term on)"
    if row == PHYSICS_DEFAULTS:
        return "the calibration (SimAppearance() physics defaults, every term on)"
    term = TERMS[row]
    return f"{term.what} [{', '.join(f'{k}={v}' for k, v in term.settings.items())}]"


def _row_task(ablation: SimAblation, job: tuple[str, int]) -> dict:
    """The task of one row and seed (executor seam)."""
    set_torch_threads(ablation.config.cnn.threads)
    return ablation.run_row(*job)


def markdown(summary: dict) -> str:
    """The summary as a Markdown table (accuracies: mean over seeds, per-seed values in brackets)."""
    def cell(block: dict, key: str = "") -> str:
        values = block["diff_vs_full"] if key else block
        sign = "+" if key else ""
        seeds = ", ".join(f"{v:{sign}.3f}" for v in values["per_seed"])
        return f"{values['mean']:{sign}.3f} ({seeds})"

    lines = [f"Sim-only CNN, single-look accuracy on the real frames; {summary['seeds']} seed(s), mean (per seed); "
             f"diff: paired, row minus full, same seeds. Chance {summary['chance']:.3f}; "
             f"{summary['test_frames']} test-sector and {summary['training_sector_frames']} training-sector frames.",
             "",
             "| row | test sectors | diff vs full | training sectors | diff vs full | training sectors by pose "
             "| realism AUC | switched off |",
             "|---|---|---|---|---|---|---|---|"]
    for row, block in summary["rows"].items():
        test, train = block["test_accuracy"], block["training_sector_accuracy"]
        auc = "" if block["realism_auc"] is None else f"{block['realism_auc']:.3f}"
        poses = ", ".join(f"{pose} {value:.3f}" for pose, value in block[BY_POSE].items())
        note = " (already off in full: the same set and fits)" if block["same_as_full"] else ""
        lines.append(f"| {row} | {cell(test)} | {cell(test, 'diff')} | {cell(train)} | {cell(train, 'diff')} | {poses} "
                     f"| {auc} | {block['switched_off']}{note} |")
    full = summary["rows"].get(FULL)
    if full is not None:
        by_class = full[BY_CLASS]
        frames = summary["training_sector_frames_by_class"]
        lines += ["", f"Row `{FULL}`, real training-sector frames per class (mean over seeds; taken for: the other "
                  "class they are most often predicted as, per seed; share of predictions against the class's share "
                  "of the frames):", "",
                  "| class | accuracy | taken for | share of predictions | share of frames |", "|---|---|---|---|---|"]
        for name, accuracy in by_class["accuracy"].items():
            taken = ", ".join("-" if seed is None else f"{seed[0]} {seed[1]:.2f}"
                              for seed in by_class["taken_for_per_seed"][name])
            lines.append(f"| {name} | {accuracy:.3f} | {taken} | {by_class['prediction_share'][name]:.3f} "
                         f"| {frames[name]:.3f} |")
    return "\n".join(lines) + "\n"
