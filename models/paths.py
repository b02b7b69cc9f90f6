"""Where the project finds the real dataset and writes its runs.

Resolution order for the dataset: an explicit path (the CLI's ``--data-dir``), then the
environment variable ``ACTIVE_FLS_DATA``, then ``data/marine-debris-turntable`` under the
project root.
"""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
DATA_ENV_VAR = "ACTIVE_FLS_DATA"
DEFAULT_DATA_DIR = PROJECT_ROOT / "data" / "marine-debris-turntable"
RUNS_DIR = PROJECT_ROOT / "runs"


def resolve_data_dir(explicit: str | os.PathLike | None = None) -> Path:
    """Return the real dataset's folder; raise FileNotFoundError naming every place looked at."""
    if explicit is not None:
        candidate, origin = Path(explicit), "--data-dir"
    elif os.environ.get(DATA_ENV_VAR):
        candidate, origin = Path(os.environ[DATA_ENV_VAR]), f"${DATA_ENV_VAR}"
    else:
        candidate, origin = DEFAULT_DATA_DIR, "the default location"
    if not candidate.is_dir():
        raise FileNotFoundError(
            f"turntable dataset not found at {candidate} (from {origin}); pass --data-dir, set "
            f"{DATA_ENV_VAR}, or run `make data-link` next to ../shared/data (see data/README.md)"
        )
    return candidate


# Default output folders and the file names every reader and writer agrees on.
DEMO_DIR = RUNS_DIR / "demo"
DEFAULT_CNN_DIR = DEMO_DIR / "cnn"
DEFAULT_POLICY_ROOT = DEMO_DIR / "ppo"
"""Default policy folders: DEFAULT_POLICY_ROOT / agent name."""
CNN_CHECKPOINT_NAME = "cnn.pt"
CNN_REPORT_NAME = "cnn_report.json"
POLICY_CONFIG_NAME = "config.json"
POLICY_MODEL_NAME = "policy.zip"


def cnn_checkpoint(cnn_dir: str | os.PathLike) -> Path:
    """The CNN checkpoint file of a CNN run folder."""
    return Path(cnn_dir) / CNN_CHECKPOINT_NAME
