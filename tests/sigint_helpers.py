"""Shared by the Ctrl-C tests of the scripts: start a script as a `&` job of a non-interactive
shell starts it (SIGINT ignored, inherited), and send it a SIGINT once its training has begun.
(In tests/, beside conftest.py, so that pytest puts it on the path for every test folder.)"""

import signal
import subprocess
import time
from pathlib import Path


def start_ignoring_sigint(cmd: list, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN), **kwargs)


def interrupt_once_training(proc: subprocess.Popen, metrics: Path, timeout: float,
                            again_after: float | None = None) -> tuple[str, str]:
    """Wait until the run has logged a few rows to ``metrics`` (it is training, with train.py's
    handler set), send ``proc`` alone one SIGINT (and, with ``again_after``, a second that many
    seconds later), and return its (stdout, stderr)."""
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) > 5:
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        proc.send_signal(signal.SIGINT)
        if again_after is not None:
            time.sleep(again_after)
            proc.send_signal(signal.SIGINT)
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
