"""``report.md``: the evaluation report as tables (the paper's Tables 1 and 2, accuracy after n
looks, ablations), rendered from ``report.json``'s dictionary."""

from __future__ import annotations

from agents.evaluation.metrics import RELIABILITY_AGENT, seed_families
from models.calibration import CALIBRATED_FLOOR_DRAWS
from models.protocol import NUM_VIEWPOINTS

DEFAULT_AGENTS = ("proposed", "model_free", "greedy_eig", "random", "sweep", "all_views")
"""The agents ``evaluate`` compares unless told otherwise; other PPO policies are ablations."""


def _fmt(value: float | None, digits: int = 3) -> str:
    return "never" if value is None else f"{value:.{digits}f}"


def _ablations(report: dict) -> list[str]:
    """PPO belief-state agents whose observation or reward differs from ``proposed``'s (the first
    seed of each; the others are in the seed table)."""
    agents = report["protocol"]["agents"]
    return [name for name in seed_families(agents)
            if name not in DEFAULT_AGENTS and agents[name]["policy_dir"] is not None]


def _seed_lines(report: dict) -> list[str]:
    spread = report.get("seed_spread") or {}
    if not spread:
        return []
    lines = ["", "## Across training seeds", "",
             "Each PPO policy trained once per seed, every seed evaluated on the same episodes; mean and "
             "sample standard deviation across seeds, then each seed's value.", "",
             "| condition | policy (seeds) | final accuracy | mean looks | D (accuracy minus the curve) |",
             "| --- | --- | --- | --- | --- |"]

    def cell(entry: dict | None, digits: int, sign: str = "") -> str:
        if entry is None:
            return "-"
        values = ", ".join(f"{v:{sign}.{digits}f}" for v in entry["values"])
        return f"{entry['mean']:{sign}.{digits}f} +- {entry['std']:.{digits}f} ({values})"

    for condition, families in spread.items():
        for family, s in families.items():
            lines.append(f"| {condition} | {family} ({len(s['members'])}) | {cell(s['final_accuracy'], 3)} | "
                         f"{cell(s['mean_observations'], 2)} | {cell(s.get('accuracy_minus_curve'), 3, '+')} |")
    return lines


