"""What happens when... the run state is damaged or stale: the second reliability probe (issue 22)
on checkpoints, stage files, input files, locks and full disks, one cheap case each.

Every case states what the user sees (an exception type and the words of its message, a note on
stderr and a recomputed stage, or an exit code) and checks it. None compiles a robot loop: the
cases exercise :class:`RunDir`, the io functions, :func:`minimize` on a 2-parameter quadratic,
and the CLI only where it fails before computing. The ``id`` of each case is the README table's
first column.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import tempfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay import io as jio
from jaxdelay.app import cli
from jaxdelay.app.config import dumps, parse_override, resolve
from jaxdelay.app.run_directory import RunDir, RunDirError
from jaxdelay.io import DamagedFileError, read_npz, write_json_atomic, write_npz_atomic
from jaxdelay.optimize import minimize

URDF = """<robot name="arm">
  <link name="base"/>
  <link name="l1"><inertial><mass value="{mass}"/><origin xyz="0.5 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
</robot>
"""
MOTORS = "[robot.motors]\nR_R = 0.5\nJ_M = 1e-5\nC_M = 0.04\nC_E = 0.04\nN_v = 100.0\nN_m = 100.0\n"


def _loss(p):
    return jnp.sum((jnp.log(p["x"]) - jnp.log(2.0)) ** 2)  # minimum at x = 2 (2 parameters)


def _minimize(f):
    return minimize(_loss, {"x": jnp.ones(2)}, max_steps=3, checkpoint=f, progress=False)


def _checkpoint(tmp, damage):
    """A checkpoint of :func:`minimize`, damaged by ``damage(bytes) -> bytes``, then rerun."""
    f = tmp / "opt.ckpt"
    _minimize(f)
    f.write_bytes(damage(f.read_bytes()))
    return _minimize(f)


def _flip_last_bit(data: bytes) -> bytes:  # the last byte is inside the last array's data
    return data[:-1] + bytes([data[-1] ^ 1])


def _header_edit(edit):
    def damage(data: bytes) -> bytes:
        size = int.from_bytes(data[:8], "little")
        meta = json.loads(data[8 : 8 + size])
        h = json.dumps(edit(meta)).encode()
        return len(h).to_bytes(8, "little") + h + data[8 + size :]

    return damage


def _without_hash(meta):
    meta.pop("sha256")
    return meta


def _other_losses(meta):  # valid JSON, other counters: the loop would resume from wrong ones
    meta["losses"][0] += 1e-9
    return meta


def _project(tmp, mass="1.0", where="proj"):
    """``where/c.toml`` with ``robot.urdf = "arm.urdf"`` beside it, as a user writes it."""
    d = tmp / where
    d.mkdir(exist_ok=True)
    (d / "arm.urdf").write_text(URDF.format(mass=mass))
    (d / "c.toml").write_text(f'[robot]\nurdf = "arm.urdf"\n{MOTORS}')
    return d


def _urdf_edited_between_runs(tmp):
    d = _project(tmp)
    RunDir(d / "run", "optimize", resolve(d / "c.toml")).release()
    (d / "arm.urdf").write_text(URDF.format(mass="5.0"))  # masses 1.0 -> 5.0, same file
    return RunDir(d / "run", "optimize", resolve(d / "c.toml"))


def _learned_gains_changed(tmp):
    opt = tmp / "opt"
    write_npz_atomic(opt / "stages" / "optimize.npz", {"Kp": np.ones(5), "Kv": np.ones(5)})
    cfg = resolve(None, [parse_override(f"sweep.learned='{opt}'")])
    RunDir(tmp / "run", "sweep", cfg).release()
    write_npz_atomic(opt / "stages" / "optimize.npz", {"Kp": np.ones(5), "Kv": 2 * np.ones(5)})
    return RunDir(tmp / "run", "sweep", cfg)


def _lock(text):
    def run(tmp):
        (tmp / "run").mkdir()
        (tmp / "run" / ".lock").write_text(text)
        return RunDir(tmp / "run", "optimize", resolve())

    return run


def _damaged_learned(tmp):
    opt = tmp / "opt"
    f = write_npz_atomic(opt / "stages" / "optimize.npz", {"Kp": np.ones(5), "Kv": np.ones(5)})
    f.write_bytes(f.read_bytes()[:-30])
    from jaxdelay.app.commands.common import learned_from

    return learned_from(str(opt), 5)


def _full_disk(monkeypatch):
    """Every atomic write goes to /dev/full (ENOSPC when its data is flushed); the temporary
    file it would have been is made and removed as usual."""
    real = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        fd, name = real(*args, **kwargs)
        os.close(fd)
        return os.open("/dev/full", os.O_WRONLY), name

    monkeypatch.setattr(jio.tempfile, "mkstemp", mkstemp)


def _results_on_a_full_disk(tmp):
    with pytest.MonkeyPatch.context() as mp:
        _full_disk(mp)
        return write_json_atomic(tmp / "run" / "metrics.json", {"a": 1.0})


# (id, what the user sees, action(tmp), exception, message pattern)
RAISES = [
    ("checkpoint: one flipped bit in an array's data",
     "DamagedFileError (an OSError, exit 1) naming the file: sha256 mismatch",
     lambda tmp: _checkpoint(tmp, _flip_last_bit), DamagedFileError,
     r"opt.ckpt' is truncated or damaged \(sha256 mismatch: \w{12}.. recorded, \w{12}.. read\)"),
    ("checkpoint: its counters edited (valid JSON)",
     "DamagedFileError naming the file: sha256 mismatch",
     lambda tmp: _checkpoint(tmp, _header_edit(_other_losses)), DamagedFileError,
     r"opt.ckpt' is truncated or damaged \(sha256 mismatch"),
    ("checkpoint: no SHA-256 (an older jaxdelay's)",
     "DamagedFileError: written by an older jaxdelay",
     lambda tmp: _checkpoint(tmp, _header_edit(_without_hash)), DamagedFileError,
     r"opt.ckpt' .*lacks \['sha256'\]: written by an older jaxdelay"),
    ("input: the URDF edited between run and resume",
     "RunDirError naming the key, the file as written and both hashes; --restart or a new --out",
     _urdf_edited_between_runs, RunDirError,
     r"robot.urdf 'arm.urdf' changed since the run in '.*run' began \(sha256 \w{12}.. then, "
     r"\w{12}.. now\); pass --restart to recompute from scratch or choose a new --out"),
    ("input: sweep.learned's gains changed between run and resume",
     "RunDirError naming sweep.learned and its file",
     _learned_gains_changed, RunDirError,
     r"sweep.learned '.*opt/stages/optimize.npz' changed since the run .* pass --restart"),
    ("input: sweep.learned's stage file damaged", "DamagedFileError naming the file (exit 1)",
     _damaged_learned, DamagedFileError,
     r"sweep.learned: stage file '.*optimize.npz' is damaged \(BadZipFile"),
    ("lock: a .lock of garbage",
     "RunDirError: holds no process id, its contents; remove it or pass --force",
     _lock("garbage\n"), RunDirError,
     r"lock file '.*\.lock' holds no process id \(contents 'garbage'\); if no run is active, "
     r"remove it or pass --force"),
    ("lock: an empty .lock",
     "RunDirError: holds no process id (it is empty); remove it or pass --force",
     _lock(""), RunDirError, r"'.*\.lock' holds no process id \(it is empty\).*--force"),
    ("lock: a .lock of another host",
     "RunDirError naming the pid and host; pass --force if no run is active there",
     _lock("1 elsewhere.example\n"), RunDirError,
     r"in use by another jaxdelay run \(pid 1 on elsewhere.example.*if no run is active on "
     r"elsewhere.example, pass --force"),
    ("result file: disk full",
     "OSError naming the file: cannot write 'DIR/metrics.json': No space left on device",
     _results_on_a_full_disk, OSError,
     r"cannot write '.*run/metrics.json': No space left on device"),
]  # fmt: skip


@pytest.mark.parametrize(
    "action, error, pattern", [c[2:] for c in RAISES], ids=[c[0] for c in RAISES]
)
def test_damaged_or_stale_state_is_refused_naming_the_file(tmp_path, action, error, pattern):
    with pytest.raises(error, match=pattern):
        action(tmp_path)
    assert not list(tmp_path.rglob("*.tmp"))  # no temporary file left behind


def _truncate(f: Path):
    f.write_bytes(f.read_bytes()[:-40])


def _flip_byte(f: Path):  # a byte inside the first entry's deflate stream
    data = bytearray(f.read_bytes())
    data[60] ^= 0xFF
    f.write_bytes(bytes(data))


def _same_zip_other_arrays(f: Path):
    """An intact archive whose arrays are not those its SHA-256 was taken of."""
    with np.load(f) as d:
        arrays = {k: d[k] for k in d.files}
    arrays["Kp"] = arrays["Kp"] + 1e-12
    np.savez_compressed(f, **arrays)


def _no_hash(f: Path):
    with np.load(f) as d:
        arrays = {k: d[k] for k in d.files if k != jio.SHA256_KEY}
    np.savez_compressed(f, **arrays)


# (id, what the user sees, the stage, damage(file), note pattern)
STAGES = [
    ("stage: stages/evaluate.npz truncated",
     "a note naming the file (BadZipFile); the stage is recomputed",
     "evaluate", _truncate, r"stage file '.*stages/evaluate.npz' is damaged \(BadZipFile"),
    ("stage: one flipped byte in stages/optimize.npz",
     "a note naming the file; the stage is recomputed",
     "optimize", _flip_byte, r"stage file '.*stages/optimize.npz' is damaged \((error|BadZipFile)"),
    ("stage: arrays altered in an intact archive",
     "a note naming the file: sha256 mismatch; the stage is recomputed",
     "optimize", _same_zip_other_arrays, r"'.*optimize.npz' is damaged \(sha256 mismatch"),
    ("stage: no SHA-256 (an older jaxdelay's)", "a note naming the file; the stage is recomputed",
     "evaluate", _no_hash, r"stage file '.*evaluate.npz' records no SHA-256 \(written by an older"),
]  # fmt: skip


@pytest.mark.parametrize("name, damage, note", [c[2:] for c in STAGES], ids=[c[0] for c in STAGES])
def test_a_damaged_stage_is_recomputed_with_a_note(tmp_path, capsys, name, damage, note):
    run = RunDir(tmp_path / "run", "optimize", resolve())
    calls = []

    def compute():
        calls.append(1)
        return {"Kp": np.array([1.0, 2.0]), "Kv": np.array([0.1, 0.2]), "stopped": "converged"}

    first = run.stage(name, compute)
    assert run.stage(name, compute)["Kp"].tolist() == [1.0, 2.0] and len(calls) == 1
    assert capsys.readouterr().err == ""  # an intact stage: loaded, silently
    damage(tmp_path / "run" / "stages" / f"{name}.npz")
    again = run.stage(name, compute)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(calls) == 2 and len(err) == 1 and re.search(note, err[0]), err
    assert err[0].startswith("note: ") and err[0].endswith("; recomputing")
    assert {k: v.tolist() for k, v in again.items()} == {k: v.tolist() for k, v in first.items()}
    assert read_npz(tmp_path / "run" / "stages" / f"{name}.npz")["Kv"].tolist() == [0.1, 0.2]
    run.release()


def test_result_arrays_carry_their_sha256(tmp_path):
    """arrays.npz (and every .npz jaxdelay writes) can be checked by :func:`read_npz`."""
    f = write_npz_atomic(tmp_path / "arrays.npz", {"Kp": np.arange(6.0).reshape(2, 3)})
    assert read_npz(f)["Kp"].shape == (2, 3)
    _same_zip_other_arrays(f)
    with pytest.raises(DamagedFileError, match=r"arrays.npz' is damaged \(sha256 mismatch"):
        read_npz(f)


def test_restart_after_an_input_changed_recomputes_from_scratch_keeping_other_files(tmp_path):
    d = _project(tmp_path)
    run = RunDir(d / "run", "optimize", resolve(d / "c.toml"))
    run.stage("evaluate", lambda: {"a": np.ones(2)})
    for name in ("metrics.json", "report.md", "optimizer.ckpt"):
        (d / "run" / name).write_text("x")
    (d / "run" / "figures").mkdir()
    (d / "run" / "figures" / "loss.png").write_text("x")
    (d / "run" / "notes.txt").write_text("the user's")  # not jaxdelay's: kept
    run.release()
    (d / "arm.urdf").write_text(URDF.format(mass="5.0"))
    with pytest.raises(RunDirError, match="pass --restart"):
        RunDir(d / "run", "optimize", resolve(d / "c.toml"))
    again = RunDir(d / "run", "optimize", resolve(d / "c.toml"), restart=True)
    assert not again.resumed
    assert sorted(p.name for p in (d / "run").iterdir()) == [".lock", "config.toml", "notes.txt"]
    again.release()
    RunDir(d / "run", "optimize", resolve(d / "c.toml")).release()  # the new file: resumes


def test_urdf_path_is_stored_as_written_and_a_moved_project_resumes(tmp_path, monkeypatch):
    """config.toml records ``urdf = "arm.urdf"`` as the user wrote it (not an absolute path) and
    the file's SHA-256: the project copied elsewhere resumes, its URDF found beside its config."""
    d = _project(tmp_path)
    monkeypatch.chdir(tmp_path)  # the URDF is found from the config's directory, not the cwd
    cfg = resolve(d / "c.toml")
    assert cfg.robot.urdf == "arm.urdf" and cfg.robot.urdf_path == d / "arm.urdf"
    assert 'urdf = "arm.urdf"' in dumps(cfg) and str(d) not in dumps(cfg)
    RunDir(d / "run", "optimize", cfg).release()
    text = (d / "run" / "config.toml").read_text()
    assert re.search(r"^# input robot.urdf 'arm.urdf' sha256 [0-9a-f]{64}$", text, re.M), text
    moved = shutil.copytree(d, tmp_path / "moved")
    again = RunDir(moved / "run", "optimize", resolve(moved / "c.toml"))
    assert again.resumed
    again.release()


