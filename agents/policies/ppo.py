"""The deployed PPO viewpoint policy (:class:`PPOAgent`) and its belief features.

Two policies share this code: ``proposed`` (MaskablePPO on the belief state, with the
information reward) and ``model_free`` (MaskablePPO on the latest CNN posterior alone, no
fusion, no information reward); :mod:`agents.training.ppo` trains them.

At deployment :class:`PPOAgent` runs the actor network as a few numpy matrix products (exported
from the trained torch policy and checked against ``MaskablePPO.predict``), because SB3's
``predict`` spends most of its time in input handling, not in the network.

The observation stays the paper's policy state; what the network *sees* of the belief is the
features extractor's business (:class:`LogBeliefFeatures`, on by default): in probability space
a belief of 0.99 and one of 0.999 differ by 0.009, a tenth of the spread PPO's tanh units need to
tell them apart, while the stop decision hinges on exactly that difference (the error rate drops
tenfold). The extractor appends the scaled log-belief, log(1 - max b) and the log-margin between
the two most likely classes; :class:`NumpyActor` applies the same transform.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from sb3_contrib import MaskablePPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from torch import nn

from agents.env import DecisionState
from agents.training.config import config_from_json
from models.paths import POLICY_CONFIG_NAME, POLICY_MODEL_NAME


LOG_FLOOR = 1e-6
"""Smallest probability the log features resolve (the belief update's likelihood floor)."""


def log_belief_features(observation, num_classes: int, xp=np):
    """``[observation, s(b), s(1 - max b), s(b_1) - s(b_2)]`` with s(p) = 1 + log(max(p, LOG_FLOOR)) / 13.8.

    ``observation`` is (..., D) with the belief (or latest posterior) in its first ``num_classes``
    entries; s maps [1e-6, 1] onto [0, 1]; b_1 >= b_2 are the two largest entries. ``xp`` is
    ``numpy`` or ``torch``: the one definition serves training (torch) and deployment (numpy).
    """
    scale = -float(np.log(LOG_FLOOR))
    if xp is np:
        def log(v):
            return np.log(np.maximum(v, LOG_FLOOR))
        cat, top2 = np.concatenate, lambda b: -np.sort(-b, axis=-1)[..., :2]
    else:
        def log(v):
            return xp.log(xp.clamp(v, min=LOG_FLOOR))
        cat, top2 = xp.cat, lambda b: xp.topk(b, 2, dim=-1).values
    belief = observation[..., :num_classes]
    top = top2(belief)
    logs = log(belief) / scale + 1.0
    error = log(1.0 - top[..., :1]) / scale + 1.0
    margin = (log(top[..., :1]) - log(top[..., 1:2])) / scale
    return cat([observation, logs, error, margin], -1)


class LogBeliefFeatures(BaseFeaturesExtractor):
    """SB3 features extractor: :func:`log_belief_features` of the observation (no parameters)."""

    def __init__(self, observation_space, num_classes: int) -> None:
        super().__init__(observation_space, int(observation_space.shape[0]) + num_classes + 2)
        self.num_classes = int(num_classes)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return log_belief_features(observations, self.num_classes, xp=torch)


class NumpyActor:
    """The actor of a trained SB3 policy as numpy arrays: features extractor (identity or
    :class:`LogBeliefFeatures`), MLP, masked argmax of the logits."""

    _ACTIVATIONS = {nn.Tanh: np.tanh, nn.ReLU: lambda x: np.maximum(x, 0.0)}

    def __init__(self, policy) -> None:
        extractor = policy.pi_features_extractor
        if isinstance(extractor, LogBeliefFeatures):
            self.log_features_classes: int | None = extractor.num_classes
        elif isinstance(extractor, FlattenExtractor):
            self.log_features_classes = None
        else:
            raise ValueError(f"cannot export features extractor {extractor!r}")
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []
        self.activations = []
        modules = list(policy.mlp_extractor.policy_net) + [policy.action_net]
        for module in modules:
            if isinstance(module, nn.Linear):
                self.layers.append((module.weight.detach().numpy().T.astype(np.float64),
                                    module.bias.detach().numpy().astype(np.float64)))
                self.activations.append(None)
            elif type(module) in self._ACTIVATIONS:
                self.activations[-1] = self._ACTIVATIONS[type(module)]
            else:
                raise ValueError(f"cannot export policy layer {module!r}")

    def act(self, observation: np.ndarray, action_mask: np.ndarray) -> int:
        x = np.asarray(observation, dtype=np.float32)  # what SB3's predict feeds the network
        if self.log_features_classes is not None:
            x = log_belief_features(x, self.log_features_classes)
        x = x.astype(np.float64)
        for (weight, bias), activation in zip(self.layers, self.activations):
            x = x @ weight + bias
            if activation is not None:
                x = activation(x)
        return int(np.argmax(np.where(action_mask, x, -np.inf)))


class PPOAgent:
    """A trained policy, deterministic (argmax of the masked action distribution)."""

    def __init__(self, model: MaskablePPO, env_options: dict, name: str, training: dict | None = None) -> None:
        self.model = model
        self.env_options = dict(env_options)
        self.name = name
        self.training = training or {}
        """How the policy was trained (variant flags), for reports."""
        self._actor = NumpyActor(model.policy)

    @classmethod
    def load(cls, policy_dir: str | Path) -> "PPOAgent":
        policy_dir = Path(policy_dir)
        config_path, model_path = policy_dir / POLICY_CONFIG_NAME, policy_dir / POLICY_MODEL_NAME
        if not config_path.is_file() or not model_path.is_file():
            raise FileNotFoundError(f"no trained policy in {policy_dir} (expected config.json and "
                                    f"policy.zip; run `active-fls train-policy --out {policy_dir}`)")
        config = config_from_json(json.loads(config_path.read_text())["config"])
        training = {"agent": config.agent, "orientation_features": config.orientation_features,
                    "info_reward": config.effective_reward.info > 0,
                    "perturbed_probability": config.perturbed_probability, "timesteps": config.timesteps,
                    "log_belief_features": config.log_belief_features, "arc_probability": config.arc_probability,
                    "reward": asdict(config.effective_reward), "seed": config.seed}
        return cls(MaskablePPO.load(model_path, device="cpu"), config.env_options, config.agent, training)

    def reset(self, rng: np.random.Generator) -> None:
        pass

    def act(self, state: DecisionState) -> int:
        return self._actor.act(state.observation, state.action_mask)