def _frontier_lines(report: dict) -> list[str]:
    frontier = report.get("frontier") or {}
    if not frontier:
        return []
    lines = ["", "## Frontier: accuracy against the baselines' accuracy-vs-looks curve", "",
             "The curve is the upper envelope of the baselines' (mean looks, accuracy) points (confidence-stop rows "
             "NAME@C, POMCP budgets, all_views, and `first_look`: declaring after the first look, which every agent can), linear between them. D = an agent's accuracy minus the curve at the "
             "agent's own mean looks; its interval is a paired bootstrap over sequences (every resample recomputes "
             "the agent and every baseline on the same resampled episodes). D > 0 with the interval above 0 means "
             "above the frontier.", "",
             "| condition | agent | accuracy | mean looks | curve at those looks | D [95% CI] | fewest-looks baseline at least as accurate |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for condition, agents in frontier.items():
        for name, f in agents.items():
            matched = ("none" if f["matched_baseline"] is None
                       else f"{f['matched_baseline']} ({f['matched_baseline_mean_observations']:.2f} looks)")
            lines.append(f"| {condition} | {name} | {f['accuracy']:.3f} | {f['mean_observations']:.2f} | "
                         f"{f['curve_at_mean_observations']:.3f} | {f['accuracy_minus_curve']:+.3f} "
                         f"[{f['ci'][0]:+.3f}, {f['ci'][1]:+.3f}] | {matched} |")
    return lines


def _paired_table(report: dict, key: str, title: str, column: str, digits: int) -> list[str]:
    """A table of paired differences (accuracy and looks, each with its interval) stored per
    condition under ``key``: {row name: {"accuracy": ..., "mean_observations": ...}}."""
    blocks = {c: b[key] for c, b in report["conditions"].items() if key in b}
    if not blocks:
        return []
    lines = ["", f"## {title} (same episodes, bootstrap over sequences)", "",
             f"| condition | {column} | accuracy difference [95% CI] | looks difference [95% CI] |",
             "| --- | --- | --- | --- |"]
    for condition, rows in blocks.items():
        for name, d in rows.items():
            a, m = d["accuracy"], d["mean_observations"]
            lines.append(f"| {condition} | {name} | {a['difference']:+.{digits}f} [{a['ci'][0]:+.{digits}f}, "
                         f"{a['ci'][1]:+.{digits}f}] | {m['difference']:+.2f} [{m['ci'][0]:+.2f}, {m['ci'][1]:+.2f}] |")
    return lines


def _fusion_lines(protocol: dict) -> list[str]:
    record = protocol.get("fusion")
    if not record or "candidates" not in record:
        return []
    lines = ["", "## Fusion model (chosen on training-sector episodes)", "",
             f"Chosen: `{record['chosen']}`, exponents per number of looks "
             + ", ".join(f"{a:.3f}" for a in record["model"]["exponents"])
             + f". Fitted on {record['episodes']} training-sector episodes ({record['groups']} sequences, out-of-fold "
             "posteriors, all 8 looks in random order); held-out NLL from two folds over sequences:", "",
             "| fusion | held-out NLL (mean over n = 1..8) |", "| --- | --- |"]
    for kind, score in record["candidates"].items():
        lines.append(f"| {kind} | {score['heldout_nll_mean']:.4f} |")
    return lines


def _single_look_lines(protocol: dict) -> list[str]:
    summary = protocol.get("single_look")
    if not summary:
        return []
    deploy = protocol.get("config", {}).get("deploy", "full")
    lines = ["", "## Single look: training beliefs against deployed ones", "",
             f"Mean top probability (accuracy) of one look: `train`, the out-of-fold posteriors training episodes "
             f"use; `test`, the deployed CNN's (`--deploy {deploy}`). Policies meet at deployment the beliefs "
             "they trained on when the two agree.", "",
             "| looks | " + " | ".join(summary) + " |", "| --- | " + " | ".join("---" for _ in summary) + " |"]
    for kind in ("clean", "perturbed", "occluded"):
        cells = [summary[part].get(kind) for part in summary]
        if any(cells):
            lines.append(f"| {kind} | " + " | ".join(
                f"{c['mean_top_probability']:.3f} ({c['accuracy']:.3f})" if c else "-" for c in cells) + " |")
    return lines


def _reliability_agent_ece_lines(conditions: dict) -> list[str]:
    """Two tables for `RELIABILITY_AGENT`: each ECE value's interval over sequence resamples, and
    the ECE a calibrated belief would score on the same episodes (what the value is read against)."""
    tables = (
        ("ece_by_observations_ci95", lambda row: [f"{lo:.3f}-{hi:.3f}" for lo, hi in row],
         "95% interval of each value above, bootstrap over sequences (how finely the test sequences pin the ECE)"),
        ("ece_by_observations_calibrated_floor", lambda row: [f"{v:.3f}" for v in row],
         "the ECE a calibrated belief would score on the same episodes (same confidences, each episode's "
         f"correctness drawn as Bernoulli(confidence), mean of {CALIBRATED_FLOOR_DRAWS} draws; binned ECE is "
         "biased upwards on a finite sample, and episodes that share looks would raise this floor further)"),
    )
    lines = []
    for key, cells, caption in tables:
        rows = {c: b["agents"][RELIABILITY_AGENT][key] for c, b in conditions.items()
                if key in b["agents"].get(RELIABILITY_AGENT, {})}
        if rows:
            lines += ["", f"{RELIABILITY_AGENT}: {caption}:", "",
                      "| condition | " + " | ".join(str(n) for n in range(1, NUM_VIEWPOINTS + 1)) + " |",
                      "| --- | " + " | ".join("---" for _ in range(NUM_VIEWPOINTS)) + " |"]
            lines += [f"| {condition} | " + " | ".join(cells(row)) + " |" for condition, row in rows.items()]
    return lines


def render_markdown(report: dict) -> str:
    """report.md: Table 1 (recognition), Table 2 (timing), ablations."""
    protocol = report["protocol"]
    conditions = report["conditions"]
    lines = [
        "# Active viewpoint selection: evaluation",
        "",
        f"Split `{protocol['split']}`, source `{protocol['source']}`, {protocol['episodes']} test episodes per "
        f"condition (the same for every agent), seed {protocol['seed']}, look table `{protocol['table_key']}`. "
        f"Test looks from the `{protocol.get('config', {}).get('deploy', 'full')}` CNN. "
        f"Step and episode times from: {protocol['timing_source']}.",
        "",
        "## Table 1: recognition",
        "",
        "Intervals are 95% percentile bootstraps over turntable sequences (resampling sequences, keeping each "
        "sequence's episodes); differences between agents are paired on the same episodes.",
        "",
        "| condition | agent | final accuracy [95% CI over sequences] | steps to 90% | mean looks | mean path [m] | ECE |",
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
    lines += ["", "## Fused-belief ECE after n looks", "",
              "| condition | agent | " + " | ".join(str(n) for n in range(1, NUM_VIEWPOINTS + 1)) + " |",
              "| --- | --- | " + " | ".join("---" for _ in range(NUM_VIEWPOINTS)) + " |"]
    for condition, block in conditions.items():
        for name, m in block["agents"].items():
            if "ece_by_observations" in m:
                lines.append(f"| {condition} | {name} | " + " | ".join(f"{a:.3f}" for a in m["ece_by_observations"]) + " |")
    lines += _reliability_agent_ece_lines(conditions)
    lines += _frontier_lines(report)
    lines += _paired_table(report, "paired_vs_proposed", "Paired differences: proposed minus each agent",
                           "other agent", 3)
    lines += _paired_table(report, "pomcp_budget_paired", "POMCP budgets: each budget minus the one before it",
                           "budgets", 4)
    lines += _seed_lines(report)
    lines += _fusion_lines(protocol)
    lines += _single_look_lines(protocol)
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
