"""What happens when...: each bad input and fault of the README table, one cheap case each.

Every case states what the user sees (an exception type and the words of its message, or an
outcome) and checks it. Most need no JAX compile; the few that run something use a scalar DDE
with a closed-form solution. The ``id`` of each case is the README table's first column.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app import cli
from jaxdelay.app.commands.common import sweep_finding, sweep_summary
from jaxdelay.app.config import ConfigError, parse_override, resolve
from jaxdelay.app.run_directory import RunDir, RunDirError
from jaxdelay.io import OutputPathError, check_output_dir, write_json_atomic
from jaxdelay.optimize import minimize
from jaxdelay.solver import RESULTS, solve_dde


def _decay(t, x, xd, args):
    return -xd


def _grow(t, x, xd, args):
    return 40.0 * x  # x(t) = exp(40 t): 2e17 at t = 1, finite all along


def _resolve(*sets):
    return lambda tmp: resolve(None, [parse_override(s) for s in sets])


def _config_file(text: bytes):
    def run(tmp):
        f = tmp / "c.toml"
        f.write_bytes(text)
        return resolve(f)

    return run


def _solve(**kw):
    base = dict(history=jnp.ones(1), tau=0.1, t1=1.0, dt=0.1)
    base.update(kw)
    vf = base.pop("vf", _decay)
    return lambda tmp: solve_dde(vf, base.pop("history"), base.pop("tau"), **base)


def _design(**kw):
    def run(tmp):
        from _plants import slide

        from jaxdelay.design import pd_design
        from jaxdelay.reference import JointStep

        plant = slide()
        args = dict(tau=0.05, t1=0.5, dt=0.01, scale=0.01)
        args.update(kw)
        return pd_design(plant, JointStep([0.0], [0.01], 0.1), args.pop("tau"), args.pop("t1"),
                         args.pop("dt"), args.pop("scale"), x0=jnp.zeros(2), **args)  # fmt: skip

    return run


def _gains_without_kv(tmp):
    return _design()(tmp).loss({"Kp": jnp.ones(1)})


def _cli(*argv):
    """The CLI in-process: returns (exit code, stderr lines)."""

    def run(tmp, capsys):
        argv_ = [a.replace("TMP", str(tmp)) for a in argv]
        rc = cli.main(argv_)
        err = capsys.readouterr().err.strip().splitlines()
        return rc, err

    return run


def _run_dir_twice(first: dict, second: dict, command2="optimize"):
    def run(tmp):
        a = b = resolve()
        for (s, k), v in first.items():
            a = a.replace(s, **{k: v})
        for (s, k), v in second.items():
            b = b.replace(s, **{k: v})
        RunDir(tmp / "run", "optimize", a).release()
        return RunDir(tmp / "run", command2, b)

    return run


def _held_run_dir(tmp):
    cfg = resolve()
    held = RunDir(tmp / "run", "optimize", cfg)  # this process is alive: the lock holds
    try:
        return RunDir(tmp / "run", "optimize", cfg)
    finally:
        held.release()


def _foreign_dir(tmp):
    (tmp / "run").mkdir()
    (tmp / "run" / "notes.txt").write_text("mine")
    return RunDir(tmp / "run", "optimize", resolve())


def _checkpoint(tmp, cut=None, header=None):
    f = tmp / "opt.ckpt"
    loss = lambda p: jnp.sum((jnp.log(p["x"]) - 1.0) ** 2)  # noqa: E731
    minimize(loss, {"x": jnp.ones(1)}, max_steps=2, checkpoint=f, progress=False)
    data = f.read_bytes()
    if header is not None:  # an older checkpoint: its header lacks the loop counters
        size = int.from_bytes(data[:8], "little")
        h = json.dumps(header).encode()
        data = len(h).to_bytes(8, "little") + h + data[8 + size :]
    f.write_bytes(data[:cut] if cut else data)
    return minimize(loss, {"x": jnp.ones(1)}, max_steps=2, checkpoint=f, progress=False)


def _unwritable_dir(tmp):
    if os.geteuid() == 0:  # root writes through permission bits: use a read-only mount
        d = Path("/sys/kernel")
    else:
        d = tmp / "ro"
        d.mkdir()
        d.chmod(0o500)
    return check_output_dir(d / "out")


# (id, what the user sees, action(tmp), exception, message pattern)
RAISES = [
    ("config: unknown section", "ConfigError naming it and the allowed ones",
     _resolve("nope.x=1"), ConfigError, r"'nope': unknown section; allowed"),
    ("config: unknown key", "ConfigError naming the key and the allowed ones",
     _resolve("problem.tua=0.1"), ConfigError, r"'problem.tua': unknown key"),
    ("config: text for a number", "ConfigError: expected a number",
     _resolve("problem.tau=abc"), ConfigError, r"'problem.tau': expected a number .*got str"),
    ("config: true for a number", "ConfigError: expected a number",
     _resolve("problem.tau=true"), ConfigError, r"'problem.tau': expected a number .*got bool"),
    ("config: negative delay", "ConfigError with the range",
     _resolve("problem.tau=-0.1"), ConfigError, r"'problem.tau': must be >= 0"),
    ("config: infinite delay", "ConfigError: must be finite",
     _resolve("problem.tau=inf"), ConfigError, r"'problem.tau': must be finite"),
    ("config: fractional step count", "ConfigError: expected an integer",
     _resolve("optimize.steps=2.5"), ConfigError, r"'optimize.steps': expected an integer"),
    ("config: unknown reference", "ConfigError listing the references",
     _resolve("problem.reference=ramp"), ConfigError, r"'problem.reference': must be one of"),
    ("config: Chebyshev degree out of range", "ConfigError with the range",
     _resolve("objective.N=2"), ConfigError, r"'objective.N': must be >= 4"),
    ("config: sweep.tau_max < sweep.tau_min", "ConfigError naming both",
     _resolve("sweep.tau_min=0.3", "sweep.tau_max=0.1"), ConfigError, r"'sweep.tau_max'.*tau_min"),
    ("config: problem.dt = problem.t1", "ConfigError: at least 10 steps over the horizon",
     _resolve("problem.dt=1.0", "problem.t1=1.0"), ConfigError, r"'problem.dt'.*10 steps"),
    ("config: problem.eval_dt too coarse", "ConfigError: at least 10 steps over the horizon",
     _resolve("problem.eval_dt=0.5"), ConfigError, r"'problem.eval_dt': must be <= problem.t1"),
    ("config: sweep.dt too coarse", "ConfigError: at least 10 steps over the horizon",
     _resolve("sweep.dt=1.0"), ConfigError, r"'sweep.dt': must be <= sweep.t1"),
    ("config: empty gain grid", "ConfigError: expected a non-empty list",
     _resolve("sweep.map_kp=[]"), ConfigError, r"'sweep.map_kp': expected a non-empty list"),
    ("config: negative grid entry", "ConfigError naming the entry",
     _resolve("sweep.map_kp=[1.0, -2.0]"), ConfigError, r"'sweep.map_kp\[1\]': must be >= 0"),
    ("config: override without '='", "ConfigError with the expected form",
     lambda tmp: parse_override("problem.tau"), ConfigError, r"section.key=value"),
    ("config: file missing", "ConfigError naming the file",
     lambda tmp: resolve(tmp / "none.toml"), ConfigError, r"none.toml' does not exist"),
    ("config: file not TOML", "ConfigError naming the file and the line",
     _config_file(b"[problem\n"), ConfigError, r"c.toml' is not valid TOML"),
    ("config: file not UTF-8", "ConfigError naming the file and the byte",
     _config_file(b"[problem]\ntau = 0.1 # \xff\n"), ConfigError, r"c.toml' is not UTF-8.*byte"),
    ("--out: an existing file", "one line naming the path, before any work",
     lambda tmp: check_output_dir((tmp / "f").touch() or tmp / "f"), OutputPathError,
     r"'.*/f' is an existing file, not a directory"),
    ("--out: below a file", "one line naming the file in the way",
     lambda tmp: check_output_dir((tmp / "f").touch() or tmp / "f" / "run"), OutputPathError,
     r"cannot be created: '.*/f' is a file"),
    ("--out: unwritable directory", "one line naming the directory",
     _unwritable_dir, OutputPathError, r"cannot be written: no new file can be made in"),
    ("--out: a directory of other files", "refused, nothing written",
     _foreign_dir, RunDirError, r"not a jaxdelay run directory .*notes.txt"),
    ("--out: a run of another configuration", "refused, naming the differing keys",
     _run_dir_twice({("optimize", "steps"): 60}, {("optimize", "steps"): 80}), RunDirError,
     r"optimize.steps: 60 there, 80 now"),
    ("--out: a run of another command", "refused, naming both commands",
     _run_dir_twice({}, {}, "sweep"), RunDirError, r"command 'optimize', not 'sweep'"),
    ("--out: held by a live run", "refused, naming the pid and the lock file",
     _held_run_dir, RunDirError, rf"in use by another jaxdelay run \(pid {os.getpid()}"),
    ("checkpoint: truncated header", "ValueError naming the file: delete it",
     lambda tmp: _checkpoint(tmp, cut=20), ValueError, r"opt.ckpt' is truncated"),
    ("checkpoint: truncated arrays", "ValueError naming the file: delete it",
     lambda tmp: _checkpoint(tmp, cut=-8), ValueError, r"opt.ckpt' is truncated"),
    ("checkpoint: older format", "ValueError: written by an older jaxdelay",
     lambda tmp: _checkpoint(tmp, header={"step": 2}), ValueError, r"older jaxdelay"),
    ("solve_dde: dt larger than the span", "ValueError: dt must be <= t1 - t0",
     _solve(t1=3.0, dt=5.0), ValueError, r"dt must be <= t1 - t0 = 3.0"),
    ("solve_dde: dt <= 0", "ValueError naming dt",
     _solve(dt=0.0), ValueError, r"dt must be > 0"),
    ("solve_dde: t1 <= t0", "ValueError naming t1 and t0",
     _solve(t1=0.0), ValueError, r"t1 must be > t0"),
    ("solve_dde: negative delay", "ValueError naming tau",
     _solve(tau=-0.1), ValueError, r"tau must be >= 0"),
    ("solve_dde: delay beyond max_delay", "ValueError naming both",
     _solve(tau=0.5, max_delay=0.2), ValueError, r"tau=0.5 exceeds max_delay=0.2"),
    ("solve_dde: non-finite history", "ValueError naming the history",
     _solve(history=jnp.array([np.nan])), ValueError, r"history has non-finite values"),
    ("solve_dde: vector field of another shape", "ValueError with both shapes",
     _solve(vf=lambda t, x, xd, a: jnp.zeros(2)), ValueError, r"must return shape \(1,\)"),
    ("solve_dde: unknown method", "ValueError listing the methods",
     _solve(method="euler"), ValueError, r"method must be one of \['rk4', 'ros2', 'ros2-frozen'\]"),
    ("solve_dde: divergence_bound <= 0", "ValueError naming it",
     _solve(divergence_bound=0.0), ValueError, r"divergence_bound must be > 0"),
    ("simulate: dt larger than the horizon", "ValueError: dt must be <= t1 - t0",
     lambda tmp: _design(t1=0.5, dt=0.5)(tmp).simulate({"Kp": 1.0, "Kv": 0.1}, dt=1.0),
     ValueError, r"dt must be <= t1 - t0 = 0.5"),
    ("pd_design: a weight given as text", "ValueError naming the weight",
     _design(weights={"tracking": "a"}), ValueError, r"weights\['tracking'\] must be a finite"),
    ("pd_design: scale of the wrong shape", "ValueError with the expected shape",
     _design(scale=[0.01, 0.02, 0.03]), ValueError, r"scale must be .* shape \(1,\); got \(3,\)"),
    ("pd_design: fractional N", "ValueError: N must be an integer in [4, 200]",
     _design(N=4.7), ValueError, r"N must be in \[4, 200\] \(an integer\); got 4.7"),
    ("pd_design: unknown loss term", "ValueError listing the terms",
     _design(weights={"trackin": 1.0}), ValueError, r"unknown loss terms \['trackin'\]"),
    ("pd_design: every weight 0", "ValueError",
     _design(weights={"tracking": 0.0}), ValueError, r"at least one weight must be > 0"),
    ("design: gains without Kv", "ValueError naming the missing key",
     _gains_without_kv, ValueError, r"missing \['Kv'\]"),
    ("minimize: non-positive start", "ValueError: optimised in log space",
     lambda tmp: minimize(lambda p: p["x"].sum(), {"x": -jnp.ones(1)}), ValueError,
     r"finite and > 0"),
    ("minimize: patience 0", "ValueError naming patience",
     lambda tmp: minimize(lambda p: p["x"].sum(), {"x": jnp.ones(1)}, patience=0), ValueError,
     r"patience must be >= 1"),
]  # fmt: skip


@pytest.mark.parametrize(
    "action, error, pattern", [c[2:] for c in RAISES], ids=[c[0] for c in RAISES]
)
def test_bad_input_is_refused_naming_the_culprit(tmp_path, action, error, pattern):
    with pytest.raises(error, match=pattern):
        action(tmp_path)


CLI = [
    ("cli: --out an existing file", "one line, exit 2, no traceback",
     _cli("optimize", "--out", "TMP/f"), 2, r"--out '.*/f' is an existing file"),
    ("cli: reproduce --out an existing file", "one line, exit 2, before any section is computed",
     _cli("reproduce", "--out", "TMP/f"), 2, r"--out '.*/f' is an existing file"),
    ("cli: bad --set", "one line naming the key, exit 2",
     _cli("sweep", "--out", "TMP/run", "--set", "sweep.num=0"), 2, r"'sweep.num': must be >= 1"),
    ("cli: stability --tau -1", "one line naming --tau, exit 2",
     _cli("stability", "--out", "TMP/run", "--tau", "-1"), 2, r"--tau must be a finite delay"),
]  # fmt: skip


@pytest.mark.parametrize("action, code, pattern", [c[2:] for c in CLI], ids=[c[0] for c in CLI])
def test_cli_failure_is_one_line_and_an_exit_code(tmp_path, capsys, action, code, pattern):
    (tmp_path / "f").touch()
    rc, err = action(tmp_path, capsys)
    assert rc == code
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert re.search(pattern, err[0]), err


def test_stale_lock_of_a_killed_run_is_taken_over(tmp_path):
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=30)  # a pid that no longer runs
    run = tmp_path / "run"
    run.mkdir()
    (run / ".lock").write_text(f"{p.pid} {os.uname().nodename}\n")
    d = RunDir(run, "optimize", resolve())
    assert (run / ".lock").read_text().split()[0] == str(os.getpid())
    d.release()
    assert not (run / ".lock").exists()


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_result_files_get_the_mode_open_would_give(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        f = write_json_atomic(tmp_path / "metrics.json", {"a": 1.0})
    finally:
        os.umask(old)
    assert f.stat().st_mode & 0o777 == mode
    assert json.loads(f.read_text()) == {"a": 1.0}


def test_sweep_summary_skips_failed_simulations():
    taus = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    failed = np.array([False, False, True, True, True])
    tracking = np.array([[1.0, 3.0], [2.0, 2.0], [np.nan, 1.0], [5e30, 5e30], [np.nan, np.nan]])
    sw = {
        "stable": np.array([True, True, False, False, False]),
        "failed": failed,
        "tracking": tracking,
        "abscissa": np.array([-1.0, -0.5, 0.5, np.nan, 2.0]),
        "theorem1_horizon": np.array([3.0, 2.0, 1.0, np.nan, 0.5]),
    }
    m = sweep_summary(taus, sw, 0.15)
    assert (m["tracking_mean_min"], m["tracking_mean_max"]) == (2.0, 2.0)  # rows 0 and 1 only
    assert (m["abscissa_max"], m["theorem1_horizon_max"]) == (2.0, 3.0)
    assert m["failed_simulations"] == 3 and m["failed_delays"] == [0.2, 0.3, 0.4]
    text = sweep_finding("eq. (19)", m, 5)
    assert "nan" not in text and "over the 2 of 5 delays" in text and "3 failed" in text


def test_a_blow_up_before_overflow_is_a_failure_with_its_time():
    sol = solve_dde(_grow, jnp.ones(1), 0.0, 1.0, 1e-3, divergence_bound=1e8, throw=False)
    assert int(sol.result) == RESULTS.BOUND_EXCEEDED
    # x = exp(40 t) passes 1e8 at t = ln(1e8) / 40 = 0.4605 s (closed form), within a step
    assert abs(float(sol.divergence_time) - np.log(1e8) / 40) <= 1e-3 + 1e-9
    # finite up to the first state beyond the bound; NaN after it (test_probe_solver.py)
    kept = np.asarray(sol.ts) <= float(sol.divergence_time)
    assert np.all(np.isfinite(np.asarray(sol.xs)[kept]))
    with pytest.raises(Exception, match="beyond divergence_bound"):
        sol.raise_if_failed()
    free = solve_dde(_grow, jnp.ones(1), 0.0, 1.0, 1e-3)  # no bound: only non-finite counts
    assert int(free.result) == RESULTS.SUCCESSFUL


def test_readme_table_lists_these_cases():
    text = (Path(__file__).parent.parent / "README.md").read_text()
    section = text.split("### What happens when...", 1)[1].split("\n## ", 1)[0]
    rows = [r.split(" | ") for r in section.splitlines() if r.startswith("| ") and "---" not in r]
    listed = lambda f: {r[0].removeprefix("| ") for r in rows if r[-1].strip(" |") == f}  # noqa: E731
    assert len(rows) - 1 >= 80
    assert {c[0] for c in RAISES + CLI} <= listed("test_failures.py")
    import test_probe_inputs
    import test_probe_solver
    import test_probe_state
    import test_throw

    for module in (test_probe_inputs, test_probe_solver, test_probe_state, test_throw):
        cases = [getattr(module, t, []) for t in ("RAISES", "CLI", "STAGES", "CASES")]
        assert {c[0] for table in cases for c in table} <= listed(module.__name__ + ".py")


def test_racing_runs_on_one_directory_one_wins_the_others_are_told_it_is_in_use(tmp_path):
    """Eight claims at once on each of 10 fresh directories (threads of this process, so the
    winner's pid is alive): one claim succeeds, every other is refused as in use, never as 'not a
    jaxdelay run directory' (which is what the losers of such a race used to read)."""
    cfg = resolve()
    for i in range(10):
        path = tmp_path / f"run{i}"
        barrier = threading.Barrier(8)
        won, lost = [], []

        def claim(path=path, barrier=barrier, won=won, lost=lost):
            barrier.wait()
            try:
                won.append(RunDir(path, "optimize", cfg))
            except RunDirError as e:
                lost.append(str(e))

        threads = [threading.Thread(target=claim) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
        assert len(won) == 1 and len(lost) == 7, (won, lost)
        assert all("in use by another jaxdelay run" in m for m in lost), lost
        won[0].release()


def test_a_step_that_does_not_divide_the_span_is_shrunk_to_fit():
    """The adopted rule: dt > t1 - t0 is refused; a dt that does not divide the span becomes
    h = (t1 - t0) / ceil((t1 - t0) / dt) <= dt, reported in ``Solution.dt``."""
    sol = solve_dde(_decay, jnp.ones(1), 0.1, 1.0, 0.3)
    assert sol.dt == 0.25 and sol.ts.shape == (5,)


@pytest.mark.parametrize(
    "call",
    [
        "solve_dde(lambda t, x, xd, a: -xd, jnp.ones(1), 0.1, 1.0, 0.1)",
        "spectral_abscissa(-jnp.eye(2), 0.1 * jnp.eye(2), 0.1)",
    ],
    ids=["solve_dde", "spectral_abscissa"],
)
def test_float32_is_announced(call):
    """With x64 off the solver and the stability layer warn (as the model does); the warning is
    made an error, so that nothing is compiled."""
    script = (
        "import warnings; warnings.simplefilter('error')\n"
        "import jax.numpy as jnp\n"
        "from jaxdelay.solver import solve_dde\n"
        "from jaxdelay.stability import spectral_abscissa\n" + call
    )
    env = {**os.environ, "JAX_ENABLE_X64": "0", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                       timeout=120)  # fmt: skip
    assert r.returncode != 0 and "float64 is disabled" in r.stderr, r.stderr[-2000:]


def test_a_run_that_fails_midway_frees_its_directory(tmp_path, monkeypatch):
    """In a long-lived process (a notebook), a failed run must not keep its directory locked."""
    from jaxdelay.app.commands import optimize

    def fail(*args):
        raise RuntimeError("boom")

    monkeypatch.setattr(optimize, "compute", fail)  # called right after the claim
    with pytest.raises(RuntimeError, match="boom"):
        optimize.run(resolve(), tmp_path / "run")
    assert (tmp_path / "run" / "config.toml").exists()
    assert not (tmp_path / "run" / ".lock").exists()
    RunDir(tmp_path / "run", "optimize", resolve()).release()  # the rerun may claim it
