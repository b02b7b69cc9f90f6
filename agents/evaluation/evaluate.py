"""Side-by-side evaluation of viewpoint agents under the GUIDE's protocol, and its report.

``evaluate(config)`` draws one list of test episodes per condition (target sequence, azimuth
offset in an even sector, start viewpoint, perturbed draw per viewpoint) and replays exactly
those episodes for every agent. Accuracies come from the cached look table; decision times are
measured around ``agent.act`` in that run; whole-look and whole-episode times are measured live
(``perception.observe`` on the frame image, decoded in advance; belief update; decision; the
episodes those of the table, the conditions' synthetic perturbations untimed) on the first
``live_timing_episodes`` episodes when a perception pipeline is given or can be loaded, all in
this process on one thread after warm-up, the agents taking turns episode by episode. Without
one, step and episode times are the table run's and ``timing_source`` says ``table``.

Writes ``report.json`` (``protocol`` and ``conditions.{clean,perturbed}.agents.NAME`` =
METRICS of :func:`agents.metrics.summarize`), ``report.md`` (the paper's Tables 1 and 2 plus
extra columns and the ablation rows) and the plots under ``out_dir``.

Agents with a parameter in their name (:data:`agents.policies.AGENT_VARIANTS`) get one row per
value: ``pomcp_budgets`` adds ``pomcp@BUDGET`` rows, ``stop_confidences`` adds ``NAME@C`` for
every confidence-stop baseline among ``agents`` (``sweep@0.99``), so the PPO policies, which
choose when to stop themselves, are compared with each baseline's whole accuracy/looks curve
(``accuracy_vs_looks_pareto.png``) rather than with one arbitrary threshold.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from agents.env import ActiveFLSEnv, EpisodeSpec, TableLookSource
from agents.episode import EpisodeRecord, play_episode
from agents.evaluation.config import EvaluateConfig
from agents.evaluation.metrics import (RELIABILITY_AGENT, EpisodeLog, frontier_statement, paired_difference,
                                      reliability_by_observations, seed_spread, summarize)
from agents.evaluation.plots import (plot_accuracy_curves, plot_accuracy_vs_looks, plot_budget_curve, plot_reliability,
                                     plot_timing, plot_trajectories)
from agents.evaluation.report import render_markdown
from agents.executors import Executor, LocalExecutor
from agents.policies.base import Agent, AgentContext
from agents.policies.registry import make_agent
from models.fusion import FusionModel
from models.io import ensure_writable_dir, write_atomic
from models.look_table import LookTable, SequenceLooks, confidence_summary
from models.paths import cnn_checkpoint, resolve_data_dir
from models.protocol import CONDITIONS, Condition
from models.threads import set_torch_threads


class Perceiver(Protocol):
    def observe(self, image_gray_u8: np.ndarray, rng: np.random.Generator | None = None,
                perturbed: bool = False) -> Any: ...


class LiveLookSource:
    """Runs a look live with ``perception.observe`` (timing only).

    A look's time is the GUIDE's ``step_ms``: preprocess, CNN, orientation, belief, decision. Two
    things a vehicle does not compute stay out of it: reading files (the frames of the table are
    decoded from their PNG files once, up front; the sonar hands over an image in memory) and the
    synthetic occlusion and jitter of the perturbed and occluded_arc conditions (the world does
    that to the image). So every live look runs the clean pipeline on the frame, whose cost does
    not depend on the pixels, and hands the env the table's posterior and orientation of the
    look's frame and draw: the timed episodes are the reported ones, look for look, perturbed
    draws included."""

    def __init__(self, perception: Perceiver, table: LookTable) -> None:
        from models.turntable import read_gray  # local: only live timing reads images

        for sequence in table.sequences:
            if not sequence.frame_paths:
                raise ValueError(f"sequence {sequence.sequence_id} has no frame paths for live looks")
        self._images = {sequence.sequence_id: [read_gray(Path(p)) for p in sequence.frame_paths]
                        for sequence in table.sequences}
        self.perception = perception
        self._table = TableLookSource()

    def look(self, sequence: SequenceLooks, frame: int, draw: int,
             rng: np.random.Generator) -> tuple[np.ndarray, float]:
        self.perception.observe(self._images[sequence.sequence_id][frame])
        return self._table.look(sequence, frame, draw, rng)


def draw_episodes(table: LookTable, count: int, condition: Condition | float,
                  rng: np.random.Generator, partition: str = "test") -> list[EpisodeSpec]:
    """Episodes of ``partition`` under the sector protocol and ``condition`` (a float is a
    perturbed share)."""
    if not isinstance(condition, Condition):
        condition = Condition(perturbed_probability=float(condition))
    sampler = ActiveFLSEnv(table, partition=partition, perturbed_probability=condition.perturbed_probability,
                           arc_probability=condition.arc_probability)
    return [sampler.sample_episode(rng) for _ in range(count)]


FIRST_LOOK = "first_look"
"""Curve point of the frontier: declare after the first look (1 look, the same for every agent)."""
BASELINE_AGENTS = ("greedy_eig", "random", "sweep", "all_views", "pomcp")
"""Agents (and their NAME@VALUE rows) that make up the baselines' accuracy-vs-looks curve."""


