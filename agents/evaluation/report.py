"""``report.md``: the evaluation report as tables (the paper's Tables 1 and 2, accuracy after n
looks, ablations), rendered from ``report.json``'s dictionary."""

from __future__ import annotations

from models.protocol import NUM_VIEWPOINTS

DEFAULT_AGENTS = ("proposed", "model_free", "greedy_eig", "random", "sweep", "all_views")
"""The agents ``evaluate`` compares unless told otherwise; other PPO policies are ablations."""


def _fmt(value: float | None, digits: int = 3) -> str:
    return "never" if value is None else f"{value:.{digits}f}"


def _ablations(report: dict) -> list[str]:
    """PPO belief-state agents whose observation or reward differs from ``proposed``'s."""
    agents = report["protocol"]["agents"]
    return [name for name, spec in agents.items()
            if name not in DEFAULT_AGENTS and spec["policy_dir"] is not None]


def render_markdown(report: dict) -> str:
    """report.md: Table 1 (recognition), Table 2 (timing), ablations."""
    protocol = report["protocol"]
    conditions = report["conditions"]
    lines = [
        "# Active viewpoint selection: evaluation",
        "",
        f"Split `{protocol['split']}`, source `{protocol['source']}`, {protocol['episodes']} test episodes per "
        f"condition (the same for every agent), seed {protocol['seed']}, look table `{protocol['table_key']}`. "
        f"Step and episode times from: {protocol['timing_source']}.",
        "",
        "## Table 1: recognition",
        "",
        "| condition | agent | final accuracy [95% CI] | steps to 90% | mean looks | mean path [m] | ECE |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for condition, block in conditions.items():
        for name, m in block["agents"].items():
            lo, hi = m["final_accuracy_ci95"]
            lines.append(f"| {condition} | {name} | {m['final_accuracy']:.3f} [{lo:.3f}, {hi:.3f}] | "
                         f"{_fmt(m['steps_to_90'], 2)} | {m['mean_observations']:.2f} | "
                         f"{m['mean_path_length_m']:.2f} | {m['ece_final_belief']:.3f} |")
    lines += ["", "## Table 2: computation (medians, one thread)", "",
              "| condition | agent | decision per step [ms] | whole look [ms] | episode [ms] |",
              "| --- | --- | --- | --- | --- |"]
    for condition, block in conditions.items():
        for name, m in block["agents"].items():
            lines.append(f"| {condition} | {name} | {_fmt(m['decision_ms_median'], 4)} | "
                         f"{_fmt(m['step_ms_median'], 3)} | {_fmt(m['episode_ms_median'], 3)} |")
    lines += ["", "## Accuracy after n looks", "",
              "| condition | agent | " + " | ".join(str(n) for n in range(1, NUM_VIEWPOINTS + 1)) + " |",
              "| --- | --- | " + " | ".join("---" for _ in range(NUM_VIEWPOINTS)) + " |"]
    for condition, block in conditions.items():
        for name, m in block["agents"].items():
            lines.append(f"| {condition} | {name} | " + " | ".join(f"{a:.3f}" for a in m["accuracy_by_observations"]) + " |")
    ablations = _ablations(report)
    lines += ["", "## Ablations", ""]
    if ablations:
        lines += ["| condition | agent | trained as | final accuracy | mean looks | steps to 90% |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for condition, block in conditions.items():
            for name in ("proposed", *ablations):
                if name in block["agents"]:
                    m = block["agents"][name]
                    training = protocol["agents"][name]["training"] or {}
                    variant = ", ".join(f"{k}={training[k]}" for k in ("orientation_features", "info_reward")
                                        if k in training)
                    lines.append(f"| {condition} | {name} | {variant} | {m['final_accuracy']:.3f} | "
                                 f"{m['mean_observations']:.2f} | {_fmt(m['steps_to_90'], 2)} |")
    else:
        lines.append("No ablation policies were given (evaluate `--policy NAME=DIR` adds one).")
    lines += ["", "Plots: `accuracy_vs_looks.png`, `accuracy_vs_looks_pareto.png` (final accuracy against mean "
              "looks; NAME@VALUE rows joined into one curve per NAME), `trajectories.png`, `timing.png`.", ""]
    return "\n".join(lines)
