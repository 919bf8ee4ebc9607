"""agent.rnn.gru_recurrence and the instruction encoder that uses it agree with nn.GRU."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from agent.models import InstructionEncoder
from agent.rnn import gru_recurrence

PARAMS = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")


def test_stacked_recurrence_matches_nn_gru_outputs_and_gradients():
    torch.manual_seed(0)
    grus = [nn.GRU(5, 7, batch_first=True).double() for _ in range(3)]
    x = torch.randn(3, 4, 6, 5, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(3, 4, 6, 7, dtype=torch.float64)  # a loss that weights every state

    ref = torch.stack([g(x[i])[0] for i, g in enumerate(grus)])
    params = [x] + [p for g in grus for p in g.parameters()]
    ref_grads = torch.autograd.grad((ref * weights).sum(), params)

    stacked = [torch.stack([getattr(g, name) for g in grus]) for name in PARAMS]
    out = gru_recurrence(x, *stacked)
    grads = torch.autograd.grad((out * weights).sum(), params)

    assert out.shape == (3, 4, 6, 7)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    for name, g, r in zip(["x"] + [f"gru{i}.{n}" for i in range(3) for n in PARAMS], grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12, msg=f"gradient of {name}")


def test_recurrence_passes_gradcheck():
    torch.manual_seed(1)
    x = torch.randn(2, 3, 4, 2, dtype=torch.float64, requires_grad=True)
    w_ih = torch.randn(2, 9, 2, dtype=torch.float64, requires_grad=True)
    w_hh = torch.randn(2, 9, 3, dtype=torch.float64, requires_grad=True)
    b_ih = torch.randn(2, 9, dtype=torch.float64, requires_grad=True)
    b_hh = torch.randn(2, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(gru_recurrence, (x, w_ih, w_hh, b_ih, b_hh))


def test_recurrence_without_grad_matches_and_saves_nothing():
    torch.manual_seed(2)
    g = nn.GRU(4, 4, batch_first=True)
    x = torch.randn(1, 3, 5, 4)
    with torch.no_grad():
        out = gru_recurrence(x, *[getattr(g, n)[None] for n in PARAMS])
        ref = g(x[0])[0]
    assert out.grad_fn is None
    torch.testing.assert_close(out[0], ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_instruction_encoder_recurrence_equals_nn_gru_path(bidirectional):
    """The CPU path (stacked recurrence) and the nn.GRU path of InstructionEncoder give the same
    states, final states and parameter gradients, with padding and rows of different lengths."""
    torch.manual_seed(3)
    enc = InstructionEncoder(vocab_size=20, embed_dim=8, bidirectional=bidirectional).double()
    tokens = torch.zeros(4, 9, dtype=torch.long)
    for row, length in enumerate([9, 1, 5, 3]):
        tokens[row, :length] = torch.randint(2, 20, (length,))

    results = []
    for use_recurrence in (True, False):
        enc.use_recurrence = use_recurrence
        enc.zero_grad()
        text = enc(tokens)
        loss = (text.states * text.valid[..., None]).sin().sum() + text.final.pow(2).sum()
        loss.backward()
        results.append((text, {n: p.grad.clone() for n, p in enc.named_parameters()}))
    (a, grads_a), (b, grads_b) = results
    torch.testing.assert_close(a.states, b.states, rtol=0, atol=1e-12)
    torch.testing.assert_close(a.final, b.final, rtol=0, atol=1e-12)
    assert torch.equal(a.valid, b.valid)
    assert grads_a.keys() == grads_b.keys()
    for name in grads_a:
        torch.testing.assert_close(grads_a[name], grads_b[name], rtol=1e-10, atol=1e-12, msg=name)


def test_grad_stacks_differentiates_the_leading_stacks_only():
    """With grad_stacks=k the first k GRUs get exactly the gradients of a full backward pass and
    the others zeros; the forward pass is unchanged. Out of range is refused."""
    torch.manual_seed(4)
    x = torch.randn(4, 3, 5, 2, dtype=torch.float64, requires_grad=True)
    w = [torch.randn(4, 9, 2, dtype=torch.float64, requires_grad=True),
         torch.randn(4, 9, 3, dtype=torch.float64, requires_grad=True),
         torch.randn(4, 9, dtype=torch.float64, requires_grad=True),
         torch.randn(4, 9, dtype=torch.float64, requires_grad=True)]
    weights = torch.randn(4, 3, 5, 3, dtype=torch.float64)
    full_out = gru_recurrence(x, *w)
    full = torch.autograd.grad((full_out * weights).sum(), [x, *w])
    part_out = gru_recurrence(x, *w, grad_stacks=2)
    part = torch.autograd.grad((part_out * weights).sum(), [x, *w])
    assert torch.equal(part_out, full_out)
    for g_full, g_part in zip(full, part):
        torch.testing.assert_close(g_part[:2], g_full[:2], rtol=1e-12, atol=1e-12)
        assert torch.count_nonzero(g_part[2:]) == 0 and torch.count_nonzero(g_full[2:]) > 0
    for bad in (0, 5):
        with pytest.raises(ValueError, match="grad_stacks must be between 1 and the 4 stacked GRUs"):
            gru_recurrence(x, *w, grad_stacks=bad)