def _is_baseline(name: str) -> bool:
    return name.partition("@")[0] in BASELINE_AGENTS


def _record_episodes(config: EvaluateConfig, condition: str, name: str, env: ActiveFLSEnv, agent: Agent,
                     table: LookTable, specs: list[EpisodeSpec], seeds: list[int]) -> None:
    """Rerun recordings of the first ``config.rerun_episodes`` episodes (replayed; timing unaffected)."""
    from agents.recording.files import record_evaluation_episodes
    from agents.recording.images import TurntableImages
    from agents.recording.log import EpisodeMetadata
    from sonar_render import ARIS_EXPLORER_3000

    policy_dir = config.policy_dir(name)
    metadata = EpisodeMetadata(agent=name, seed=config.seed, source=config.source, condition=condition,
                               checkpoint=str(cnn_checkpoint(config.cnn_dir)), table_key=table.key,
                               policy_dir=None if policy_dir is None else str(policy_dir))
    count = config.rerun_episodes
    record_evaluation_episodes(config.rerun_dir, condition, env, agent, specs[:count], seeds[:count], metadata,
                               ARIS_EXPLORER_3000, TurntableImages(table))


def _load_perception(config: EvaluateConfig) -> Perceiver | None:
    from models.perception import Perception

    checkpoint = cnn_checkpoint(config.cnn_dir)
    if not checkpoint.is_file():
        warnings.warn(f"no CNN checkpoint at {checkpoint}; step and episode times come from the table")
        return None
    # crossfit_adjacent's member depends on the frame; each member costs what the full CNN costs.
    return Perception.load(checkpoint, deploy="crossfit_mean" if config.deploy == "crossfit_mean" else "full")


def _pick_trajectories(logs: list[EpisodeLog]) -> list[tuple[str, EpisodeLog]]:
    right = [log for log in logs if log.correct] or logs
    confident = min(right, key=lambda log: (log.looks, -log.final_confidence))
    ambiguous = max(logs, key=lambda log: (log.looks, -float(np.max(log.beliefs[0]))))
    return [("confident episode", confident), ("ambiguous episode", ambiguous)]


def _timed_runs(env: ActiveFLSEnv, agent: Agent, episodes: list[tuple[EpisodeSpec, int]],
                warmup: int) -> list[EpisodeRecord]:
    """Play ``warmup`` untimed episodes, then every episode of ``episodes``."""
    for spec, seed in episodes[:warmup]:
        play_episode(env, agent, spec, seed)
    return [play_episode(env, agent, spec, seed) for spec, seed in episodes]


