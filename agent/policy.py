"""A trained agent as a greedy policy: load a training checkpoint, act on env observations."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from agent.checkpoint import load_checkpoint
from agent.models import ModelConfig, build_model
from agent.obs import ObsEncoder, to_tensors


class GreedyPolicy:
    """argmax_a Q(s, a) of the online network; interactions with objects that are not in the
    observation are masked by the model itself (as in training)."""

    def __init__(self, model: torch.nn.Module, config: ModelConfig, meta: Mapping[str, Any] | None = None):
        self.model = model.eval()
        self.config = config
        self.meta = dict(meta or {})
        self.encoder = ObsEncoder()
        self.last_attention: dict[str, np.ndarray | None] = {}

    @classmethod
    def from_checkpoint(cls, path) -> "GreedyPolicy":
        data = load_checkpoint(path)
        cfg = ModelConfig(**data["model_config"])
        model = build_model(cfg)
        model.load_state_dict(data["learner"]["online"])
        return cls(model, cfg, {"path": str(path), "counters": data["counters"], "config": data["config"]})

    def reset(self) -> None:
        self.last_attention = {}

    @torch.no_grad()
    def act(self, obs: Mapping[str, Any], info: Mapping[str, Any] | None = None) -> int:
        out = self.model(**to_tensors(self.encoder(obs)))
        self.last_attention = {
            "text": None if out.text_attention is None else out.text_attention[0].numpy(),
            "objects": None if out.object_attention is None else out.object_attention[0].numpy(),
        }
        return int(out.q[0].argmax())