def test_force_takes_over_a_lock_that_holds_no_process_id(tmp_path, capsys):
    for text in ("garbage\n", "", "1 elsewhere.example\n"):
        run = tmp_path / "run"
        run.mkdir(exist_ok=True)
        (run / ".lock").write_text(text)
        d = RunDir(run, "optimize", resolve(), force=True)
        assert (run / ".lock").read_text() == f"{os.getpid()} {socket.gethostname()}\n"
        assert "note: took over" in capsys.readouterr().err
        d.release()
    live = RunDir(run, "optimize", resolve())  # a live process's lock: never taken over
    with pytest.raises(RunDirError, match=rf"in use by another jaxdelay run \(pid {os.getpid()}"):
        RunDir(run, "optimize", resolve(), force=True)
    live.release()


def _cli(*argv, setup=None):
    """The CLI in-process: returns (exit code, stderr lines)."""

    def run(tmp, capsys, monkeypatch):
        if setup:
            setup(tmp, monkeypatch)
        rc = cli.main([a.replace("TMP", str(tmp)) for a in argv])
        return rc, capsys.readouterr().err.strip().splitlines()

    return run


def _garbage_lock(tmp, monkeypatch):
    (tmp / "run").mkdir()
    (tmp / "run" / ".lock").write_text("garbage\n")