def _play_shard(shared: tuple[EvaluateConfig, LookTable, FusionModel],
                task: tuple[str, list[tuple[EpisodeSpec, int]]]) -> tuple[list[EpisodeLog], list[float], list[float]]:
    """The task of one shard (executor seam): agent ``name`` on the given episodes from the table,
    after ``warmup_episodes`` untimed ones; its logs, step and episode times. Every episode is
    seeded by its own seed, so a shard's logs do not depend on which worker plays it or on the
    other shards."""
    config, table, fusion = shared
    name, episodes = task
    set_torch_threads(1)
    agent = make_agent(name, replace(_context(config, table, fusion), policy_dir=config.policy_dir(name)))
    env = ActiveFLSEnv(table, partition=config.partition, radius_m=config.radius_m, reward=config.reward,
                       fusion=fusion, **agent.env_options)
    records = _timed_runs(env, agent, episodes, config.warmup_episodes)
    return ([record.log() for record in records], [ms for record in records for ms in record.step_ms],
            [record.episode_ms for record in records])


def _live_times(config: EvaluateConfig, table: LookTable, agents: dict[str, Agent],
                episodes: list[tuple[EpisodeSpec, int]], live: LiveLookSource,
                fusion: FusionModel) -> dict[str, tuple[list[float], list[float]]]:
    """Step and episode times per agent on the first ``live_timing_episodes`` episodes, looks run
    live. The agents take turns episode by episode (warm-up too), so a slow phase of a shared
    machine slows every agent alike instead of whichever agent it happens to fall on."""
    envs = {name: ActiveFLSEnv(table, partition=config.partition, radius_m=config.radius_m, reward=config.reward,
                               look_source=live, fusion=fusion, **agent.env_options)
            for name, agent in agents.items()}
    for spec, seed in episodes[:config.warmup_episodes]:
        for name, agent in agents.items():
            play_episode(envs[name], agent, spec, seed)
    records: dict[str, list[EpisodeRecord]] = {name: [] for name in agents}
    for spec, seed in episodes[:config.live_timing_episodes]:
        for name, agent in agents.items():
            records[name].append(play_episode(envs[name], agent, spec, seed))
    return {name: ([ms for record in timed for ms in record.step_ms], [record.episode_ms for record in timed])
            for name, timed in records.items()}


def _context(config: EvaluateConfig, table: LookTable, fusion: FusionModel) -> AgentContext:
    return AgentContext(table=table, radius_m=config.radius_m, reward=config.reward,
                        stop_confidence=config.stop_confidence, fusion=fusion)


def _protocol(config: EvaluateConfig, table: LookTable, agents: dict[str, Agent], timing_source: str) -> dict:
    return {
        "split": "sector", "source": config.source, "episodes": config.episodes, "seed": config.seed,
        "partition": config.partition, "table_key": table.key, "timing_source": timing_source,
        "config": json.loads(json.dumps(asdict(config), default=str)),
        "agents": {name: {"env_options": agent.env_options, "training": getattr(agent, "training", None),
                          "policy_dir": None if config.policy_dir(name) is None else str(config.policy_dir(name))}
                   for name, agent in agents.items()},
    }


def _write_outputs(config: EvaluateConfig, report: dict, table: LookTable,
                   trajectory: tuple[str, list[EpisodeLog]] | None) -> None:
    out_dir = Path(config.out_dir)
    results = {c: v["agents"] for c, v in report["conditions"].items()}
    write_atomic(out_dir / "report.json", json.dumps(report, indent=2).encode())
    write_atomic(out_dir / "report.md", render_markdown(report).encode())
    plot_accuracy_curves(results, out_dir / "accuracy_vs_looks.png")
    plot_timing(results, out_dir / "timing.png")
    plot_accuracy_vs_looks(results, out_dir / "accuracy_vs_looks_pareto.png")
    if trajectory is not None:
        name, logs = trajectory
        plot_trajectories([(f"{name}: {t}", log) for t, log in _pick_trajectories(logs)],
                          table.class_names, out_dir / "trajectories.png")
    diagrams = {c: v["agents"][RELIABILITY_AGENT]["reliability_by_observations"] for c, v in report["conditions"].items()
                if RELIABILITY_AGENT in v["agents"]}
    if diagrams:
        plot_reliability(diagrams, out_dir / "reliability.png", RELIABILITY_AGENT)
    if config.pomcp_budgets:
        plot_budget_curve(results, config.budget_agents, out_dir / "pomcp_budget.png")


