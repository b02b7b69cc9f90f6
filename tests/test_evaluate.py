"""Evaluation smoke run on a synthetic table: the report's shape, shared episodes, live timing."""

import argparse
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from agents.commands import evaluate as evaluate_command
from agents.env import ActiveFLSEnv
from agents.episode import play_episode
from agents.evaluation.evaluate import EvaluateConfig, draw_episodes, evaluate
from agents.evaluation.report import DEFAULT_AGENTS
from agents.policies.base import AgentContext
from agents.policies.registry import make_agent
from agents.training.config import TrainConfig
from agents.training.ppo import train_policy
from models.look_table import confidence_summary
from tests.fixtures import synthetic_look_table

METRIC_KEYS = {"final_accuracy", "accuracy_by_observations", "steps_to_90", "mean_observations",
               "mean_path_length_m", "decision_ms_median", "step_ms_median", "episode_ms_median",
               "final_accuracy_ci95", "accuracy_by_observations_ci95", "ece_final_belief"}


class FakePerception:
    """Stands in for models.perception.Perception: a posterior from the image's mean."""

    def __init__(self, num_classes):
        self.num_classes = num_classes
        self.calls = 0

    def observe(self, image, rng=None, perturbed=False):
        self.calls += 1
        logits = np.linspace(0.0, 1.0, self.num_classes) * float(image.mean()) / 255.0
        posterior = np.exp(logits) / np.exp(logits).sum()
        return SimpleNamespace(posterior=posterior, orientation_deg=float(image.mean()) % 180.0)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    table = synthetic_look_table(np.random.default_rng(2), num_classes=4, sequences_per_class=2)
    image = root / "frame.png"
    cv2.imwrite(str(image), np.random.default_rng(0).integers(0, 255, (32, 48), dtype=np.uint8))
    table = replace(table, sequences=tuple(replace(s, frame_paths=(str(image),) * len(s.azimuth_deg))
                                           for s in table.sequences))
    policies = {}
    for name, agent, changes in [("proposed", "proposed", {}), ("model_free", "model_free", {}),
                                 ("proposed_no_info", "proposed", {"info_reward": False})]:
        config = TrainConfig(agent=agent, out_dir=root / name, timesteps=128, n_envs=2, n_steps=64,
                             batch_size=64, n_epochs=1, checkpoint_every=128, bench_steps=100, **changes)
        policies[name] = train_policy(config, table=table)
    return root, table, policies