def _damaged_checkpoint(tmp, monkeypatch):
    """A run directory with a damaged checkpoint. The eq. (19) gains the optimiser would start
    from are given (their eager evaluation costs 100 small compiles, 7 s): the run fails on
    loading the checkpoint, before any step, as it does with the real ones."""
    from jaxdelay.app.commands.common import Problem
    from jaxdelay.control import DelayedPD

    gains = DelayedPD(jnp.full(5, 100.0), jnp.zeros(5))
    monkeypatch.setattr(Problem, "formula_gains", lambda self: gains)
    RunDir(tmp / "run", "optimize", resolve(None, [parse_override(s) for s in TINY])).release()
    f = tmp / "run" / "optimizer.ckpt"
    _minimize(f)
    f.write_bytes(_flip_last_bit(f.read_bytes()))


TINY = ["problem.t1=0.2", "problem.dt=0.01", "problem.eval_dt=0.01", "objective.N=4"]
_TINY = [a for s in TINY for a in ("--set", s)]
_ARM_MOTORS = [a for k in ("R_R", "J_M", "C_M", "C_E", "N_v", "N_m")
               for a in ("--set", f"robot.motors.{k}=1.0")]  # fmt: skip

CLI = [
    ("cli: a .lock that holds no process id",
     "one line naming the lock file and --force, exit 2, before any work",
     _cli("optimize", "--out", "TMP/run", setup=_garbage_lock), 2,
     r"lock file '.*run/.lock' holds no process id \(contents 'garbage'\).*--force"),
    ("cli: disk full while writing the run directory",
     "one line, cannot write 'DIR/config.toml': No space left on device, exit 1",
     _cli("optimize", "--out", "TMP/run", setup=lambda tmp, mp: _full_disk(mp)), 1,
     r"error: cannot write '.*run/config.toml': No space left on device$"),
    ("cli: an unreadable URDF", "one line naming robot.urdf and the file, exit 1",
     _cli("optimize", "--out", "TMP/run", "--set", "robot.urdf='/proc/self/mem'", *_ARM_MOTORS), 1,
     r"error: config key 'robot.urdf': cannot read '/proc/self/mem': Input/output error$"),
    ("cli: a damaged optimizer.ckpt", "one line naming the file (sha256 mismatch), exit 1",
     _cli("optimize", "--out", "TMP/run", *_TINY, setup=_damaged_checkpoint), 1,
     r"error: checkpoint '.*run/optimizer.ckpt' is truncated or damaged \(sha256 mismatch"),
]  # fmt: skip


