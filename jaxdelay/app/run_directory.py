"""Run directories of ``jaxdelay optimize | sweep | compare``: staging, resume and locks.

The commands themselves are in :mod:`jaxdelay.app.commands`.

Each run directory holds

* ``config.toml`` -- the resolved configuration (written first, after it has been checked),
  headed by the command and the SHA-256 of every input file the run reads (:func:`input_files`:
  the URDF, the learned gains a sweep reads), as comment lines;
* ``stages/*.npz`` -- every finished piece of work (a sweep chunk, an evaluation, the learned
  gains), written atomically with the SHA-256 of its arrays; a rerun with the same configuration
  and directory loads them instead of recomputing, and the optimiser resumes from
  ``optimizer.ckpt`` (checksummed too, see :mod:`jaxdelay.optimize.adam`);
* ``metrics.json``, ``arrays.npz``, ``figures/*.png`` and ``report.md`` -- the results.

A directory that holds a run with a *different* configuration is refused (nothing is written;
the message names the differing keys), and so is one whose input files changed since its run
began (the message names the file and both hashes): a resumed run would mix results of the
old and the new file. ``restart=True`` (``--restart``) removes what the earlier run wrote and
starts afresh instead. A stage file that is damaged (truncated, a bad deflate stream or CRC, or
arrays whose SHA-256 is not the recorded one) is recomputed, with a note naming it: a stage is
a cache, and using a damaged one silently would give wrong results.

A directory another live run holds (lock file ``.lock``) is refused; the lock of a killed run is
taken over; a lock file that holds no process id (empty, or garbage) is reported as such and
taken over only with ``force=True`` (``--force``): it may be a live run's lock that another
program damaged, which only the user can tell.
"""

from __future__ import annotations

import atexit
import contextlib
import contextvars
import functools
import os
import re
import socket
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np

from jaxdelay.app.config import Config, ConfigError, dumps
from jaxdelay.app.report import Report
from jaxdelay.io import (
    DamagedFileError,
    check_output_dir,
    file_sha256,
    read_npz,
    write_json_atomic,
    write_npz_atomic,
    write_text_atomic,
)

