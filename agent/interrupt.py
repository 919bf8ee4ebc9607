"""Ctrl-C for the scripts, however they were started (no torch).

A shell that is not interactive starts each ``&`` job with SIGINT ignored, and every process that
job starts inherits that. Python turns SIGINT into ``KeyboardInterrupt`` only when it finds it at
its default, so a script started from such a job would let ``kill -INT`` (or a Ctrl-C that reaches
it) pass unnoticed and run on. The scripts that run for long, and clean up or stop their children
on ``KeyboardInterrupt``, call :func:`ctrl_c_interrupts` first. (``scripts/train.py`` installs a
handler of its own, which saves a checkpoint before it exits.)
"""

from __future__ import annotations

import signal
import threading


def ctrl_c_interrupts() -> None:
    """Make SIGINT raise ``KeyboardInterrupt`` in this process, as in a script started in the
    foreground, even where it was inherited ignored. Only the main thread can set it; elsewhere
    (a script's ``main()`` called from a thread) this does nothing."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
