"""A small sim episode the recording tests make themselves: a few rendered synthetic frames of one
catalogue object, in a look table over the catalogue's class names (no CNN, no real data)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from agents.env import ActiveFLSEnv
from agents.policies.base import AgentContext
from agents.policies.registry import make_agent
from agents.simdata.config import SyntheticConfig
from agents.simdata.synthetic import frame_path, generate, sample_draw
from models.look_table import LookTable
from sim.catalogue import DEBRIS_NAMES
from tests.fixtures import synthetic_look_table

SIM_OBJECT = "metal-box"
"""The object the sim fixture renders (a box: its yaw is easy to see in the 3D view)."""
SIM_FRAMES = 32
"""Frames over a full rotation: 11.25 degrees apart, so every viewpoint has a test-sector frame."""


def sim_look_table(root: Path, seed: int = 11) -> LookTable:
    """A look table over the catalogue's classes whose ``SIM_OBJECT`` sequence is a rendered
    synthetic set in ``root`` (its other sequences are posteriors only)."""
    config = SyntheticConfig(per_object=1, frames=SIM_FRAMES, objects=(SIM_OBJECT,), seed=seed)
    folder = generate(config, Path(root) / "synthetic", progress=False)
    draw = sample_draw(config, 0, 0)
    names = tuple(DEBRIS_NAMES)
    table = synthetic_look_table(np.random.default_rng(seed), num_classes=len(names), sequences_per_class=1,
                                 frames=SIM_FRAMES)
    sequences = []
    for looks in table.sequences:
        name = names[looks.label]
        if name == SIM_OBJECT:
            looks = replace(looks, sequence_id=f"{name}/object-{draw.file_pose}",
                            frame_paths=tuple(str(frame_path(folder, draw, i)) for i in range(SIM_FRAMES)))
        else:
            looks = replace(looks, sequence_id=f"{name}/object-standing")
        sequences.append(looks)
    return replace(table, class_names=names, sequences=tuple(sequences))


def sim_episode(table: LookTable, agent_name: str = "sweep", seed: int = 3):
    """(env, agent, spec) of one test episode on the rendered sequence."""
    env = ActiveFLSEnv(table, partition="test")
    agent = make_agent(agent_name, AgentContext(table=table, stop_confidence=0.95))
    index = next(i for i, s in enumerate(table.sequences) if s.frame_paths)
    spec = replace(env.sample_episode(np.random.default_rng(seed)), sequence_index=index)
    return env, agent, spec