__all__ = ["RunDir", "RunDirError", "input_files", "log", "release_locks", "releasing"]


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

    ``restart``: remove the stages, checkpoint and results an earlier run wrote here (only
    those) and start afresh, whatever configuration or inputs it had. ``force``: take over a
    lock file that holds no process id, or one of another host (whose process cannot be
    checked); never the lock of a live process on this host.
    """

    def __init__(
        self, path, command: str, config: Config, restart: bool = False, force: bool = False
    ):
        self.path = check_output_dir(path)
        text = f"# jaxdelay {command}\n" + _input_lines(command, config) + dumps(config)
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
        self._lock = _claim(self.path, force)
        if _OPENED.get() is not None:
            _OPENED.get().append(self)
        try:  # checked again under the lock: another run may have written it meanwhile
            if cfg.exists() and not restart:
                old = cfg.read_text(encoding="utf-8", errors="replace")
                if old != text:
                    raise RunDirError(_refusal(self.path, old, text))
                self.resumed = True
            else:
                if restart:
                    _clear(self.path)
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
        """Arrays of the stage ``name``: loaded if done before (their SHA-256 checked), else
        computed and saved. A stage file that is damaged, or that records no SHA-256 (an older
        jaxdelay's), is recomputed, with a one-line note naming it."""
        f = self.path / "stages" / f"{name}.npz"
        if f.exists():
            try:
                return read_npz(f)
            except DamagedFileError as e:
                _log(f"note: stage file {e}; recomputing")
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


def _claim(path: Path, force: bool = False) -> Path:
    """Create ``path/.lock`` atomically or refuse with the holder's pid (``force``: see
    :class:`RunDir`)."""
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK
    me = f"{os.getpid()} {socket.gethostname()}\n"
    # the lock is written beside and hard-linked into place: link() fails if the name exists
    # (as O_EXCL does), and a reader never sees a lock file without its pid
    tmp = path / f".lock.{os.getpid()}.{threading.get_ident()}.tmp"
    tmp.write_text(me)
    try:
        return _link_lock(path, lock, tmp, force)
    finally:
        tmp.unlink()


def _link_lock(path: Path, lock: Path, tmp: Path, force: bool = False) -> Path:
    here = socket.gethostname()
    for _ in range(5):
        try:
            os.link(tmp, lock)
        except FileExistsError:
            try:  # a lock is linked into place whole: what is read is all it will ever hold
                seen = lock.read_text(encoding="utf-8", errors="replace")
            except FileNotFoundError:  # gone meanwhile (released or taken over): again
                time.sleep(0.05)
                continue
            except OSError as e:
                raise RunDirError(
                    f"lock file {str(lock)!r} cannot be read ({e.strerror}); if no run is "
                    "active, remove it"
                ) from None
            pid, host = _lock_holder(seen)
            if pid is None:
                if not force:
                    what = "it is empty" if not seen.strip() else f"contents {seen.strip()[:60]!r}"
                    raise RunDirError(
                        f"lock file {str(lock)!r} holds no process id ({what}); if no run is "
                        "active, remove it or pass --force"
                    ) from None
                _take_over(lock, tmp, seen, f"note: took over the lock file {str(lock)!r}, "
                           "which held no process id (--force)")  # fmt: skip
                continue
            if host == here and not _pid_alive(pid):  # stale: its process is gone (killed)
                _take_over(lock, tmp, seen, f"note: took over the stale lock of process {pid} "
                           "(no longer running)")  # fmt: skip
                continue
            if host != here and force:  # its process cannot be checked from here
                _take_over(lock, tmp, seen, f"note: took over the lock of process {pid} on "
                           f"{host} (--force)")  # fmt: skip
                continue
            other = "" if host == here else f"; if no run is active on {host}, pass --force"
            raise RunDirError(
                f"output directory {str(path)!r} is in use by another jaxdelay run (pid {pid} "
                f"on {host}; lock file {str(lock)!r}); wait for it to finish or choose another "
                f"--out{other}"
            ) from None
        _HELD.add(lock)
        return lock
    raise RunDirError(
        f"could not claim output directory {str(path)!r}: its lock file {str(lock)!r} kept "
        "changing (other runs starting at once?); try again"
    )


def _lock_holder(text: str) -> tuple[int | None, str]:
    """``(pid, host)`` of a lock's ``"PID HOST"``; ``pid`` None for anything else (an empty or
    damaged file: no process can be asked whether it lives)."""
    pid_text, _, host = text.strip().partition(" ")
    try:
        pid = int(pid_text)
    except ValueError:
        return None, ""
    if not 0 < pid < 2**31 or not host.strip():  # os.kill(0) or (-1) signals a group
        return None, ""
    return pid, host.strip()


def _take_over(lock: Path, tmp: Path, seen: str, note: str) -> None:
    """Remove the lock file ``lock``, which held ``seen``. It is renamed first, so that of two
    runs taking it over only one succeeds (the loser sees the winner's new lock); one that
    changed meanwhile (another run's new lock) is put back."""
    aside = tmp.with_suffix(".stale.tmp")
    try:
        os.rename(lock, aside)
    except FileNotFoundError:
        return
    try:
        if aside.read_text(encoding="utf-8", errors="replace") != seen:
            with contextlib.suppress(FileExistsError):
                os.link(aside, lock)
            return
    finally:
        aside.unlink()
    _log(note)


def _release(lock: Path) -> None:
    _HELD.discard(lock)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(lock)


@atexit.register
def release_locks() -> None:
    """Release every run directory this process holds (at exit, and by the CLI on Ctrl-C)."""
    for lock in list(_HELD):
        _release(lock)


#: what a run writes into its directory besides config.toml (and all that ``restart`` removes)
WRITTEN = ("metrics.json", "arrays.npz", "report.md", "report.json", "optimizer.ckpt")
WRITTEN_IN = {"stages": "*.npz", "figures": "*.png"}


def _clear(path: Path) -> None:
    """Remove the files a run wrote into ``path`` (``restart``), and nothing else: the results,
    the checkpoint, ``stages/*.npz`` and ``figures/*.png`` (with the temporary files of atomic
    writes there); the two folders too where that leaves them empty."""
    removed = 0
    for name in WRITTEN:
        with contextlib.suppress(FileNotFoundError):
            (path / name).unlink()
            removed += 1
    for folder, pattern in WRITTEN_IN.items():
        d = path / folder
        if d.is_dir():
            for f in [*d.glob(pattern), *d.glob(".*.tmp")]:
                with contextlib.suppress(FileNotFoundError):
                    f.unlink()
                    removed += 1
            with contextlib.suppress(OSError):  # not empty: another's files stay
                d.rmdir()
    if removed:
        _log(f"note: --restart: removed the {removed} files an earlier run wrote in {str(path)!r}")


def input_files(command: str, config: Config) -> dict[str, tuple[str, Path]]:
    """The files a run of ``command`` reads besides its configuration, ``{config key: (the
    path as written, the file)}``: the URDF of a URDF robot and, for ``sweep``, the learned
    gains of ``sweep.learned``. Their SHA-256 is part of the run's identity."""
    files = {}
    if config.robot.preset == "urdf":
        files["robot.urdf"] = (config.robot.urdf, Path(config.robot.urdf_path))
    if command == "sweep" and config.sweep.learned:
        f = Path(config.sweep.learned) / "stages" / "optimize.npz"
        files["sweep.learned"] = (str(f), f)
    return files


def _input_lines(command: str, config: Config) -> str:
    """``# input KEY 'PATH' sha256 HEX`` for each of :func:`input_files` (TOML comments)."""
    lines = []
    for key, (written, f) in input_files(command, config).items():
        try:
            digest = file_sha256(f)
        except OSError as e:
            raise type(e)(
                e.errno, f"config key {key!r}: cannot read {str(f)!r}: {e.strerror}"
            ) from None
        lines.append(f"# input {key} {written!r} sha256 {digest}\n")
    return "".join(lines)


_INPUT = re.compile(r"# input (\S+) (.*) sha256 ([0-9a-f]{64})")


def _parts(text: str) -> tuple[list[str], dict[str, tuple[str, str]]]:
    """A stored configuration's lines without its input lines, and those: ``{key: (path as
    written, SHA-256)}``."""
    rest, inputs = [], {}
    for line in text.splitlines():
        m = _INPUT.fullmatch(line)
        if m:
            inputs[m[1]] = (m[2], m[3])
        else:
            rest.append(line)
    return rest, inputs


def _refusal(path: Path, old: str, new: str) -> str:
    """Why a directory holding the stored configuration ``old`` cannot resume ``new``."""
    (old_rest, old_in), (new_rest, new_in) = _parts(old), _parts(new)
    if old_rest == new_rest:  # the same configuration: an input file changed
        for key, (written, digest) in new_in.items():
            then = old_in.get(key, (None, None))[1]
            if then != digest:
                was = "not recorded" if then is None else f"{then[:12]}.."
                return (
                    f"{key} {written} changed since the run in {str(path)!r} began (sha256 "
                    f"{was} then, {digest[:12]}.. now); pass --restart to recompute from "
                    "scratch or choose a new --out"
                )
    return (
        f"output directory {str(path)!r} holds a run with another command or configuration "
        f"({_config_diff(old, new)}); choose a new --out (or pass --restart to recompute from "
        "scratch there)"
    )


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
