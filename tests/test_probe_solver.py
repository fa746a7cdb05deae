"""What happens when... (reliability round 2, the solver's part): outputs after a failure, delays
beyond the horizon, step counts and memory. Each case is a row of the README table.

Every case states what the user sees and checks it. The solves are scalar DDEs with closed forms
(``x' = 40 x`` passes the bound 1e8 at ``ln(1e8) / 40``; ``x' = -x(t - tau)`` is ``1 - t`` while
``t < tau``); one small simulate of a one-joint slide shows the voltages. The memory refusals
happen on the host before anything is compiled, so they cost nothing; the command-line ones stop
before the run directory is made.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.app import cli
from jaxdelay.app.commands.common import Problem, check_memory
from jaxdelay.app.config import ConfigError, parse_override, resolve
from jaxdelay.solver import RESULTS, solve_dde
from jaxdelay.solver.memory import ENV_VAR, MAX_FIXED_STEPS, memory_limit

sys.path.insert(0, str(Path(__file__).parent))

BOUND = 1e8
T_BOUND = np.log(BOUND) / 40.0  # where exp(40 t) passes the bound: 0.4605 s


def _decay(t, x, xd, args):
    return -xd


def _grow(t, x, xd, args):
    return 40.0 * x  # x(t) = exp(40 t): 2e17 at t = 1, finite all along


def _blow_up(t, x, xd, args):
    return x * xd  # tau = 0: x' = x^2, x = 1 / (1 - t), infinite at t = 1


def _cli(*argv):
    """The CLI in-process: (exit code, stderr lines)."""

    def run(tmp, capsys):
        rc = cli.main([a.replace("TMP", str(tmp)) for a in argv])
        return rc, capsys.readouterr().err.strip().splitlines()

    return run


# --- outputs after a failure ---------------------------------------------------------------


def test_saveat_times_never_reached_are_nan():
    """Three steps of at most tau = 0.01 reach t <= 0.03: the saved times after the last
    accepted step are NaN (they held the last step's cubic extrapolated, finite numbers that
    read as data); x(t0) and the flag stay."""
    ts = jnp.array([0.0, 0.25, 0.5, 1.0])
    sol = solve_dde(_decay, jnp.ones(1), 0.01, 1.0, saveat=ts, max_steps=3, throw=False)
    assert int(sol.result) == RESULTS.MAX_STEPS_REACHED
    xs = np.asarray(sol.xs[:, 0])
    assert xs[0] == 1.0 and np.all(np.isnan(xs[1:]))
    assert float(sol.divergence_time) == np.inf


def test_an_unstable_adaptive_run_stopped_by_max_steps_shows_nothing_beyond_its_last_step():
    """The probe's 6e9 'against a bound of 1e8' with MAX_STEPS_REACHED was the cubic of the last
    accepted step extrapolated to later saveat times: now NaN, and every finite output is an
    accepted state or lies between two."""
    ts = jnp.linspace(0.0, 1.0, 201)
    sol = solve_dde(_grow, jnp.ones(1), 0.1, 1.0, saveat=ts, max_steps=20, divergence_bound=BOUND,
                    throw=False)  # fmt: skip
    assert int(sol.result) == RESULTS.MAX_STEPS_REACHED and float(sol.divergence_time) == np.inf
    xs, t = np.asarray(sol.xs[:, 0]), np.asarray(ts)
    last = int(sol.num_steps) - 1
    t_final = float(sol.dense.t_start[last] + sol.dense.h[last])
    assert 0.0 < t_final < 1.0
    assert np.all(np.isfinite(xs[t <= t_final])) and np.all(np.isnan(xs[t > t_final]))
    assert np.max(xs[t <= t_final]) <= float(sol.dense.x1[last, 0]) * (1 + 1e-12)


def test_adaptive_divergence_is_flagged_with_its_time_and_nothing_after_it():
    """x = exp(40 t) passes 1e8 at 0.4605 s: BOUND_EXCEEDED at the end of the first accepted
    step beyond it (as on the fixed grid), that state kept, every later saved time NaN."""
    ts = jnp.linspace(0.0, 1.0, 101)
    sol = solve_dde(_grow, jnp.ones(1), 0.1, 1.0, saveat=ts, divergence_bound=BOUND, throw=False)
    assert int(sol.result) == RESULTS.BOUND_EXCEEDED
    t_div = float(sol.divergence_time)
    assert T_BOUND <= t_div < T_BOUND + 0.05
    xs, t = np.asarray(sol.xs[:, 0]), np.asarray(ts)
    assert np.all(np.isfinite(xs[t <= t_div])) and np.all(np.isnan(xs[t > t_div]))
    steps = np.asarray(sol.dense.t_start[: int(sol.num_steps)] + sol.dense.h[: int(sol.num_steps)])
    assert np.isclose(steps[-1], t_div)  # the end of the last accepted step
    with pytest.raises(Exception, match="beyond divergence_bound"):
        sol.raise_if_failed()


def test_fixed_step_divergence_keeps_the_diverged_state_and_fills_nan_after_it():
    """Fixed steps integrate the whole grid; after the first state beyond the bound they used to
    return the blow-up's arithmetic (finite up to 2e17 here, then inf): now NaN, as adaptive."""
    sol = solve_dde(_grow, jnp.ones(1), 0.0, 1.0, 1e-3, divergence_bound=BOUND, throw=False)
    assert int(sol.result) == RESULTS.BOUND_EXCEEDED
    t_div = float(sol.divergence_time)
    assert abs(t_div - T_BOUND) <= 1e-3 + 1e-9
    xs, t = np.asarray(sol.xs[:, 0]), np.asarray(sol.ts)
    assert np.all(np.isfinite(xs[t <= t_div])) and xs[t == t_div][0] > BOUND
    assert np.all(np.isnan(xs[t > t_div]))


