"""Q-networks of the kitchen agent: the attention model of the seed paper, its
ablations, and the two baselines.

Action layout (shared with the env): indices 0..7 are navigation; index
``8 + b*N + (o-1)`` is interaction ``b`` (0..6) on object id ``o`` (1..N).

Models (``ModelConfig.name``):

* ``"ours"``: text subgoal attention (Eq. 1-2) -> cross-modal object attention
  (Eq. 3-4) -> Q_nav (Eq. 5) and the additive Q_int^add (Eq. 7), joined by Eq. 8.
* ``"no_cross_modal"``: as ``"ours"`` without v_sg (ablation (a) of Table 3).
* ``"full"``: as ``"ours"`` but with the atomic Q_int^full (Eq. 6) (ablation (b)).
* ``"rnn"``, ``"gated_attention"``: the baselines (a fixed instruction encoding).

Every model's ``forward(rgb, tokens, objects, subgoals_done, text=None, features=None,
instr_index=None)`` returns a ``ModelOutput``; ``text`` is an optional ``TextEncoding`` of
``tokens`` from the model's own ``text`` module, ``features`` an optional
``model.image_features(rgb)`` (then ``rgb`` is not read: a frozen encoder's features come from
the replay), and ``instr_index`` the row of ``tokens`` that holds each sample's instruction, so
that a batch can carry each distinct instruction once. The same pass is also offered in two
phases, ``instruction_tables`` (per distinct instruction and subgoal count) and ``q_values``
(per sample), which the Double-DQN update calls apart (``_TwoPhase``). Q-values of interactions
on objects absent from ``objects`` are set to ``MASKED_Q``. Instructions are 0-padded at the end
(``PAD = 0``); the ids in ``objects`` are 0-padded too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional

import torch
from torch import nn
from torch.nn import functional as F

from .encoders import ENCODERS, ConvEncoder, build_encoder
from .rnn import gru_recurrence_tokens

_GRU_PARAMS = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")

__all__ = [
    "MASKED_Q",
    "PER_INSTRUCTION",
    "NUM_NAV",
    "NUM_INTERACTIONS",
    "MODEL_NAMES",
    "TEXT_ENCODERS",
    "ENCODERS",
    "ModelConfig",
    "ModelOutput",
    "TextEncoding",
    "detach_text",
    "encode_instructions",
    "interaction_mask",
    "build_model",
    "count_parameters",
    "AttentionQNet",
    "RNNQNet",
    "GatedAttentionQNet",
]

MASKED_Q: float = -1e8
# the entries of instruction_tables that hold one row per instruction (the others are shared)
PER_INSTRUCTION = frozenset({"t_sg", "w_text", "obj_logits", "o_score", "instr", "gate"})
NUM_NAV: int = 8
NUM_INTERACTIONS: int = 7
MODEL_NAMES = ("ours", "no_cross_modal", "full", "rnn", "gated_attention")
TEXT_ENCODERS = ("gru", "bigru")


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of a Q-network (paper defaults: sizes 32, MLP 256, CNN 512)."""

    name: str
    num_objects: int
    vocab_size: int
    embed_dim: int = 32
    hidden: int = 256
    cnn_features: int = 512
    encoder: str = "nature"
    max_subgoals: int = 4
    text_encoder: str = "gru"

    def __post_init__(self):
        if self.name not in MODEL_NAMES:
            raise ValueError(f"unknown model name {self.name!r}; valid: {', '.join(MODEL_NAMES)}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}; valid: {', '.join(ENCODERS)}")
        if self.text_encoder not in TEXT_ENCODERS:
            raise ValueError(f"unknown text encoder {self.text_encoder!r}; valid: {', '.join(TEXT_ENCODERS)}")
        for field in ("num_objects", "vocab_size", "embed_dim", "hidden", "cnn_features"):
            if int(getattr(self, field)) < 1:
                raise ValueError(f"{field} must be >= 1, got {getattr(self, field)!r}")
        if self.max_subgoals < 0:
            raise ValueError(f"max_subgoals must be >= 0, got {self.max_subgoals!r}")

    @property
    def num_actions(self) -> int:
        return NUM_NAV + NUM_INTERACTIONS * self.num_objects


