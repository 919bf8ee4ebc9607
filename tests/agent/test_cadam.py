"""agent/cadam.py: the compiled Adam step of a float32 weight from a bfloat16 gradient equals
torch's fused Adam given the same gradient in float32, and its bfloat16 copy equals torch's cast."""

from __future__ import annotations

import math

import pytest
import torch

from agent import cadam


@pytest.fixture(scope="module")
def lib():
    lib = cadam.library()
    assert lib is not None, "the kernel did not build (setup.sh installs a C compiler)"
    return lib


@pytest.mark.parametrize("shape", [(37, 51), (512, 392)])  # one thread; split over threads (> 65536)
@pytest.mark.parametrize("threads", [1, 3])
def test_adam_step_equals_torch_fused_adam_and_writes_the_bf16_copy(lib, shape, threads):
    gen = torch.Generator().manual_seed(0)
    weight = torch.randn(shape, generator=gen)
    exp_avg, exp_avg_sq = torch.zeros(shape), torch.zeros(shape)
    out = torch.empty(shape, dtype=torch.bfloat16)
    ref = torch.nn.Parameter(weight.clone())
    opt = torch.optim.Adam([ref], lr=3e-3, betas=(0.8, 0.99), eps=1e-6, fused=True)
    for step, scale in enumerate([1.0, 2.5, 1.0, 7.0], start=1):
        grad = (torch.randn(shape, generator=gen) * 0.1).to(torch.bfloat16)
        ref.grad = grad.float()
        opt.grad_scale = torch.tensor(scale)
        opt.step()
        del opt.grad_scale
        cadam.adam_step(lib, weight, grad, exp_avg, exp_avg_sq, out, lr=3e-3, beta1=0.8, beta2=0.99, eps=1e-6,
                        step=step, inv_scale=1.0 / scale, threads=threads)
        state = opt.state[ref]
        # float rounding apart (the kernel multiplies by 1/scale and may fuse multiply-adds):
        # gradients are ~0.1 / scale, so m ~1e-2 and v ~1e-3
        torch.testing.assert_close(exp_avg, state["exp_avg"], rtol=1e-5, atol=1e-8)
        torch.testing.assert_close(exp_avg_sq, state["exp_avg_sq"], rtol=1e-5, atol=1e-10)
        torch.testing.assert_close(weight, ref.detach(), rtol=1e-6, atol=1e-6)
        assert torch.equal(out, weight.to(torch.bfloat16)), f"step {step}: the copy is not the cast"
    assert not torch.equal(weight, torch.randn(shape, generator=torch.Generator().manual_seed(0)))  # it moved


def test_bf16_copy_rounds_to_nearest_even_like_torch(lib):
    """Values halfway between two bfloat16 numbers, just off it, large, tiny, negative: an Adam
    step that leaves the weight where it is (zero gradient, zero state) writes its cast."""
    base = torch.tensor([1.0, 1.0 + 2**-8, 1.0 + 3 * 2**-8, 1.0 + 2**-8 + 2**-20, -3.0 - 2**-7, 1e30, 1e-30,
                         -0.0, 65504.0, 3.3895e38])
    weight = base.clone()
    zeros = torch.zeros_like(weight)
    out = torch.empty_like(weight, dtype=torch.bfloat16)
    cadam.adam_step(lib, weight, zeros.to(torch.bfloat16), zeros.clone(), zeros.clone(), out,
                    lr=1e-3, beta1=0.9, beta2=0.999, eps=1e-8, step=1)
    assert torch.equal(weight, base)
    assert torch.equal(out.view(torch.int16), base.to(torch.bfloat16).view(torch.int16))


def test_sum_of_squares(lib):
    g = (torch.randn(100_003, generator=torch.Generator().manual_seed(1)) * 3).to(torch.bfloat16)
    want = g.double().square().sum().item()
    assert math.isclose(cadam.sum_of_squares(lib, g), want, rel_tol=1e-6)
    assert cadam.sum_of_squares(lib, g[:0]) == 0.0


def test_refuses_wrong_dtypes_shapes_and_layouts(lib):
    w, s = torch.zeros(4, 6), torch.zeros(4, 6)
    g, out = torch.zeros(4, 6, dtype=torch.bfloat16), torch.empty(4, 6, dtype=torch.bfloat16)
    kw = dict(lr=1e-3, beta1=0.9, beta2=0.999, eps=1e-8, step=1)
    with pytest.raises(TypeError, match="bfloat16 gradient"):
        cadam.adam_step(lib, w, g.float(), s, s.clone(), out, **kw)
    with pytest.raises(ValueError, match="contiguous CPU tensors of one shape"):
        cadam.adam_step(lib, w, g, s.t().contiguous().t(), s.clone(), out, **kw)
    with pytest.raises(ValueError, match="contiguous CPU tensors of one shape"):
        cadam.adam_step(lib, w, g[:2], s, s.clone(), out, **kw)
    with pytest.raises(ValueError, match="out must be"):
        cadam.adam_step(lib, w, g, s, s.clone(), out.float(), **kw)
    with pytest.raises(ValueError, match="contiguous bfloat16"):
        cadam.sum_of_squares(lib, g.t())


def test_backend_choice(monkeypatch):
    monkeypatch.setenv("KITCHEN_MJ_ADAM", "torch")
    assert cadam.backend_library() is None
    monkeypatch.setenv("KITCHEN_MJ_ADAM", "c")
    assert cadam.backend_library() is cadam.library() is not None
    monkeypatch.setenv("KITCHEN_MJ_ADAM", "fast")
    with pytest.raises(ValueError, match="KITCHEN_MJ_ADAM must be one of auto, c, torch; got 'fast'"):
        cadam.backend_library()
    assert cadam.backend_library("auto") is cadam.library()
