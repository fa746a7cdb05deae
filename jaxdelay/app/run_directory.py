"""Run directories of ``jaxdelay optimize | sweep | compare``: staging, resume and locks.

The commands themselves are in :mod:`jaxdelay.app.commands`.

Each run directory holds

* ``config.toml`` -- the resolved configuration (written first, after it has been checked);
* ``stages/*.npz`` -- every finished piece of work (a sweep chunk, an evaluation, the learned
  gains), written atomically; a rerun with the same configuration and directory loads them
  instead of recomputing, and the optimiser resumes from ``optimizer.ckpt``;
* ``metrics.json``, ``arrays.npz``, ``figures/*.png`` and ``report.md`` -- the results.

A directory that holds a run with a *different* configuration is refused (nothing is written;
the message names the differing keys), and so is a directory another live run holds (lock file
``.lock``).
"""

from __future__ import annotations

import atexit
import contextlib
import contextvars
import functools
import os
import socket
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from jaxdelay.app.config import Config, ConfigError, dumps
from jaxdelay.app.report import Report
from jaxdelay.io import check_output_dir, write_json_atomic, write_npz_atomic, write_text_atomic

__all__ = ["RunDir", "RunDirError", "log", "release_locks", "releasing"]


def log(msg: str) -> None:
    """A progress line of a command (stderr)."""
    print(msg, file=sys.stderr, flush=True)


_log = log


class RunDir:
    """An output directory bound to one resolved configuration (see the module docstring).

    The directory is claimed for the life of the run by a lock file ``.lock`` (created
    atomically, holding the pid and host): a second run on the same directory is refused while
    the first is alive; a lock left by a process that no longer exists (killed) is taken over.
    The lock is released by :meth:`finish` or at interpreter exit.
    """

    def __init__(self, path, command: str, config: Config):
        self.path = check_output_dir(path)
        text = f"# jaxdelay {command}\n" + dumps(config)
        cfg = self.path / "config.toml"
        if not cfg.exists() and self.path.is_dir():
            # config.toml itself may appear meanwhile (a racing run that just claimed it)
            foreign = [
                f.name for f in self.path.iterdir() if not _ours(f.name) and f.name != cfg.name
            ]
            if foreign:
                raise RunDirError(
                    f"output directory {str(self.path)!r} exists and is not a jaxdelay run "
                    f"directory (no config.toml; holds {sorted(foreign)[:3]}); choose a new --out"
                )
        self._lock = _claim(self.path)
        if _OPENED.get() is not None:
            _OPENED.get().append(self)
        try:  # checked again under the lock: another run may have written it meanwhile
            if cfg.exists():
                old = cfg.read_text(encoding="utf-8", errors="replace")
                if old != text:
                    raise RunDirError(
                        f"output directory {str(self.path)!r} holds a run with another "
                        f"command or configuration ({_config_diff(old, text)}); choose a new "
                        "--out "
                        "(or delete the directory)"
                    )
                self.resumed = True
            else:
                write_text_atomic(cfg, text)
                self.resumed = False
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Give up the claim on the directory (idempotent)."""
        if self._lock is not None:
            _release(self._lock)
            self._lock = None

    def stage(self, name: str, compute) -> dict:
        """Arrays of the stage ``name``: loaded if done before, else computed and saved."""
        f = self.path / "stages" / f"{name}.npz"
        if f.exists():
            with np.load(f) as data:
                return {k: data[k] for k in data.files}
        out = {k: np.asarray(v) for k, v in compute().items()}
        write_npz_atomic(f, out)
        return out

    def finish(self, metrics: dict, arrays: dict, report: Report) -> None:
        """Write the results (each file atomically) and release the directory."""
        write_json_atomic(self.path / "metrics.json", metrics)
        write_npz_atomic(self.path / "arrays.npz", arrays)
        report.write(self.path)  # draws its figure specs, then report.md and report.json
        self.release()


class RunDirError(ConfigError):
    """An output directory that cannot take this run (named in the message)."""


LOCK = ".lock"
_OPENED: contextvars.ContextVar[list | None] = contextvars.ContextVar("run_dirs", default=None)


def releasing(run):
    """A command's ``run`` releases the directories it claimed when it returns or raises (so that a
    failed run in a long-lived process, a notebook say, does not keep its directory locked)."""

    @functools.wraps(run)
    def wrapper(*args, **kwargs):
        token = _OPENED.set([])
        try:
            return run(*args, **kwargs)
        finally:
            for d in _OPENED.get():
                d.release()
            _OPENED.reset(token)

    return wrapper


_HELD: set[Path] = set()  # lock files of this process, released at exit (and on Ctrl-C)


def _ours(name: str) -> bool:
    """Files another run may have in a directory it is just claiming: its lock, the write probe
    of :func:`check_output_dir` and the temporary file of an atomic write."""
    return (
        name == LOCK
        or name.startswith(".jaxdelay-probe.")
        or (name.startswith(".") and name.endswith(".tmp"))
    )


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _claim(path: Path) -> Path:
    """Create ``path/.lock`` atomically or refuse with the holder's pid."""
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK
    me = f"{os.getpid()} {socket.gethostname()}\n"
    # the lock is written beside and hard-linked into place: link() fails if the name exists
    # (as O_EXCL does), and a reader never sees a lock file without its pid
    tmp = path / f".lock.{os.getpid()}.{threading.get_ident()}.tmp"
    tmp.write_text(me)
    try:
        return _link_lock(path, lock, tmp)
    finally:
        tmp.unlink()


