"""Atomic file output: a reader never sees a half-written result file.

Files get the mode an ordinary ``open`` would give them (``0o666 & ~umask``, e.g. 0644 under
umask 0022): ``mkstemp`` creates its temporary file 0600, which ``os.replace`` would keep.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot hold the results (named in the message)."""


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Refuse, before any work, an output directory that cannot be written: ``path`` naming an
    existing file, or a nearest existing ancestor that is a file or refuses a new file (a real
    probe, so that read-only mounts and root count too)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{flag} {str(path)!r} is an existing file, not a directory")
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputPathError(
            f"{flag} {str(path)!r} cannot be created: {str(parent)!r} is a file, not a directory"
        )
    try:
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".jaxdelay-probe.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise OutputPathError(
            f"{flag} {str(path)!r} cannot be written: no new file can be made in "
            f"{str(parent)!r} ({e.strerror})"
        ) from e
    return path


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w"):
    """Open a temporary file beside ``path``; on success it replaces ``path`` (``os.replace``),
    on error it is removed and ``path`` is left as it was."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:  # name the file the caller asked for, not the temporary one
        raise type(e)(e.errno, f"cannot write {str(path)!r}: {e.strerror}") from e
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def current_umask() -> int:
    """The process's umask (read by setting it and restoring it at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def write_npz_atomic(path: str | os.PathLike, arrays: dict) -> Path:
    """Write a dict of arrays as a compressed ``.npz`` atomically."""
    import numpy as np

    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return Path(path)


def write_json_atomic(path: str | os.PathLike, data) -> Path:
    """Write ``data`` as indented JSON (non-finite floats as strings) atomically."""
    return write_text_atomic(path, json.dumps(_jsonable(data), indent=2) + "\n")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not (x == x and abs(x) != float("inf")):
        return str(x)
    return x
