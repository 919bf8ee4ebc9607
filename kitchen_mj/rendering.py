"""Offscreen rendering: pick a headless GL backend and make renderers, with one clear error.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and Mesa reads
``LP_NUM_THREADS`` when its library loads. This module is imported by kitchen_mj before
``mujoco`` so that the defaults below take effect; a value the user set is always kept.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import platform
import sys
import weakref

BACKENDS = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}
HELP = (
    "kitchen_mj renders offscreen with MUJOCO_GL=egl (needs libEGL, e.g. Debian's libegl1 and "
    "libegl-mesa0; works on a CPU through Mesa llvmpipe) or MUJOCO_GL=osmesa (needs libOSMesa, "
    "Debian's libosmesa6: apt-get install -y libosmesa6)."
)


# The values mujoco accepts (mujoco/rendering/classic/gl_context.py): these turn its GL off ...
GL_OFF = ("disable", "disabled", "off", "false", "0")
# ... and these pick a backend; only egl and osmesa render without a display
GL_ON = ("enable", "enabled", "on", "true", "1", "glfw") + {
    "Linux": ("glx", "egl", "osmesa"), "Windows": ("wgl",), "Darwin": ("cgl",)}.get(platform.system(), ())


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
    if "mujoco" in sys.modules:  # too late to change anything once mujoco is imported
        return os.environ.get("MUJOCO_GL", "")
    value = os.environ.get("MUJOCO_GL", "").strip()
    if value and value.lower() not in GL_OFF + GL_ON:
        # mujoco itself would fail with a bare RuntimeError when it first renders
        raise RenderingUnavailable(
            f"MUJOCO_GL={value!r} is not a value mujoco accepts (backends: {', '.join(GL_ON)}; off: "
            f"{', '.join(GL_OFF)}). {HELP}")
    # single-threaded llvmpipe is 30-40 % faster on frames this small (PITFALLS.md)
    os.environ.setdefault("LP_NUM_THREADS", "0")
    if not value:  # unset or blank: a headless backend
        os.environ["MUJOCO_GL"] = next(
            (b for b, libs in BACKENDS.items() if any(_loadable(x) for x in libs)), "egl")
    return os.environ["MUJOCO_GL"]


BACKEND = choose_backend()
_LIVE: "weakref.WeakSet" = weakref.WeakSet()


@atexit.register
def _close_all():
    # close GL contexts before the interpreter tears down the GL modules (OSMesa complains otherwise)
    for r in list(_LIVE):
        try:
            r.close()
        except Exception:
            pass


def make_renderer(model, height: int, width: int):
    """A mujoco.Renderer, or RenderingUnavailable naming both backends and what each needs."""
    import mujoco

    try:
        r = mujoco.Renderer(model, height=height, width=width)
        _LIVE.add(r)
        return r
    except Exception as e:  # the GL layers raise many types: AttributeError, RuntimeError, FatalError
        backend = os.environ.get("MUJOCO_GL")
        if not backend:
            hint = (" MUJOCO_GL is unset and mujoco was imported before kitchen_mj, so mujoco chose a windowed "
                    "backend: set MUJOCO_GL=egl (or osmesa) in the environment, or import kitchen_mj first.")
        elif backend.strip().lower() in GL_OFF:
            hint = f" MUJOCO_GL={backend} turns mujoco's rendering off (KitchenSim(render=False) needs none)."
        elif backend.strip().lower() not in ("egl", "osmesa"):
            hint = f" MUJOCO_GL={backend} needs a display; headless machines need egl or osmesa."
        else:
            hint = ""
        raise RenderingUnavailable(
            f"could not create an offscreen GL context with MUJOCO_GL={backend or '(unset)'}: "
            f"{type(e).__name__}: {e}.{hint} {HELP}") from e
