"""File helpers without torch, for the scripts that write outputs through a temporary file."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def temp_beside(path: str | os.PathLike, suffix: str) -> Path:
    """A new empty file in ``path``'s folder, named ``<stem>.XXXX<suffix>``, with the permissions
    a plainly created file gets (mkstemp's are 0600), to write into and then ``os.replace`` onto
    ``path``. OSError when the folder takes no new file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f"{path.stem}.", suffix=suffix, dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)
    os.close(fd)
    return Path(tmp)


def replace_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file of this call's own, so a reader (or
    another writer of the same path) sees the old file or the new one, never a part; the last
    writer wins. The temporary file is removed when writing fails."""
    _replace(path, lambda tmp: tmp.write_text(text))


def replace_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` as ``replace_text`` writes text."""
    _replace(path, lambda tmp: tmp.write_bytes(data))


def _replace(path: str | os.PathLike, write) -> None:
    path = Path(path)
    tmp = temp_beside(path, ".part")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