class TextEncoding(NamedTuple):
    """An instruction batch run through ``InstructionEncoder``; reusable for any observation
    batch with the same instructions (e.g. s and s' of a transition)."""

    states: torch.Tensor  # (B, L', D) GRU states H (zeros past each row's last token)
    valid: torch.Tensor  # (B, L') bool, real tokens
    final: torch.Tensor  # (B, D) state at each row's last token


def detach_text(text: "TextEncoding") -> "TextEncoding":
    return TextEncoding(*(t.detach() for t in text))


class ModelOutput(NamedTuple):
    q: torch.Tensor  # (B, 8 + 7N), MASKED_Q on invalid interactions
    text_attention: Optional[torch.Tensor]  # (B, L) or None
    object_attention: Optional[torch.Tensor]  # (B, K+1) or None; last column = no-object


def interaction_mask(objects: torch.Tensor, num_objects: int) -> torch.Tensor:
    """Valid actions (B, 8 + 7N): navigation always; (b, o) iff id o is in ``objects`` (0 = padding)."""
    objects = objects.long()
    b = objects.shape[0]
    present = torch.zeros(b, num_objects + 1, dtype=torch.bool, device=objects.device)
    present.scatter_(1, objects, True)
    obj_ok = present[:, 1:]  # (B, N); column 0 (padding) dropped
    nav = torch.ones(b, NUM_NAV, dtype=torch.bool, device=objects.device)
    return torch.cat([nav, obj_ok.repeat(1, NUM_INTERACTIONS)], dim=1)


def count_parameters(model: nn.Module, trainable_only: bool = True) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    """Single-hidden-layer MLP with ReLU (the paper's f_nav / f_int)."""
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, out))


