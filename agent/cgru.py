"""Build and call ``agent/gru_kernel.c``, the GRU recurrence of ``agent.rnn`` as compiled loops.

The kernel is compiled on first use with the system's C compiler (``$CC``, else ``cc`` or
``gcc``) into a per-user cache (``$KITCHEN_MJ_CACHE``, else ``$XDG_CACHE_HOME/kitchen_mj``, else
``~/.cache/kitchen_mj``), under a name that hashes the source, the flags, the compiler and this
CPU's feature flags, so a cache shared by different machines never loads a library built for
another CPU. The library is written to a temporary file and renamed, so processes that build it
at once never load a half-written file. Without a working compiler, ``library()`` returns None
and ``agent.rnn`` keeps its torch implementation (``KITCHEN_MJ_GRU`` there picks one by hand).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
import warnings
from pathlib import Path

import torch

from agent import machine

SOURCE = Path(__file__).with_name("gru_kernel.c")
FLAGS = ("-O3", "-march=native", "-fno-trapping-math", "-fno-math-errno", "-shared", "-fPIC")

_lock = threading.Lock()
_state: dict[str, object] = {}


def cache_dir() -> Path:
    root = os.environ.get("KITCHEN_MJ_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "kitchen_mj"


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return name
    return None


def build(cc: str, out_dir: Path) -> Path:
    """Compile the kernel (if this exact build is not cached yet) and return the library's path."""
    version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=60).stdout
    key = hashlib.sha256("\0".join([SOURCE.read_text(), " ".join(FLAGS), version, machine.cpu_flags_line()]).encode())
    path = out_dir / f"gru_kernel-{key.hexdigest()[:16]}.so"
    if path.exists():
        return path
    out_dir.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=out_dir)
    os.close(fd)
    try:
        proc = subprocess.run([cc, *FLAGS, "-o", tmp, str(SOURCE), "-lm"], capture_output=True, text=True, timeout=300)
        if proc.returncode != 0:
            raise RuntimeError(f"{cc} failed on {SOURCE}:\n{proc.stderr.strip()}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def library() -> ctypes.CDLL | None:
    """The loaded kernel, built on first call; None (with one warning) where it cannot be built."""
    with _lock:
        if "lib" in _state:
            return _state["lib"]  # type: ignore[return-value]
        lib = None
        cc = _compiler()
        try:
            if cc is None:
                raise RuntimeError("no C compiler found ($CC, cc, gcc)")
            lib = ctypes.CDLL(str(build(cc, cache_dir())))
            p, i = ctypes.c_void_p, ctypes.c_int
            for suffix in ("f32", "f64"):
                fwd = getattr(lib, f"gru_forward_{suffix}")
                fwd.argtypes = [i, i, i, i, p, p, p, p, p, i, p]
                bwd = getattr(lib, f"gru_backward_{suffix}")
                bwd.argtypes = [i, i, i, i, p, p, p, p, p, p, p]
                fwd.restype = bwd.restype = i
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            warnings.warn(f"agent.cgru: the compiled GRU kernel is unavailable ({exc}); "
                          "agent.rnn uses its torch implementation", RuntimeWarning, stacklevel=2)
            lib = None
        _state["lib"] = lib
        return lib


_SUFFIX = {torch.float32: "f32", torch.float64: "f64"}


def supports(*tensors: torch.Tensor) -> bool:
    """Whether the kernel takes these tensors: CPU, all float32 or all float64."""
    dtypes = {t.dtype for t in tensors}
    return len(dtypes) == 1 and dtypes.pop() in _SUFFIX and all(t.device.type == "cpu" for t in tensors)


def _ptr(t: torch.Tensor | None) -> ctypes.c_void_p:
    return ctypes.c_void_p(None if t is None else t.data_ptr())


def _lengths(lengths: torch.Tensor | None, b: int, length: int) -> torch.Tensor | None:
    """``lengths`` as the kernel reads them: contiguous int32 (B,), each in 0..L; None: all L."""
    if lengths is None:
        return None
    lengths = lengths.to(torch.int32).contiguous()
    if lengths.shape != (b,) or int(lengths.min()) < 0 or int(lengths.max()) > length:
        raise ValueError(f"lengths must be ({b},) steps in 0..{length}; got shape {tuple(lengths.shape)}")
    return lengths


def forward(lib: ctypes.CDLL, gi: torch.Tensor, w_hh: torch.Tensor, b_hh: torch.Tensor,
            save_stacks: int, lengths: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """hs (S, B, L, D) and the saved gates (K, B, L, 4D) of the first ``save_stacks`` stacks;
    ``lengths`` (B,): each row's steps, the rest skipped (zeros), or None for all."""
    gi, w_hh, b_hh = gi.contiguous(), w_hh.contiguous(), b_hh.contiguous()
    s, b, length, three_d = gi.shape
    d = three_d // 3
    out = gi.new_empty(s, b, length, d)
    gates = gi.new_empty(save_stacks, b, length, 4 * d)
    lengths = _lengths(lengths, b, length)
    rc = getattr(lib, f"gru_forward_{_SUFFIX[gi.dtype]}")(
        s, b, length, d, _ptr(gi), _ptr(w_hh), _ptr(b_hh), _ptr(out), _ptr(gates), save_stacks, _ptr(lengths))
    if rc:
        raise MemoryError("agent/gru_kernel.c: gru_forward could not allocate its work space")
    return out, gates


def backward(lib: ctypes.CDLL, grad_out: torch.Tensor, out: torch.Tensor, gates: torch.Tensor,
             w_hh: torch.Tensor, lengths: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gradients of the first K = len(gates) stacks: d gi (K, B, L, 3D), d W_hh (K, 3D, D), d b_hh (K, 3D)
    (``lengths`` as ``forward`` had them). The kernel gives d gi and the gradient of every step's
    W_hh h_{t-1} + b_hh; the weight's and the bias's are their sums over the steps, one product here."""
    k, b, length, four_d = gates.shape
    d = four_d // 4
    grad_out, out, w_hh = grad_out[:k].contiguous(), out[:k].contiguous(), w_hh[:k].contiguous()
    dgi = out.new_empty(k, b, length, 3 * d)
    dgh = out.new_empty(k, b, length, 3 * d)
    lengths = _lengths(lengths, b, length)
    rc = getattr(lib, f"gru_backward_{_SUFFIX[out.dtype]}")(
        k, b, length, d, _ptr(grad_out), _ptr(out), _ptr(gates), _ptr(w_hh), _ptr(dgi), _ptr(dgh), _ptr(lengths))
    if rc:
        raise MemoryError("agent/gru_kernel.c: gru_backward could not allocate its work space")
    h_prev = torch.cat([out.new_zeros(k, b, 1, d), out[:, :, :-1]], dim=2)  # the state each step starts from
    dw = torch.bmm(dgh.reshape(k, b * length, 3 * d).transpose(1, 2), h_prev.reshape(k, b * length, d))
    return dgi, dw, dgh.sum(dim=(1, 2))
