"""Exact resume: a `jaxdelay optimize` run killed (SIGKILL) right after a checkpoint taken during
an early-stopping plateau, then rerun, ends with every metric equal to an uninterrupted run's.

The truth is the uninterrupted run of the same configuration (an independent process); before the
early-stopping counter was stored in the checkpoint, the resumed run restarted the counter at 0,
took more steps and ended with other gains.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.optimize import checkpoint_info, minimize

# short horizon, coarse steps, a coarse spectrum: about 15 s per run once compiled. With this
# configuration the loss plateaus over steps 30-34 and the run converges at step 34 (patience 5).
ARGS = [
    "--steps", "40",
    "--set", "problem.t1=0.3", "--set", "problem.dt=0.01", "--set", "problem.eval_dt=0.01",
    "--set", "objective.N=8",
    "--set", "optimize.patience=5", "--set", "optimize.checkpoint_every=5",
]  # fmt: skip
TIMEOUT = 240


def _cli(out):
    return [sys.executable, "-m", "jaxdelay.app.cli", "optimize", "--out", str(out), *ARGS]


@pytest.fixture(scope="module")
def xla_cache(tmp_path_factory):
    """A persistent compilation cache shared by this file's runs: after the first run, the
    others load the compiled loss step and evaluation instead of compiling them again."""
    return tmp_path_factory.mktemp("xla-cache")


def _env(cache):
    return {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": str(cache)}


def _run(out, env):
    old = os.umask(0o022)  # inherited by the child (a preexec_fn would fork a threaded process)
    try:
        r = subprocess.run(_cli(out), env=env, capture_output=True, text=True, timeout=TIMEOUT)
    finally:
        os.umask(old)
    assert r.returncode == 0, r.stderr[-3000:]


def _kill_after_checkpoint(out, env, step: int) -> dict:
    """Start a run, freeze it (SIGSTOP) whenever its checkpoint changes, and SIGKILL it as soon as
    the checkpoint holds ``step``; return that checkpoint's header."""
    ckpt = out / "optimizer.ckpt"
    p = subprocess.Popen(_cli(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seen, deadline = None, time.monotonic() + TIMEOUT
    try:
        while time.monotonic() < deadline:
            if p.poll() is not None:
                pytest.fail(f"run ended (rc {p.returncode}) before its step-{step} checkpoint")
            stamp = ckpt.stat().st_mtime_ns if ckpt.exists() else None
            if stamp is not None and stamp != seen:
                p.send_signal(signal.SIGSTOP)
                seen, info = stamp, checkpoint_info(ckpt)
                if info["step"] == step:
                    p.kill()
                    p.wait(timeout=30)
                    return info
                p.send_signal(signal.SIGCONT)
            time.sleep(0.005)
        pytest.fail(f"no step-{step} checkpoint within {TIMEOUT} s")
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)


def _flatten(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_sigkilled_run_resumed_during_a_plateau_equals_the_uninterrupted_run(xla_cache, tmp_path):
    env = _env(xla_cache)
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    _run(whole, env)
    ref = json.loads((whole / "metrics.json").read_text())
    steps = ref["optimizer"]["steps"]
    assert ref["optimizer"]["stopped"] == "converged" and steps < 40, ref["optimizer"]
    # the last checkpoint before the uninterrupted run stopped, inside its final plateau
    kill_at = (steps - 1) // 5 * 5

    info = _kill_after_checkpoint(cut, env, kill_at)
    assert info["stopped"] is None and info["since_best"] > 0, info  # killed during a plateau
    assert not (cut / "metrics.json").exists()
    _run(cut, env)

    got = json.loads((cut / "metrics.json").read_text())
    a, b = _flatten(ref), _flatten(got)
    assert a.keys() == b.keys()
    differ = [k for k in a if k != "optimizer.seconds" and a[k] != b[k]]
    assert not differ, {k: (a[k], b[k]) for k in differ}
    # the wall time is summed over both sessions, not only the one after the resume
    assert got["optimizer"]["seconds"] > info["seconds"] > 0
    # under umask 0022 every file of a run is readable by all (mkstemp alone gives 0600)
    modes = {str(f.relative_to(cut)): oct(f.stat().st_mode & 0o777) for f in cut.rglob("*")
             if f.is_file()}  # fmt: skip
    assert "optimizer.ckpt" in modes and "stages/optimize.npz" in modes
    assert set(modes.values()) == {"0o644"}, modes
    assert not (cut / ".lock").exists()
    with np.load(whole / "arrays.npz") as x, np.load(cut / "arrays.npz") as y:
        assert x.files == y.files
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def _loss(p):
    # log-parametrised minimum at p = 2 (a closed form); the iterates pass it and come back
    return jnp.sum((jnp.log(p["x"]) - jnp.log(2.0)) ** 2)


def test_rerunning_a_finished_checkpoint_takes_no_further_step(tmp_path):
    ckpt = tmp_path / "opt.ckpt"
    first = minimize(_loss, {"x": jnp.ones(2)}, max_steps=300, patience=5, rtol=1e-2,
                     learning_rate=0.1, checkpoint=ckpt, progress=False)  # fmt: skip
    assert first.stopped == "converged" and first.steps < 300
    np.testing.assert_allclose(first.params["x"], 2.0, rtol=0.05)
    traced = []

    def counting_loss(p):
        traced.append(1)
        return _loss(p)

    again = minimize(counting_loss, {"x": jnp.ones(2)}, max_steps=300, patience=5, rtol=1e-2,
                     learning_rate=0.1, checkpoint=ckpt, progress=False)  # fmt: skip
    assert not traced  # not a single step compiled, let alone taken
    assert (again.steps, again.stopped, again.best_loss) == (first.steps, first.stopped,
                                                              first.best_loss)  # fmt: skip
    np.testing.assert_array_equal(again.losses, first.losses)
    np.testing.assert_array_equal(again.params["x"], first.params["x"])
    assert again.seconds == pytest.approx(first.seconds)


def test_truncated_checkpoint_is_named(tmp_path):
    ckpt = tmp_path / "opt.ckpt"
    minimize(_loss, {"x": jnp.ones(2)}, max_steps=3, checkpoint=ckpt, progress=False)
    data = ckpt.read_bytes()
    for cut in (20, len(data) - 10):
        ckpt.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=r"opt\.ckpt.*truncated"):
            minimize(_loss, {"x": jnp.ones(2)}, max_steps=3, checkpoint=ckpt, progress=False)


def test_ctrl_c_is_one_line_keeps_the_checkpoint_and_exits_130(xla_cache, tmp_path):
    """SIGINT to a real `jaxdelay optimize` once its first checkpoint exists (the same loss as
    above, so that the compiled step comes from the shared cache)."""
    out = tmp_path / "run"
    args = [*ARGS, "--set", "optimize.checkpoint_every=1"]  # the last --set wins
    p = subprocess.Popen(
        [sys.executable, "-m", "jaxdelay.app.cli", "optimize", "--out", str(out), *args],
        env=_env(xla_cache), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + TIMEOUT
    try:
        while not (out / "optimizer.ckpt").exists():
            assert p.poll() is None, p.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "no checkpoint within 240 s"
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)
    assert p.returncode == 130, err[-2000:]
    last = [line for line in err.replace("\r", "\n").splitlines() if line.strip()]
    assert "Traceback" not in err and "interrupted (Ctrl-C)" in last[-1], err[-2000:]
    info = checkpoint_info(out / "optimizer.ckpt")  # the finished steps are kept
    assert info["step"] >= 1 and info["stopped"] is None
    assert not (out / ".lock").exists()  # the directory is free for the rerun
