"""A trained agent as a greedy policy: load a training checkpoint, act on env observations."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from agent.checkpoint import load_checkpoint
from agent.dqn import valid_actions
from agent.models import ModelConfig, build_model
from agent.obs import ObsEncoder, to_tensors


WEIGHTS = ("online", "averaged")  # the learner's networks a policy can be loaded from


def parse_weights(text: str) -> list[str] | None:
    """A ``--weights`` value: comma-separated ``WEIGHTS`` (repeats dropped), or ``auto`` (None: the
    caller picks what is there)."""
    names = list(dict.fromkeys(w.strip() for w in text.split(",") if w.strip()))
    if names == ["auto"]:
        return None
    if not names or set(names) - set(WEIGHTS):
        raise ValueError(f"--weights takes {' and '.join(WEIGHTS)}, or auto; got {text!r}")
    return names


def checkpoint_weights(path) -> list[str]:
    """The ``WEIGHTS`` a training checkpoint holds: online, and averaged where the run kept an average."""
    learner = load_checkpoint(path)["learner"]
    return [w for w in WEIGHTS if w in learner]


class GreedyPolicy:
    """argmax_a Q(s, a) of a trained network (a checkpoint's online net, or the moving average
    of its weights) over the actions it was trained to consider:
    interactions on objects in view, and, for a run trained with the env's action mask, only
    what ``info["action_mask"]`` allows. With ``epsilon > 0`` it acts as in training: with that
    probability a uniformly random one of those actions (``seed`` seeds the draws)."""

    def __init__(self, model: torch.nn.Module, config: ModelConfig, meta: Mapping[str, Any] | None = None,
                 epsilon: float = 0.0, seed: int = 0):
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1]; got {epsilon}")
        self.model = model.eval()
        self.config = config
        self.meta = dict(meta or {})
        self.encoder = ObsEncoder()
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.last_attention: dict[str, np.ndarray | None] = {}

    @classmethod
    def from_checkpoint(cls, path, epsilon: float = 0.0, seed: int = 0, weights: str = "online") -> "GreedyPolicy":
        """The policy of a training checkpoint. ``weights``: ``online`` (the learner's online
        net) or ``averaged`` (the moving average of its weights that a run with
        ``--average-horizon`` keeps)."""
        if weights not in WEIGHTS:
            raise ValueError(f"weights must be one of {', '.join(WEIGHTS)}; got {weights!r}")
        data = load_checkpoint(path)
        if weights not in data["learner"]:
            raise ValueError(f"checkpoint {path} has no {weights} weights (the run kept no average: "
                             f"train with --average-horizon N); it has: online")
        cfg = ModelConfig(**data["model_config"])
        model = build_model(cfg)
        model.load_state_dict(data["learner"][weights])
        return cls(model, cfg, {"path": str(path), "counters": data["counters"], "config": data["config"],
                                "weights": weights}, epsilon=epsilon, seed=seed)

    def reset(self) -> None:
        self.last_attention = {}

    @torch.no_grad()
    def forward(self, obs: Mapping[str, Any], action_mask: np.ndarray | None = None):
        """The network's output on one observation or a batch of them (as ``ObsEncoder`` takes
        them), and the actions the policy chooses among (bool, batch × actions): interactions on
        objects in view and, for a run trained with the env's action mask, only what
        ``action_mask`` (the env's ``info["action_mask"]``, one row per observation) allows."""
        inputs = self.encoder(obs)
        if action_mask is not None and self.meta.get("config", {}).get("env_mask", False):
            inputs["action_mask"] = np.asarray(action_mask, np.bool_).reshape(len(inputs["tokens"]), -1)
        t = to_tensors(inputs)
        out = self.model(t["rgb"], t["tokens"], t["objects"], t["subgoals_done"])
        return out, valid_actions(t, self.config.num_objects)

    def act(self, obs: Mapping[str, Any], info: Mapping[str, Any] | None = None) -> int:
        out, valid = self.forward(obs, None if info is None else info["action_mask"])
        self.last_attention = {
            "text": None if out.text_attention is None else out.text_attention[0].numpy(),
            "objects": None if out.object_attention is None else out.object_attention[0].numpy(),
        }
        if self.epsilon and self.rng.random() < self.epsilon:
            return int(self.rng.choice(np.flatnonzero(valid[0].numpy())))
        return int(out.q.masked_fill(~valid, float("-inf"))[0].argmax())
