"""Failures are loud by default (issue 21, item 5): ``solve_dde`` and ``simulate`` raise
:class:`~jaxdelay.SolverFailedError` on ``MAX_STEPS_REACHED``, ``DIVERGED`` and
``BOUND_EXCEEDED`` (``throw=True``, as diffrax's), eagerly and under ``jit``, ``vmap`` and
``grad``; ``throw=False`` returns the flagged result. Each case is a row of the README table.

The solves are scalar DDEs with closed forms: ``x' = -x(t - tau)`` (three steps of at most
``tau = 0.01`` cannot reach ``t1 = 1``), ``x' = 40 x`` (passes the bound 1e8 at ``ln(1e8) / 40``)
and ``x' = x^2`` (``1 / (1 - t)``, infinite at ``t = 1``); one small simulate of a one-joint slide.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdelay.solver import RESULTS, SolverFailedError, solve_dde

sys.path.insert(0, str(Path(__file__).parent))

BOUND = 1e8
T_BOUND = np.log(BOUND) / 40.0  # 0.4605 s


def _decay(t, x, xd, args):
    return -args * xd


def _grow(t, x, xd, args):
    return 40.0 * x


def _blow_up(t, x, xd, args):
    return x * xd  # tau = 0: x' = x^2


def _rate(t, x, xd, args):
    return args * x  # exp(args t)


#: (id, what the user sees, solve_dde arguments, flag, words of the message)
CASES = [
    ("solve_dde: max_steps reached", "SolverFailedError: the flag, the time reached, raise "
     "max_steps or loosen rtol, or throw=False",
     dict(vector_field=_decay, tau=0.01, t1=1.0, args=1.0, max_steps=3,
          saveat=jnp.array([0.0, 0.5, 1.0])),
     RESULTS.MAX_STEPS_REACHED,
     [r"solve_dde failed: max_steps reached before t1", r"stopped at t = ([\d.e-]+) of t1 = 1 ",
      r"max_steps = 3", r"raise max_steps, loosen rtol", r"throw=False"]),
    ("solve_dde: state beyond divergence_bound", "SolverFailedError: the flag, the divergence "
     "time, what to check, or throw=False",
     dict(vector_field=_grow, tau=0.0, t1=1.0, dt=1e-3, divergence_bound=BOUND),
     RESULTS.BOUND_EXCEEDED,
     [r"diverged \(state beyond divergence_bound\)", r"first diverged state is at t = 0\.46",
      r"stable at this delay", r"throw=False"]),
    ("solve_dde: non-finite state", "SolverFailedError: the flag, the divergence time, what to "
     "check, or throw=False",
     dict(vector_field=_blow_up, tau=0.0, t1=1.5, dt=1e-3),
     RESULTS.DIVERGED,
     [r"diverged \(non-finite state\)", r"first diverged state is at t = (0\.9\d*|1(\.0\d*)?) ",
      r"every output after it is NaN", r"throw=False"]),
]  # fmt: skip

IDS = [c[0] for c in CASES]


def _run(kw, **extra):
    kw = {**kw, **extra}
    vf, history = kw.pop("vector_field"), kw.pop("history", jnp.ones(1))
    return solve_dde(vf, history, kw.pop("tau"), kw.pop("t1"), **kw)


@pytest.mark.parametrize("kw, flag, words", [c[2:] for c in CASES], ids=IDS)
def test_a_failed_solve_raises_by_default_naming_flag_time_and_remedy(kw, flag, words):
    with pytest.raises(SolverFailedError) as info:
        _run(kw)
    text = str(info.value)
    assert RESULTS.describe(int(flag)) in text
    for w in words:
        assert re.search(w, text), (w, text)
    if flag == RESULTS.MAX_STEPS_REACHED:  # three steps of at most tau = 0.01
        assert 0.0 < float(re.search(words[1], text).group(1)) <= 0.03 + 1e-12, text


@pytest.mark.parametrize("kw, flag, words", [c[2:] for c in CASES], ids=IDS)
def test_throw_false_returns_the_flagged_result(kw, flag, words):
    sol = _run(kw, throw=False)
    assert int(sol.result) & flag
    if flag != RESULTS.MAX_STEPS_REACHED:
        assert np.isfinite(float(sol.divergence_time))


@pytest.mark.parametrize("kw, flag, words", [c[2:] for c in CASES], ids=IDS)
def test_under_jit_a_failure_raises_from_the_compiled_call(kw, flag, words):
    run = jax.jit(lambda: _run(kw).xs)
    with pytest.raises(Exception, match=words[0]) as info:
        jax.block_until_ready(run())
    assert "throw=False" in str(info.value)


def test_under_equinox_filter_jit_too():
    kw = CASES[1][2]
    with pytest.raises(Exception, match="beyond divergence_bound"):
        jax.block_until_ready(eqx.filter_jit(lambda: _run(kw).xs)())


def test_a_successful_solve_is_returned_unchanged():
    """The bound case's solve (compiled once) from 1e-12: exp(40) 1e-12 = 2.4e5 < 1e8."""
    kw = dict(CASES[1][2])
    kw["vector_field"], kw["history"] = _grow, jnp.full(1, 1e-12)
    loud, quiet = _run(kw), _run(kw, throw=False)
    assert int(loud.result) == 0
    np.testing.assert_array_equal(np.asarray(loud.xs), np.asarray(quiet.xs))