def _masked_softmax(logits: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Softmax over the last dim; invalid entries get exactly 0 (each row has a valid entry)."""
    return torch.softmax(logits.masked_fill(~valid, float("-inf")), dim=-1)


def _apply_mask(q: torch.Tensor, objects: torch.Tensor, num_objects: int) -> torch.Tensor:
    return q.masked_fill(~interaction_mask(objects, num_objects), MASKED_Q)


class InstructionEncoder(nn.Module):
    """Token embeddings E -> GRU -> contextual token states H (and the final state).

    Instructions are 0-padded at the end, so a unidirectional GRU's states at real
    tokens do not depend on padding; the sequence is trimmed to the longest
    instruction of the batch and the final state is read at each row's last token.

    ``bidirectional=True`` adds a second GRU that reads each instruction from its last
    real token back to its first (padding never enters it); a token's state is the sum of
    both directions' states, so H keeps size ``embed_dim`` and every state sees the whole
    instruction. The final state is then the sum of the forward state at the last token
    and the backward state at the first.

    On a CPU the GRUs run through ``agent.rnn.gru_recurrence_tokens`` (both directions in one
    stacked recurrence, a hand-written backward pass, the input projection once per vocabulary
    word; ``scripts/bench_update.py`` times an update with each) with the ``nn.GRU`` modules' own
    parameters;
    elsewhere, or with ``use_recurrence = False``, through ``nn.GRU``. Both compute the same
    function (``tests/agent/test_rnn.py``).
    """

    def __init__(self, vocab_size: int, embed_dim: int, bidirectional: bool = False):
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embed_dim, padding_idx=0)
        self.gru = nn.GRU(embed_dim, embed_dim, batch_first=True)
        self.gru_backward = nn.GRU(embed_dim, embed_dim, batch_first=True) if bidirectional else None
        self.use_recurrence = True

    def forward(self, tokens: torch.Tensor) -> TextEncoding:
        """tokens (B, L) -> H (B, L', D), valid (B, L') bool, final (B, D); L' = max length."""
        return encode_instructions([self], tokens)[0]


def encode_instructions(encoders: list[InstructionEncoder], tokens: torch.Tensor) -> list[TextEncoding]:
    """Encode one instruction batch with several ``InstructionEncoder`` s of the same shape (e.g.
    the online and the target net's), one ``TextEncoding`` each. On a CPU all their GRUs run as
    one stacked ``gru_recurrence_tokens``, so the per-step cost of the recurrence is paid once."""
    bidirectional = {e.gru_backward is not None for e in encoders}
    if len(bidirectional) != 1:
        raise ValueError("encode_instructions needs encoders that are all uni- or all bidirectional")
    bidirectional = bidirectional.pop()
    tokens = tokens.long()
    lengths = (tokens != 0).sum(dim=1).clamp_(min=1)
    lmax = int(lengths.max())
    tokens = tokens[:, :lmax]
    pos = torch.arange(lmax, device=tokens.device)[None, :]
    valid = pos < lengths[:, None]
    rows = torch.arange(tokens.shape[0], device=tokens.device)
    idx = None
    if bidirectional:
        # position i of the reversed row holds token len-1-i; padding stays at the end
        rev = torch.where(valid, lengths[:, None] - 1 - pos, pos)
        idx = rev[:, :, None].expand(-1, -1, encoders[0].embedding.embedding_dim)
    per_dir = 2 if bidirectional else 1
    if all(enc.use_recurrence for enc in encoders) and tokens.device.type == "cpu":
        grus = [g for enc in encoders for g in ([enc.gru, enc.gru_backward] if bidirectional else [enc.gru])]
        table = torch.stack([enc.embedding.weight for enc in encoders for _ in range(per_dir)])
        ids = [tokens, torch.gather(tokens, 1, rev)] if bidirectional else [tokens]
        w = [torch.stack([getattr(g, name) for g in grus]) for name in _GRU_PARAMS]
        # differentiate up to the last encoder whose weights train (a target net's need no gradient)
        trains = [any(p.requires_grad for p in enc.parameters()) for enc in encoders]
        upto = max((i + 1 for i, t in enumerate(trains) if t), default=len(encoders))
        hs = gru_recurrence_tokens(table, torch.stack(ids * len(encoders)), *w, grad_stacks=per_dir * upto,
                                   lengths=lengths).unbind(0)
        states = [(hs[per_dir * i], hs[per_dir * i + 1] if bidirectional else None) for i in range(len(encoders))]
    else:  # (the states past each row's end are zeros, as the recurrence returns them)
        embeds = [enc.embedding(tokens) for enc in encoders]
        inside = valid[..., None].to(embeds[0].dtype)
        states = [(enc.gru(e)[0] * inside,
                   enc.gru_backward(torch.gather(e, 1, idx))[0] * inside if bidirectional else None)
                  for enc, e in zip(encoders, embeds)]
    out = []
    for h, hb in states:
        final = h[rows, lengths - 1]
        if hb is not None:
            hb = torch.gather(hb, 1, idx)  # the reversal is its own inverse
            final = final + hb[:, 0]
            h = h + hb
        out.append(TextEncoding(h, valid, final))
    return out


class SubgoalAttention(nn.Module):
    """Text subgoal t_sg = Attention(query = N_sg^e, keys = values = H) (Eq. 1-2)."""

    def __init__(self, dim: int):
        super().__init__()
        self.q = nn.Linear(dim, dim, bias=False)
        self.k = nn.Linear(dim, dim, bias=False)
        self.v = nn.Linear(dim, dim, bias=False)

    def forward(self, s: torch.Tensor, h: torch.Tensor, valid: torch.Tensor):
        """s (B, D), h (B, L, D), valid (B, L) -> t_sg (B, D), weights (B, L)."""
        logits = torch.einsum("bd,bld->bl", self.q(s), self.k(h))
        w = _masked_softmax(logits, valid)
        return torch.einsum("bl,bld->bd", w, self.v(h)), w


class CrossModalAttention(nn.Module):
    """Object subgoal v_sg = Attention(query = t_sg, keys = values = O_e + [o_e^no-obj]) (Eq. 3-4)."""

    def __init__(self, dim: int):
        super().__init__()
        self.no_object = nn.Parameter(torch.randn(dim))
        self.q = nn.Linear(dim, dim, bias=False)
        self.k = nn.Linear(dim, dim, bias=False)
        self.v = nn.Linear(dim, dim, bias=False)

    def forward(self, t_sg: torch.Tensor, obj_emb: torch.Tensor, obj_valid: torch.Tensor):
        """t_sg (B, D), obj_emb (B, K, D), obj_valid (B, K) -> v_sg (B, D), weights (B, K+1)."""
        b = obj_emb.shape[0]
        o = torch.cat([obj_emb, self.no_object.expand(b, 1, -1)], dim=1)
        valid = torch.cat([obj_valid, obj_valid.new_ones(b, 1)], dim=1)
        logits = torch.einsum("bd,bkd->bk", self.q(t_sg), self.k(o))
        w = _masked_softmax(logits, valid)
        return torch.einsum("bk,bkd->bd", w, self.v(o)), w


class _EObsFeatures:
    """``image_features`` of the models whose CNN output is e_obs (the encoder's forward)."""

    def image_features(self, rgb: torch.Tensor, lowp: list[torch.Tensor] | None = None) -> torch.Tensor:
        """e_obs (B, cnn_features) float32; ``lowp``: low-precision encoder weights (``ConvEncoder.lowp_weights``)."""
        return self.encoder(rgb) if lowp is None else self.encoder.forward_lowp(rgb, lowp)

    def perception_parameters(self) -> list[nn.Parameter]:
        """The parameters that ``image_features`` reads: what a frozen, pretrained encoder fixes."""
        return list(self.encoder.parameters())

    def feature_shape(self) -> tuple[int, ...]:
        """Shape of one frame's ``image_features``."""
        return (self.cfg.cnn_features,)


class _TwoPhase:
    """The forward pass in two phases, so that work that depends on fewer inputs than a sample is
    done once (``DoubleDQN.loss``):

    * ``instruction_tables(tokens)``: everything that depends only on an instruction and on the
      number of subgoals done, for each distinct instruction row u and each subgoal count s of
      ``0..max_subgoals`` (the text subgoal t_sg of Eq. 1-2 is a function of (u, s) alone, and
      so are the cross-modal query and the additive object score f_int^o of Eq. 7);
    * ``q_values(tables, features, objects, subgoals_done, instr_index)``: the per-sample rest,
      for samples whose instruction is row ``instr_index[b]`` of the tables.

    ``forward`` is the two run back to back with one instruction row per sample; a batch that
    repeats instructions (a replay batch holds a few dozen distinct ones, and s and s' of a
    transition share one) can encode each once and index it.
    """

    def forward(self, rgb, tokens, objects, subgoals_done, text: TextEncoding | None = None,
                features: torch.Tensor | None = None, instr_index: torch.Tensor | None = None) -> ModelOutput:
        """Q-values of a batch. ``text``: this model's encoding of ``tokens``, if already computed;
        ``features``: ``image_features(rgb)``, if already computed (``rgb`` is then not read);
        ``instr_index`` (B,): the row of ``tokens`` that is each sample's instruction (default: row
        b for sample b)."""
        tables = self.instruction_tables(tokens, text)
        e = self.image_features(rgb) if features is None else features
        if instr_index is None:
            instr_index = torch.arange(objects.shape[0], device=objects.device)
        return self.q_values(tables, e, objects, subgoals_done, instr_index)

    def _subgoal_index(self, subgoals_done: torch.Tensor) -> torch.Tensor:
        return subgoals_done.long().clamp(0, self.cfg.max_subgoals)


def _first_layer(mlp: nn.Sequential, parts: list[torch.Tensor]) -> torch.Tensor:
    """``mlp[0]`` (a Linear) applied to the concatenation of ``parts`` along dim 1 without building
    it: each part times its block of the weight's columns, summed, plus the bias. A part that needs
    no gradient (a frozen encoder's features) then costs its weight's gradient alone."""
    return _blockwise(mlp[0].weight, mlp[0].bias, parts)


def _blockwise(weight: torch.Tensor, bias: torch.Tensor, parts: list[torch.Tensor]) -> torch.Tensor:
    blocks = torch.split(weight, [x.shape[1] for x in parts], dim=1)
    out = torch.addmm(bias, parts[0], blocks[0].t())
    for x, w in zip(parts[1:], blocks[1:]):
        out = torch.addmm(out, x, w.t())
    return out


def _rest(mlp: nn.Sequential, pre: torch.Tensor) -> torch.Tensor:
    """The MLP after its first layer's pre-activation."""
    return mlp[2](torch.relu(pre))


class AttentionQNet(_TwoPhase, _EObsFeatures, nn.Module):
    """Attention Q-network: Q(s, a) per Eq. 8 from Q_nav (Eq. 5) and Q_int^add (Eq. 7) or Q_int^full (Eq. 6).

    ``additive``: Q_int^add(b, o) = f_int^a(b | e_obs, t_sg, v_sg) + f_int^o(o | t_sg), where
    f_int^o(o | t_sg) = MLP(t_sg) . E_obj[o] scores each object through the same object
    embedding table used by the cross-modal attention. Otherwise Q_int^full = f_int(...)
    with 7N atomic outputs. ``cross_modal=False`` drops v_sg from the MLP inputs.

    Computed in two phases (``_TwoPhase``): t_sg, the cross-modal query's logits against every
    object id's key and f_int^o per (instruction, subgoal count); per sample, the attention over
    the ids in view (the logits of the ids in ``objects``, weighted by how often each occurs
    there, plus the no-object entry), v_sg, and the MLPs on [e_obs, t_sg, v_sg].
    """

    def __init__(self, cfg: ModelConfig, additive: bool = True, cross_modal: bool = True):
        super().__init__()
        self.cfg = cfg
        self.additive = additive
        self.cross_modal = cross_modal
        d, n = cfg.embed_dim, cfg.num_objects
        self.encoder: ConvEncoder = build_encoder(cfg.encoder, cfg.cnn_features)
        self.text = InstructionEncoder(cfg.vocab_size, d, cfg.text_encoder == "bigru")
        self.subgoal_embedding = nn.Embedding(cfg.max_subgoals + 1, d)
        self.subgoal_attention = SubgoalAttention(d)
        self.object_embedding = nn.Embedding(n + 1, d, padding_idx=0)
        self.cross_attention = CrossModalAttention(d) if cross_modal else None
        ctx = cfg.cnn_features + d + (d if cross_modal else 0)
        self.f_nav = _mlp(ctx, cfg.hidden, NUM_NAV)
        if additive:
            self.f_int_a = _mlp(ctx, cfg.hidden, NUM_INTERACTIONS)
            self.f_int_o = _mlp(d, cfg.hidden, d)
        else:
            self.f_int = _mlp(ctx, cfg.hidden, NUM_INTERACTIONS * n)

    def instruction_tables(self, tokens: torch.Tensor, text: TextEncoding | None = None) -> dict:
        """Per instruction row u (U of them) and subgoal count s (S = max_subgoals + 1): t_sg
        (U, S, D) and its text attention (U, S, L'); with cross-modal attention, the logits of
        the query Q' t_sg against the keys K' of every object id and of the no-object embedding
        (U, S, N + 2: column 0 the padding id, N + 1 no-object) and those entries' values V'
        (N + 2, D); with the additive head, f_int^o (U, S, N)."""
        h, valid, _ = self.text(tokens) if text is None else text
        sa = self.subgoal_attention
        query = sa.q(self.subgoal_embedding.weight)  # (S, D), Eq. 2's Q s for every N_sg
        logits = torch.einsum("sd,uld->usl", query, sa.k(h))
        w_text = _masked_softmax(logits, valid[:, None, :])  # (U, S, L')
        t_sg = torch.einsum("usl,uld->usd", w_text, sa.v(h))
        tables = {"t_sg": t_sg, "w_text": w_text, "length": tokens.shape[1]}
        if self.cross_modal:
            ca = self.cross_attention
            entries = torch.cat([self.object_embedding.weight, ca.no_object[None]])  # (N + 2, D)
            tables["obj_logits"] = ca.q(t_sg) @ ca.k(entries).t()  # (U, S, N + 2), Eq. 4's logits
            tables["obj_values"] = ca.v(entries)
        if self.additive:
            tables["o_score"] = self.f_int_o(t_sg) @ self.object_embedding.weight[1:].t()  # (U, S, N)
        # the first layers of the two MLPs on [e_obs, t_sg, v_sg] (f_nav, and f_int^a or f_int),
        # stacked once here and run as one product per part for every batch of samples
        heads = (self.f_nav, self.f_int_a if self.additive else self.f_int)
        tables["w1"] = torch.cat([h[0].weight for h in heads])
        tables["b1"] = torch.cat([h[0].bias for h in heads])
        return tables

    def q_values(self, tables: dict, e_obs: torch.Tensor, objects: torch.Tensor, subgoals_done: torch.Tensor,
                 instr_index: torch.Tensor) -> ModelOutput:
        n = self.cfg.num_objects
        objects = objects.long()
        e_obs = e_obs.float()
        b = objects.shape[0]
        u, s = instr_index, self._subgoal_index(subgoals_done)
        t_sg = tables["t_sg"][u, s]  # (B, D)
        w_obj = None
        parts = [e_obs, t_sg]
        if self.cross_modal:
            # how often each id is in view (0: padding, never attended), and the no-object entry;
            # softmax over the slots = each id's exp(logit) times its count, normalised
            counts = torch.zeros(b, n + 2, device=objects.device).scatter_add_(
                1, objects, torch.ones_like(objects, dtype=torch.float32))
            counts[:, 0] = 0.0
            counts[:, -1] = 1.0
            logits = tables["obj_logits"][u, s]
            top = logits.masked_fill(counts == 0, float("-inf")).amax(dim=1, keepdim=True).detach()
            mass = torch.exp(logits - top) * counts
            w_ids = mass / mass.sum(dim=1, keepdim=True)  # (B, N + 2): an id's mass over its slots
            v_sg = w_ids @ tables["obj_values"]  # Eq. 3-4
            parts.append(v_sg)
            per_slot = (w_ids / counts.clamp(min=1.0)).gather(1, objects)  # each slot's weight (0 on padding)
            w_obj = torch.cat([per_slot, w_ids[:, -1:]], dim=1)
        hidden = torch.relu(_blockwise(tables["w1"], tables["b1"], parts))  # (B, 2 x hidden): both MLPs
        h = self.cfg.hidden
        q_nav = self.f_nav[2](hidden[:, :h])
        if self.additive:
            a_score = self.f_int_a[2](hidden[:, h:])  # (B, 7)
            o_score = tables["o_score"][u, s]  # (B, N)
            q_int = (a_score[:, :, None] + o_score[:, None, :]).reshape(-1, NUM_INTERACTIONS * n)
        else:
            q_int = self.f_int[2](hidden[:, h:])
        q = _apply_mask(torch.cat([q_nav, q_int], dim=1), objects, n)
        w_text = None
        if "w_text" in tables:  # (tables kept for a target net's values leave it out)
            w_text = tables["w_text"][u, s]
            w_text = F.pad(w_text, (0, tables["length"] - w_text.shape[1]))
        return ModelOutput(q, w_text, w_obj)


class RNNQNet(_TwoPhase, _EObsFeatures, nn.Module):
    """RNN baseline: Q = MLP([e_obs, GRU(instruction), N_sg^e]) with atomic outputs for all 8 + 7N actions.

    The instruction has one fixed encoding (the GRU's final state) for the whole
    episode. Like the attention models, it also sees the N_sg embedding, so the
    comparison isolates how the instruction is used.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.encoder: ConvEncoder = build_encoder(cfg.encoder, cfg.cnn_features)
        self.text = InstructionEncoder(cfg.vocab_size, d, cfg.text_encoder == "bigru")
        self.subgoal_embedding = nn.Embedding(cfg.max_subgoals + 1, d)
        self.head = _mlp(cfg.cnn_features + 2 * d, cfg.hidden, cfg.num_actions)

    def instruction_tables(self, tokens: torch.Tensor, text: TextEncoding | None = None) -> dict:
        """The instruction's final GRU state (U, D)."""
        _, _, instr = self.text(tokens) if text is None else text
        return {"instr": instr}

    def q_values(self, tables: dict, e_obs: torch.Tensor, objects: torch.Tensor, subgoals_done: torch.Tensor,
                 instr_index: torch.Tensor) -> ModelOutput:
        s = self.subgoal_embedding(self._subgoal_index(subgoals_done))
        q = _rest(self.head, _first_layer(self.head, [e_obs.float(), tables["instr"][instr_index], s]))
        return ModelOutput(_apply_mask(q, objects, self.cfg.num_objects), None, None)


class GatedAttentionQNet(_TwoPhase, nn.Module):
    """Gated-Attention baseline (Chaplot et al. 2018): conv map * sigmoid(W GRU(instruction)) per channel -> MLP.

    The gated map is flattened -> Linear(cnn_features) -> ReLU, concatenated with the
    N_sg embedding (as for every model, so the comparison isolates how the
    instruction is used) and mapped by an MLP to all 8 + 7N atomic Q-values.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.encoder: ConvEncoder = build_encoder(cfg.encoder, cfg.cnn_features)
        self.text = InstructionEncoder(cfg.vocab_size, d, cfg.text_encoder == "bigru")
        self.gate = nn.Linear(d, self.encoder.out_channels)
        self.subgoal_embedding = nn.Embedding(cfg.max_subgoals + 1, d)
        self.head = _mlp(cfg.cnn_features + d, cfg.hidden, cfg.num_actions)

    def image_features(self, rgb: torch.Tensor, lowp: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The last conv map (B, C, h, w) float32, which the instruction gates; ``lowp``: low-precision
        encoder weights (``ConvEncoder.lowp_weights``; the projection after the gate stays float32)."""
        return self.encoder.conv_map(rgb) if lowp is None else self.encoder.conv_map_lowp(rgb, lowp).float()

    def perception_parameters(self) -> list[nn.Parameter]:
        """The conv stack's parameters (what ``image_features`` reads); the projection after the
        gate belongs to the instruction-conditioned part and trains."""
        return list(self.encoder.conv.parameters())

    def feature_shape(self) -> tuple[int, ...]:
        e = self.encoder
        return (e.out_channels, e.map_size, e.map_size)

    def instruction_tables(self, tokens: torch.Tensor, text: TextEncoding | None = None) -> dict:
        """The channel gates sigmoid(W GRU(instruction)) (U, C)."""
        _, _, instr = self.text(tokens) if text is None else text
        return {"gate": torch.sigmoid(self.gate(instr))}

    def q_values(self, tables: dict, fmap: torch.Tensor, objects: torch.Tensor, subgoals_done: torch.Tensor,
                 instr_index: torch.Tensor) -> ModelOutput:
        e = self.encoder.project(fmap.float() * tables["gate"][instr_index][:, :, None, None])
        s = self.subgoal_embedding(self._subgoal_index(subgoals_done))
        q = _rest(self.head, _first_layer(self.head, [e, s]))
        return ModelOutput(_apply_mask(q, objects, self.cfg.num_objects), None, None)


def build_model(cfg: ModelConfig) -> nn.Module:
    """Instantiate the Q-network named by ``cfg.name``."""
    if cfg.name == "ours":
        return AttentionQNet(cfg, additive=True, cross_modal=True)
    if cfg.name == "no_cross_modal":
        return AttentionQNet(cfg, additive=True, cross_modal=False)
    if cfg.name == "full":
        return AttentionQNet(cfg, additive=False, cross_modal=True)
    if cfg.name == "rnn":
        return RNNQNet(cfg)
    if cfg.name == "gated_attention":
        return GatedAttentionQNet(cfg)
    raise ValueError(f"unknown model name {cfg.name!r}; valid: {', '.join(MODEL_NAMES)}")
