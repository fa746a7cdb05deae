"""Atomic file output: a reader never sees a half-written result file.

Files get the mode an ordinary ``open`` would give them (``0o666 & ~umask``, e.g. 0644 under
umask 0022): ``mkstemp`` creates its temporary file 0600, which ``os.replace`` would keep.

A write that fails (a full disk, a quota) names the file the caller asked for, never the
temporary one: ``cannot write 'DIR/metrics.json': No space left on device``.

Every ``.npz`` written here carries its content hash, the SHA-256 of its arrays' names, dtypes,
shapes and bytes (:func:`arrays_sha256`), in an entry ``__sha256__`` of the archive;
:func:`read_npz` checks it. The zip format's own CRC catches most damage, but not all (a file
rewritten whole, a flipped bit that the deflate stream still decodes), and a damaged file that
loads is the worst case: it gives wrong results silently. A file that cannot be used as it is
raises :class:`DamagedFileError`, naming the file and why.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path


class OutputPathError(ValueError):
    """An output path that cannot hold the results (named in the message)."""


class DamagedFileError(OSError, ValueError):
    """A file jaxdelay wrote that cannot be used as it is: truncated, altered (its SHA-256 does not
    match), or of an older format; the message names the file and what to do.

    An :class:`OSError`, since it is a file that cannot be read (exit code 1 on the command
    line), and a :class:`ValueError`, which is what a damaged checkpoint raised before."""


#: the entry of an ``.npz`` that holds the SHA-256 of the other entries (:func:`arrays_sha256`)
SHA256_KEY = "__sha256__"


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
        raise _write_error(e, path) from e
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException as e:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(e, OSError) and e.errno is not None:  # ENOSPC in write, close or replace
            raise _write_error(e, path) from e
        raise


def _write_error(e: OSError, path: Path) -> OSError:
    """``e`` (of the same type, e.g. PermissionError) with a message naming ``path``."""
    return type(e)(e.errno, f"cannot write {str(path)!r}: {e.strerror or e}")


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
    """Write a dict of arrays as a compressed ``.npz`` atomically, with their SHA-256 in the
    entry ``__sha256__`` (see the module docstring; :func:`read_npz` checks it)."""
    import numpy as np

    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    if SHA256_KEY in arrays:
        raise ValueError(f"{SHA256_KEY!r} is the name of the checksum entry; rename that array")
    with atomic_open(path, "wb") as f:
        np.savez_compressed(f, **arrays, **{SHA256_KEY: np.asarray(arrays_sha256(arrays))})
    return Path(path)


def arrays_sha256(arrays: dict) -> str:
    """SHA-256 (hex) of a dict of arrays: each one's name, dtype, shape and bytes, in name order
    (so that it depends on the content only, not on how the file was compressed)."""
    import numpy as np

    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        h.update(json.dumps([name, a.dtype.str, list(a.shape)]).encode() + b"\0")
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


def read_npz(path: str | os.PathLike, require_checksum: bool = True) -> dict:
    """The arrays of an ``.npz`` written by :func:`write_npz_atomic`, their SHA-256 checked.

    Raises :class:`DamagedFileError` naming the file for a file that cannot be read whole (a
    truncated archive, a damaged deflate stream, a bad CRC), whose arrays do not give the
    recorded SHA-256, or (``require_checksum``) that records none: written by an older jaxdelay.
    """
    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise
    except Exception as e:  # noqa: BLE001 -- zipfile.BadZipFile, zlib.error, EOFError, ...
        raise DamagedFileError(
            f"{str(path)!r} is damaged ({type(e).__name__}: {e})".replace("\n", " ")
        ) from e
    recorded = arrays.pop(SHA256_KEY, None)
    if recorded is None:
        if require_checksum:
            raise DamagedFileError(
                f"{str(path)!r} records no SHA-256 (written by an older jaxdelay)"
            )
        return arrays
    actual = arrays_sha256(arrays)
    if str(recorded) != actual:
        raise DamagedFileError(
            f"{str(path)!r} is damaged (sha256 mismatch: {str(recorded)[:12]}.. recorded, "
            f"{actual[:12]}.. read)"
        )
    return arrays


def file_sha256(path: str | os.PathLike) -> str:
    """SHA-256 (hex) of a file's bytes (an input file a run reads, such as its URDF)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