def test_vmap_raises_if_any_member_fails_and_throw_false_gives_each_members_flags():
    """x' = a x: a = -1 decays, a = 40 passes the bound at 0.46 s."""

    def one(a, throw):
        return solve_dde(_rate, jnp.ones(1), 0.1, 1.0, 1e-2, args=a, divergence_bound=BOUND,
                         throw=throw)  # fmt: skip

    gains = jnp.array([-1.0, 40.0, -1.0])
    sols = jax.jit(jax.vmap(lambda a: one(a, False)))(gains)
    np.testing.assert_array_equal(np.asarray(sols.result), [0, RESULTS.BOUND_EXCEEDED, 0])
    assert np.isfinite(np.asarray(sols.xs[0])).all() and np.isnan(np.asarray(sols.xs[1, -1])).all()
    loud = jax.jit(jax.vmap(lambda a: one(a, True).xs))
    with pytest.raises(Exception, match=r"batch member 1; 1 of 3 failed"):
        jax.block_until_ready(loud(gains))
    assert np.isfinite(np.asarray(loud(jnp.array([-1.0, -2.0, -0.5])))).all()


def test_derivatives_pass_through_the_check():
    """x' = -a x(t - 0.3), x = 1 before 0, by the method of steps: x(1) = 1 - a + 0.49 a^2 / 2
    - 0.064 a^3 / 6 + 0.0001 a^4 / 24, so dx(1)/da at a = 1 is -0.541983... Forward mode (the
    check's custom_jvp; reverse mode transposes the same identity, and costs 3x the compile)."""

    def x1(a):
        return solve_dde(_decay, jnp.ones(1), 0.3, 1.0, 0.01, args=a).xs[-1, 0]

    tangent = jax.jit(lambda a: jax.jvp(x1, (a,), (jnp.ones_like(a),))[1])(1.0)
    exact = -1.0 + 0.49 - 3 * 0.064 / 6 + 4 * 0.0001 / 24
    assert float(tangent) == pytest.approx(exact, abs=1e-7)


def test_simulate_raises_by_default_and_returns_the_flags_with_throw_false():
    """A start beyond the loop's divergence bound (1e8): flagged at t = 0 on the fixed grid."""
    from _plants import slide

    from jaxdelay.control import DelayedPD
    from jaxdelay.loop.closed_loop import simulate
    from jaxdelay.reference import JointStep

    plant = slide()
    pd = DelayedPD(5.0 * plant.motors.back_emf_gain(), jnp.zeros(1))
    args = (plant, pd, JointStep([0.0], [0.0], 0.1), 0.02, 0.05, 0.01)
    kw = dict(x0=jnp.array([1e9, 0.0]), method="rk4")
    words = r"simulate failed: diverged \(state beyond divergence_bound\).* at t = 0 \(t1 = 0\.05\)"
    with pytest.raises(SolverFailedError, match=words):
        simulate(*args, **kw)
    bad = simulate(*args, **kw, throw=False)
    assert int(bad.result) == RESULTS.BOUND_EXCEEDED and np.isnan(np.asarray(bad.q[1:])).all()


def test_throw_must_be_a_bool():
    with pytest.raises(ValueError, match="throw must be True or False"):
        solve_dde(_decay, jnp.ones(1), 0.1, 1.0, 0.1, args=1.0, throw="no")
