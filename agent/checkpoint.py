"""Atomic, validated checkpoints of a training run (and of its replay buffer).

A checkpoint is one ``torch.save`` dict::

    {"format_version": 1, "learner": DoubleDQN.state_dict() (both nets, Adam, updates),
     "counters": {"env_steps", "updates", "episodes", "stage", "stage_steps", ...},
     "epsilon": float, "rng": capture_rng(...), "config": run args, "model_config": ModelConfig}

Writes are atomic: the data goes to ``<path>.tmp`` in the same folder, is flushed and fsynced,
the previous file is kept as ``<path>.prev`` (a hard link, so ``<path>`` never disappears), and
``os.replace`` moves the new file into place. A kill at any moment leaves ``<path>`` either the
old or the new complete file. A write that fails (a full disk, say) raises ``CheckpointWriteError``
naming the file, and leaves ``<path>`` and ``<path>.prev`` as they were, with no temporary file.

The replay buffer goes to a separate ``.npz`` (``save_replay``), written the same way. It holds
the filled part of the buffer only, so it costs about what the buffer holds in memory:
21,269 B per stored transition, i.e. 2,127 MB per 100k transitions (kitchen_mj's
MAX_VISIBLE = 29 and the env mask; see ``agent.replay``), and takes ~5 s per GB to write (~6 s to read); the previous
file is kept as ``replay.npz.prev`` (a hard link), so disk use is up to twice that, and three times
while a save is being written (the new file beside both). Runs that can
live without it pass ``--save-replay false``: a resumed run then refills the buffer first.

Loading refuses (``CheckpointError``, naming the file and what is wrong) a file that is
truncated, garbage, not a checkpoint dict, of another format version, or made for another
model (name, encoder, num_objects, vocab_size, ...).
"""

from __future__ import annotations

import os
import pickle
import random
import zipfile
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from agent.files import temp_beside

FORMAT_VERSION = 1
REPLAY_FORMAT_VERSION = 2  # 2: per-slot action masks (1 bit per action)


class CheckpointError(RuntimeError):
    """A checkpoint or replay file that cannot be used; the message names the file."""


class CheckpointWriteError(CheckpointError):
    """A checkpoint or replay file that could not be written (a full disk, a file-size limit,
    ...); the message names the file and says that the file it would have replaced is untouched."""


