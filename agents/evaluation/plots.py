"""Figures of training and evaluation, and atomic writing of every output file of agents/.

Each plot function takes plain data (curve rows, METRICS dicts, episode logs) and a path, and
writes one PNG atomically; nothing here computes a metric.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from models.protocol import NUM_VIEWPOINTS, VIEWPOINT_SPACING_DEG  # noqa: E402
from agents.evaluation.metrics import EpisodeLog  # noqa: E402
from models.io import write_atomic  # noqa: E402


def _save(figure: plt.Figure, path: str | os.PathLike) -> None:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=120, bbox_inches="tight")
    plt.close(figure)
    write_atomic(path, buffer.getvalue())


def plot_training_curve(rows: Sequence[Mapping], path: str | os.PathLike, title: str) -> None:
    """Mean episode reward, declared-class accuracy and looks per episode against env steps."""
    figure, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    steps = [r["timesteps"] for r in rows]
    for axis, key, label in zip(axes, ("episode_reward_mean", "accuracy", "episode_length_mean"),
                                ("mean episode reward", "accuracy (train episodes)", "steps per episode")):
        axis.plot(steps, [r[key] for r in rows], marker="." if len(rows) < 30 else None)
        axis.set_xlabel("env steps")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    figure.suptitle(title)
    _save(figure, path)


def plot_accuracy_curves(conditions: Mapping[str, Mapping[str, Mapping]], path: str | os.PathLike) -> None:
    """Accuracy against number of looks, one line per agent, one panel per condition."""
    figure, axes = plt.subplots(1, len(conditions), figsize=(6 * len(conditions), 4), squeeze=False)
    looks = np.arange(1, NUM_VIEWPOINTS + 1)
    for axis, (condition, agents) in zip(axes[0], conditions.items()):
        for name, metrics in agents.items():
            axis.plot(looks, metrics["accuracy_by_observations"], marker="o", label=name)
        axis.axhline(0.9, color="grey", linestyle=":", linewidth=1)
        axis.set_title(condition)
        axis.set_xlabel("looks (a stopped episode keeps its decision)")
        axis.set_ylabel("accuracy")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    _save(figure, path)


def plot_accuracy_vs_looks(conditions: Mapping[str, Mapping[str, Mapping]], path: str | os.PathLike) -> None:
    """Final accuracy against mean looks, one panel per condition. Agents named ``NAME@VALUE``
    (threshold or budget rows) and a plain ``NAME`` beside them form one curve per NAME, ordered
    by looks and labelled with VALUE (the plain NAME, at its default parameter, is left unlabelled);
    every other agent is one point. Looks on a log axis (1 to 8). Up and left is better."""
    figure, axes = plt.subplots(1, len(conditions), figsize=(7 * len(conditions), 5), squeeze=False)
    for axis, (condition, agents) in zip(axes[0], conditions.items()):
        groups: dict[str, list[tuple[str, Mapping]]] = {}
        for name, metrics in agents.items():
            base, _, value = name.partition("@")
            groups.setdefault(base, []).append((value, metrics))
        for base, members in groups.items():
            members.sort(key=lambda member: member[1]["mean_observations"])
            looks = [m["mean_observations"] for _, m in members]
            accuracy = [m["final_accuracy"] for _, m in members]
            if len(members) > 1:
                axis.plot(looks, accuracy, marker="o", label=base)
                for (value, _), x, y in zip(members, looks, accuracy):
                    if value:
                        axis.annotate(value, (x, y), textcoords="offset points", xytext=(4, -10), fontsize=7)
            else:
                axis.scatter(looks, accuracy, marker="*" if base.startswith("proposed") else "s", s=80,
                             zorder=3, label=base)
        axis.set_title(f"{condition}: final accuracy against looks (up-left is better)")
        axis.set_xscale("log")
        ticks = [1, 1.5, 2, 3, 4, 6, 8]
        axis.set_xticks(ticks, [f"{t:g}" for t in ticks])
        axis.minorticks_off()
        axis.set_xlabel("mean looks per episode (log scale)")
        axis.set_ylabel("final accuracy")
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    _save(figure, path)


def plot_timing(conditions: Mapping[str, Mapping[str, Mapping]], path: str | os.PathLike) -> None:
    """Median decision, step and episode times per agent (clean condition), log scale."""
    agents = next(iter(conditions.values()))
    keys = ("decision_ms_median", "step_ms_median", "episode_ms_median")
    figure, axis = plt.subplots(figsize=(max(6, 1.3 * len(agents)), 4))
    width = 0.8 / len(keys)
    for i, key in enumerate(keys):
        values = [agents[a][key] or 0.0 for a in agents]
        axis.bar(np.arange(len(agents)) + (i - 1) * width, values, width, label=key.replace("_median", ""))
    axis.set_xticks(np.arange(len(agents)), list(agents), rotation=20)
    axis.set_yscale("log")
    axis.set_ylabel("median time [ms]")
    source = {m["timing_source"] for m in agents.values()}
    axis.set_title(f"timing (one thread; step/episode from {'/'.join(sorted(source))})")
    axis.legend(fontsize=8)
    _save(figure, path)


def plot_trajectories(samples: Sequence[tuple[str, EpisodeLog]], class_names: Sequence[str],
                      path: str | os.PathLike) -> None:
    """Per sample: the viewpoint circle with the path taken (arcs, start starred, looks coloured
    in order), and the belief after each look."""
    figure, axes = plt.subplots(len(samples), 2, figsize=(12, 4.2 * len(samples)), squeeze=False,
                                gridspec_kw={"width_ratios": [1, 2.2]})
    angles = np.deg2rad(VIEWPOINT_SPACING_DEG * np.arange(NUM_VIEWPOINTS))
    for (title, log), (circle, belief) in zip(samples, axes):
        circle.plot(np.cos(np.linspace(0, 2 * np.pi, 200)), np.sin(np.linspace(0, 2 * np.pi, 200)),
                    color="lightgrey")
        circle.scatter(np.cos(angles), np.sin(angles), color="grey", zorder=2)
        for k, a in enumerate(angles):
            circle.annotate(str(k), (1.15 * np.cos(a), 1.15 * np.sin(a)), ha="center", va="center")
        xs, ys = np.cos(angles[list(log.viewpoints)]), np.sin(angles[list(log.viewpoints)])
        for a, b in zip(log.viewpoints[:-1], log.viewpoints[1:]):
            steps = (b - a) % NUM_VIEWPOINTS
            steps = steps - NUM_VIEWPOINTS if steps > NUM_VIEWPOINTS // 2 else steps  # shortest way round
            arc = angles[a] + np.linspace(0.0, np.deg2rad(steps * VIEWPOINT_SPACING_DEG), 30)
            circle.plot(0.97 * np.cos(arc), 0.97 * np.sin(arc), color="tab:blue", zorder=3)
        circle.scatter(xs, ys, c=np.arange(len(xs)), cmap="viridis", zorder=4, s=60)
        circle.scatter([xs[0]], [ys[0]], marker="*", s=250, color="tab:red", zorder=5, label="start")
        circle.scatter([0], [0], marker="s", color="black")
        circle.set_aspect("equal")
        circle.set_axis_off()
        verdict = "right" if log.correct else "wrong"
        circle.set_title(f"{title}\n{log.looks} looks, {log.path_length_m:.1f} m, {verdict}")
        image = belief.imshow(log.beliefs, aspect="auto", cmap="magma", vmin=0, vmax=1)
        belief.set_yticks(range(log.looks), [f"look {i + 1} (v{v})" for i, v in enumerate(log.viewpoints)])
        belief.set_xticks(range(len(class_names)), class_names, rotation=60, ha="right", fontsize=7)
        belief.get_xticklabels()[log.label].set_color("tab:green")
        belief.set_title(f"belief after each look (true: {class_names[log.label]})")
        figure.colorbar(image, ax=belief, fraction=0.03)
    _save(figure, path)

REFERENCE_AGENTS = {"greedy_eig": "--", "proposed": ":"}
"""Agents drawn as horizontal references in the budget plot, with their line styles."""


def plot_budget_curve(conditions: dict[str, dict[str, dict]], agents: tuple[str, ...], path) -> None:
    """Final accuracy, mean looks and median decision time of ``agents`` (``pomcp@BUDGET``, in
    budget order) per condition, with the reference agents that were evaluated as flat lines."""
    keys = (("final_accuracy", "final accuracy"), ("mean_observations", "mean looks"),
            ("decision_ms_median", "median decision time [ms]"))
    figure, axes = plt.subplots(1, len(keys), figsize=(16, 4))
    labels = [name.partition("@")[2] for name in agents]
    for condition, results in conditions.items():
        rows = [results[name] for name in agents if name in results]
        for axis, (key, _) in zip(axes, keys):
            line, = axis.plot(labels[:len(rows)], [m[key] for m in rows], marker="o", label=f"pomcp, {condition}")
            for reference, style in REFERENCE_AGENTS.items():
                if reference in results:
                    axis.axhline(results[reference][key], color=line.get_color(), linestyle=style, linewidth=1,
                                 label=f"{reference}, {condition}")
    for axis, (_, label) in zip(axes, keys):
        axis.set_xlabel("POMCP budget per decision (simulations, or ms)")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[-1].set_yscale("log")
    axes[0].legend(fontsize=7)
    _save(figure, path)


def plot_sim2real(summary: dict, path: Path) -> None:
    """Accuracy on the real test frames against real images per object, one line per arm."""
    arms = summary["arms"]
    shots = list(arms["real_only"])
    x = np.arange(len(shots))
    figure, axis = plt.subplots(figsize=(5.5, 3.8))
    for arm, style in (("real_only", "o-"), ("sim_pretrained", "s-")):
        mean = np.array([arms[arm][k]["mean"] for k in shots])
        std = np.array([arms[arm][k]["std"] for k in shots])
        axis.errorbar(x, mean, yerr=std, fmt=style, capsize=3, label=arm)
    for arm, colour in (("sim_only", "tab:green"), ("sim_only_uncalibrated", "tab:olive"),
                        ("sim_only_synthetic_val", "tab:cyan")):
        sim = arms[arm]
        axis.axhspan(sim["mean"] - sim["std"], sim["mean"] + sim["std"], color=colour, alpha=0.2)
        axis.axhline(sim["mean"], color=colour, label=f"{arm} (k = 0)")
    axis.axhline(summary["chance"], color="grey", linestyle=":", label="chance")
    axis.set_xticks(x, shots)
    axis.set_xlabel("real training images per object (k)")
    axis.set_ylabel("single-look accuracy, real test sectors")
    axis.set_ylim(0, 1)
    axis.legend(fontsize=8)
    _save(figure, path)


def plot_reliability(diagrams: Mapping[str, Sequence[Sequence[Sequence[float]]]], path: str | os.PathLike,
                     agent: str) -> None:
    """Reliability diagrams of the fused belief after n = 1..8 looks, one panel per condition:
    ``diagrams[condition][n-1]`` is a list of (mean confidence, accuracy, looks) per non-empty bin."""
    figure, axes = plt.subplots(1, len(diagrams), figsize=(5 * len(diagrams), 4.5), squeeze=False)
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, NUM_VIEWPOINTS))
    for axis, (condition, per_n) in zip(axes[0], diagrams.items()):
        axis.plot([0, 1], [0, 1], color="grey", linestyle=":", linewidth=1)
        for n, bins in enumerate(per_n, start=1):
            if bins:
                conf, acc, _ = np.asarray(bins).T
                axis.plot(conf, acc, marker="o", markersize=3, color=colours[n - 1], label=f"{n} looks")
        axis.set_title(f"{condition}: {agent}, fused belief")
        axis.set_xlabel("confidence (top belief)")
        axis.set_ylabel("accuracy")
        axis.set_xlim(0, 1.02)
        axis.set_ylim(0, 1.02)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    _save(figure, path)


def _cue_panel(axis, classifier: Mapping) -> None:
    """Held-out AUC of the linear probe on each cue family (bars on the objects' y axis)."""
    cues = classifier["cues"]["auc"]
    families = sorted(cues, key=cues.get)
    y = np.arange(len(families))
    bars = axis.barh(y, [cues[f] for f in families], color="tab:purple")
    axis.bar_label(bars, labels=[f"{cues[f]:.2f} {f}" for f in families], fontsize=6)
    axis.axvline(0.5, color="grey", linestyle=":")
    axis.axvline(classifier["target_auc"], color="black", linestyle="--", linewidth=1)
    axis.set_xlim(0.4, 1.6)  # room for the labels: AUC and family
    axis.set_xticks(np.linspace(0.5, 1, 6))
    axis.tick_params(axis="y", left=False, labelleft=False)
    axis.set_title("by what: linear probe per cue family, held-out AUC", fontsize=9)


def plot_mean_views(views: Mapping, path: str | os.PathLike) -> None:
    """Per object, the mean recogniser view of the real and the synthetic crops side by side, on
    one grey scale (far range at the top, as in the crops)."""
    objects = list(views)
    columns = 6  # three objects per row, real and sim each
    rows = -(-len(objects) // (columns // 2))
    figure, axes = plt.subplots(rows, columns, figsize=(1.9 * columns, 2.0 * rows + 0.6), squeeze=False,
                                layout="constrained")
    stacked = np.array([views[o][side] for o in objects for side in ("real", "sim")])
    low, high = np.percentile(stacked, [1, 99])
    for axis in axes.flat:
        axis.set_axis_off()
    for k, name in enumerate(objects):
        for j, side in enumerate(("real", "sim")):
            axis = axes.flat[2 * k + j]
            axis.imshow(np.asarray(views[name][side]), cmap="gray", vmin=low, vmax=high, interpolation="bilinear")
            axis.set_title(f"{name}\n{side}", fontsize=7)
    figure.suptitle("mean recogniser view per object: real training-sector crops against synthetic crops")
    _save(figure, path)


def plot_realism(report: Mapping, statistics: Sequence[str], path: str | os.PathLike) -> None:
    """Per object, real (training sectors) against synthetic mean +- spread of each of
    ``statistics`` (one panel each, titled with its mean standardised distance over objects), the
    domain classifier's held-out AUC per object (chance 0.5, target dashed) and its cue probes;
    with a ``real_recogniser`` section, also its accuracy per object on the synthetic crops."""
    objects = list(report["statistics"])
    y = np.arange(len(objects))
    transfer = report.get("real_recogniser")
    panels = len(statistics) + 2 + (transfer is not None)
    columns = 4
    rows = -(-panels // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 0.22 * len(objects) * rows + 1.5 * rows),
                                sharey=True, squeeze=False, layout="constrained")
    for axis, name in zip(axes.flat, statistics):
        for side, offset, marker in (("real", -0.15, "o"), ("sim", 0.15, "s")):
            mean = [report["statistics"][o][side][name]["mean"] for o in objects]
            std = [report["statistics"][o][side][name]["std"] for o in objects]
            axis.errorbar(mean, y + offset, xerr=std, fmt=marker, markersize=4, capsize=2, label=side)
        distance = np.mean([report["statistics"][o]["standardised_distance"][name] for o in objects])
        axis.set_title(f"{name} (mean distance {distance:.1f})", fontsize=9)
        axis.grid(alpha=0.3)
    classifier = report["domain_classifier"]
    axis = axes.flat[len(statistics)]
    auc = [classifier["per_object"][o] for o in objects]
    bars = axis.barh(y, auc, color=["tab:red" if a > classifier["target_auc"] else "tab:green" for a in auc])
    axis.bar_label(bars, fmt="%.2f", fontsize=7)
    axis.axvline(0.5, color="grey", linestyle=":", label="chance")
    axis.axvline(classifier["target_auc"], color="black", linestyle="--", linewidth=1, label="target")
    axis.set_xlim(0, 1.12)  # room for the bar labels
    axis.set_xticks(np.linspace(0, 1, 6))
    axis.set_title(f"domain classifier held-out AUC (all: {classifier['auc']:.3f})", fontsize=9)
    axis.legend(fontsize=7)
    if transfer is not None:
        axis = axes.flat[len(statistics) + 1]
        scored = transfer["per_object"]
        accuracy = [scored[o]["accuracy"] if o in scored else np.nan for o in objects]
        bars = axis.barh(y, accuracy, color="tab:blue")
        axis.bar_label(bars, labels=[f"{a:.2f} ({scored[o]['taken_for'][0]})" if o in scored else "" for a, o in
                                     zip(accuracy, objects)], fontsize=6)
        axis.axvline(transfer["chance"], color="grey", linestyle=":", label="chance")
        axis.set_xlim(0, 1.6)  # room for the labels: accuracy (most predicted class)
        axis.set_xticks(np.linspace(0, 1, 6))
        axis.set_title(f"real recogniser on the sim crops (mean: {transfer['accuracy']:.3f})", fontsize=9)
        axis.legend(fontsize=7)
    _cue_panel(axes.flat[panels - 1], classifier)  # last: its bars are families, not the objects of the row
    for spare in axes.flat[panels:]:
        spare.set_axis_off()
    axes[0, 0].set_yticks(y, objects)
    for axis in axes[:, 0]:
        axis.tick_params(axis="y", labelsize=8)
    axes[0, 0].invert_yaxis()
    axes[0, 0].legend(fontsize=7)
    figure.suptitle("realism: real training-sector crops against synthetic crops, per object")
    _save(figure, path)