def test_evaluate_smoke(setup):
    root, table, policies = setup
    perception = FakePerception(table.num_classes)
    config = EvaluateConfig(out_dir=root / "report", episodes=25, source="synthetic", live_timing_episodes=3,
                            warmup_episodes=1, policy_dirs=tuple(policies.items()))
    report = evaluate(config, table=table, perception=perception)
    on_disk = json.loads((root / "report" / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    assert report["protocol"]["split"] == "sector" and report["protocol"]["episodes"] == 25
    assert report["protocol"]["source"] == "synthetic" and report["protocol"]["seed"] == 0
    assert set(report["conditions"]) == {"clean", "perturbed", "occluded_arc"}
    assert set(report["frontier"]) == {"clean", "perturbed", "occluded_arc"}
    assert perception.calls > 0
    for block in report["conditions"].values():
        agents = block["agents"]
        assert set(agents) == set(DEFAULT_AGENTS) | {"proposed_no_info"}
        for metrics in agents.values():
            assert METRIC_KEYS <= set(metrics)
            assert len(metrics["accuracy_by_observations"]) == 8
            assert metrics["timing_source"] == "live"
            assert 1 <= metrics["mean_observations"] <= 8
            assert len(metrics["ece_by_observations"]) == 8 and len(metrics["ece_by_observations_ci95"]) == 8
            assert len(metrics["ece_by_observations_calibrated_floor"]) == 8
            assert all(0 <= v <= 1 for v in metrics["ece_by_observations_calibrated_floor"])
            lo, hi = metrics["final_accuracy_ci95"]
            assert lo <= metrics["final_accuracy"] <= hi
        first = {round(m["accuracy_by_observations"][0], 9) for m in agents.values()}
        assert len(first) == 1
        assert agents["all_views"]["mean_observations"] == 8
    for condition, block in report["frontier"].items():
        assert set(block) == {"proposed", "model_free", "proposed_no_info"}
        for entry in block.values():
            assert entry["ci"][0] <= entry["ci"][1]
    single_look = report["protocol"]["single_look"]
    assert single_look == json.loads(json.dumps(confidence_summary(table)))
    assert set(single_look) == {"train", "test"} and single_look["test"]["clean"]["looks"] > 0
    markdown = (root / "report" / "report.md").read_text()
    assert "Table 1" in markdown and "Table 2" in markdown and "proposed_no_info" in markdown
    assert "## Single look: training beliefs against deployed ones" in markdown
    low, high = report["conditions"]["clean"]["agents"]["all_views"]["ece_by_observations_ci95"][0]
    assert f"| clean | {low:.3f}-{high:.3f} |" in markdown
    floor = report["conditions"]["clean"]["agents"]["all_views"]["ece_by_observations_calibrated_floor"]
    assert "| clean | " + " | ".join(f"{v:.3f}" for v in floor) + " |" in markdown
    test_clean = single_look["test"]["clean"]
    assert f"{test_clean['mean_top_probability']:.3f} ({test_clean['accuracy']:.3f})" in markdown
    for plot in ("accuracy_vs_looks.png", "trajectories.png", "timing.png"):
        assert (root / "report" / plot).stat().st_size > 0


def test_live_timing_takes_turns_episode_by_episode(setup, monkeypatch):
    """Live timing plays episode k of every agent before episode k + 1 of any, warm-up first, on
    the first ``live_timing_episodes`` episodes, so a slow phase of the machine falls on every agent
    alike; each live episode runs the pipeline once per look and is the table's episode, look for
    look (perturbed draws included: the conditions' synthetic perturbations are not timed)."""
    import agents.evaluation.evaluate as evaluate_module

    root, table, policies = setup
    played = []

    def spy(env, agent, spec, seed, **kwargs):
        calls = perception.calls
        record = play_episode(env, agent, spec, seed, **kwargs)
        if isinstance(env.look_source, evaluate_module.LiveLookSource):
            played.append((agent.name, spec, len(record.step_ms)))
            assert perception.calls - calls == len(record.looks)  # the pipeline ran once per look
            replay = play_episode(ActiveFLSEnv(table, partition="test", fusion=env.fusion, **agent.env_options),
                                  agent, spec, seed)
            assert [(look.viewpoint, look.frame, look.draw) for look in record.looks] == [
                (look.viewpoint, look.frame, look.draw) for look in replay.looks]
            assert np.array_equal(record.log().beliefs, replay.log().beliefs)  # the reported episode, look for look
        return record

    monkeypatch.setattr(evaluate_module, "play_episode", spy)
    config = EvaluateConfig(out_dir=root / "turns", episodes=12, source="synthetic", live_timing_episodes=4,
                            warmup_episodes=2, conditions=("perturbed",), agents=("sweep", "all_views", "proposed"),
                            policy_dirs=(("proposed", policies["proposed"]),))
    perception = FakePerception(table.num_classes)
    report = evaluate(config, table=table, perception=perception)
    names = ["sweep", "all_views", "proposed"]
    assert [name for name, _, _ in played] == names * 6
    specs = [spec for _, spec, _ in played]
    assert all(len({id(s) for s in specs[3 * k:3 * k + 3]}) == 1 for k in range(6))  # one episode per turn
    assert len({id(s) for s in specs}) == 4  # warm-up episodes are the first timed ones
    assert all(count == 8 for name, _, count in played if name == "all_views")
    assert all(report["conditions"]["perturbed"]["agents"][name]["timing_source"] == "live" for name in names)


def test_same_episodes_for_every_agent(setup):
    """Every look of every agent (not only the first) shows the frame and draw the episode spec
    fixes for that viewpoint, so agents differ only in which viewpoints they pick."""
    _, table, policies = setup
    specs = draw_episodes(table, 10, 1.0, np.random.default_rng(0))
    assert specs == draw_episodes(table, 10, 1.0, np.random.default_rng(0))
    assert all(min(s.draws) >= 1 for s in specs)
    reference = ActiveFLSEnv(table, partition="test")
    for name in ("sweep", "proposed", "all_views"):
        agent = make_agent(name, AgentContext(table=table, policy_dir=policies.get(name)))
        env = ActiveFLSEnv(table, partition="test", **agent.env_options)
        records = [play_episode(env, agent, spec, seed) for seed, spec in enumerate(specs)]
        for spec, record in zip(specs, records):
            frames = reference._nearest_frames(spec.sequence_index, spec.phi_deg)
            assert record.looks[0].viewpoint == spec.start_viewpoint
            for look in record.looks:
                assert (look.sequence_index, look.frame, look.draw) == (
                    spec.sequence_index, int(frames[look.viewpoint]), spec.draws[look.viewpoint])
        again = [play_episode(env, agent, spec, seed).log() for seed, spec in enumerate(specs)]
        assert [r.log().predictions for r in records] == [log.predictions for log in again]
    # all_views sees 8 distinct frames per episode: a check of later looks has something to check
    assert all(len({look.frame for look in r.looks}) == 8 for r in records)


def test_evaluate_table_timing_without_perception(setup):
    root, table, _ = setup
    config = EvaluateConfig(agents=("random", "sweep"), out_dir=root / "table-only", episodes=10,
                            conditions=("clean",), live_timing_episodes=0)
    report = evaluate(config, table=table)
    metrics = report["conditions"]["clean"]["agents"]["sweep"]
    assert metrics["timing_source"] == "table" and metrics["step_ms_median"] > 0
    assert "No ablation policies" in (root / "table-only" / "report.md").read_text()


def test_threshold_rows_and_pareto_plot(setup):
    root, table, _ = setup
    config = EvaluateConfig(agents=("sweep", "greedy_eig", "all_views"), out_dir=root / "thresholds", episodes=30,
                            conditions=("clean",), live_timing_episodes=0, stop_confidences=(0.5, 0.999))
    assert config.threshold_agents == ("greedy_eig@0.5", "greedy_eig@0.999", "sweep@0.5", "sweep@0.999")
    report = evaluate(config, table=table)
    agents = report["conditions"]["clean"]["agents"]
    assert set(agents) == {"sweep", "greedy_eig", "all_views", "greedy_eig@0.5", "greedy_eig@0.999",
                           "sweep@0.5", "sweep@0.999"}
    # a higher confidence stop never looks less on the same episodes
    assert agents["sweep@0.5"]["mean_observations"] <= agents["sweep"]["mean_observations"] \
        <= agents["sweep@0.999"]["mean_observations"]
    assert "| clean | sweep@0.999 |" in (root / "thresholds" / "report.md").read_text()
    assert (root / "thresholds" / "accuracy_vs_looks_pareto.png").stat().st_size > 0
    with pytest.raises(ValueError, match="stop confidence"):
        EvaluateConfig(stop_confidences=(0.0,))


def test_pomcp_budgets_are_compared_pairwise_on_the_same_episodes(setup):
    root, table, _ = setup
    config = EvaluateConfig(agents=("sweep",), out_dir=root / "budgets", episodes=24, conditions=("clean",),
                            live_timing_episodes=0, pomcp_budgets=("4", "16", "2"))
    report = evaluate(config, table=table)
    agents = report["conditions"]["clean"]["agents"]
    pairs = report["conditions"]["clean"]["pomcp_budget_paired"]
    assert list(pairs) == ["pomcp@16 - pomcp@4", "pomcp@2 - pomcp@16"]  # the given order, not sorted
    for pair, entry in pairs.items():
        high, low = pair.split(" - ")
        assert entry["accuracy"]["difference"] == pytest.approx(
            agents[high]["final_accuracy"] - agents[low]["final_accuracy"])
        assert entry["mean_observations"]["difference"] == pytest.approx(
            agents[high]["mean_observations"] - agents[low]["mean_observations"])
        assert entry["accuracy"]["ci"][0] <= entry["accuracy"]["ci"][1]
    markdown = (root / "budgets" / "report.md").read_text()
    assert "| clean | pomcp@16 - pomcp@4 |" in markdown


def test_cli_defaults():
    parser = argparse.ArgumentParser()
    evaluate_command.register(parser.add_subparsers())
    args = parser.parse_args(["evaluate", "--out", "/tmp/r", "--policy", "proposed_no_info=/tmp/x", "--episodes", "7"])
    assert args.agents.split(",") == list(DEFAULT_AGENTS) and args.episodes == 7
    assert args.policy == [("proposed_no_info", Path("/tmp/x"))]
    assert args.stop_confidences == () and args.pomcp_budgets == ()
    args = parser.parse_args(["evaluate", "--out", "/tmp/r", "--stop-confidences", "0.9,0.99,0.999",
                              "--pomcp-budgets", "50,20ms"])
    assert args.stop_confidences == (0.9, 0.99, 0.999) and args.pomcp_budgets == ("50", "20ms")
    for bad in (["--stop-confidences", "0.9,high"], ["--stop-confidences", "0.9,2"], ["--stop-confidence", "2"],
                ["--policy", "no-equals-sign"], ["--episodes", "0"], ["--seed", "-5"], ["--episodes", "nan"]):
        with pytest.raises(SystemExit):
            parser.parse_args(["evaluate", "--out", "/tmp/r", *bad])
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate"])  # --out is required: no default overwrites the demo's report


def test_seed_siblings_are_pooled_in_the_seed_table_not_listed_as_ablations(setup):
    root, table, policies = setup
    sibling = train_policy(TrainConfig(agent="proposed", out_dir=root / "proposed_seed1", timesteps=128, n_envs=2,
                                       n_steps=64, batch_size=64, n_epochs=1, checkpoint_every=128, bench_steps=100,
                                       seed=1), table=table)
    config = EvaluateConfig(out_dir=root / "seeds", episodes=20, live_timing_episodes=0, conditions=("clean",),
                            policy_dirs=(*policies.items(), ("proposed_seed1", sibling)))
    report = evaluate(config, table=table)
    spread = report["seed_spread"]["clean"]
    assert list(spread) == ["proposed"] and spread["proposed"]["members"] == ["proposed", "proposed_seed1"]
    agents = report["conditions"]["clean"]["agents"]
    assert spread["proposed"]["final_accuracy"]["values"] == [agents["proposed"]["final_accuracy"],
                                                              agents["proposed_seed1"]["final_accuracy"]]
    markdown = (root / "seeds" / "report.md").read_text()
    assert "## Across training seeds" in markdown and "| clean | proposed (2) |" in markdown
    ablations = markdown.split("## Ablations")[1]
    assert "proposed_no_info" in ablations and "proposed_seed1" not in ablations
