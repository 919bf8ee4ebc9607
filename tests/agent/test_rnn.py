"""agent.rnn.gru_recurrence (both backends: the compiled kernel of agent/gru_kernel.c and the
torch implementation) and the instruction encoder that uses it agree with nn.GRU."""

from __future__ import annotations

import warnings

import pytest
import torch
from torch import nn

from agent import cgru
from agent.models import InstructionEncoder
from agent.rnn import gru_recurrence, gru_recurrence_tokens

PARAMS = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")
BACKENDS = ("c", "torch")


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """Each test runs with the compiled kernel and with the torch implementation, picked the way a
    user picks them (KITCHEN_MJ_GRU), so code that does not pass ``backend=`` is covered too."""
    monkeypatch.setenv("KITCHEN_MJ_GRU", request.param)
    return request.param


@pytest.mark.parametrize("hidden", [7, 32])  # 32: the kernel's copy for the agent's size
def test_stacked_recurrence_matches_nn_gru_outputs_and_gradients(backend, hidden):
    torch.manual_seed(0)
    grus = [nn.GRU(5, hidden, batch_first=True).double() for _ in range(3)]
    x = torch.randn(3, 4, 6, 5, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(3, 4, 6, hidden, dtype=torch.float64)  # a loss that weights every state

    ref = torch.stack([g(x[i])[0] for i, g in enumerate(grus)])
    params = [x] + [p for g in grus for p in g.parameters()]
    ref_grads = torch.autograd.grad((ref * weights).sum(), params)

    stacked = [torch.stack([getattr(g, name) for g in grus]) for name in PARAMS]
    out = gru_recurrence(x, *stacked)
    grads = torch.autograd.grad((out * weights).sum(), params)

    assert out.shape == (3, 4, 6, hidden)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    for name, g, r in zip(["x"] + [f"gru{i}.{n}" for i in range(3) for n in PARAMS], grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12, msg=f"gradient of {name}")


@pytest.mark.parametrize("hidden", [7, 32])
def test_rows_of_different_lengths_match_nn_gru_on_each_rows_own_steps(backend, hidden):
    """With ``lengths`` each row is its own first steps: states and gradients equal nn.GRU run on
    the row cut to its length; the states after a row's end are zeros and nothing flows back
    through them (the compiled kernel skips them), with and without gradients."""
    torch.manual_seed(3)
    grus = [nn.GRU(5, hidden, batch_first=True).double() for _ in range(2)]
    lengths = torch.tensor([6, 1, 4, 3])
    x = torch.randn(2, 4, 6, 5, dtype=torch.float64, requires_grad=True)
    weights = torch.randn(2, 4, 6, hidden, dtype=torch.float64)
    params = [x] + [p for g in grus for p in g.parameters()]
    inside = (torch.arange(6)[None, :] < lengths[:, None]).double()[None, :, :, None]
    ref = torch.stack([torch.nn.utils.rnn.pad_sequence(
        [g(x[i, b: b + 1, : int(n)])[0][0] for b, n in enumerate(lengths)], batch_first=True)
        for i, g in enumerate(grus)])
    ref_grads = torch.autograd.grad((ref * weights).sum(), params)
    stacked = [torch.stack([getattr(g, name) for g in grus]) for name in PARAMS]
    out = gru_recurrence(x, *stacked, lengths=lengths)
    grads = torch.autograd.grad((out * weights).sum(), params)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    assert torch.equal(out * (1 - inside), torch.zeros_like(out))
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12)
    assert torch.equal(grads[0] * (1 - inside[..., :1]), torch.zeros_like(grads[0]))  # nothing past the ends
    with torch.no_grad():
        torch.testing.assert_close(gru_recurrence(x, *stacked, lengths=lengths), ref, rtol=0, atol=1e-12)


