"""A GRU recurrence with a hand-written backward pass, for short instructions on a CPU.

An instruction is a dozen or two tokens, and a batch of 32 of them is tiny: the cost of a GRU
here is the number of operations the recurrence dispatches, not the arithmetic. ``nn.GRU`` on
the CPU runs a cell of about ten small operations per time step, and its backward pass goes
through the autograd graph of every one of them. ``gru_recurrence`` instead

* runs several independent GRUs of the same size (e.g. the two directions of a bidirectional
  encoder) as one stacked recurrence with batched matrix products, and
* differentiates the whole recurrence in one ``autograd.Function`` whose backward pass is a
  loop of a few fused tensor operations per step, with the weight gradient as a single
  batched product at the end.

The input projections ``x W_ih^T + b_ih`` of all time steps are one matrix product outside the
recurrence (ordinary autograd); for embedded tokens, ``gru_recurrence_tokens`` computes them once
per vocabulary row and looks them up per token. The gates follow PyTorch's ``nn.GRU`` exactly (``r``, ``z``,
``n`` in that order, ``b_hn`` inside the reset gate's product), so its parameters can be used as
they are; ``tests/agent/test_rnn.py`` checks outputs and gradients against ``nn.GRU``.

The recurrence has two implementations of the same maths: the compiled loops of
``agent/gru_kernel.c`` (``agent.cgru``; no torch operation per time step, float32 and float64
on the CPU), and torch operations per step (``_GRURecurrence``), for other dtypes, devices, and
machines without a C compiler. ``backend=`` or the environment variable ``KITCHEN_MJ_GRU``
picks one: ``auto`` (the default: compiled where it can be), ``c`` or ``torch``.
"""

from __future__ import annotations

import os

import torch
from torch.autograd.function import once_differentiable

from agent import cgru

BACKENDS = ("auto", "c", "torch")