def test_fixed_step_overflow_is_diverged_at_the_first_non_finite_state():
    """x' = x^2 from 1 overflows before t = 1: DIVERGED at the first non-finite grid state, and
    NaN (not inf, not a mix) after it."""
    sol = solve_dde(_blow_up, jnp.ones(1), 0.0, 1.5, 1e-3, throw=False)
    assert int(sol.result) & RESULTS.DIVERGED
    t_div = float(sol.divergence_time)
    xs, t = np.asarray(sol.xs[:, 0]), np.asarray(sol.ts)
    assert 0.9 < t_div < 1.1
    assert np.all(np.isfinite(xs[t < t_div])) and not np.isfinite(xs[t == t_div][0])
    assert np.all(np.isnan(xs[t > t_div]))


def test_a_start_beyond_the_bound_is_flagged_at_t0_on_both_paths():
    for dt in (None, 0.1):
        sol = solve_dde(_decay, jnp.full(1, 1e9), 0.1, 1.0, dt, divergence_bound=BOUND, throw=False)
        assert int(sol.result) & RESULTS.BOUND_EXCEEDED, dt
        assert float(sol.divergence_time) == 0.0, dt


def test_simulate_after_max_steps_has_nan_states_and_voltages_but_its_references():
    """The voltages are recomputed from the saved states; a PD's reads only the delayed state,
    so without care it looked like data at times never reached."""
    from _plants import slide

    from jaxdelay.control import DelayedPD
    from jaxdelay.loop.closed_loop import simulate
    from jaxdelay.reference import JointStep

    plant = slide()
    pd = DelayedPD(5.0 * plant.motors.back_emf_gain(), jnp.zeros(1))
    ref = JointStep([0.0], [0.0], 0.1)
    x0 = jnp.array([0.01, 0.0])  # off the reference: the loop moves from t = 0
    short = simulate(plant, pd, ref, 0.2, 0.5, x0=x0, saveat=jnp.array([0.25, 0.5]), max_steps=3,
                     throw=False)  # fmt: skip
    assert int(short.result) == RESULTS.MAX_STEPS_REACHED
    for field in (short.q, short.qd, short.u):
        assert np.all(np.isnan(np.asarray(field)))
    assert np.all(np.isfinite(np.asarray(short.q_ref)))


# --- delays, step counts and memory ---------------------------------------------------------


def test_a_delay_far_beyond_the_horizon_needs_only_the_horizon_of_history():
    """tau = 1e9 with t1 = 0.3 once asked for a 48 TB ring buffer: every t - tau is before t0,
    so the delayed state is the history all along (x' = -1: x = 1 - t), and the buffer is the
    span's. The same holds for a traced tau under max_delay = 1e9 (a vmapped sweep)."""
    sol = solve_dde(_decay, jnp.ones(1), 1e9, 0.3, 0.004)
    assert int(sol.result) == RESULTS.SUCCESSFUL
    np.testing.assert_allclose(np.asarray(sol.xs[:, 0]), 1.0 - np.asarray(sol.ts), atol=1e-12)
    sweep = jax.vmap(lambda tau: solve_dde(_decay, jnp.ones(1), tau, 0.3, 0.004, max_delay=1e9))
    sols = sweep(jnp.array([0.1, 1e9]))
    np.testing.assert_allclose(np.asarray(sols.xs[1]), np.asarray(sol.xs), atol=1e-12)
    # tau = 0.1 by the method of steps: 1 - t + (t - 0.1)^2 / 2 - (t - 0.2)^3 / 6 at t = 0.3
    assert float(sols.xs[0, -1, 0]) == pytest.approx(1 - 0.3 + 0.02 - 0.001 / 6, abs=1e-9)


def test_a_dt_whose_step_count_overflows_is_refused_naming_dt_and_the_count():
    with pytest.raises(ValueError, match=rf"dt = 1e-12 gives .* = 300000000000 steps.*"
                       rf"at most {MAX_FIXED_STEPS}"):  # fmt: skip
        solve_dde(_decay, jnp.ones(1), 0.1, 0.3, 1e-12)


