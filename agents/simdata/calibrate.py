"""``active-fls calibrate-sim``: fit the simulator's appearance to real ARIS crops of the training sectors.

What it sees of the real data: only the summary statistics of `sim.crop_statistics` over the
real frames of the **training sectors** (`models.splits.sector_partition` == TRAIN); a
test-sector file is never opened, and no recogniser is trained.

What it fits (`sim.appearance.SimAppearance`, flat names), in two stages:

1. **scene-wide** (`GLOBAL_SEARCH`): receiver gain and display span and law, the pulse and beam
   point-spread widths, the side lobes, speckle looks, the plate's backscatter, the shells'
   transmission gain, and the across-fan beam pattern with the heading offset that puts the
   target off the fan's centre (which `port_balance` sees); objective: the mean over objects of
   each object's misfit;
2. **per object** (`OBJECT_SEARCH`), one object at a time with the scene-wide values fixed:
   its reflectivity, specular share, transmission, reverberation and crop size in beams (the
   empty turntable: its crop size only); objective: that object's misfit.

An object's misfit is the mean of log(1 + d^2) over every statistic, d the standardised
distance (`sim.crop_statistics.standardised_distance`) between its rendered and its real crops. Rendered crops come from make-synthetic's own scene randomisation
(`agents.simdata.synthetic.sample_draw`): ``draws`` scene draws per object, ``looks`` views of
each at evenly spread aspects, with the same seeds in every trial (common random numbers, so two
trials differ by their parameters only).

The optimiser is optuna's TPE sampler, seeded; every trial is stored in ``<out>.journal``
(optuna's journal file), so an interrupted run resumes where it stopped, and a lock beside the
output keeps two runs from writing it at once. The result, ``<out>`` (JSON, written
atomically), holds the fitted appearance (`sim.appearance.load_calibration` reads it), every
object's misfit before and after, the real and rendered statistics, and the config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import draw_view_source, sample_draw
from models.io import exclusive_lock, write_atomic
from models.splits import TRAIN, sector_partition
from models.turntable import Task, TurntableDataset, read_gray
from sim.appearance import OBJECT_PARAMETERS, SimAppearance
from sim.catalogue import DEBRIS_NAMES, PLATFORM_NAME, scene_digest
from sim.crop_statistics import STATISTICS, crop_statistics, standardised_distance, summarise

GLOBAL_SEARCH: dict[str, tuple[float, float]] = {
    "gain_db": (-10.0, 10.0),
    "display_range_db": (12.0, 45.0),
    "display_power": (0.0, 0.6),
    "psf_range_bins": (0.0, 2.0),
    "psf_beams": (0.2, 2.0),
    "sidelobe_level_db": (-32.0, -10.0),
    "detection_range_bins": (0.0, 2.0),
    "speckle_looks": (1, 4),
    "plate_reflectivity": (0.05, 0.6),
    "transmission_gain": (0.0, 1.5),
    "azimuth_edge_gain_db": (-20.0, 0.0),
    "heading_offset_deg": (-8.0, 8.0),
}
"""Search range of each scene-wide parameter (inside `SimAppearance.bounds`; integers stay integers).
The seafloor's backscatter is not fitted: the real object crops show the plate, never the floor
(the valve aside). In the two fits that included it the floor came out five times brighter than
the physics default (0.144 and 0.147 against 0.03), filling the rendered crops' shadows, and
sim-only accuracy on the real training sectors fell (seed 0: 0.08 and 0.26, against 0.34 at the
physics defaults)."""
OBJECT_SEARCH: dict[str, tuple[float, float]] = {
    "reflectivity": (0.05, 1.0),
    "specular": (0.0, 1.0),
    "transmission": (0.0, 0.9),
    "reverberation": (0.0, 0.8),
}
"""Search range of each per-object acoustic parameter; the crop size searches `CROP_SEARCH_FACTOR`
around the catalogue's value."""
CROP_SEARCH_FACTOR = 1.5
"""Crop widths and heights in beams search [default / f, default * f]."""
CROP_PARAMETERS = tuple(name for name in OBJECT_PARAMETERS if name.startswith("crop_"))


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    """One calibration run (its hash keys the journal's studies, so a changed search never resumes
    an old one)."""

    objects: tuple[str, ...] = DEBRIS_NAMES
    """Catalogue objects fitted (each must have real frames)."""
    draws: int = 4
    """Scene draws per object rendered in every trial."""
    looks: int = 3
    """Views per draw, at evenly spread aspects."""
    global_trials: int = 60
    """Trials of the scene-wide stage."""
    object_trials: int = 30
    """Trials per object of the per-object stage."""
    rounds: int = 2
    """Passes of (scene-wide, then per-object) stages: a later pass refits the scene-wide values
    to the fitted objects, and the objects to those."""
    seed: int = 0
    """Seeds the optimiser and every rendered draw and look."""
    start: SimAppearance = dataclasses.field(default_factory=SimAppearance)
    """The appearance the fit starts from (and keeps where it fits nothing)."""
    parameters: tuple[str, ...] = ()
    """Fit only these (scene-wide names of `GLOBAL_SEARCH`, per-object ones by their last part,
    e.g. ``reflectivity``); empty: all of them."""

    def __post_init__(self) -> None:
        for name in ("draws", "looks", "rounds"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("global_trials", "object_trials"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not self.objects:
            raise ValueError("objects must name at least one catalogue object")
        unknown = sorted(set(self.parameters) - set(GLOBAL_SEARCH) - set(OBJECT_PARAMETERS))
        if unknown:
            raise ValueError(f"unknown parameters {unknown}; choose from {sorted(GLOBAL_SEARCH) + list(OBJECT_PARAMETERS)}")
        SyntheticConfig(objects=self.objects)  # validates the names

    def to_json(self) -> dict:
        data = dataclasses.asdict(self)
        data["start"] = self.start.to_json()
        data["objects"] = list(self.objects)
        data["parameters"] = list(self.parameters)
        return data

    def fits(self, flat_name: str) -> bool:
        """Whether parameter `flat_name` is fitted."""
        return not self.parameters or flat_name.rsplit(".", 1)[-1] in self.parameters

    @property
    def config_hash(self) -> str:
        """Hash of everything but the trial and round counts: a rerun with more extends the same studies."""
        search = {k: v for k, v in self.to_json().items() if k not in ("global_trials", "object_trials", "rounds")}
        search["scene"] = scene_digest()  # trials rendered with another geometry are not resumed into this fit
        search["statistics"] = list(STATISTICS)  # nor trials scored on another set of statistics
        return hashlib.sha256(json.dumps(search, sort_keys=True).encode()).hexdigest()[:16]


# ----- the two sides ----------------------------------------------------------------------------


def real_statistics(data_dir: Path, objects: tuple[str, ...]) -> dict[str, dict]:
    """Summaries of the real object crops of the training sectors, per object; test-sector and
    guard-band files are never opened."""
    dataset = TurntableDataset.open(Path(data_dir), Task("objects18", "object"))
    by_object: dict[str, list[dict]] = {name: [] for name in objects}
    frames = [f for f in dataset.frames if f.object_name in by_object]
    train = sector_partition(np.array([f.azimuth_deg for f in frames])) == TRAIN
    for frame in tqdm([f for f, keep in zip(frames, train) if keep], desc="real training-sector crops", leave=False):
        by_object[frame.object_name].append(crop_statistics(read_gray(frame.path)))
    missing = sorted(name for name, rows in by_object.items() if not rows)
    if missing:
        raise ValueError(f"{data_dir} has no training-sector object crops of {missing}")
    return {name: summarise(rows) for name, rows in by_object.items()}


def rendered_statistics(appearance: SimAppearance, config: CalibrationConfig, objects: tuple[str, ...]) -> dict[str, dict]:
    """Summaries of crops rendered with `appearance` (draws x looks per object, fixed seeds)."""
    synthetic = SyntheticConfig(objects=config.objects, appearance=appearance, seed=config.seed)
    result = {}
    for name in objects:
        o = config.objects.index(name)
        rows = []
        for d in range(config.draws):
            source, target = draw_view_source(synthetic, sample_draw(synthetic, o, d))
            for look in range(config.looks):
                aspect = 360.0 * (look + d / config.draws) / config.looks
                rng = np.random.default_rng([config.seed, o, d, look])
                rows.append(crop_statistics(source.view(target, aspect, rng).image))
        result[name] = summarise(rows)
    return result


def misfit(rendered: dict, real: dict) -> float:
    """One object's misfit: the mean over the statistics of log(1 + d^2), d the standardised
    distance. A robust (Cauchy) loss: with squared distances one statistic far outside the real
    spread (the dark fraction, whose real spread is tiny) outweighed all others, and the fit
    bought it back with a seafloor five times brighter and a lower object-to-background contrast."""
    distance = np.array(list(standardised_distance(rendered, real).values()))
    return float(np.mean(np.log1p(distance * distance)))


# ----- the search -------------------------------------------------------------------------------


def _object_search(name: str, start: SimAppearance) -> dict[str, tuple[float, float]]:
    look = start.object(name)
    search = {} if name == PLATFORM_NAME else {f"objects.{name}.{p}": r for p, r in OBJECT_SEARCH.items()}
    for parameter in CROP_PARAMETERS:
        value = getattr(look, parameter)
        search[f"objects.{name}.{parameter}"] = (value / CROP_SEARCH_FACTOR, value * CROP_SEARCH_FACTOR)
    return search


def _clipped(search: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    bounds = SimAppearance.bounds()
    return {name: (max(low, bounds[name][0]), min(high, bounds[name][1])) for name, (low, high) in search.items()}


def _suggest(trial, search: dict[str, tuple[float, float]]) -> dict[str, float]:
    values = {}
    for name, (low, high) in search.items():
        if isinstance(low, int) and isinstance(high, int):
            values[name] = trial.suggest_int(name, low, high)
        else:
            values[name] = trial.suggest_float(name, float(low), float(high))
    return values


class _Stage:
    """One optuna study in the journal: minimise `objective(values)` over `search`, starting
    with a trial at the current values (so the fit can only improve on its start)."""

    def __init__(self, storage, study_name: str, seed: int, search: dict, current: dict) -> None:
        import optuna

        # Widened to hold the current value, so the enqueued start is a valid point.
        self.search = {name: (min(low, current[name]), max(high, current[name]))
                       for name, (low, high) in _clipped(search).items()}
        self.study = optuna.create_study(study_name=study_name, storage=storage, direction="minimize",
                                         sampler=optuna.samplers.TPESampler(seed=seed), load_if_exists=True)
        if not self.study.trials:
            self.study.enqueue_trial({name: current[name] for name in self.search})

    def finished(self) -> int:
        import optuna

        return sum(t.state == optuna.trial.TrialState.COMPLETE for t in self.study.trials)

    def run(self, objective: Callable[[dict], float], trials: int, bar: tqdm) -> dict[str, float]:
        remaining = max(trials - self.finished(), 0)

        def wrapped(trial) -> float:
            value = objective(_suggest(trial, self.search))
            bar.update(1)
            bar.set_postfix(best=f"{min(value, self.best_value()):.3g}")
            return value

        if remaining:
            self.study.optimize(wrapped, n_trials=remaining)
        return dict(self.study.best_params)

    def best_value(self) -> float:
        try:
            return float(self.study.best_value)
        except ValueError:  # no finished trial yet
            return float("inf")


def _fit_round(config: CalibrationConfig, real: dict, storage, prefix: str, appearance: SimAppearance,
               scene_search: dict, fitted_objects: list[str], bar: tqdm) -> SimAppearance:
    """One pass: the scene-wide stage, then each object's stage; returns the refitted appearance."""
    def scene_wide(values: dict, base=appearance) -> float:
        rendered = rendered_statistics(base.replace_flat(values), config, config.objects)
        return float(np.mean([misfit(rendered[name], real[name]) for name in config.objects]))

    if config.global_trials and scene_search:
        stage = _Stage(storage, f"{prefix}-scene", config.seed, scene_search, appearance.to_flat())
        bar.update(min(stage.finished(), config.global_trials))
        appearance = appearance.replace_flat(stage.run(scene_wide, config.global_trials, bar))
    for i, name in enumerate(fitted_objects):
        if not config.object_trials:
            break
        fixed = appearance
        search = {flat: r for flat, r in _object_search(name, fixed).items() if config.fits(flat)}

        def one_object(values: dict, name=name, fixed=fixed) -> float:
            return misfit(rendered_statistics(fixed.replace_flat(values), config, (name,))[name], real[name])

        stage = _Stage(storage, f"{prefix}-{name}", config.seed + 1 + i, search, fixed.to_flat())
        bar.update(min(stage.finished(), config.object_trials))
        appearance = fixed.replace_flat(stage.run(one_object, config.object_trials, bar))
    return appearance


def calibrate(config: CalibrationConfig, data_dir: Path, out: Path, progress: bool = True) -> dict:
    """Run (or resume) the calibration of `config` against the real frames in `data_dir`; write
    and return the calibration file's content."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    optuna.logging.set_verbosity(logging.WARNING)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    journal = out.with_name(out.name + ".journal")
    with exclusive_lock(out.with_name(out.name + ".lock")):
        real = real_statistics(data_dir, config.objects)
        storage = JournalStorage(JournalFileBackend(str(journal)))
        prefix = f"calibrate-{config.config_hash}"
        appearance = config.start
        before = rendered_statistics(appearance, config, config.objects)
        scene_search = {name: r for name, r in GLOBAL_SEARCH.items() if config.fits(name)}
        fitted_objects = [name for name in config.objects
                          if any(config.fits(flat) for flat in _object_search(name, appearance))]
        total = config.rounds * (config.global_trials * bool(scene_search) + config.object_trials * len(fitted_objects))
        with tqdm(total=total, desc="calibrate-sim trials", unit="trial", disable=not progress) as bar:
            for round_ in range(config.rounds):
                appearance = _fit_round(config, real, storage, f"{prefix}-round{round_}", appearance,
                                        scene_search, fitted_objects, bar)
        after = rendered_statistics(appearance, config, config.objects)
        result = {
            "appearance": appearance.to_json(),
            "misfit": {name: {"start": misfit(before[name], real[name]), "fitted": misfit(after[name], real[name])}
                       for name in config.objects},
            "mean_misfit": {"start": float(np.mean([misfit(before[n], real[n]) for n in config.objects])),
                            "fitted": float(np.mean([misfit(after[n], real[n]) for n in config.objects]))},
            "statistics": {name: {"real": real[name], "start": before[name], "fitted": after[name]}
                           for name in config.objects},
            "real_frames": "training sectors only (models.splits.sector_partition == TRAIN)",
            "config": config.to_json(),
            "config_hash": config.config_hash,
        }
        write_atomic(out, (json.dumps(result, indent=2) + "\n").encode())
    return result
