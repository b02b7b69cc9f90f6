"""The settings of one evaluation run (:class:`EvaluateConfig`), apart from the evaluator so that
reading them needs neither torch nor matplotlib."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from agents.env import RewardWeights
from agents.evaluation.report import DEFAULT_AGENTS
from agents.policies.base import DEFAULT_STOP_CONFIDENCE
from agents.policies.pomcp import PlanningBudget
from agents.policies.registry import (POLICY_AGENTS, THRESHOLD_AGENTS, check_agent_name, parse_stop_confidence,
                                      variant_names)
from models.cnn import DEFAULT_DEPLOY, DEPLOY_MODES
from models.paths import DEFAULT_CNN_DIR, DEFAULT_POLICY_ROOT, DEMO_DIR
from models.protocol import CONDITIONS, VIEWPOINT_RADIUS_M


@dataclass(frozen=True)
class EvaluateConfig:
    """One evaluation run (every knob here; serialised into report.json's protocol)."""

    agents: tuple[str, ...] = DEFAULT_AGENTS
    """Agents to compare (names in agents.policies.AGENT_FACTORIES or given in policy_dirs)."""
    out_dir: Path = DEMO_DIR
    """Where report.json, report.md and the plots go."""
    episodes: int = 2000
    """Test episodes per condition (the same episodes for every agent)."""
    seed: int = 0
    """Seeds the episode draws and the agents' own randomness."""
    cnn_dir: Path = DEFAULT_CNN_DIR
    """CNN run: its cached look table and its checkpoint for live timing."""
    data_dir: Path | None = None
    """Real dataset folder (None: models.paths resolution)."""
    policy_dirs: tuple[tuple[str, Path], ...] = ()
    """(name, folder) of trained policies; proposed/model_free default to runs/demo/ppo/NAME.
    A name not in ``agents`` is evaluated too (ablations)."""
    pomcp_budgets: tuple[str, ...] = ()
    """POMCP budgets per decision (``"200"`` simulations or ``"20ms"``): each adds an agent
    ``pomcp@BUDGET`` and the plot ``pomcp_budget.png`` of accuracy and decision time."""
    conditions: tuple[str, ...] = tuple(CONDITIONS)
    """Conditions to run (clean, perturbed, occluded_arc)."""
    deploy: str = DEFAULT_DEPLOY
    """Which CNN answers for test looks (models.cnn.DEPLOY_MODES); training
    looks are always out of fold, so policies and the fusion model do not depend on it."""
    partition: str = "test"
    """``test`` (the report) or ``train``: the same protocol on the training sectors with
    out-of-fold posteriors, the validation partition every choice is made on."""
    radius_m: float = VIEWPOINT_RADIUS_M
    """Radius of the viewpoint circle (path lengths)."""
    reward: RewardWeights = field(default_factory=RewardWeights)
    """Reward weights (greedy EIG's costs; env rewards do not enter any metric)."""
    stop_confidence: float = DEFAULT_STOP_CONFIDENCE
    """Confidence stop of random, sweep and greedy_eig."""
    stop_confidences: tuple[float, ...] = ()
    """Extra confidence stops: each adds a row ``NAME@C`` for every confidence-stop baseline
    (greedy_eig, random, sweep) among ``agents``."""
    live_timing_episodes: int = 50
    """Episodes per agent and condition timed live with perception (0: table timing only); 50 give
    65-400 timed looks per agent (1.3-8 looks an episode)."""
    warmup_episodes: int = 5
    """Untimed episodes per agent before timing."""
    trajectory_agent: str = "proposed"
    """Agent whose episodes the trajectory plot shows (falls back to the first agent)."""
    source: str = "real"
    """View source name written to the protocol."""
    rerun_dir: Path | None = None
    """Folder for rerun recordings (agents.recording) of the first ``rerun_episodes`` episodes of
    every agent and condition, one .rrd each (None: no recordings)."""
    rerun_episodes: int = 1
    """Episodes recorded per agent and condition when ``rerun_dir`` is given."""
    episodes_per_task: int = 250
    """Episodes of one agent per executor task (the results do not depend on it: every episode
    carries its own seed)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError("episodes must be positive")
        if self.episodes_per_task < 1:
            raise ValueError("episodes_per_task must be positive")
        if self.rerun_episodes < 0:
            raise ValueError("rerun_episodes must be >= 0")
        if self.partition not in ("test", "train"):
            raise ValueError(f"partition must be test or train, got {self.partition!r}")
        if self.deploy not in DEPLOY_MODES:
            raise ValueError(f"deploy must be one of {DEPLOY_MODES}, got {self.deploy!r}")
        unknown = set(self.conditions) - set(CONDITIONS)
        if unknown:
            raise ValueError(f"unknown conditions {sorted(unknown)}; known: {list(CONDITIONS)}")
        for name in self.agents:
            check_agent_name(name, tuple(n for n, _ in self.policy_dirs))
        for budget in self.pomcp_budgets:
            PlanningBudget.parse(budget)
        for confidence in self.stop_confidences:
            parse_stop_confidence(confidence)

    def policy_dir(self, name: str) -> Path | None:
        given = dict(self.policy_dirs)
        if name in given:
            return Path(given[name])
        return DEFAULT_POLICY_ROOT / name if name in POLICY_AGENTS else None

    @property
    def all_agents(self) -> tuple[str, ...]:
        named = tuple(self.agents) + tuple(n for n, _ in self.policy_dirs if n not in self.agents)
        variants = self.budget_agents + self.threshold_agents
        return named + tuple(n for n in dict.fromkeys(variants) if n not in named)

    @property
    def budget_agents(self) -> tuple[str, ...]:
        """``pomcp@BUDGET`` per entry of ``pomcp_budgets``."""
        return variant_names("pomcp", self.pomcp_budgets)

    @property
    def threshold_agents(self) -> tuple[str, ...]:
        """``NAME@C`` per confidence-stop baseline in ``agents`` and entry of ``stop_confidences``."""
        return tuple(name for base in THRESHOLD_AGENTS if base in self.agents
                     for name in variant_names(base, tuple(float(c) for c in self.stop_confidences)))