def test_recurrence_passes_gradcheck(backend):
    torch.manual_seed(1)
    x = torch.randn(2, 3, 4, 2, dtype=torch.float64, requires_grad=True)
    w_ih = torch.randn(2, 9, 2, dtype=torch.float64, requires_grad=True)
    w_hh = torch.randn(2, 9, 3, dtype=torch.float64, requires_grad=True)
    b_ih = torch.randn(2, 9, dtype=torch.float64, requires_grad=True)
    b_hh = torch.randn(2, 9, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(gru_recurrence, (x, w_ih, w_hh, b_ih, b_hh))


def test_recurrence_without_grad_matches_and_saves_nothing(backend):
    torch.manual_seed(2)
    g = nn.GRU(4, 4, batch_first=True)
    x = torch.randn(1, 3, 5, 4)
    with torch.no_grad():
        out = gru_recurrence(x, *[getattr(g, n)[None] for n in PARAMS])
        ref = g(x[0])[0]
    assert out.grad_fn is None
    torch.testing.assert_close(out[0], ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("bidirectional", [False, True])
def test_instruction_encoder_recurrence_equals_nn_gru_path(backend, bidirectional):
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


def test_grad_stacks_differentiates_the_leading_stacks_only(backend):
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


@pytest.mark.parametrize("hidden", [7, 32])  # 32: the kernel's vectorised copy
@pytest.mark.parametrize("ragged", [False, True])
def test_compiled_float32_kernel_matches_nn_gru(hidden, ragged):
    """In float32 the kernel uses its own vectorised exp; outputs and gradients stay within float32
    rounding of nn.GRU's, also with rows of different lengths (each against nn.GRU on its own steps)."""
    torch.manual_seed(5)
    grus = [nn.GRU(hidden, hidden, batch_first=True) for _ in range(4)]
    x = (torch.randn(4, 32, 18, hidden) * 2).requires_grad_()
    weights = torch.randn(4, 32, 18, hidden)
    lengths = torch.randint(1, 19, (32,)) if ragged else None
    if ragged:
        lengths[0] = 18
        ref = torch.stack([torch.nn.utils.rnn.pad_sequence(
            [g(x[i, b: b + 1, : int(n)])[0][0] for b, n in enumerate(lengths)], batch_first=True)
            for i, g in enumerate(grus)])
    else:
        ref = torch.stack([g(x[i])[0] for i, g in enumerate(grus)])
    params = [x] + [p for g in grus for p in g.parameters()]
    ref_grads = torch.autograd.grad((ref * weights).sum(), params)
    out = gru_recurrence(x, *[torch.stack([getattr(g, n) for g in grus]) for n in PARAMS], backend="c",
                         lengths=lengths)
    grads = torch.autograd.grad((out * weights).sum(), params)
    torch.testing.assert_close(out, ref, rtol=1e-5, atol=2e-6)
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-4)


def test_token_recurrence_equals_the_recurrence_on_embedded_tokens(backend):
    """``gru_recurrence_tokens`` (the input projection once per vocabulary row) gives the outputs and
    gradients of ``gru_recurrence`` on the looked-up embeddings, each stack with its own table and
    tokens; the padding row (0) gets no gradient, even from a row that is all padding."""
    torch.manual_seed(6)
    s, b, length, v, e, d = 3, 5, 7, 11, 4, 6
    table = torch.randn(s, v, e, dtype=torch.float64)
    table[:, 0] = 0.0
    table.requires_grad_()
    tokens = torch.randint(1, v, (s, b, length))
    lengths = torch.tensor([7, 3, 1, 5, 1])
    tokens[:, torch.arange(length)[None, :] >= lengths[:, None]] = 0
    tokens[:, 4] = 0  # an empty instruction: one step of padding (encode_instructions clamps lengths at 1)
    w = [torch.randn(s, 3 * d, e, dtype=torch.float64, requires_grad=True),
         torch.randn(s, 3 * d, d, dtype=torch.float64, requires_grad=True),
         torch.randn(s, 3 * d, dtype=torch.float64, requires_grad=True),
         torch.randn(s, 3 * d, dtype=torch.float64, requires_grad=True)]
    weights = torch.randn(s, b, length, d, dtype=torch.float64)
    out = gru_recurrence_tokens(table, tokens, *w, lengths=lengths)
    grads = torch.autograd.grad((out * weights).sum(), [table, *w])
    x = torch.stack([table[i][tokens[i]] for i in range(s)])
    ref = gru_recurrence(x, *w, lengths=lengths)
    ref_grads = torch.autograd.grad((ref * weights).sum(), [table, *w])
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    assert torch.count_nonzero(grads[0][:, 0]) == 0 and torch.count_nonzero(ref_grads[0][:, 0]) > 0
    torch.testing.assert_close(grads[0][:, 1:], ref_grads[0][:, 1:], rtol=1e-10, atol=1e-12)
    for g, r in zip(grads[1:], ref_grads[1:]):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12)


def test_backend_choice_errors_are_clear(monkeypatch):
    x = torch.randn(1, 2, 3, 4)
    w = [torch.randn(1, 12, 4), torch.randn(1, 12, 4), torch.randn(1, 12), torch.randn(1, 12)]
    with pytest.raises(ValueError, match="backend must be one of auto, c, torch; got 'fast'"):
        gru_recurrence(x, *w, backend="fast")
    monkeypatch.setenv("KITCHEN_MJ_GRU", "cuda")
    with pytest.raises(ValueError, match="KITCHEN_MJ_GRU must be one of auto, c, torch; got 'cuda'"):
        gru_recurrence(x, *w)
    monkeypatch.setenv("KITCHEN_MJ_GRU", "auto")
    half = [t.bfloat16() for t in [x, *w]]
    with pytest.raises(RuntimeError, match="compiled GRU kernel is unavailable for torch.bfloat16 on cpu"):
        gru_recurrence(*half, backend="c")
    out = gru_recurrence(*half)  # auto: the torch implementation takes what the kernel does not
    assert out.dtype == torch.bfloat16 and out.shape == (1, 2, 3, 4)


def test_kernel_build_is_cached_and_a_failing_compiler_is_reported(tmp_path):
    cc = cgru._compiler()
    assert cc is not None, "the test machine needs a C compiler (scripts/setup.sh installs gcc where there is none)"
    first = cgru.build(cc, tmp_path)
    stamp = first.stat().st_mtime_ns
    assert cgru.build(cc, tmp_path) == first and first.stat().st_mtime_ns == stamp
    assert [p.name for p in tmp_path.iterdir()] == [first.name]  # no temporary file left behind
    with pytest.raises(RuntimeError, match="false failed on .*gru_kernel.c"):
        cgru.build("false", tmp_path / "other")
    assert not list((tmp_path / "other").iterdir())


def test_without_a_compiler_auto_falls_back_to_torch(monkeypatch, tmp_path):
    monkeypatch.setattr(cgru, "_state", {})
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("KITCHEN_MJ_CACHE", str(tmp_path / "cache"))
    torch.manual_seed(6)
    g = nn.GRU(3, 3, batch_first=True)
    x = torch.randn(1, 2, 4, 3)
    with pytest.warns(RuntimeWarning, match="compiled GRU kernel is unavailable .no C compiler found"):
        out = gru_recurrence(x, *[getattr(g, n)[None] for n in PARAMS])
    torch.testing.assert_close(out[0], g(x[0])[0], rtol=1e-5, atol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once, not on every call
        gru_recurrence(x, *[getattr(g, n)[None] for n in PARAMS])
    with pytest.raises(RuntimeError, match="compiled GRU kernel is unavailable"):
        gru_recurrence(x, *[getattr(g, n)[None] for n in PARAMS], backend="c")
