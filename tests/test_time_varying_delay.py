"""Time-varying delays ``tau(t)`` (jaxdelay.solver.delays) in solve_dde and simulate.

Truths: ``x' = a x + b x(t - tau(t))`` with a constant past, solved segment by segment in closed
form by the method of steps (independent of the solver: exponential-polynomial algebra on the
host) for a piecewise-constant delay and for a sample-and-hold delay; jitcdde with the same
sinusoidal delay; and the typed constant delay against the float path, bit for bit.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import Polynomial

import jaxdelay as jd
from jaxdelay.solver import (
    ConstantDelay,
    PiecewiseConstantDelay,
    SampleAndHold,
    SmoothDelay,
    solve_dde,
)
from jaxdelay.solver.delays import breakpoint_schedule, pad_schedule

A, B = -0.5, -1.2  # x' = A x + B x(t - tau(t)), x = 1 for t <= 0 (oscillatory, decaying)
T1 = 4.0
SAVE = np.linspace(0.0, T1, 81)


def vf(t, x, xd, args):
    return A * x + B * xd


X0 = jnp.ones(1)


def piecewise_closed_form(times, values, t1, a, b, sample):
    """Method of steps in closed form for ``x' = a x + b x(t - tau(t))``, ``x = 1`` for
    ``t <= 0``, with ``tau = values[i]`` on ``[times[i-1], times[i])``.

    Segments: the closure of ``{0, t1, switching times}`` under ``p -> p + v`` (each piece's
    delay ``v``, kept when ``p + v`` lies on that piece), so that on each segment the delay is
    one ``v`` and ``t - v`` stays in one earlier segment (or the past). On every segment
    ``x(t) = exp(a t) P(t) + K`` (``P`` a polynomial, ``K`` a constant; the past is ``P = 0``,
    ``K = 1``), since ``x(t) = e^{a (t - p)} x(p) + b int_p^t e^{a (t - s)} x(s - v) ds`` keeps
    that form. Returns ``x`` at ``sample``.
    """
    times, values = np.asarray(times, float), np.asarray(values, float)
    lo = np.concatenate([[-np.inf], times])
    hi = np.concatenate([times, [np.inf]])

    def tau(t):
        return values[np.searchsorted(times, t, side="right")]

    points = {0.0, t1, *[s for s in times if 0.0 < s < t1]}
    frontier = sorted(points)
    while frontier:
        new = []
        for p in frontier:
            for v, l_, h_ in zip(values, lo, hi):
                q = p + v
                if l_ <= q < h_ and q < t1 and all(abs(q - r) > 1e-12 for r in points):
                    points.add(q)
                    new.append(q)
        frontier = new
    bounds = np.asarray(sorted(points))
    segs = []  # (start, end, P, K)

    def locate(s):
        if s <= 0.0:
            return None
        return segs[int(np.searchsorted(bounds, s, side="right")) - 1]

    x_p = 1.0
    for p, q in zip(bounds[:-1], bounds[1:]):
        v = tau(0.5 * (p + q))
        src = locate(0.5 * (p + q) - v)
        p_src, k_src = (Polynomial([0.0]), 1.0) if src is None else (src[2], src[3])
        r = p_src(Polynomial([-v, 1.0])).integ()  # antiderivative of P_src(s - v) in s
        const = (
            math.exp(-a * p) * x_p - b * math.exp(-a * v) * r(p) + b * k_src * math.exp(-a * p) / a
        )
        poly = Polynomial([const]) + b * math.exp(-a * v) * r
        k = -b * k_src / a
        segs.append((p, q, poly, k))
        x_p = math.exp(a * q) * poly(q) + k
    out = []
    for s in sample:
        if s <= 0.0:
            out.append(1.0)
            continue
        i = min(int(np.searchsorted(bounds, s, side="right")) - 1, len(segs) - 1)
        _, _, poly, k = segs[i]
        out.append(math.exp(a * s) * poly(s) + k)
    return np.asarray(out)


def sample_and_hold_closed_form(tau0, h, a, b, sample):
    """``x' = a x + b x(k h - tau0)`` on ``[k h, (k+1) h)``, ``x = 1`` for ``t <= 0``: on each hold
    interval the delayed term is a constant ``c``, so ``x(t) = e^{a s} x(k h) + b c (e^{a s} - 1)
    / a`` with ``s = t - k h`` (recursively: ``c`` is ``x`` at an earlier time)."""
    cache = {}

    def x_at_sample(k):
        if k <= 0:
            return 1.0
        if k not in cache:
            cache[k] = x(k * h, k - 1)  # the end of hold interval k - 1
        return cache[k]

    def x(t, k=None):
        if t <= 0.0:
            return 1.0
        k = math.floor(t / h) if k is None else k
        s = t - k * h
        c = x(k * h - tau0)
        return math.exp(a * s) * x_at_sample(k) + b * c * (math.exp(a * s) - 1.0) / a

    return np.asarray([x(s) for s in sample])


PC_TIMES = (0.8, 1.7, 2.9)
PC_VALUES = (0.6, 0.35, 0.9, 0.5)  # up, down and up again: t - tau(t) jumps both ways


def test_piecewise_constant_delay_matches_method_of_steps_closed_form():
    delay = PiecewiseConstantDelay(PC_TIMES, PC_VALUES)
    sol = solve_dde(vf, X0, delay, T1, rtol=1e-10, atol=1e-12, saveat=jnp.asarray(SAVE))
    truth = piecewise_closed_form(PC_TIMES, PC_VALUES, T1, A, B, SAVE)
    assert np.max(np.abs(np.asarray(sol.xs[:, 0]) - truth)) < 1e-8
    # the solution is not trivial: the delay's jumps move it by far more than the tolerance
    const = piecewise_closed_form((), (0.6,), T1, A, B, SAVE)
    assert np.max(np.abs(truth - const)) > 0.05
    np.testing.assert_allclose(sol.tau, [delay(jnp.asarray(s)) for s in SAVE])


def test_sample_and_hold_matches_closed_form():
    tau0, h = 0.3, 0.25
    sol = solve_dde(vf, X0, SampleAndHold(tau0, h), T1, rtol=1e-10, atol=1e-12,
                    saveat=jnp.asarray(SAVE))  # fmt: skip
    truth = sample_and_hold_closed_form(tau0, h, A, B, SAVE)
    assert np.max(np.abs(np.asarray(sol.xs[:, 0]) - truth)) < 1e-8


def test_typed_constant_delay_is_the_float_path_bit_for_bit():
    for dt in (None, 0.05):
        ref = solve_dde(vf, X0, 0.7, T1, dt)
        typed = solve_dde(vf, X0, ConstantDelay(0.7), T1, dt)
        np.testing.assert_array_equal(np.asarray(typed.xs), np.asarray(ref.xs))
        np.testing.assert_array_equal(np.asarray(typed.ts), np.asarray(ref.ts))


def test_fixed_steps_read_the_history_at_t_minus_tau_t():
    smooth = SmoothDelay(0.7, 0.2, 1.5)
    ref = solve_dde(vf, X0, smooth, T1, rtol=1e-11, atol=1e-13, saveat=jnp.asarray(SAVE))
    fixed = solve_dde(vf, X0, smooth, T1, 0.01, method="rk4")
    err = np.max(np.abs(np.asarray(fixed.xs[::5, 0]) - np.asarray(ref.xs[:, 0])))
    # RK4 is O(h^2) here: the start-up kink at t0 is propagated off the grid
    assert err < 1e-5
    # a constant delay with the smooth delay's mean differs by far more
    const = piecewise_closed_form((), (0.7,), T1, A, B, SAVE)
    assert np.max(np.abs(const - np.asarray(ref.xs[:, 0]))) > 1e-2
    # piecewise-constant on fixed steps: first order at the jumps between grid points
    pc = PiecewiseConstantDelay(PC_TIMES, PC_VALUES)
    fixed_pc = solve_dde(vf, X0, pc, T1, 0.01, method="rk4")
    truth = piecewise_closed_form(PC_TIMES, PC_VALUES, T1, A, B, SAVE)
    assert np.max(np.abs(np.asarray(fixed_pc.xs[::5, 0]) - truth)) < 2e-2


def test_breakpoint_schedule_propagates_through_t_minus_tau_t():
    delay = PiecewiseConstantDelay(PC_TIMES, PC_VALUES)
    times, is_jump = breakpoint_schedule(delay, 0.0, T1, [1.3], 4096)
    assert times[-1] == T1 and not is_jump[-1]
    assert np.all(np.diff(times) > 0)
    np.testing.assert_array_equal(times[is_jump], [0.8, 1.3, 1.7, 2.9])
    # every other breakpoint is the echo of an earlier one: t - tau(t) is a breakpoint (or t0)
    sources = np.concatenate([[0.0], times])
    for t in times[~is_jump][:-1]:
        back = t - float(delay(jnp.asarray(t)))
        assert np.min(np.abs(sources - back)) < 1e-12
    # levels bound the propagation; the sample-and-hold schedule is its sample times only
    short, _ = breakpoint_schedule(
        PiecewiseConstantDelay(PC_TIMES, PC_VALUES, propagation_levels=1), 0.0, T1, [], 4096
    )
    assert short.shape[0] < times.shape[0]
    sh, sh_jump = breakpoint_schedule(SampleAndHold(0.3, 0.5), 0.0, 2.0, [], 4096)
    np.testing.assert_array_equal(sh, [0.5, 1.0, 1.5, 2.0])
    assert list(sh_jump) == [True, True, True, False]
    with pytest.raises(ValueError, match="raise max_steps"):
        breakpoint_schedule(SampleAndHold(0.3, 0.001), 0.0, 2.0, [], 100)


def test_random_jitter_is_seeded_and_bounded():
    a = PiecewiseConstantDelay.random_jitter(0.2, 0.05, 0.1, 2.0, seed=3)
    b = PiecewiseConstantDelay.random_jitter(0.2, 0.05, 0.1, 2.0, seed=3)
    c = PiecewiseConstantDelay.random_jitter(0.2, 0.05, 0.1, 2.0, seed=4)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.array_equal(a.values, c.values)
    assert len(a.times) == 19 and len(a.values) == 20
    assert a.max_delay == pytest.approx(0.25) and min(a.values) >= 0.2 and max(a.values) < 0.25


def test_a_new_delay_of_the_same_kind_reuses_the_compiled_solve():
    """The delay's values are inputs of the compiled solve and the schedule is padded to a power
    of two: another seed (same number of switching times) or another tau0 traces nothing new."""
    traces = []

    def counting(t, x, xd, args):
        traces.append(None)  # runs only while tracing
        return A * x + B * xd

    def solve(delay):
        return solve_dde(counting, X0, delay, T1, rtol=1e-8, saveat=jnp.asarray(SAVE))

    def jitter(seed):
        return PiecewiseConstantDelay.random_jitter(0.5, 0.2, 0.5, T1, seed=seed)

    seeds = (2, 5)  # 33 and 35 breakpoints, both padded to 64
    sizes = {
        pad_schedule(*breakpoint_schedule(jitter(s), 0.0, T1, [], 4096))[0].size for s in seeds
    }
    assert len(sizes) == 1  # the same padded size (else a new size recompiles, by design)
    first = solve(jitter(seeds[0]))
    n_traces = len(traces)
    solve(jitter(seeds[0]))  # the same delay again: only the host-side shape check traces
    per_call = len(traces) - n_traces
    second = solve(jitter(seeds[1]))
    assert len(traces) == n_traces + 2 * per_call
    assert np.max(np.abs(np.asarray(first.xs) - np.asarray(second.xs))) > 1e-4


def test_delay_values_and_delayed_times():
    sh = SampleAndHold(0.3, 0.25)
    for t, want in ((0.0, 0.3), (0.1, 0.4), (0.25, 0.3), (0.6, 0.4)):
        assert float(sh(jnp.asarray(t))) == pytest.approx(want)
    # one ulp before a sample time the old sample holds (the solver's left limit)
    before = np.nextafter(0.5, 0.0)
    assert float(sh.delayed_time(jnp.asarray(before))) == pytest.approx(0.25 - 0.3)
    assert float(sh.delayed_time(jnp.asarray(0.5))) == pytest.approx(0.5 - 0.3)
    pc = PiecewiseConstantDelay(PC_TIMES, PC_VALUES)
    assert float(pc(jnp.asarray(0.8))) == 0.35 and float(pc(jnp.asarray(before + 0.3))) == 0.6
    # d/dt (t - tau(t)): 0 while held, 1 for a piecewise-constant delay
    assert float(jax.grad(sh.delayed_time)(jnp.asarray(0.6))) == 0.0
    assert float(jax.grad(pc.delayed_time)(jnp.asarray(0.6))) == 1.0


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: SampleAndHold(-0.1, 0.1), "tau0 must be >= 0"),
        (lambda: SampleAndHold(0.1, 0.0), "h must be > 0"),
        (lambda: SampleAndHold(0.1, 0.1, max_delay=0.15), r"max_delay must be >= 0.2"),
        (lambda: PiecewiseConstantDelay([1.0], [0.1]), "values must have len"),
        (lambda: PiecewiseConstantDelay([1.0, 0.5], [0.1, 0.2, 0.3]), "strictly increasing"),
        (lambda: PiecewiseConstantDelay([1.0], [0.1, -0.2]), "values must be finite delays >= 0"),
        (lambda: PiecewiseConstantDelay([1.0], [0.1, 0.2], max_delay=0.15), "max_delay"),
        (lambda: SmoothDelay(0.1, 0.2, 1.0), r"amplitude must be in \[-tau0, tau0\]"),
        (lambda: SmoothDelay(0.5, 0.4, 3.0), r"\|amplitude \* omega\| must be < 1"),
        (lambda: SmoothDelay(fn=lambda t: 0.1 + 0 * t), "tau_min and max_delay"),
        (lambda: ConstantDelay(-1.0), "tau must be >= 0"),
        (lambda: ConstantDelay(float("nan")), "tau must be finite"),
        (lambda: SampleAndHold(0.1, 0.1, propagation_levels=-1), "propagation_levels"),
    ],
)
def test_bad_delays_are_refused_naming_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_solver_refuses_delays_it_cannot_solve():
    with pytest.raises(ValueError, match="tau_min > 0"):
        solve_dde(vf, X0, SampleAndHold(0.0, 0.1), 1.0)
    bad_fn = SmoothDelay(fn=lambda t: 0.5 + 0.4 * t, tau_min=0.1, max_delay=1.0)
    with pytest.raises(ValueError, match=r"stay in \[tau_min, max_delay\]"):
        solve_dde(vf, X0, bad_fn, 2.0)
    with pytest.raises(ValueError, match="raise max_steps"):
        solve_dde(vf, X0, SampleAndHold(0.1, 0.001), 2.0, max_steps=64)
    with pytest.raises(ValueError, match="holds traced values"):
        jax.jit(lambda d: solve_dde(vf, X0, d, 1.0).xs)(SampleAndHold(0.1, 0.1))


@pytest.mark.slow  # four closed-loop compiles, about 40 s on 2 loaded cores
def test_simulate_takes_a_typed_delay():
    from _plants import slide

    from jaxdelay.control.pd import DelayedPD

    plant = slide()
    ctrl = DelayedPD([50.0], [0.5])
    ref = jd.reference.JointStep([0.0], [0.01], 0.1)
    ts = jnp.linspace(0.0, 0.5, 11)
    sh = SampleAndHold(0.01, 0.02)
    sim = jd.simulate(plant, ctrl, ref, sh, 0.5, saveat=ts, rtol=1e-6)
    assert sim.result == 0 and np.all(np.isfinite(np.asarray(sim.q)))
    np.testing.assert_allclose(sim.tau, [sh(t) for t in ts])
    const = jd.simulate(plant, ctrl, ref, ConstantDelay(0.01), 0.5, saveat=ts, rtol=1e-6)
    ref_float = jd.simulate(plant, ctrl, ref, 0.01, 0.5, saveat=ts, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(const.q), np.asarray(ref_float.q))
    # fixed steps (ROS2): every stage reads its own t - tau(t); the 1 ms grid holds the samples
    fixed = jd.simulate(plant, ctrl, ref, sh, 0.5, 1e-3)
    assert fixed.result == 0 and fixed.tau.shape == fixed.ts.shape
    q_fixed = np.interp(np.asarray(ts), np.asarray(fixed.ts), np.asarray(fixed.q[:, 0]))
    diff = np.abs(q_fixed - np.asarray(sim.q[:, 0]))
    # first order at the reference's jump (the fixed step ending at 0.1 s sees the new reference;
    # the adaptive one takes its left limit), then the two agree as the transient settles
    assert np.max(diff) < 5e-4 and np.max(diff[np.asarray(ts) >= 0.2]) < 1e-6


def test_matches_jitcdde_with_the_same_time_dependent_delay():
    # jitcdde is a peer in the bench extra, not in the test one: skipped where it is not
    # installed (CI); it runs wherever `pip install ".[bench]"` was done
    jitcdde = pytest.importorskip("jitcdde", reason="jitcdde: pip install '.[bench]'")
    symengine = pytest.importorskip("symengine", reason="symengine comes with jitcdde")
    tau0, amp, omega = 0.7, 0.2, 1.5
    y, t = jitcdde.y, jitcdde.t
    dde = jitcdde.jitcdde(
        [A * y(0) + B * y(0, t - (tau0 + amp * symengine.sin(omega * t)))],
        max_delay=tau0 + amp,
        verbose=False,
    )
    dde.set_integration_parameters(rtol=1e-10, atol=1e-12)
    dde.constant_past([1.0])
    dde.generate_lambdas()  # no C compiler round trip: the test stays fast
    dde.adjust_diff()
    sample = SAVE[SAVE >= 0.5]
    peer = np.asarray([dde.integrate(s)[0] for s in sample])
    ours = solve_dde(vf, X0, SmoothDelay(tau0, amp, omega), T1, rtol=1e-11, atol=1e-13,
                     saveat=jnp.asarray(SAVE))  # fmt: skip
    # matched accuracy: jitcdde's Bogacki-Shampine pair, smoothed start (adjust_diff), at 1e-10
    assert np.max(np.abs(np.asarray(ours.xs[SAVE >= 0.5, 0]) - peer)) < 1e-6


@pytest.mark.slow  # two more compiles of the adaptive loop
def test_time_varying_delay_inside_jit_and_grad_through_args():
    """The delay is static, so the schedule is built at trace time: solve_dde under the user's
    jit gives the eager numbers, and the derivative in a vector-field parameter matches central
    finite differences."""
    delay = PiecewiseConstantDelay(PC_TIMES, PC_VALUES)

    def vf_b(t, x, xd, b):
        return A * x + b * xd

    def final(b):
        sol = solve_dde(vf_b, X0, delay, T1, args=b, rtol=1e-10, atol=1e-12,
                        saveat=jnp.asarray([T1]))  # fmt: skip
        return sol.xs[-1, 0]

    eager = float(final(jnp.asarray(B)))
    jitted = float(jax.jit(final)(jnp.asarray(B)))
    truth = piecewise_closed_form(PC_TIMES, PC_VALUES, T1, A, B, [T1])[0]
    assert abs(eager - jitted) < 1e-13 and abs(eager - truth) < 1e-8
    g = float(jax.grad(final)(jnp.asarray(B)))
    eps = 1e-5
    fd = (
        piecewise_closed_form(PC_TIMES, PC_VALUES, T1, A, B + eps, [T1])[0]
        - piecewise_closed_form(PC_TIMES, PC_VALUES, T1, A, B - eps, [T1])[0]
    ) / (2 * eps)
    assert abs(g - fd) < 1e-6