def test_a_solve_beyond_the_memory_bound_is_refused_before_compiling(monkeypatch):
    monkeypatch.setenv(ENV_VAR, "1M")
    pattern = (
        r"solve_dde with t1 - t0 = 100 and dt = 0.001 \(100000 steps.*needs about 2.4 MB.*"
        rf"more than the memory limit 1.05 MB \({ENV_VAR}=1M\)"
    )
    with pytest.raises(ValueError, match=pattern):
        solve_dde(_decay, jnp.ones(1), 0.1, 100.0, 0.001)
    monkeypatch.setenv(ENV_VAR, "1G")
    with pytest.raises(ValueError, match=r"max_steps = 10000000000 .*needs about 640 GB"):
        solve_dde(_decay, jnp.ones(1), 0.1, 1.0, max_steps=10**10)


def test_simulate_counts_its_own_arrays_in_the_bound(monkeypatch):
    from _plants import slide

    from jaxdelay.control import DelayedPD
    from jaxdelay.loop.closed_loop import simulate
    from jaxdelay.reference import JointStep

    monkeypatch.setenv(ENV_VAR, "64M")
    plant = slide()
    pd = DelayedPD(plant.motors.back_emf_gain(), jnp.zeros(1))
    with pytest.raises(ValueError, match=r"simulate with t1 = 10000 and dt = 0.001 \(10000000"):
        simulate(plant, pd, JointStep([0.0], [0.01], 0.1), 0.1, 1e4, 1e-3, x0=jnp.zeros(2))


@pytest.mark.parametrize("text", ["lots", "-1G", "0"])
def test_a_malformed_memory_limit_is_named(monkeypatch, text):
    monkeypatch.setenv(ENV_VAR, text)
    with pytest.raises(ValueError, match=rf"{ENV_VAR}='{re.escape(text)}': expected a number"):
        memory_limit()


def test_the_memory_limit_defaults_to_half_the_memory_and_reads_suffixes(monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    limit, source = memory_limit()
    assert limit > 0 and "half the" in source and ENV_VAR in source
    monkeypatch.setenv(ENV_VAR, "8G")
    assert memory_limit()[0] == 8 * 1024**3
    monkeypatch.setenv(ENV_VAR, "inf")
    assert memory_limit()[0] == np.inf


# --- the command line: refused before any work, nothing written -----------------------------

CLI = [
    ("cli: [problem] t1 = 1e6", "one line naming problem.t1 and problem.dt, the estimate and the "
     "limit, exit 2, before the run directory is made",
     _cli("optimize", "--out", "TMP/run", "--set", "problem.t1=1e6"), 2,
     r"config keys 'problem.t1', 'problem.dt', 'problem.tau': the training simulation "
     r"\(250000000 steps of 0.004 s over 1e\+06 s, state size 10, reverse mode\) needs about "
     r"[\d.]+ GB .*more than the memory limit 17.2 GB \(JAXDELAY_MEMORY_LIMIT=16G\)"),
    ("cli: problem.dt = 1e-12", "one line naming problem.dt and the step count, exit 2",
     _cli("optimize", "--out", "TMP/run", "--set", "problem.dt=1e-12"), 2,
     r"'problem.dt'.*2000000000000 steps"),
    ("cli: a sweep chunk too large for memory", "one line naming sweep.chunk, the batch and the "
     "estimate, exit 2",
     _cli("sweep", "--out", "TMP/run", "--set", "sweep.t1=2000", "--set", "sweep.chunk=256"), 2,
     r"'sweep.chunk'.*the delay sweep \(1000000 steps.* x 256 runs\)"),
    ("cli: compare on a reference whose horizon is too long at eval_dt", "one line naming "
     "problem.eval_dt and compare.references, exit 2",
     _cli("compare", "--out", "TMP/run", "--set", "problem.eval_dt=1e-7"), 2,
     r"'problem.eval_dt', 'compare.references'.*evaluation on 'step'"),
]  # fmt: skip


@pytest.mark.parametrize("action, code, pattern", [c[2:] for c in CLI], ids=[c[0] for c in CLI])
def test_cli_refuses_a_run_too_large_before_any_work(tmp_path, capsys, monkeypatch, action, code,
                                                     pattern):  # fmt: skip
    monkeypatch.setenv(ENV_VAR, "16G")  # the same bound on every machine
    rc, err = action(tmp_path, capsys)
    assert rc == code
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert re.search(pattern, err[0]), err
    assert not (tmp_path / "run").exists()  # no config.toml left behind: nothing at all


def test_cli_delay_beyond_the_horizon_passes_the_memory_check(monkeypatch):
    """tau = 1e9 with t1 = 0.3 needs 0.3 s of history, not 1e9 s: the check passes under a bound
    of 64 MB, which the uncapped buffer (1e9 / 0.004 grid points) would exceed a million-fold."""
    monkeypatch.setenv(ENV_VAR, "64M")
    sets = ["problem.tau=1e9", "problem.t1=0.3", "problem.eval_dt=0.001"]
    check_memory(Problem.of(resolve(None, [parse_override(s) for s in sets])), "optimize")
    big = resolve(None, [parse_override("problem.t1=200")])
    with pytest.raises(ConfigError, match=r"the evaluation .*x 2 runs"):
        check_memory(Problem.of(big), "optimize")
