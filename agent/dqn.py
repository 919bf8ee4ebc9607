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

from agent import machine
from agent.models import PER_INSTRUCTION, ModelConfig, TextEncoding, build_model, detach_text, interaction_mask

OBS_FIELDS = ("rgb", "tokens", "objects", "subgoals_done")  # a frozen-encoder batch has "features" for "rgb"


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
    """Whether this CPU has AMX bfloat16 tiles (``agent.machine``), where the encoder's bfloat16
    convolutions run on the matrix units."""
    return machine.has_amx_bf16()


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


def amp_bf16_warning(value: bool | str, device: torch.device | str = "cpu",
                     cpuinfo: str = machine.CPUINFO) -> str | None:
    """A warning where ``--amp-bf16 on`` asks for the bfloat16 CNN on a CPU learner without AMX
    bfloat16 tiles, where it is slower than float32, not faster (about 6x per update on an
    AVX2-only AMD EPYC: ``scripts/bench_update.py``, 398 against 63.6 ms); None otherwise. ``auto``
    never warns: it turns bfloat16 on only with AMX."""
    if isinstance(value, str) and value.strip().lower() == "auto":
        return None
    if not resolve_amp_bf16(value, device) or torch.device(device).type != "cpu" or machine.has_amx_bf16(cpuinfo):
        return None
    return ("--amp-bf16 on: this CPU has no AMX bfloat16 tiles, and without them the bfloat16 CNN is slower than "
            "float32, not faster (about 6x per update on an AVX2-only AMD EPYC, by scripts/bench_update.py); "
            "--amp-bf16 auto (the default) leaves it off on such CPUs")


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


def _forward(net: nn.Module, obs: Mapping[str, torch.Tensor], text: TextEncoding | None = None):
    """``net`` on an observation batch of frames (``rgb``) or of frozen-encoder ``features``."""
    return net(obs.get("rgb"), obs["tokens"], obs["objects"], obs["subgoals_done"], text=text,
               features=obs.get("features"))


def _row_keys(tokens: torch.Tensor) -> np.ndarray:
    """Each row of a 2-D integer tensor as one bytes-like numpy scalar (hashable, comparable)."""
    a = np.ascontiguousarray(tokens.detach().cpu().numpy())
    return a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()


class TargetTables:
    """The target net's instruction tables (``instruction_tables``), computed once per distinct
    instruction while the target net stays as it is: its weights change only at a copy, every
    ``target_update_period`` updates, so a replay's few hundred instructions are encoded once per
    copy instead of once per update. ``clear()`` at every change of the target's weights."""

    def __init__(self):
        self.clear()

    def clear(self) -> None:
        self.slot: dict[bytes, int] = {}
        self.rows: dict[str, torch.Tensor] = {}
        self.shared: dict = {}

    @torch.no_grad()
    def get(self, target: nn.Module, tokens: torch.Tensor) -> dict:
        """The tables of ``tokens``' rows (distinct instructions), without the text attention."""
        keys = [k.tobytes() for k in _row_keys(tokens)]
        missing = [i for i, k in enumerate(keys) if k not in self.slot]
        if missing:
            made = target.instruction_tables(tokens[torch.as_tensor(missing, device=tokens.device)])
            new = {k: v for k, v in made.items() if k in PER_INSTRUCTION and k != "w_text"}
            self.shared = {k: v for k, v in made.items() if k not in PER_INSTRUCTION}
            for j, i in enumerate(missing):
                self.slot[keys[i]] = len(self.slot)
            self.rows = new if not self.rows else {k: torch.cat([self.rows[k], v]) for k, v in new.items()}
        idx = torch.as_tensor([self.slot[k] for k in keys], device=tokens.device)
        return {**self.shared, **{k: v[idx] for k, v in self.rows.items()}}