class _GRURecurrence(torch.autograd.Function):
    """hs = GRU recurrence over gi; shapes: gi (S, B, L, 3D), w_hh (S, 3D, D), b_hh (S, 3D),
    hs (S, B, L, D); S independent GRUs, initial state zero. Only the first ``grad_stacks``
    GRUs are differentiated; the others get zero gradients (for stacks whose inputs and weights
    need none, such as a target network's)."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, grad_stacks: int) -> torch.Tensor:
        s, b, length, three_d = gi.shape
        d = three_d // 3
        w_t = w_hh.transpose(1, 2)  # (S, D, 3D)
        bias = b_hh[:, None, :]
        h = gi.new_zeros(s, b, d)
        save = any(ctx.needs_input_grad)
        keep = slice(None) if grad_stacks == s else slice(0, grad_stacks)
        hs, rzs, ns, ghns = [], [], [], []
        for g in gi.unbind(2):
            gh = torch.baddbmm(bias, h, w_t)  # (S, B, 3D)
            rz = torch.sigmoid(g[..., : 2 * d] + gh[..., : 2 * d])
            gh_n = gh[..., 2 * d:]
            n = torch.tanh(torch.addcmul(g[..., 2 * d:], rz[..., :d], gh_n))
            h = torch.lerp(n, h, rz[..., d:])  # (1 - z) * n + z * h
            hs.append(h)
            if save:
                rzs.append(rz)
                ns.append(n)
                ghns.append(gh_n)
        out = torch.stack(hs, dim=2)
        ctx.total = s
        if save:
            gates = torch.cat([torch.stack(rzs, dim=2), torch.stack(ns, dim=2)], dim=-1)[keep]
            # the output itself (not a view of it: that would tie a reference cycle to this node)
            ctx.save_for_backward(out, gates, torch.stack(ghns, dim=2)[keep], w_hh)
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        out, gates, ghn, w_hh = ctx.saved_tensors
        s = gates.shape[0]  # the differentiated stacks
        out, w_hh, grad_out = out[:s], w_hh[:s], grad_out[:s]
        b, length, d = out.shape[1:]
        r_all, z_all, n_all = gates[..., :d], gates[..., d: 2 * d], gates[..., 2 * d:]
        h_prev_all = torch.cat([out.new_zeros(s, b, 1, d), out[:, :, :-1]], dim=2)
        # step-independent factors, for all steps at once: with dh the gradient of a step's
        # state, d(pre-sigmoid r), d(pre-sigmoid z), d(gh_n) are dh times these three
        dn_factor = (1.0 - z_all) * (1.0 - n_all * n_all)  # dh -> pre-tanh of n
        factors = torch.stack([dn_factor * ghn * r_all * (1.0 - r_all),
                               (h_prev_all - n_all) * z_all * (1.0 - z_all),
                               dn_factor * r_all], dim=3)  # (S, B, L, 3, D)
        f_t, z_t, g_t = factors.unbind(2), z_all.unbind(2), grad_out.unbind(2)
        dgh: list[torch.Tensor] = [None] * length  # per step: d(pre r), d(pre z), d(gh_n)
        dhs: list[torch.Tensor] = [None] * length
        dh = g_t[length - 1]
        for t in range(length - 1, -1, -1):
            dhs[t] = dh
            dgh[t] = (dh[:, :, None, :] * f_t[t]).view(s, b, 3 * d)
            if t > 0:  # dh_prev = g_prev + dh * z + dgh @ W_hh
                dh = torch.baddbmm(torch.addcmul(g_t[t - 1], dh, z_t[t]), dgh[t], w_hh)
        dgh_all = torch.stack(dgh, dim=2)  # (S, B, L, 3D)
        dgi = torch.cat([dgh_all[..., : 2 * d], torch.stack(dhs, dim=2) * dn_factor], dim=-1)
        grad_w = torch.bmm(dgh_all.reshape(s, b * length, 3 * d).transpose(1, 2),
                           h_prev_all.reshape(s, b * length, d))
        grad_b = dgh_all.sum(dim=(1, 2))
        return _pad(dgi, ctx.total), _pad(grad_w, ctx.total), _pad(grad_b, ctx.total), None


class _GRUKernel(torch.autograd.Function):
    """``_GRURecurrence`` through the compiled kernel (``agent.cgru``); same shapes and contract."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor, grad_stacks: int, lib,
                lengths: torch.Tensor | None) -> torch.Tensor:
        save = any(ctx.needs_input_grad)
        out, gates = cgru.forward(lib, gi, w_hh, b_hh, grad_stacks if save else 0, lengths)
        ctx.lib, ctx.total, ctx.lengths = lib, gi.shape[0], lengths
        if save:
            ctx.save_for_backward(out, gates, w_hh)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        out, gates, w_hh = ctx.saved_tensors
        dgi, dw, db = cgru.backward(ctx.lib, grad_out, out, gates, w_hh, ctx.lengths)
        return _pad(dgi, ctx.total), _pad(dw, ctx.total), _pad(db, ctx.total), None, None, None


def _kernel(backend: str | None, *tensors: torch.Tensor):
    """The compiled kernel's library when ``backend`` (or ``KITCHEN_MJ_GRU``) asks for it and it
    takes these tensors; None for the torch implementation."""
    source = "backend" if backend is not None else "KITCHEN_MJ_GRU"
    choice = (backend if backend is not None else os.environ.get("KITCHEN_MJ_GRU", "auto")).strip().lower()
    if choice not in BACKENDS:
        raise ValueError(f"{source} must be one of {', '.join(BACKENDS)}; got {choice!r}")
    if choice == "torch":
        return None
    lib = cgru.library() if cgru.supports(*tensors) else None
    if lib is None and choice == "c":
        raise RuntimeError(f"{source}=c: the compiled GRU kernel is unavailable for "
                           f"{', '.join(sorted({f'{t.dtype} on {t.device}' for t in tensors}))} "
                           "(it takes float32 or float64 CPU tensors and needs a C compiler)")
    return lib


def _pad(grad: torch.Tensor, stacks: int) -> torch.Tensor:
    """Zero gradients for the stacks after the differentiated ones."""
    if grad.shape[0] == stacks:
        return grad
    return torch.cat([grad, grad.new_zeros((stacks - grad.shape[0],) + grad.shape[1:])])