# --------------------------------------------------------------------- atomic io
def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[Any], None], keep_prev: bool = True) -> Path:
    """Write a file atomically: ``write(fileobj)`` fills a new temporary file beside ``path``
    (``<stem>.XXXX.tmp``, a name of this writer's own), which is fsynced and then moved onto
    ``path``; the old ``path`` survives as ``<path>.prev``. Two processes writing one path at once
    (two commands over one finished run) each leave a whole file; the last move wins."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = prev_tmp = None
    try:
        tmp = temp_beside(path, ".tmp")
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if keep_prev and path.exists():
            prev = path.with_name(path.name + ".prev")
            prev_tmp = temp_beside(path, ".prev.tmp")
            prev_tmp.unlink()  # the name only: os.link makes the file
            try:
                os.link(path, prev_tmp)
            except OSError:  # no hard links on this file system: copy
                import shutil

                shutil.copyfile(path, prev_tmp)
            os.replace(prev_tmp, prev)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:  # torch.save reports a failed write as a RuntimeError
        kept = f"{path} is left as it was" if path.exists() else f"{path} was not written"
        raise CheckpointWriteError(f"could not write {path}: {err}; {kept}") from err
    finally:
        for leftover in (tmp, prev_tmp):
            if leftover is not None:
                leftover.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


def check_writable(path: str | os.PathLike) -> Path:
    """Make sure ``atomic_write(path, ...)`` can write ``path`` later (before a long run whose
    result goes there): not a folder or other non-file, in an existing folder that takes a new
    file. Raises ``CheckpointWriteError`` naming the file and why; leaves nothing behind."""
    path = Path(path)
    if path.is_dir():
        raise CheckpointWriteError(f"cannot write {path}: it is a folder; give the path of a file")
    if path.exists() and not path.is_file():
        raise CheckpointWriteError(f"cannot write {path}: it exists and is not a regular file")
    if not path.parent.is_dir():
        raise CheckpointWriteError(f"cannot write {path}: the folder {path.parent} does not exist")
    try:
        temp_beside(path, ".tmp").unlink()  # what atomic_write will make there
    except OSError as err:
        raise CheckpointWriteError(f"cannot write {path}: {err.strerror or err}") from err
    return path


# -------------------------------------------------------------------------- rng
def capture_rng(np_rng: np.random.Generator | None = None) -> dict[str, Any]:
    """Every RNG state the run uses: python ``random``, a numpy Generator, torch (CPU and CUDA)."""
    state: dict[str, Any] = {"python": random.getstate(), "torch": torch.get_rng_state()}
    if np_rng is not None:
        state["numpy"] = np_rng.bit_generator.state
    if torch.cuda.is_available():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: Mapping[str, Any], np_rng: np.random.Generator | None = None) -> None:
    random.setstate(_to_tuple(state["python"]))
    torch.set_rng_state(state["torch"])
    if np_rng is not None and "numpy" in state:
        np_rng.bit_generator.state = state["numpy"]
    if "torch_cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["torch_cuda"])


def _to_tuple(x):
    return tuple(_to_tuple(v) for v in x) if isinstance(x, (list, tuple)) else x


# ------------------------------------------------------------------- checkpoint
def save_checkpoint(path: str | os.PathLike, payload: Mapping[str, Any]) -> Path:
    """Atomically ``torch.save`` ``payload`` (plus the format version) to ``path``."""
    data = dict(payload)
    data["format_version"] = FORMAT_VERSION
    return atomic_write(path, lambda f: torch.save(data, f))


def load_checkpoint(path: str | os.PathLike, expect: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Load and validate a checkpoint. ``expect`` maps ``model_config`` fields (e.g. ``name``,
    ``num_objects``, ``vocab_size``, ``encoder``) to the values this run needs."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch's unpickler raises many types on a file that is not one (KeyError, IndexError, ...)
        raise CheckpointError(f"checkpoint {path} is corrupt, truncated or not a checkpoint: "
                              f"{type(e).__name__}: {e}") from e
    if not isinstance(data, dict):
        raise CheckpointError(f"checkpoint {path} holds a {type(data).__name__}, not a checkpoint dict")
    missing = [k for k in ("format_version", "learner", "counters", "model_config", "rng", "config") if k not in data]
    if missing:
        raise CheckpointError(f"checkpoint {path} lacks {', '.join(missing)}: not a training checkpoint")
    if data["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {data['format_version']!r}, this code reads {FORMAT_VERSION}"
        )
    check_model_config(data, expect, path)
    return data


def check_model_config(data: Mapping[str, Any], expect: Mapping[str, Any] | None, path: str | os.PathLike) -> None:
    """Raise ``CheckpointError`` unless the checkpoint's model_config has the ``expect``ed values."""
    mismatched = [
        f"{k}: file has {data['model_config'].get(k)!r}, expected {v!r}"
        for k, v in (expect or {}).items()
        if data["model_config"].get(k) != v
    ]
    if mismatched:
        raise CheckpointError(f"checkpoint {path} does not match this run: " + "; ".join(mismatched))


# ----------------------------------------------------------------------- replay
def save_replay(path: str | os.PathLike, buffer, pending_obs: Mapping[str, np.ndarray] | None = None,
                meta: Mapping[str, int] | None = None) -> Path:
    """Atomically write the buffer's content (``ReplayBuffer.state_arrays``) as an uncompressed
    ``.npz``. ``pending_obs`` are the observations the envs returned last (not yet stored):
    a resumed run starts fresh episodes, so ``load_replay`` cuts the streams there (the last
    transitions become truncated ones that bootstrap from these observations). ``meta`` (ints,
    e.g. ``env_steps``) lets the loader check that the file belongs to the checkpoint."""
    arrays = dict(buffer.state_arrays())
    arrays["replay_format_version"] = np.asarray(REPLAY_FORMAT_VERSION)
    for k, v in (meta or {}).items():
        arrays[f"meta_{k}"] = np.asarray(v)
    for k, v in (pending_obs or {}).items():
        arrays[f"pending_{k}"] = np.asarray(v)
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def load_replay(path: str | os.PathLike, buffer, expect_meta: Mapping[str, int] | None = None) -> None:
    """Fill ``buffer`` from a file written by ``save_replay`` (then cut its streams)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"replay file {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            version = int(data["replay_format_version"])
            if version != REPLAY_FORMAT_VERSION:
                raise CheckpointError(f"replay file {path} has format version {version}, this code reads {REPLAY_FORMAT_VERSION}")
            for k, v in (expect_meta or {}).items():
                if f"meta_{k}" not in data or int(data[f"meta_{k}"]) != v:
                    got = int(data[f"meta_{k}"]) if f"meta_{k}" in data else None
                    raise CheckpointError(f"replay file {path} has {k}={got}, expected {v}")
            buffer.load_state_arrays(data)
            pending = {k[len("pending_"):]: data[k] for k in data.files if k.startswith("pending_")}
    except CheckpointError:
        raise
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError) as e:
        buffer.clear()
        raise CheckpointError(f"replay file {path} is corrupt or does not fit this buffer: {type(e).__name__}: {e}") from e
    if pending:
        buffer.cut(pending)