def _comparisons(config: EvaluateConfig, c_key: int, agents: dict[str, Agent], specs: list[EpisodeSpec],
                 logs: dict[str, list[EpisodeLog]]) -> tuple[dict, dict | None]:
    """The condition's frontier statement and the paired differences of ``proposed`` against every
    other agent, both bootstrapped over sequences on the same episodes."""
    groups = np.array([spec.sequence_index for spec in specs])
    correct = {name: np.array([log.correct for log in agent_logs], dtype=np.float64) for name, agent_logs in logs.items()}
    looks = {name: np.array([log.looks for log in agent_logs], dtype=np.float64) for name, agent_logs in logs.items()}
    block: dict = {}
    statement = None
    baselines = [n for n in agents if _is_baseline(n)]
    if baselines:
        # every agent's first look is the same, so "declare after the first look" is a point every
        # baseline reaches: the curve's left end at 1 look
        first = next(iter(logs.values()))
        correct[FIRST_LOOK] = np.array([log.predictions[0] == log.label for log in first], dtype=np.float64)
        looks[FIRST_LOOK] = np.ones(len(specs))
        baselines.append(FIRST_LOOK)
    if baselines and any(not _is_baseline(n) for n in agents):
        statement = frontier_statement(correct, looks, groups, baselines, np.random.default_rng([config.seed, c_key, 3]))
        block["frontier_curve"] = statement["curve"]
    if "proposed" in agents:
        block["paired_vs_proposed"] = {
            other: {"accuracy": paired_difference(correct["proposed"], correct[other], groups,
                                                  np.random.default_rng([config.seed, c_key, 4])),
                    "mean_observations": paired_difference(looks["proposed"], looks[other], groups,
                                                           np.random.default_rng([config.seed, c_key, 5]))}
            for other in agents if other != "proposed"}
    # POMCP's budgets in the order given (the budget plot's order), each against the one before it on
    # the same episodes: whether a larger budget changes its accuracy beyond what the sequences resolve
    budgets = [name for name in config.budget_agents if name in agents]
    if len(budgets) > 1:
        block["pomcp_budget_paired"] = {
            f"{high} - {low}": {"accuracy": paired_difference(correct[high], correct[low], groups,
                                                              np.random.default_rng([config.seed, c_key, 6])),
                                "mean_observations": paired_difference(looks[high], looks[low], groups,
                                                                       np.random.default_rng([config.seed, c_key, 7]))}
            for low, high in zip(budgets, budgets[1:])}
    return block, None if statement is None else statement["agents"]


def _condition_episodes(config: EvaluateConfig, table: LookTable, condition: str) -> list[tuple[EpisodeSpec, int]]:
    """The condition's episodes and their seeds (the same for every agent)."""
    c_key = list(CONDITIONS).index(condition)  # seeds per condition name, not per position
    specs = draw_episodes(table, config.episodes, CONDITIONS[condition],
                          np.random.default_rng([config.seed, c_key]), config.partition)
    seeds = [int(s) for s in np.random.default_rng([config.seed, c_key, 1]).integers(2**31, size=len(specs))]
    return list(zip(specs, seeds))


def _play_table_runs(config: EvaluateConfig, table: LookTable, fusion: FusionModel, agents: tuple[str, ...],
                     episodes: dict[str, list[tuple[EpisodeSpec, int]]], executor: Executor | None) -> dict:
    """(condition, agent) -> (logs, step ms, episode ms) of the table runs, played in shards of
    ``episodes_per_task`` episodes on ``executor`` and put back in episode order."""
    size = config.episodes_per_task
    keys = [(condition, name, start) for condition in config.conditions for name in agents
            for start in range(0, config.episodes, size)]
    tasks = [(name, episodes[condition][start:start + size]) for condition, name, start in keys]
    shards = (executor or LocalExecutor()).map(_play_shard, tasks, shared=(config, table, fusion), desc="evaluate",
                                               weights=[len(e) for _, e in tasks], unit="episode")
    played: dict = {}
    for (condition, name, _), shard in zip(keys, shards):
        logs, step_ms, episode_ms = played.setdefault((condition, name), ([], [], []))
        logs += shard[0]
        step_ms += shard[1]
        episode_ms += shard[2]
    return played