def gru_recurrence(x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                   b_ih: torch.Tensor, b_hh: torch.Tensor, grad_stacks: int | None = None,
                   backend: str | None = None, lengths: torch.Tensor | None = None) -> torch.Tensor:
    """S stacked single-layer GRUs from a zero state.

    Args:
        x: (S, B, L, E) inputs of each GRU.
        w_ih, w_hh: (S, 3D, E) and (S, 3D, D), ``nn.GRU``'s ``weight_ih_l0``/``weight_hh_l0``
            of each GRU stacked.
        b_ih, b_hh: (S, 3D).
        grad_stacks: differentiate only the first this many GRUs (default: all); the others'
            inputs and weights get zero gradients, so it is for stacks that need none.
        backend: ``auto``, ``c`` or ``torch`` (see the module's docstring); default
            ``$KITCHEN_MJ_GRU``, else ``auto``.
        lengths: (B,) the steps of each row (the rest is padding), or None for all L. The states
            past a row's end come back as zeros and nothing flows back through them; the compiled
            kernel skips those steps (a batch of instructions is padded to its longest).
    Returns:
        (S, B, L, D) hidden states at every step.
    """
    s, b, length, e = x.shape
    gi = torch.baddbmm(b_ih[:, None, :], x.reshape(s, b * length, e), w_ih.transpose(1, 2))
    return _recurrence(gi.reshape(s, b, length, -1), w_ih, w_hh, b_ih, b_hh, grad_stacks, backend, lengths)


def gru_recurrence_tokens(table: torch.Tensor, tokens: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                          b_ih: torch.Tensor, b_hh: torch.Tensor, grad_stacks: int | None = None,
                          backend: str | None = None, lengths: torch.Tensor | None = None) -> torch.Tensor:
    """``gru_recurrence`` on embedded tokens, x[s, b, t] = table[s, tokens[s, b, t]], without
    building x: the input projection x W_ih^T + b_ih is a function of the token alone, so it is
    computed once per vocabulary entry (V rows per stack) and looked up per token, where
    ``gru_recurrence`` multiplies every token of the batch (B L rows per stack, a few thousand in
    an update, against the 145 words of the default vocabulary).

    ``table``: (S, V, E) each stack's embedding table, whose row 0 is the padding token's (zeros,
    as ``nn.Embedding(padding_idx=0)`` keeps it: like there, it gets no gradient); ``tokens``:
    (S, B, L) int64 ids; the rest as ``gru_recurrence``. Same outputs and gradients as
    ``gru_recurrence(table[s][tokens[s]] for each s, ...)`` (``tests/agent/test_rnn.py``).
    """
    s, v, e = table.shape
    proj = torch.baddbmm(b_ih[:, None, :], table[:, 1:], w_ih.transpose(1, 2))  # (S, V - 1, 3D)
    proj = torch.cat([b_ih[:, None, :], proj], dim=1).reshape(s * v, -1)  # the padding row: b_ih alone
    offset = torch.arange(s, device=tokens.device)[:, None, None] * v
    gi = torch.nn.functional.embedding(tokens + offset, proj)  # (S, B, L, 3D)
    return _recurrence(gi, w_ih, w_hh, b_ih, b_hh, grad_stacks, backend, lengths)


def _recurrence(gi: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor, b_ih: torch.Tensor, b_hh: torch.Tensor,
                grad_stacks: int | None, backend: str | None, lengths: torch.Tensor | None) -> torch.Tensor:
    """The recurrence over input projections gi (S, B, L, 3D); their dtype and device pick the backend."""
    s, b, length, _ = gi.shape
    grad_stacks = s if grad_stacks is None else int(grad_stacks)
    if not 1 <= grad_stacks <= s:
        raise ValueError(f"grad_stacks must be between 1 and the {s} stacked GRUs, got {grad_stacks}")
    lib = _kernel(backend, gi, w_ih, w_hh, b_ih, b_hh)
    if lib is not None:
        return _GRUKernel.apply(gi, w_hh, b_hh, grad_stacks, lib, lengths)
    hs = _GRURecurrence.apply(gi, w_hh, b_hh, grad_stacks)
    if lengths is None:
        return hs
    inside = torch.arange(length, device=gi.device)[None, :] < lengths.to(gi.device)[:, None]  # (B, L)
    return hs * inside[None, :, :, None].to(hs.dtype)
