"""Double DQN learner (van Hasselt, Guez and Silver 2016) for the kitchen Q-networks.

Target of a sampled n-step transition (s, a, G, s', d) with d = gamma^m, or 0 if the episode
terminated inside the window:

    a* = argmax_{a' valid in s'} Q_online(s', a')         (online net selects ...)
    y  = G + d * Q_target(s', a*)                          (... the target net evaluates)

"valid" is the interaction mask of s' (navigation always, interactions only on the object ids
in s'["objects"]), so the target never bootstraps from an action the agent cannot take. The
loss is the Huber loss between Q_online(s, a) and y; gradients are clipped by global norm and
the target net follows the online net by a hard copy every ``target_update_period`` updates
(``tau = 1``) or by Polyak averaging every update (``tau < 1``).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from agent.models import ModelConfig, TextEncoding, build_model, detach_text, interaction_mask

OBS_FIELDS = ("rgb", "tokens", "objects", "subgoals_done")


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """Linear annealing from ``start`` to ``end`` over ``duration`` steps, then ``end``."""
    if duration <= 0:
        return end
    frac = min(max(t / duration, 0.0), 1.0)
    return start + frac * (end - start)


def make_adam(params, lr: float, eps: float = 1.5e-4) -> torch.optim.Adam:
    """Adam with the fused kernel where this torch build offers it (much faster on CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, eps=eps)


