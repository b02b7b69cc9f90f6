"""Look tables over simulated targets: what ``--source sim`` episodes are made of.

A sim episode needs the same thing a real one does: per target sequence, CNN posteriors and
orientations of frames over a full rotation, partitioned by the sector protocol. So a sim look
table is the look table (models/look_table_builder.py) of a synthetic dataset
(agents/simdata/synthetic.py) rendered once under ``<root>/synthetic-<config hash>`` and reused. The table
is cached next to the CNN, keyed by the checkpoint and the synthetic set's manifest. If the CNN
was trained on that very set, its training frames get out-of-fold posteriors as usual;
otherwise (a real CNN looking at sim targets) its deployed posteriors answer for every frame.
"""

from __future__ import annotations

from pathlib import Path

from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import generate
from models.look_table import LookTable
from models.look_table_builder import load_or_build_look_table
SIM_TARGETS_FOLDER = "sim-targets"
"""Sub-folder of a CNN run where the sim targets of its sim look tables are rendered."""
SIM_EPISODE_TARGETS = SyntheticConfig(per_object=3, frames=96, seed=1000)
"""The sim targets of ``--source sim``: 3 scene draws per object, 96 frames per rotation (about
the real sequences' frame spacing), a seed apart from any training set's."""


def synthetic_dir(config: SyntheticConfig, root: Path) -> Path:
    """The folder a synthetic set of `config` lives in under `root`."""
    return Path(root) / f"synthetic-{config.config_hash}"


def sim_look_table(cnn_dir: Path, targets: SyntheticConfig | None = None,
                   root: Path | None = None, progress: bool = True) -> LookTable:
    """The look table of the CNN in `cnn_dir` over the sim targets (None: `SIM_EPISODE_TARGETS`),
    rendered under `root` (None: the CNN folder's ``sim-targets``) and built when missing."""
    targets = targets if targets is not None else SIM_EPISODE_TARGETS
    root = Path(cnn_dir) / SIM_TARGETS_FOLDER if root is None else root
    data_dir = generate(targets, synthetic_dir(targets, root), progress=progress)
    return load_or_build_look_table(cnn_dir, data_dir=data_dir, progress=progress, other_data=True)
