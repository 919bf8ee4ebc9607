"""Build and call ``agent/adam_kernel.c``: the Adam step of a float32 weight from its bfloat16
gradient, writing the weight's bfloat16 copy in the same pass (``DoubleDQN`` uses it for the
image encoder's projection in bfloat16 updates).

Built on first use like ``agent/gru_kernel.c`` (``agent.cgru``: the system's C compiler, a
per-user cache keyed by source, flags, compiler and CPU). ``KITCHEN_MJ_ADAM`` picks the
implementation: ``auto`` (the default: the kernel where it builds), ``c`` (insist on it) or
``torch`` (the gradient converted to float32 and handed to torch's Adam, the new weight cast back
to bfloat16: the same maths in three passes).
"""

from __future__ import annotations

import ctypes
import math
import os
import subprocess
import threading
import warnings
from pathlib import Path

import torch

from agent import cgru

SOURCE = Path(__file__).with_name("adam_kernel.c")
FLAGS = (*cgru.FLAGS, "-pthread")
BACKENDS = ("auto", "c", "torch")

_lock = threading.Lock()
_state: dict[str, object] = {}


def library() -> ctypes.CDLL | None:
    """The loaded kernel, built on first call; None (with one warning) where it cannot be built."""
    with _lock:
        if "lib" in _state:
            return _state["lib"]  # type: ignore[return-value]
        lib = None
        cc = cgru._compiler()
        try:
            if cc is None:
                raise RuntimeError("no C compiler found ($CC, cc, gcc)")
            lib = ctypes.CDLL(str(cgru.build(cc, cgru.cache_dir(), SOURCE, FLAGS)))
            p, f = ctypes.c_void_p, ctypes.c_float
            lib.adam_bf16_step.argtypes = [ctypes.c_long, p, p, p, p, p, f, f, f, f, f, f, ctypes.c_int]
            lib.adam_bf16_step.restype = ctypes.c_int
            lib.bf16_sum_of_squares.argtypes = [ctypes.c_long, p]
            lib.bf16_sum_of_squares.restype = ctypes.c_double
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            warnings.warn(f"agent.cadam: the compiled Adam kernel is unavailable ({exc}); the projection's "
                          "Adam step runs in torch", RuntimeWarning, stacklevel=2)
            lib = None
        _state["lib"] = lib
        return lib


def backend_library(backend: str | None = None) -> ctypes.CDLL | None:
    """The kernel when ``backend`` (or ``KITCHEN_MJ_ADAM``) asks for it and it builds; None for torch."""
    source = "backend" if backend is not None else "KITCHEN_MJ_ADAM"
    choice = (backend if backend is not None else os.environ.get("KITCHEN_MJ_ADAM", "auto")).strip().lower()
    if choice not in BACKENDS:
        raise ValueError(f"{source} must be one of {', '.join(BACKENDS)}; got {choice!r}")
    if choice == "torch":
        return None
    lib = library()
    if lib is None and choice == "c":
        raise RuntimeError(f"{source}=c: the compiled Adam kernel is unavailable (it needs a C compiler)")
    return lib


def _check(weight: torch.Tensor, grad: torch.Tensor, *state: torch.Tensor) -> None:
    if grad.dtype != torch.bfloat16 or weight.dtype != torch.float32 or any(s.dtype != torch.float32 for s in state):
        raise TypeError(f"the Adam kernel takes a float32 weight and state and a bfloat16 gradient; got "
                        f"{weight.dtype}, {grad.dtype} and {[s.dtype for s in state]}")
    tensors = (weight, grad, *state)
    if any(t.device.type != "cpu" or not t.is_contiguous() or t.shape != weight.shape for t in tensors):
        raise ValueError("the Adam kernel takes contiguous CPU tensors of one shape; got "
                         f"{[(tuple(t.shape), str(t.device), t.is_contiguous()) for t in tensors]}")


def sum_of_squares(lib: ctypes.CDLL, grad: torch.Tensor) -> float:
    """Sum of the squares of a contiguous bfloat16 CPU tensor, accumulated in float32 and double."""
    if grad.dtype != torch.bfloat16 or grad.device.type != "cpu" or not grad.is_contiguous():
        raise ValueError(f"sum_of_squares takes a contiguous bfloat16 CPU tensor; got {grad.dtype} on {grad.device}")
    return float(lib.bf16_sum_of_squares(grad.numel(), ctypes.c_void_p(grad.data_ptr())))


def adam_step(lib: ctypes.CDLL, weight: torch.Tensor, grad: torch.Tensor, exp_avg: torch.Tensor,
              exp_avg_sq: torch.Tensor, out: torch.Tensor, *, lr: float, beta1: float, beta2: float, eps: float,
              step: float, inv_scale: float = 1.0, threads: int | None = None) -> None:
    """One Adam step in place on ``weight``, ``exp_avg`` and ``exp_avg_sq`` (float32) from ``grad``
    (bfloat16) times ``inv_scale``, at step number ``step`` (already counted, from 1), writing the
    new weight rounded to bfloat16 into ``out``. Plain tensors only: call it under no_grad."""
    _check(weight, grad, exp_avg, exp_avg_sq)
    if out.dtype != torch.bfloat16 or out.shape != weight.shape or not out.is_contiguous():
        raise ValueError(f"out must be a contiguous bfloat16 tensor of shape {tuple(weight.shape)}")
    step_size = lr / (1.0 - beta1**step)
    bc2_sqrt = math.sqrt(1.0 - beta2**step)
    ptr = lambda t: ctypes.c_void_p(t.data_ptr())  # noqa: E731
    lib.adam_bf16_step(weight.numel(), ptr(weight), ptr(grad), ptr(exp_avg), ptr(exp_avg_sq), ptr(out),
                       step_size, beta1, beta2, eps, bc2_sqrt, inv_scale,
                       torch.get_num_threads() if threads is None else int(threads))