def _link_lock(path: Path, lock: Path, tmp: Path) -> Path:
    for _ in range(5):
        try:
            os.link(tmp, lock)
        except FileExistsError:
            try:
                pid_text, _, host = lock.read_text().strip().partition(" ")
                pid = int(pid_text)
            except (OSError, ValueError):  # gone meanwhile (released or taken over): again
                time.sleep(0.05)
                continue
            if host == socket.gethostname() and not _pid_alive(pid):
                # stale: its process is gone (killed). Rename first, so that of two runs
                # taking it over only one succeeds; the loser sees the winner's new lock.
                with contextlib.suppress(FileNotFoundError):
                    os.rename(lock, tmp.with_suffix(".stale.tmp"))
                    os.unlink(tmp.with_suffix(".stale.tmp"))
                    _log(f"note: took over the stale lock of process {pid} (no longer running)")
                continue
            raise RunDirError(
                f"output directory {str(path)!r} is in use by another jaxdelay run (pid {pid} "
                f"on {host}; lock file {str(lock)!r}); wait for it to finish or choose another "
                "--out"
            ) from None
        _HELD.add(lock)
        return lock
    raise RunDirError(f"could not claim output directory {str(path)!r} (lock file {str(lock)!r})")


def _release(lock: Path) -> None:
    _HELD.discard(lock)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(lock)


@atexit.register
def release_locks() -> None:
    """Release every run directory this process holds (at exit, and by the CLI on Ctrl-C)."""
    for lock in list(_HELD):
        _release(lock)


def _config_diff(old: str, new: str) -> str:
    """The keys in which two stored configurations differ, e.g. ``optimize.steps: 60 -> 80``."""
    head = lambda t: t.split("\n", 1)[0].removeprefix("# jaxdelay ").strip()  # noqa: E731
    if head(old) != head(new):
        return f"command {head(old)!r}, not {head(new)!r}"
    try:
        a, b = tomllib.loads(old), tomllib.loads(new)
    except tomllib.TOMLDecodeError as e:
        return f"its config.toml is not valid TOML: {e}"
    keys = sorted({(s, k) for c in (a, b) for s, t in c.items() for k in t})
    get = lambda c, s, k: c.get(s, {}).get(k, "(absent)")  # noqa: E731
    diff = [
        f"{s}.{k}: {get(a, s, k)!r} there, {get(b, s, k)!r} now"
        for s, k in keys
        if get(a, s, k) != get(b, s, k)
    ]
    return "; ".join(diff[:4]) + (f"; {len(diff) - 4} more" if len(diff) > 4 else "")
