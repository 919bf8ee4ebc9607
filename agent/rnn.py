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
recurrence (ordinary autograd). The gates follow PyTorch's ``nn.GRU`` exactly (``r``, ``z``,
``n`` in that order, ``b_hn`` inside the reset gate's product), so its parameters can be used as
they are; ``tests/agent/test_rnn.py`` checks outputs and gradients against ``nn.GRU``.
"""

from __future__ import annotations

import torch


class _GRURecurrence(torch.autograd.Function):
    """hs = GRU recurrence over gi; shapes: gi (S, B, L, 3D), w_hh (S, 3D, D), b_hh (S, 3D),
    hs (S, B, L, D); S independent GRUs, initial state zero."""

    @staticmethod
    def forward(ctx, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
        s, b, length, three_d = gi.shape
        d = three_d // 3
        w_t = w_hh.transpose(1, 2)  # (S, D, 3D)
        bias = b_hh[:, None, :]
        h = gi.new_zeros(s, b, d)
        save = any(ctx.needs_input_grad)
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
        if save:
            gates = torch.cat([torch.stack(rzs, dim=2), torch.stack(ns, dim=2)], dim=-1)
            ctx.save_for_backward(out, gates, torch.stack(ghns, dim=2), w_hh)
        return out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        out, gates, ghn, w_hh = ctx.saved_tensors
        s, b, length, d = out.shape
        r_all, z_all, n_all = gates[..., :d], gates[..., d: 2 * d], gates[..., 2 * d:]
        h_prev_all = torch.cat([out.new_zeros(s, b, 1, d), out[:, :, :-1]], dim=2)
        # step-independent factors, for all steps at once
        dn_factor = ((1.0 - z_all) * (1.0 - n_all * n_all)).unbind(2)  # dh -> pre-tanh of n
        dz_factor = ((h_prev_all - n_all) * z_all * (1.0 - z_all)).unbind(2)  # dh -> pre-sigmoid of z
        dr_factor = (ghn * r_all * (1.0 - r_all)).unbind(2)  # d(pre-tanh n) -> pre-sigmoid of r
        r_t, z_t, g_t = r_all.unbind(2), z_all.unbind(2), grad_out.unbind(2)
        dgh = [None] * length  # per step: d(pre r), d(pre z), d(gh_n)
        dgi_n = [None] * length
        dh = None
        for t in range(length - 1, -1, -1):
            dh = g_t[t] if dh is None else dh + g_t[t]
            dn = dh * dn_factor[t]
            dgi_n[t] = dn
            dgh[t] = torch.cat([dn * dr_factor[t], dh * dz_factor[t], dn * r_t[t]], dim=-1)
            if t > 0:
                dh = torch.baddbmm(dh * z_t[t], dgh[t], w_hh)  # dh_prev = dh * z + dgh @ W_hh
        dgh_all = torch.stack(dgh, dim=2)  # (S, B, L, 3D)
        dgi = torch.cat([dgh_all[..., : 2 * d], torch.stack(dgi_n, dim=2)], dim=-1)
        grad_w = torch.bmm(dgh_all.reshape(s, b * length, 3 * d).transpose(1, 2),
                           h_prev_all.reshape(s, b * length, d))
        grad_b = dgh_all.sum(dim=(1, 2))
        return dgi, grad_w, grad_b


def gru_recurrence(x: torch.Tensor, w_ih: torch.Tensor, w_hh: torch.Tensor,
                   b_ih: torch.Tensor, b_hh: torch.Tensor) -> torch.Tensor:
    """S stacked single-layer GRUs from a zero state.

    Args:
        x: (S, B, L, E) inputs of each GRU.
        w_ih, w_hh: (S, 3D, E) and (S, 3D, D), ``nn.GRU``'s ``weight_ih_l0``/``weight_hh_l0``
            of each GRU stacked.
        b_ih, b_hh: (S, 3D).
    Returns:
        (S, B, L, D) hidden states at every step.
    """
    s, b, length, e = x.shape
    gi = torch.baddbmm(b_ih[:, None, :], x.reshape(s, b * length, e), w_ih.transpose(1, 2))
    return _GRURecurrence.apply(gi.reshape(s, b, length, -1), w_hh, b_hh)