def _unique_rows(tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(distinct rows, index of each row's) of a 2-D integer tensor (numpy's unique on rows as
    bytes: much faster than ``torch.unique(dim=0)`` on the CPU)."""
    _, first, inverse = np.unique(_row_keys(tokens), return_index=True, return_inverse=True)
    return tokens[torch.as_tensor(first, device=tokens.device)], torch.as_tensor(inverse.reshape(-1), device=tokens.device)


def distinct_instructions(tokens: torch.Tensor, next_tokens: torch.Tensor | None = None):
    """Each distinct instruction row of a batch once: (rows (U, L), index of each sample's row (B,),
    and that of each next observation's). A transition's s and s' share one instruction, so
    ``next_tokens`` equal to ``tokens`` (the check is exact) reuse its index."""
    if next_tokens is None or torch.equal(tokens, next_tokens):
        rows, index = _unique_rows(tokens)
        return rows, index, index
    rows, index = _unique_rows(torch.cat([tokens, next_tokens]))
    return rows, index[: len(tokens)], index[len(tokens):]


class DoubleDQN:
    """Online and target Q-networks, their optimiser and the Double-DQN update.

    Args:
        cfg: the network's ``ModelConfig`` (both nets are ``build_model(cfg)``).
        lr, adam_eps: Adam hyper-parameters.
        max_grad_norm: global gradient-norm clip (``<= 0`` or ``inf`` disables clipping).
        target_update_period: updates between hard target copies (used when ``tau == 1``).
        tau: Polyak coefficient; ``1.0`` means hard copies.
        device: torch device of both nets.
        amp_bf16: run the image encoders of an update in bfloat16 (``ConvEncoder.forward_lowp``:
            float32 master weights cast once per update, the target net's once per copy; the
            features, attention and heads stay float32); faster updates with the Nature CNN on
            CPUs with AMX bf16 (``scripts/bench_update.py``). Acting stays float32.
        average_horizon: keep ``averaged``, an exponential moving average of the online net's
            weights over about this many updates, for evaluation (0: none). It is refreshed every
            ``AVERAGE_EVERY`` updates, moving ``AVERAGE_EVERY / average_horizon`` of the way to the
            online weights. Acting in training and the TD target never read it.
        encoder_state: the ``state_dict`` of a pretrained ``ConvEncoder`` (``agent.perception``),
            or None (end to end: the CNN trains with the rest). Given, every net's encoder is
            loaded from it and the parameters its ``image_features`` read
            (``perception_parameters``) are frozen: out of the optimiser, never changed. Batches
            may then carry ``features`` (``image_features`` of the frames, computed once when the
            frame arrived) instead of ``rgb``, and the update runs no CNN.
    """

    AVERAGE_EVERY = 4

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
        average_horizon: int = 0,
        encoder_state: Mapping[str, torch.Tensor] | None = None,
        grounding_weight: float = 0.0,
    ):
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], got {tau}")
        if isinstance(average_horizon, bool) or not isinstance(average_horizon, int) or not (
                average_horizon == 0 or average_horizon >= self.AVERAGE_EVERY):
            raise ValueError(f"average_horizon must be 0 (no average) or an integer number of updates "
                             f">= {self.AVERAGE_EVERY}; got {average_horizon!r}")
        if isinstance(grounding_weight, bool) or not isinstance(grounding_weight, (int, float)) \
                or not grounding_weight >= 0.0:
            raise ValueError(f"grounding_weight must be a number >= 0 (0: no grounding loss), got {grounding_weight!r}")
        self.cfg = cfg
        self.grounding_weight = float(grounding_weight)
        self.device = torch.device(device)
        self.max_grad_norm = float(max_grad_norm)
        self.target_update_period = int(target_update_period)
        self.tau = float(tau)
        self.online: nn.Module = build_model(cfg).to(self.device, memory_format=torch.channels_last)
        self.frozen = encoder_state is not None
        if self.frozen:
            self.online.encoder.load_state_dict(encoder_state)
            for p in self.online.perception_parameters():
                p.requires_grad_(False)
        if self.grounding_weight > 0 and not getattr(self.online, "cross_modal", False):
            raise ValueError(f"grounding_weight {grounding_weight} needs a model with cross-modal attention, whose "
                             f"object logits it trains (ours, full); model {cfg.name!r} has none")
        self.target: nn.Module = self._copy_of_online()
        self.amp_bf16 = bool(amp_bf16) and not self.frozen  # a frozen encoder never runs in an update
        self._target_lowp: list[torch.Tensor] | None = None  # bf16 target encoder weights, per copy
        self.target_tables = TargetTables()  # the target's instruction tables, per copy
        # what trains: every parameter end to end; all but the encoder's perception with a frozen one
        self._trained = [i for i, p in enumerate(self.online.parameters()) if p.requires_grad]
        self.optimizer = make_adam([p for p in self.online.parameters() if p.requires_grad], lr=lr, eps=adam_eps)
        self.updates = 0
        self.average_horizon = average_horizon
        self.averaged: nn.Module | None = None
        if average_horizon:
            self.averaged = self._copy_of_online()
        self.actor: nn.Module | None = None  # keep_actor(): the weights act() uses, apart from the online net's

    def _copy_of_online(self) -> nn.Module:
        """A net of the same model with the online weights, not trained (target, average, actor)."""
        net = build_model(self.cfg).to(self.device, memory_format=torch.channels_last)
        net.load_state_dict(self.online.state_dict())
        return net.requires_grad_(False)

    # ----------------------------------------------------------------- acting
    def keep_actor(self) -> None:
        """From now on ``act`` (online, not averaged) reads a copy of the online weights that only
        ``refresh_actor`` changes, so that an update may run in another thread meanwhile."""
        if self.actor is None:
            self.actor = self._copy_of_online()

    def refresh_actor(self) -> None:
        """The acting copy takes the online weights as they are now (a no-op without one)."""
        if self.actor is not None:
            self._move_towards_online(self.actor, 1.0)

    @torch.no_grad()
    def greedy(self, obs: Mapping[str, torch.Tensor], text: TextEncoding | None = None,
               averaged: bool = False) -> torch.Tensor:
        """argmax over valid actions of the online net (``averaged``: of the averaged weights),
        (B,) int64 (``text``: that net's encoding of ``obs["tokens"]``, if already computed)."""
        return self._argmax_valid(_forward(self._net(averaged), obs, text).q, obs)

    @torch.no_grad()
    def _act_greedy(self, obs: Mapping[str, torch.Tensor], averaged: bool) -> torch.Tensor:
        """``greedy`` for acting: the acting copy's argmax where ``keep_actor`` made one."""
        if averaged or self.actor is None:
            return self.greedy(obs, averaged=averaged)
        return self._argmax_valid(_forward(self.actor, obs).q, obs)

    def _net(self, averaged: bool) -> nn.Module:
        if not averaged:
            return self.online
        if self.averaged is None:
            raise ValueError("this learner keeps no averaged weights (average_horizon=0)")
        return self.averaged

    def _argmax_valid(self, q: torch.Tensor, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return q.masked_fill(~valid_actions(obs, self.cfg.num_objects), float("-inf")).argmax(dim=1)

    def act(self, obs: Mapping[str, torch.Tensor], epsilon: float, rng: np.random.Generator,
            explore_mask: np.ndarray | None = None, averaged: bool = False) -> np.ndarray:
        """Epsilon-greedy over valid actions (``valid_actions``: navigation and interactions on
        present objects, narrowed by the env's ``action_mask`` when ``obs`` carries one): with
        probability ``epsilon`` a uniformly random valid action, else greedy. The network only
        runs for the rows that act greedily. ``explore_mask`` (bool (B, A), e.g. the env's
        ``info["action_mask"]`` for a run whose observations carry none) narrows the random
        choice further where it leaves any action. ``averaged``: the greedy choice is the averaged weights' (for evaluation)."""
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
            actions[rows] = self._act_greedy(sub, averaged).cpu().numpy()
        return actions

    # --------------------------------------------------------------- learning
    @torch.no_grad()
    def td_target(self, next_obs: Mapping[str, torch.Tensor], ret: torch.Tensor, discount: torch.Tensor,
                  online_text: TextEncoding | None = None) -> torch.Tensor:
        """y = G + d * Q_target(s', argmax_{valid a'} Q_online(s', a')). ``online_text``: the
        online net's encoding of ``next_obs["tokens"]``, if already computed."""
        a_star = self.greedy(next_obs, text=online_text)
        q_next = _forward(self.target, next_obs).q.gather(1, a_star[:, None]).squeeze(1)
        return ret + discount * q_next

    def loss(self, batch: Mapping[str, Any], parts: dict | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Huber TD loss of a batch and Q(s, a) of the taken actions; with ``grounding_weight`` > 0,
        plus that times the grounding loss (``grounding_loss``). ``parts``: a dict that receives the
        two terms as floats (``td_loss``, ``grounding_loss``).

        Computed with as few passes as the maths allows (``scripts/bench_update.py`` times it):

        * Each distinct instruction of the batch is encoded once (``distinct_instructions``; a
          transition's s and s' share one), and the online net computes its instruction tables
          (``instruction_tables``: what depends on the instruction and the subgoal count alone)
          once for s and s'. The target net's tables are kept from earlier updates while its
          weights stay the same (``TargetTables``).
        * The per-sample part runs on s with gradients and on s' without (online, for the
          argmax; target, for its value).
        * Frames: with a frozen encoder the batch carries their features and no CNN runs; end to
          end the CNN runs on s (with gradients) and on s' (without), and with ``amp_bf16`` in
          bfloat16 from weights cast once per update (online) or once per target copy (target),
          s' converted to bfloat16 once for both nets.

        ``tests/agent/test_dqn.py`` checks the loss and its gradients against the update written
        out pass by pass (``_loss_by_passes``).
        """
        online, target = self.online, self.target
        obs, nxt = batch["obs"], batch["next_obs"]
        tokens, index, next_index = distinct_instructions(obs["tokens"], nxt["tokens"])
        tables = online.instruction_tables(tokens)
        target_tables = self.target_tables.get(target, tokens)
        features, next_features, target_features = self._features(obs, nxt)
        q_s = online.q_values(tables, features, obs["objects"], obs["subgoals_done"], index).q
        with torch.no_grad():
            q_next_online = online.q_values(tables, next_features, nxt["objects"], nxt["subgoals_done"], next_index).q
            a_star = self._argmax_valid(q_next_online, nxt)
            q_next = target.q_values(target_tables, target_features, nxt["objects"], nxt["subgoals_done"],
                                     next_index).q
            y = batch["ret"] + batch["discount"] * q_next.gather(1, a_star[:, None]).squeeze(1)
        q = q_s.gather(1, batch["action"][:, None]).squeeze(1)
        loss = F.smooth_l1_loss(q, y)
        if parts is not None:
            parts["td_loss"] = float(loss.detach())
        if self.grounding_weight > 0:
            if "subgoal_objects" not in obs:
                raise ValueError("a grounding loss needs each sample's subgoal objects (obs['subgoal_objects'], "
                                 "from a ReplayBuffer with label_width > 0); this batch has none")
            grounding = self.grounding_loss(tables, index, obs["subgoal_objects"])
            loss = loss + self.grounding_weight * grounding
            if parts is not None:
                parts["grounding_loss"] = float(grounding.detach())
        return loss, q.detach()

    def grounding_loss(self, tables: dict, index: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """Cross-entropy of the cross-modal attention's object logits (``instruction_tables``'
        ``obj_logits``, the query Q' t_sg against every object id's key) against the object of each
        subgoal, for each distinct instruction of the batch once: row ``index[b]`` of the tables is
        sample b's instruction, ``labels[b, s]`` the object id of its task's subgoal s (0: none).
        What it teaches is which object each subgoal of an instruction names, from the training
        episodes' own tasks (the simulator knows them): a supervised signal for the text pathway
        beside the reward, on the instructions the replay holds (training descriptions only, never
        a held-out one or an unseen task type). Zero when no sample has a label."""
        n = self.cfg.num_objects
        labels = labels.long()
        rows = labels.new_zeros(tables["obj_logits"].shape[0], labels.shape[1]).index_copy_(0, index, labels)
        logits = tables["obj_logits"][:, : labels.shape[1], 1: n + 1]  # (U, W, N): the objects' columns
        have = rows > 0
        if not bool(have.any()):
            return logits.sum() * 0.0
        return F.cross_entropy(logits[have], rows[have] - 1)

    def _features(self, obs: Mapping[str, Any], nxt: Mapping[str, Any]):
        """The image features of s (online, with gradients end to end), of s' for the online net and
        of s' for the target net (both without)."""
        if "features" in obs:
            if not self.frozen:
                raise ValueError("a batch of image features needs a learner with a frozen encoder "
                                 "(DoubleDQN(encoder_state=...)); this one trains its CNN and needs 'rgb'")
            nxt_features = nxt["features"].float()  # converted once for both nets
            return obs["features"].float(), nxt_features, nxt_features
        online, target = self.online, self.target
        lowp = online.encoder.lowp_weights() if self.amp_bf16 else None
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.frozen):
            features = online.image_features(obs["rgb"], lowp)
        with torch.no_grad():
            next_rgb = online.encoder.lowp_input(nxt["rgb"]) if self.amp_bf16 else nxt["rgb"]  # converted once
            next_features = online.image_features(next_rgb, lowp)
            target_features = next_features if self.frozen else target.image_features(next_rgb, self.target_lowp())
        return features, next_features, target_features

    @torch.no_grad()
    def image_features(self, rgb: torch.Tensor) -> torch.Tensor:
        """The frozen encoder's features of frames (what a replay of features stores)."""
        if not self.frozen:
            raise ValueError("image_features: this learner trains its CNN end to end; features are for a frozen encoder")
        return self.online.image_features(rgb)

    def _loss_by_passes(self, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
        """The loss with one plain forward pass per network and batch (float32)."""
        obs, next_obs = batch["obs"], batch["next_obs"]
        text = self.online.text(obs["tokens"])
        shared = detach_text(text) if torch.equal(obs["tokens"], next_obs["tokens"]) else None
        y = self.td_target(next_obs, batch["ret"], batch["discount"], online_text=shared)
        q = _forward(self.online, obs, text).q.gather(1, batch["action"][:, None]).squeeze(1)
        return F.smooth_l1_loss(q, y), q.detach()

    def target_lowp(self) -> list[torch.Tensor] | None:
        """The target encoder's bfloat16 weights with ``amp_bf16`` (cast once per target copy), else None."""
        if not self.amp_bf16:
            return None
        if self._target_lowp is None:
            with torch.no_grad():
                self._target_lowp = self.target.encoder.lowp_weights()
        return self._target_lowp

    def update(self, batch: Mapping[str, Any]) -> dict[str, float]:
        """One gradient step on a batch (torch tensors, as from ``batch_to_torch``)."""
        parts: dict = {}
        loss, q = self.loss(batch, parts)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = self._clip_and_step()
        self.updates += 1
        self.sync_target()
        self.update_average()
        return {**parts, "q_mean": float(q.mean()), "grad_norm": float(grad_norm)}

    @torch.no_grad()
    def _clip_and_step(self) -> torch.Tensor:
        """Clip the gradients to ``max_grad_norm`` by their global norm (as ``clip_grad_norm_``:
        scaled by max_norm / (norm + 1e-6) where that is below 1) and take the Adam step; returns
        the norm before clipping. Fused Adam divides the gradients by the factor as it reads them
        (its ``grad_scale``), which saves a pass over them."""
        grads = [p.grad for g in self.optimizer.param_groups for p in g["params"] if p.grad is not None]
        norm = torch.nn.utils.get_total_norm(grads, foreach=True)
        if 0 < self.max_grad_norm < float("inf") and grads:
            scale = ((norm + 1e-6) / self.max_grad_norm).clamp_(min=1.0)
            if self.optimizer.defaults.get("fused"):
                self.optimizer.grad_scale = scale
                try:
                    self.optimizer.step()
                finally:
                    del self.optimizer.grad_scale
                return norm
            torch._foreach_div_(grads, scale)
        self.optimizer.step()
        return norm

    @torch.no_grad()
    def _move_towards_online(self, net: nn.Module, rate: float) -> None:
        """net's weights move ``rate`` of the way to the online net's (1: a copy); buffers are copied.
        A frozen encoder's weights are the same in every net and are left alone."""
        params, online = list(net.parameters()), list(self.online.parameters())
        params, online = [params[i] for i in self._trained], [online[i] for i in self._trained]
        if rate < 1.0:
            torch._foreach_lerp_(params, online, rate)
        else:
            torch._foreach_copy_(params, online)
        for b, bo in zip(net.buffers(), self.online.buffers()):
            b.copy_(bo)

    def sync_target(self, force: bool = False) -> None:
        if force or self.tau < 1.0 or self.updates % self.target_update_period == 0:
            self._move_towards_online(self.target, 1.0 if force else self.tau)
            self._target_lowp = None
            self.target_tables.clear()

    def update_average(self) -> None:
        """Move the averaged weights ``AVERAGE_EVERY / average_horizon`` of the way to the online
        ones, every ``AVERAGE_EVERY`` updates (a no-op without an average)."""
        if self.averaged is None or self.updates % self.AVERAGE_EVERY:
            return
        self._move_towards_online(self.averaged, self.AVERAGE_EVERY / self.average_horizon)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        state = {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }
        if self.averaged is not None:
            state["averaged"] = self.averaged.state_dict()
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a ``state_dict``. A learner with an average restores it from the state, or,
        where the state has none (saved without one), starts it from the loaded online weights.
        A state without the optimizer's (a stage's end, ``checkpoint_<stage>.pt``, which keeps only
        what evaluation and a branch need) leaves the optimizer fresh: Adam starts its moments
        again from those weights."""
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(state["updates"])
        self._target_lowp = None
        self.target_tables.clear()
        if self.averaged is not None:
            self.averaged.load_state_dict(state.get("averaged", state["online"]))


def batch_to_torch(batch: Mapping[str, Any], device: torch.device | str = "cpu") -> dict[str, Any]:
    """A replay sample (numpy) -> torch tensors on ``device``; nested obs dicts included."""
    out: dict[str, Any] = {}
    for k, v in batch.items():
        if isinstance(v, Mapping):
            out[k] = batch_to_torch(v, device)
        else:
            out[k] = torch.as_tensor(v).to(device, non_blocking=True)
    return out