def evaluate(config: EvaluateConfig, table: LookTable | None = None, perception: Perceiver | None = None,
             fusion: FusionModel | None = None, executor: Executor | None = None) -> dict:
    """Run every agent on the same episodes in each condition; write and return the report.

    ``table`` overrides the cached look table of ``config.cnn_dir`` (tests pass a synthetic
    one); ``perception`` overrides loading the checkpoint of ``config.cnn_dir`` for live timing;
    ``fusion`` overrides the fusion model fitted on the table's training looks. The table runs are
    tasks of ``episodes_per_task`` episodes of one agent (:func:`_play_shard`) on ``executor``
    (default: this process; the table goes through Ray's object store once); live timing always
    runs here, in this process, after them.
    """
    from agents.training.fusion import load_or_fit_fusion

    set_torch_threads(1)
    ensure_writable_dir(config.out_dir, "the report")  # fail before the run, not after it
    if config.rerun_dir is not None:
        ensure_writable_dir(config.rerun_dir, "recordings")
    fusion_cache = None
    if table is None:
        from models.look_table_builder import load_or_build_look_table

        config = replace(config, data_dir=resolve_data_dir(config.data_dir))  # the report names the folder used
        table = load_or_build_look_table(config.cnn_dir, data_dir=config.data_dir, progress=True,
                                         deploy=config.deploy)
        fusion_cache = config.cnn_dir
    if fusion is None:
        fusion, fusion_record = load_or_fit_fusion(table, fusion_cache)
    else:
        fusion_record = {"model": fusion.to_json(), "given": True}
    if perception is None and config.live_timing_episodes > 0:
        perception = _load_perception(config)
    context = _context(config, table, fusion)
    agents = {name: make_agent(name, replace(context, policy_dir=config.policy_dir(name)))
              for name in config.all_agents}
    live = LiveLookSource(perception, table) if perception is not None else None
    report = {"protocol": _protocol(config, table, agents, "live" if live is not None else "table"),
              "conditions": {}, "frontier": {}}
    report["protocol"]["fusion"] = fusion_record
    # Whether the beliefs the policies trained on (out of fold) look like the deployed CNN's.
    report["protocol"]["single_look"] = confidence_summary(table)
    episodes = {condition: _condition_episodes(config, table, condition) for condition in config.conditions}
    played = _play_table_runs(config, table, fusion, tuple(agents), episodes, executor)
    trajectory_agent = config.trajectory_agent if config.trajectory_agent in agents else next(iter(agents))
    trajectory = None
    for condition in config.conditions:
        c_key = list(CONDITIONS).index(condition)
        specs, seeds = (list(x) for x in zip(*episodes[condition]))
        results, logs_by_agent = {}, {}
        live_times = _live_times(config, table, agents, episodes[condition], live, fusion) if live is not None else {}
        for name, agent in agents.items():
            logs, step_ms, episode_ms = played[condition, name]
            step_ms, episode_ms = live_times.get(name, (step_ms, episode_ms))
            results[name] = summarize(logs, step_ms, episode_ms, report["protocol"]["timing_source"],
                                      np.random.default_rng([config.seed, c_key, 2]))
            if name == RELIABILITY_AGENT:
                results[name]["reliability_by_observations"] = reliability_by_observations(logs)
            logs_by_agent[name] = logs
            if config.rerun_dir is not None:
                env = ActiveFLSEnv(table, partition=config.partition, radius_m=config.radius_m, reward=config.reward,
                                   fusion=fusion, **agent.env_options)
                _record_episodes(config, condition, name, env, agent, table, specs, seeds)
            if condition == "clean" and name == trajectory_agent:
                trajectory = (name, logs)
        block, frontier = _comparisons(config, c_key, agents, specs, logs_by_agent)
        report["conditions"][condition] = {"agents": results, **block}
        if frontier is not None:
            report["frontier"][condition] = frontier
    report["seed_spread"] = seed_spread(report)
    _write_outputs(config, report, table, trajectory)
    return report
