"""Offscreen rendering: pick a headless GL backend and make renderers, with one clear error.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and Mesa reads
``LP_NUM_THREADS`` when its library loads. This module is imported by kitchen_mj before
``mujoco`` so that the defaults below take effect; a value the user set is always kept.
"""

from __future__ import annotations

import ctypes
import os
import sys

BACKENDS = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}
HELP = (
    "kitchen_mj renders offscreen with MUJOCO_GL=egl (needs libEGL, e.g. Debian's libegl1 and "
    "libegl-mesa0; works on a CPU through Mesa llvmpipe) or MUJOCO_GL=osmesa (needs libOSMesa, "
    "Debian's libosmesa6: apt-get install -y libosmesa6)."
)


class RenderingUnavailable(RuntimeError):
    """No offscreen GL backend could create a context."""


def _loadable(lib: str) -> bool:
    try:
        ctypes.CDLL(lib)
        return True
    except OSError:
        return False


def choose_backend() -> str:
    """Set MUJOCO_GL (unless the user did): egl if libEGL loads, else osmesa if libOSMesa does."""
    if "MUJOCO_GL" in os.environ:
        return os.environ["MUJOCO_GL"]
    backend = next((b for b, libs in BACKENDS.items() if any(_loadable(x) for x in libs)), "egl")
    if "mujoco" not in sys.modules:  # too late to matter once mujoco is imported
        os.environ["MUJOCO_GL"] = backend
        # single-threaded llvmpipe is 30-40 % faster on frames this small (PITFALLS.md)
        os.environ.setdefault("LP_NUM_THREADS", "0")
    return backend


BACKEND = choose_backend()


def make_renderer(model, height: int, width: int):
    """A mujoco.Renderer, or RenderingUnavailable naming both backends and what each needs."""
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # the GL layers raise many types: AttributeError, RuntimeError, FatalError
        backend = os.environ.get("MUJOCO_GL", "(unset)")
        raise RenderingUnavailable(
            f"could not create an offscreen GL context with MUJOCO_GL={backend}: "
            f"{type(e).__name__}: {e}. {HELP}") from e