def cpu_has_amx_bf16() -> bool:
    """Whether this CPU has AMX bfloat16 tiles (Linux /proc/cpuinfo), where the encoder's
    bfloat16 convolutions run on the matrix units."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and " amx_bf16" in line for line in f)
    except OSError:
        return False


def resolve_amp_bf16(value: bool | str, device: torch.device | str = "cpu") -> bool:
    """``--amp-bf16``: on | off | auto (on for a CPU learner with AMX bf16). Booleans (older
    checkpoints' configs) pass through."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("on", "true", "1", "yes"):
        return True
    if text in ("off", "false", "0", "no"):
        return False
    if text == "auto":
        return torch.device(device).type == "cpu" and cpu_has_amx_bf16()
    raise ValueError(f"amp_bf16 must be auto, on or off; got {value!r}")


def autocast_encoder(model: nn.Module, dtype: torch.dtype = torch.bfloat16) -> bool:
    """Let ``model.encoder`` (the CNN, most of the compute) run under CPU/CUDA autocast and hand
    its features back as float32, so the attention and Q heads stay in full precision. Autocast
    is on only while ``model.encoder.amp_active`` is True (the learner sets it for its updates;
    acting on a few frames is faster in float32). Weights and their checkpoints are unchanged
    (fp32 master weights). Returns False for a model without an ``encoder``."""
    encoder = getattr(model, "encoder", None)
    if encoder is None:
        return False
    inner = type(encoder).forward
    device_type = next(encoder.parameters()).device.type
    encoder.amp_active = False

    def forward(rgb):
        if not encoder.amp_active:
            return inner(encoder, rgb)
        with torch.autocast(device_type, dtype=dtype):
            out = inner(encoder, rgb)
        return out.float()

    encoder.forward = forward  # an instance attribute: state_dict keys stay the same
    return True


def valid_actions(obs: Mapping[str, torch.Tensor], num_objects: int) -> torch.Tensor:
    """(B, A) bool: interactions on objects in view (the model's own mask), narrowed by the env's
    ``action_mask`` when the observation carries one. Without the env's mask, a no-op (a failed
    interaction: same state, -0.01) is worth almost the best action's value, so the greedy policy
    can lock onto one and repeat it for the rest of the episode."""
    valid = interaction_mask(obs["objects"], num_objects)
    mask = obs.get("action_mask")
    if mask is not None:
        narrow = valid & mask.bool()
        valid = torch.where(narrow.any(dim=1, keepdim=True), narrow, valid)
    return valid


def _inputs(obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    return tuple(obs[k] for k in OBS_FIELDS)


class _Autocast:
    """Turns the encoders' bfloat16 autocast on for the duration of an update."""

    def __init__(self, models, enabled: bool):
        self.encoders = [m.encoder for m in models] if enabled else []

    def __enter__(self):
        for e in self.encoders:
            e.amp_active = True

    def __exit__(self, *exc):
        for e in self.encoders:
            e.amp_active = False
        return False


class DoubleDQN:
    """Online and target Q-networks, their optimiser and the Double-DQN update.

    Args:
        cfg: the network's ``ModelConfig`` (both nets are ``build_model(cfg)``).
        lr, adam_eps: Adam hyper-parameters.
        max_grad_norm: global gradient-norm clip (``<= 0`` or ``inf`` disables clipping).
        target_update_period: updates between hard target copies (used when ``tau == 1``).
        tau: Polyak coefficient; ``1.0`` means hard copies.
        device: torch device of both nets.
        amp_bf16: run the image encoders in bfloat16 autocast (``autocast_encoder``); about
            20 % faster updates with the Nature CNN on CPUs with AMX/AVX512-BF16.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        lr: float = 1e-4,
        adam_eps: float = 1.5e-4,
        max_grad_norm: float = 10.0,
        target_update_period: int = 1000,
        tau: float = 1.0,
        device: torch.device | str = "cpu",
        amp_bf16: bool = False,
    ):
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        self.cfg = cfg
        self.device = torch.device(device)
        self.max_grad_norm = float(max_grad_norm)
        self.target_update_period = int(target_update_period)
        self.tau = float(tau)
        self.online: nn.Module = build_model(cfg).to(self.device, memory_format=torch.channels_last)
        self.target: nn.Module = build_model(cfg).to(self.device, memory_format=torch.channels_last)
        self.target.load_state_dict(self.online.state_dict())
        self.target.requires_grad_(False)
        self.amp_bf16 = bool(amp_bf16)
        if self.amp_bf16:
            autocast_encoder(self.online)
            autocast_encoder(self.target)
        self.optimizer = make_adam(self.online.parameters(), lr=lr, eps=adam_eps)
        self.updates = 0

    # ----------------------------------------------------------------- acting
    @torch.no_grad()
    def greedy(self, obs: Mapping[str, torch.Tensor], text: TextEncoding | None = None) -> torch.Tensor:
        """argmax over valid actions of the online net, (B,) int64 (``text``: the online net's
        encoding of ``obs["tokens"]``, if already computed)."""
        q = self.online(*_inputs(obs), text=text).q
        return q.masked_fill(~valid_actions(obs, self.cfg.num_objects), float("-inf")).argmax(dim=1)

    def act(self, obs: Mapping[str, torch.Tensor], epsilon: float, rng: np.random.Generator,
            explore_mask: np.ndarray | None = None) -> np.ndarray:
        """Epsilon-greedy over valid actions: with probability ``epsilon`` a uniformly random
        valid action (navigation, or an interaction on a present object), else greedy. The
        network only runs for the rows that act greedily. ``explore_mask`` (bool (B, A), e.g.
        the env's ``info["action_mask"]``) narrows the random choice further where it leaves
        any action."""
        objects = obs["objects"]
        batch = objects.shape[0]
        explore = rng.random(batch) < epsilon
        actions = np.empty(batch, np.int64)
        if explore.any():
            mask = valid_actions({k: v.cpu() for k, v in obs.items()}, self.cfg.num_objects).numpy()
            if explore_mask is not None:
                narrow = mask & np.asarray(explore_mask, bool)
                mask = np.where(narrow.any(axis=1, keepdims=True), narrow, mask)
            for i in np.flatnonzero(explore):
                actions[i] = rng.choice(np.flatnonzero(mask[i]))
        if not explore.all():
            rows = np.flatnonzero(~explore)
            sub = obs if len(rows) == batch else {k: v[torch.as_tensor(rows, device=v.device)] for k, v in obs.items()}
            actions[rows] = self.greedy(sub).cpu().numpy()
        return actions

    # --------------------------------------------------------------- learning
    @torch.no_grad()
    def td_target(self, next_obs: Mapping[str, torch.Tensor], ret: torch.Tensor, discount: torch.Tensor,
                  online_text: TextEncoding | None = None) -> torch.Tensor:
        """y = G + d * Q_target(s', argmax_{valid a'} Q_online(s', a')). ``online_text``: the
        online net's encoding of ``next_obs["tokens"]``, if already computed."""
        a_star = self.greedy(next_obs, text=online_text)
        q_next = self.target(*_inputs(next_obs)).q.gather(1, a_star[:, None]).squeeze(1)
        return ret + discount * q_next

    def loss(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """Huber TD loss of a batch and Q(s, a) of the taken actions.

        A transition's s and s' belong to one episode, so they carry the same instruction: the
        online net encodes it once, and the argmax over s' reuses that encoding (detached).
        The check is exact, so a batch whose instructions differ is encoded twice."""
        obs, next_obs = batch["obs"], batch["next_obs"]
        with _Autocast((self.online, self.target), self.amp_bf16):
            text = self.online.text(obs["tokens"])
            shared = detach_text(text) if torch.equal(obs["tokens"], next_obs["tokens"]) else None
            y = self.td_target(next_obs, batch["ret"], batch["discount"], online_text=shared)
            q = self.online(*_inputs(obs), text=text).q.gather(1, batch["action"][:, None]).squeeze(1)
        return F.smooth_l1_loss(q, y), q.detach()

    def update(self, batch: Mapping[str, Any]) -> dict[str, float]:
        """One gradient step on a batch (torch tensors, as from ``batch_to_torch``)."""
        loss, q = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        clip = self.max_grad_norm if self.max_grad_norm > 0 else float("inf")
        grad_norm = torch.nn.utils.clip_grad_norm_(params, clip, foreach=True)
        self.optimizer.step()
        self.updates += 1
        self.sync_target()
        return {"td_loss": float(loss.detach()), "q_mean": float(q.mean()), "grad_norm": float(grad_norm)}

    @torch.no_grad()
    def sync_target(self, force: bool = False) -> None:
        online = list(self.online.parameters())
        target = list(self.target.parameters())
        if self.tau < 1.0 and not force:
            torch._foreach_lerp_(target, online, self.tau)
        elif force or self.updates % self.target_update_period == 0:
            torch._foreach_copy_(target, online)
        for bt, bo in zip(self.target.buffers(), self.online.buffers()):
            bt.copy_(bo)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])


def batch_to_torch(batch: Mapping[str, Any], device: torch.device | str = "cpu") -> dict[str, Any]:
    """A replay sample (numpy) -> torch tensors on ``device``; nested obs dicts included."""
    out: dict[str, Any] = {}
    for k, v in batch.items():
        if isinstance(v, Mapping):
            out[k] = batch_to_torch(v, device)
        else:
            out[k] = torch.as_tensor(v).to(device, non_blocking=True)
    return out