@pytest.mark.parametrize("action, code, pattern", [c[2:] for c in CLI], ids=[c[0] for c in CLI])
def test_cli_failure_is_one_line_and_an_exit_code(tmp_path, capsys, monkeypatch, action, code,
                                                  pattern):  # fmt: skip
    if "/proc/self/mem" in str(pattern) and not Path("/proc/self/mem").is_file():
        # the unreadable-URDF case needs a file that exists but cannot be read, even by root:
        # Linux's /proc/self/mem. Elsewhere (macOS) it is skipped; it runs wherever /proc exists
        pytest.skip("needs Linux's /proc/self/mem (exists, unreadable even by root); runs on Linux")
    rc, err = action(tmp_path, capsys, monkeypatch)
    err = [line for line in err if not line.startswith(("optimising", "note:"))]
    assert rc == code, err
    assert len(err) == 1 and "Traceback" not in err[0] and "[Errno" not in err[0], err
    assert re.search(pattern, err[0]), err


def test_restart_and_force_are_flags_of_the_run_commands():
    parser = cli.build_parser()
    for cmd in ("optimize", "sweep", "compare"):
        args = parser.parse_args([cmd, "--out", "d", "--restart", "--force"])
        assert args.restart and args.force
        assert not parser.parse_args([cmd, "--out", "d"]).restart


def test_errno_is_kept_for_callers():
    """The renamed write error keeps its type and errno (ENOSPC), for code that tests them."""
    e = jio._write_error(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)), Path("d/m.json"))
    assert e.errno == errno.ENOSPC and "cannot write 'd/m.json'" in str(e)
