"""Adaptive, error-controlled integration of the paper's stiff delayed loop: diffrax by the
method of steps against scipy Radau (method of steps) and jaxdelay's fixed-step ROS2.

Problem: ``_problems.paper_loop()`` (PID, 15 states, tau = 0.2 s, 20 s, step reference at t = 1 s,
actuator poles near -1e5 .. -4e7 1/s). Reference and error as in ``closed_loop_work_precision``:
scipy Radau by the method of steps at rtol 1e-9 (exact JAX Jacobian); error = max over joints of
the max abs joint-position error at t = 0.1, 0.2, ..., T, divided by that joint's step amplitude
(``_problems.AMPLITUDE``), i.e. relative to the joint amplitudes.

diffrax has no delays, so it runs under the method of steps, all in one ``jax.jit``: a
``lax.scan`` over segments [m tau, (m+1) tau]; on segment m the delayed state is the dense output
(``SaveAt(dense=True)``, a ``DenseInterpolation``) of segment m-1, carried in the scan (the
constant history on segment 0). The reference's jump at t = 1 s and its propagation 1 + k tau
are declared as ``jump_ts`` of the step-size controller (``PIDController(rtol, atol)``); segment
ends are the start-up kinks k tau. Each segment starts with the last accepted step of the one
before. Candidates: the stiff diffrax solvers (Kvaerno3/4/5, KenCarp3/4/5 with a zero explicit
term, Ros3p where the installed diffrax has it); rtol, tau and the gain are traced, so one
compile serves every tolerance.

Measured, in one process: error vs wall time (best of repeats, after compile) and compile time
per candidate; steps (accepted / rejected); f and Jacobian evaluations (a separately compiled,
counting copy of one solver); speed at equal error against scipy Radau MoS and against ROS2 at
dt = 1 ms (the goals of issue 9); the gradient of the tracking loss w.r.t. a scale of Kp through
the solve (``RecursiveCheckpointAdjoint``) against one forward run and central finite
differences; one ``vmap`` over 16 delays in [0.05, 0.4] against a loop of single solves.

Candidates are entries of ``CANDIDATES`` (built by ``candidates()``): a name, its settings and a
``make`` that returns ``setting -> joint positions at the sample times``. jaxdelay's own adaptive
``solve_dde`` joins automatically once ``solve_dde`` accepts an ``rtol`` keyword.

    python benchmarks/stiff_adaptive.py [--quick] [--solvers Kvaerno5,KenCarp4] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math
import time
from collections.abc import Callable

import _common as c
import _problems as p
import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from closed_loop_work_precision import radau_method_of_steps

import jaxdelay as jd

TAU = 0.2
REF_RTOL = 1e-9
SAMPLE_DT = 0.1
T_JUMP = 1.0  # the step reference's switching time (_problems.paper_loop)
ATOL_PER_RTOL = 1e-3  # atol = rtol * 1e-3 (joint positions ~0.01-0.1, actuator currents ~1)
MAX_STEPS = 512  # per segment (the dense output's buffer length)
AMPLITUDE = np.asarray(p.AMPLITUDE)
VMAP_DELAYS = sorted([*np.linspace(0.05, 0.4, 15).tolist(), TAU])  # 16 delays, 0.2 among them
VMAP_T1 = 5.0  # the vmap study's horizon [s]: 16 delays x ceil(T / 0.05) segments


def sample_times(t1):
    return np.round(np.arange(1, round(t1 / SAMPLE_DT) + 1) * SAMPLE_DT, 10)


def rel_error(q, q_ref):
    """Max over joints and samples of |q - q_ref| / amplitude; inf when non-finite."""
    err = float(np.max(np.abs(np.asarray(q) - q_ref) / AMPLITUDE))
    return err if np.isfinite(err) else float("inf")


# --------------------------------------------------------------------------------------------
# diffrax by the method of steps
# --------------------------------------------------------------------------------------------


def history_at(interp, s):
    """The dense output at ``s``, clamped into its range (diffrax returns NaN outside it, and
    ``t - tau`` lands a rounding error outside at segment ends)."""
    lo, hi = interp.ts[0], interp.ts[interp.ts_size - 1]
    s = jnp.clip(s, lo, hi)
    return interp._get_local_interpolation(s, left=True).evaluate(s, left=True)


def empty_history(solver, term, y0, max_steps):
    """A ``DenseInterpolation`` in the solver's layout, zero everywhere: the scan's initial carry
    (segment 0 uses the constant history instead, so its values are never used)."""
    t0, t1 = jnp.asarray(0.0), jnp.asarray(1e-3)
    if hasattr(solver, "root_finder"):  # diffeqsolve sets the root finder's tolerances
        solver = eqx.tree_at(lambda s: s.root_finder, solver, dfx.VeryChord(rtol=1e-6, atol=1e-9))
    state = solver.init(term, t0, t1, y0, None)
    dense = jax.eval_shape(lambda: solver.step(term, t0, t1, y0, None, state, False)[2])
    infos = jax.tree.map(lambda x: jnp.zeros((max_steps,) + x.shape, x.dtype), dense)
    return dfx.DenseInterpolation(
        ts=jnp.linspace(-1.0, 0.0, max_steps + 1),
        ts_size=max_steps + 1,
        infos=infos,
        interpolation_cls=solver.interpolation_cls,
        direction=1,
        t0_if_trivial=0.0,
        y0_if_trivial=y0,
    )


def make_terms(solver, vf):
    """KenCarp is IMEX: the whole loop goes in its implicit term, a zero field in the explicit."""
    if isinstance(solver, dfx.KenCarp3 | dfx.KenCarp4 | dfx.KenCarp5):
        return dfx.MultiTerm(dfx.ODETerm(lambda t, y, a: jnp.zeros_like(y)), dfx.ODETerm(vf))
    return dfx.ODETerm(vf)


def diffrax_mos(
    loop,
    y0,
    tau,
    rtol,
    solver,
    t1,
    n_seg,
    samples,
    *,
    tau_max=TAU,
    adjoint=None,
    max_steps=MAX_STEPS,
    wrap_field=None,
):
    """The loop on [0, t1] by the method of steps with diffrax; returns ``(y(samples), stats)``.

    ``tau`` and ``rtol`` may be traced; ``n_seg`` (static) must be >= t1 / tau and ``tau_max``
    (static) >= tau: segments past t1 are empty (t0 = t1), which is how one compiled scan serves
    delays of different length under ``vmap``.
    stats: per segment (steps, accepted, rejected, diffrax result code).
    """
    tau = jnp.asarray(tau, float)
    rtol = jnp.asarray(rtol, float)
    field = loop if wrap_field is None else wrap_field(loop)
    # the jump at T_JUMP propagates to T_JUMP + k tau: at offset `phase` into segments m >= 1/tau
    phase = T_JUMP - jnp.floor(T_JUMP / tau + 1e-9) * tau

    def vf(t, y, args):
        prev, first = args
        y_delayed = jnp.where(first, y0, history_at(prev, t - tau))
        return field(t, y, y_delayed)

    term = make_terms(solver, vf)
    prev0 = empty_history(solver, make_terms(solver, lambda t, y, a: loop(t, y, y0)), y0, max_steps)
    samples = jnp.asarray(samples)
    ns = samples.shape[0]
    window = math.ceil(tau_max / SAMPLE_DT) + 2  # samples a segment can hold, padded
    controller_kw = dict(rtol=rtol, atol=rtol * ATOL_PER_RTOL)
    adjoint = adjoint or dfx.RecursiveCheckpointAdjoint()

    def segment(carry, m):
        y, prev, dt0 = carry
        ta = jnp.minimum(m * tau, t1)
        tb = jnp.minimum((m + 1) * tau, t1)
        jump = ta + phase
        # a jump on a segment end is declared too: the reference is right-continuous, and its
        # new value is seen at the last stage of the step that ends there
        jumps = jnp.stack([jump, jump + tau])
        jumps = jnp.where(jumps >= T_JUMP - 1e-9, jumps, t1 + 1.0)
        controller = dfx.PIDController(**controller_kw, jump_ts=jumps)
        sol = dfx.diffeqsolve(
            term,
            solver,
            ta,
            tb,
            jnp.minimum(dt0, tau),
            y,
            args=(prev, m == 0),
            stepsize_controller=controller,
            saveat=dfx.SaveAt(t1=True, dense=True),
            max_steps=max_steps,
            adjoint=adjoint,
            throw=False,
        )
        interp = sol.interpolation
        n = interp.ts_size
        dt_last = interp.ts[n - 1] - interp.ts[jnp.maximum(n - 2, 0)]
        # samples in (ta, tb], read off this segment's dense output
        idx = jnp.floor(ta / SAMPLE_DT + 1e-9).astype(int) + jnp.arange(window)
        s = samples[jnp.clip(idx, 0, ns - 1)]
        inside = (idx < ns) & (s > ta + 1e-12) & (s <= tb + 1e-12)
        vals = jax.vmap(lambda si: history_at(interp, si))(jnp.clip(s, ta, tb))
        st = sol.stats
        stats = jnp.stack(
            [st["num_steps"], st["num_accepted_steps"], st["num_rejected_steps"], sol.result._value]
        )
        carry = (sol.ys[-1], interp, jnp.where(dt_last > 0, dt_last, dt0))
        return carry, (jnp.where(inside, idx, ns), vals, stats)

    init = (y0, prev0, jnp.asarray(1e-4))
    _, (idx, vals, stats) = jax.lax.scan(segment, init, jnp.arange(n_seg))
    n = y0.shape[0]
    out = jnp.zeros((ns + 1, n)).at[idx.reshape(-1)].set(vals.reshape(-1, n))
    return out[:ns], stats


class EvalCounter:
    """Counts loop evaluations and Jacobians (``jax.jacfwd`` through the loop, as lineax
    materialises it for the LU) in a separately compiled copy of a solve (host callbacks)."""

    def __init__(self):
        self.f = 0
        self.jac = 0

    def _tick_f(self):
        self.f += 1

    def _tick_jac(self):
        self.jac += 1

    def wrap(self, loop):
        @jax.custom_jvp
        def field(t, y, y_delayed):
            jax.debug.callback(self._tick_f)
            return loop(t, y, y_delayed)

        @field.defjvp
        def field_jvp(primals, tangents):
            jax.debug.callback(self._tick_jac)  # unbatched: once per jacfwd, not per column
            return jax.jvp(lambda *a: loop(*a), primals, tangents)

        return field


def describe_results(codes):
    """diffrax's per-segment result codes in words (1 is ``max_steps_reached``)."""
    bad = codes[codes != dfx.RESULTS.successful._value]
    if not bad.size:
        return "successful"
    if (bad == dfx.RESULTS.max_steps_reached._value).all():
        return f"max_steps_reached in {bad.size} segments"
    return f"diffrax codes {sorted(set(bad.tolist()))} in {bad.size} segments"


def diffrax_solvers():
    names = ["Kvaerno3", "Kvaerno4", "Kvaerno5", "KenCarp3", "KenCarp4", "KenCarp5", "Ros3p"]
    return [n for n in names if hasattr(dfx, n)]


# --------------------------------------------------------------------------------------------
# candidates
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Candidate:
    """One method: ``make()`` returns ``run(setting) -> (q at the samples (S, 5), info dict)``.

    ``repeats``: timed calls after the first (0: the first call is the time, no compile).
    """

    name: str
    label: str  # what a setting is: "rtol" or "dt"
    settings: list[float]
    make: Callable[[], Callable[[float], tuple[np.ndarray, dict]]]
    repeats: int = 1


def diffrax_candidate(solver_name, t1, settings):
    samples = sample_times(t1)
    n_seg = math.ceil(t1 / TAU - 1e-9)

    def make():
        loop, y0 = p.paper_loop()
        solver = getattr(dfx, solver_name)()
        fn = jax.jit(lambda rtol: diffrax_mos(loop, y0, TAU, rtol, solver, t1, n_seg, samples))

        def run(rtol):
            ys, stats = c.block(fn(jnp.asarray(rtol)))
            stats = np.asarray(stats)
            return np.asarray(ys)[:, 0:10:2], dict(
                steps=int(stats[:, 0].sum()),
                accepted=int(stats[:, 1].sum()),
                rejected=int(stats[:, 2].sum()),
                max_steps_per_segment=int(stats[:, 0].max()),
                result=describe_results(stats[:, 3]),
            )

        return run

    return Candidate(f"diffrax {solver_name} (MoS)", "rtol", settings, make)


def scipy_candidate(t1, settings):
    samples = sample_times(t1)

    def make():
        loop, y0 = p.paper_loop()
        f = jax.jit(lambda t, y, yd: loop(t, y, yd))
        jac = jax.jit(jax.jacfwd(lambda t, y, yd: loop(t, y, yd), argnums=1))
        c.block((f(0.0, y0, y0), jac(0.0, y0, y0)))  # compile outside the timing

        def run(rtol):
            out, nfev = radau_method_of_steps(
                f, jac, y0, TAU, t1, samples, rtol, rtol * ATOL_PER_RTOL
            )
            return out[:, 0:10:2], dict(nfev=nfev, result="successful")

        return run

    return Candidate("scipy Radau (MoS)", "rtol", settings, make, repeats=0)


def ros2_candidate(t1, settings):
    samples = sample_times(t1)

    def make():
        loop, y0 = p.paper_loop()

        def run(dt):
            sol = c.block(jd.solve_dde(loop, y0, TAU, t1, dt, method="ros2", throw=False))
            idx = np.rint(samples / sol.dt).astype(int)
            return np.asarray(sol.xs)[idx][:, 0:10:2], dict(
                steps=len(sol.ts) - 1, result=jd.solver.RESULTS.describe(int(sol.result))
            )

        return run

    return Candidate("jaxdelay ROS2 (fixed step)", "dt", settings, make)


def jaxdelay_adaptive_candidate(t1, settings):
    """jaxdelay's own adaptive ``solve_dde`` (present once it accepts ``rtol``)."""
    params = inspect.signature(jd.solve_dde).parameters
    if "rtol" not in params:
        return None
    samples = sample_times(t1)

    def make():
        loop, y0 = p.paper_loop()

        # rtol and atol are traced: one compile for every tolerance
        solve = jax.jit(
            lambda rtol: jd.solve_dde(
                loop, y0, TAU, t1, rtol=rtol, atol=rtol * ATOL_PER_RTOL,
                saveat=jnp.asarray(samples), jump_times=jnp.asarray([T_JUMP]),
                max_steps=16384, throw=False,
            )
        )  # fmt: skip

        def run(rtol):
            sol = c.block(solve(jnp.asarray(rtol)))
            ts, xs = np.asarray(sol.ts), np.asarray(sol.xs)
            q = xs[:, 0:10:2]
            if q.shape[0] != len(samples) or not np.allclose(ts, samples):
                q = np.stack([np.interp(samples, ts, q[:, j]) for j in range(5)], axis=1)
            info = dict(result=jd.solver.RESULTS.describe(int(np.max(np.asarray(sol.result)))))
            info.update(accepted=int(sol.num_steps), rejected=int(sol.num_rejected))
            return q, info

        return run

    return Candidate("jaxdelay solve_dde (adaptive)", "rtol", settings, make)


def candidates(t1, quick, solvers):
    rtols = [1e-4, 1e-6] if quick else [1e-4, 1e-6, 1e-8]
    out = [diffrax_candidate(s, t1, rtols) for s in solvers]
    adaptive = jaxdelay_adaptive_candidate(t1, [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
    if adaptive is not None:
        out.append(adaptive)
    out.append(scipy_candidate(t1, [1e-5, 1e-6] if quick else [1e-5, 1e-6, 1e-7]))
    out.append(ros2_candidate(t1, [4e-3, 1e-3]))
    return out


def measure(cand, q_ref):
    rows = []
    run = cand.make()
    for setting in cand.settings:
        try:
            start = time.perf_counter()
            q, info = run(setting)
            first = time.perf_counter() - start
            best = first
            if cand.repeats:
                best = c.best_time(lambda s=setting: run(s), cand.repeats)
            rows.append(
                dict(
                    tool=cand.name,
                    setting=f"{cand.label}={setting:g}",
                    error=rel_error(q, q_ref),
                    seconds=best,
                    compile_seconds=max(first - best, 0.0) if cand.repeats else 0.0,
                    **info,
                )
            )
        except Exception as err:  # a candidate that fails is a row, not a crash
            rows.append(
                dict(
                    tool=cand.name,
                    setting=f"{cand.label}={setting:g}",
                    error=float("nan"),
                    seconds=float("nan"),
                    result=f"{type(err).__name__}: {err}"[:200],
                )
            )
        print(
            f"  {rows[-1]['tool']} {rows[-1]['setting']}: error {rows[-1]['error']:.3g}, "
            f"{rows[-1]['seconds']:.3g} s",
            flush=True,
        )
    return rows


def cheapest_at(rows, tool, target):
    """Wall time of the cheapest run of ``tool`` with error <= target (nan if none)."""
    ok = [r["seconds"] for r in rows if r["tool"] == tool and r["error"] <= target]
    return min(ok) if ok else float("nan")


# --------------------------------------------------------------------------------------------
# evaluation counts, gradient, vmap over delays
# --------------------------------------------------------------------------------------------


def count_evaluations(solver_name, t1, rtols):
    """f and Jacobian evaluations per rtol, from a counting copy of the solve (not timed)."""
    loop, y0 = p.paper_loop()
    counter = EvalCounter()
    solver = getattr(dfx, solver_name)()
    samples = sample_times(t1)
    n_seg = math.ceil(t1 / TAU - 1e-9)
    fn = jax.jit(
        lambda rtol: diffrax_mos(
            loop, y0, TAU, rtol, solver, t1, n_seg, samples, wrap_field=counter.wrap
        )[1]
    )
    out = []
    for rtol in rtols:
        counter.f = counter.jac = 0
        stats = np.asarray(c.block(fn(jnp.asarray(rtol))))
        jax.effects_barrier()
        steps = int(stats[:, 0].sum())
        out.append(
            dict(
                solver=solver_name,
                rtol=rtol,
                steps=steps,
                f_evals=counter.f,
                jacobians=counter.jac,
                f_per_step=counter.f / max(steps, 1),
            )
        )
    return out


def gradient_study(solver_name, t1, rtol, fd_rtol, h=1e-3):
    """d(tracking loss)/d(Kp scale) through the solve against one forward run and central
    finite differences (at the same rtol, and at a tight ``fd_rtol`` as the truth)."""
    samples = sample_times(t1)
    n_seg = math.ceil(t1 / TAU - 1e-9)
    solver = getattr(dfx, solver_name)()

    def loss(g, rtol):
        loop, y0 = p.paper_loop(g)
        ys, _ = diffrax_mos(loop, y0, TAU, rtol, solver, t1, n_seg, samples)
        return p.tracking_loss(loop, jnp.asarray(samples), ys)

    fwd = jax.jit(loss)
    grad = jax.jit(jax.grad(loss))
    g, r = jnp.asarray(1.0), jnp.asarray(rtol)
    (_, fwd_first) = c.timed(lambda: c.block(fwd(g, r)))
    (dg, grad_first) = c.timed(lambda: float(c.block(grad(g, r))))
    t_f = c.best_time(lambda: c.block(fwd(g, r)), 1)
    t_g = c.best_time(lambda: c.block(grad(g, r)), 1)
    fd_same = (float(fwd(g + h, r)) - float(fwd(g - h, r))) / (2 * h)
    rt = jnp.asarray(fd_rtol)
    fd_tight = (float(fwd(g + h, rt)) - float(fwd(g - h, rt))) / (2 * h)
    try:
        mem = grad.lower(g, r).compile().memory_analysis()
        mem_mib = (
            mem.temp_size_in_bytes + mem.argument_size_in_bytes + mem.output_size_in_bytes
        ) / 2**20
    except Exception:  # pragma: no cover - backend without memory analysis
        mem_mib = float("nan")
    return dict(
        solver=solver_name,
        rtol=rtol,
        loss=float(fwd(g, r)),
        dloss_dgain=dg,
        fd_same_rtol=fd_same,
        fd_tight_rtol=fd_tight,
        fd_rtol=fd_rtol,
        fd_step=h,
        rel_diff_fd_same=abs(dg - fd_same) / abs(fd_tight),
        rel_diff_fd_tight=abs(dg - fd_tight) / abs(fd_tight),
        forward_seconds=t_f,
        grad_seconds=t_g,
        ratio=t_g / t_f,
        forward_compile_seconds=max(fwd_first - t_f, 0.0),
        grad_compile_seconds=max(grad_first - t_g, 0.0),
        grad_memory_mib=mem_mib,
    )


def vmap_study(solver_name, t1, rtol, delays, q_ref):
    """All delays in one jit(vmap) call vs a loop of single solves (same compiled segment
    count n_seg = ceil(t1 / min tau): the method of steps needs a static segment count)."""
    loop, y0 = p.paper_loop()
    solver = getattr(dfx, solver_name)()
    samples = sample_times(t1)
    tau_min, tau_max = float(min(delays)), float(max(delays))
    n_seg = math.ceil(t1 / tau_min - 1e-9)

    def one(tau):
        return diffrax_mos(loop, y0, tau, rtol, solver, t1, n_seg, samples, tau_max=tau_max)

    single = jax.jit(one)
    batched = jax.jit(jax.vmap(one))
    taus = jnp.asarray(delays)
    (ys_b, st_b), first_b = c.timed(lambda: c.block(batched(taus)))
    t_b = c.best_time(lambda: c.block(batched(taus)), 1)
    (_, _), first_s = c.timed(lambda: c.block(single(taus[0])))
    singles, t_loop = c.timed(lambda: [c.block(single(t)) for t in taus])
    ys_s = np.stack([np.asarray(s[0]) for s in singles])
    lane = int(np.argmin(np.abs(np.asarray(delays) - TAU)))
    steps_single = [int(np.asarray(s[1])[:, 0].sum()) for s in singles]
    return dict(
        solver=solver_name,
        rtol=rtol,
        delays=list(map(float, delays)),
        n_seg=n_seg,
        vmap_seconds=t_b,
        loop_seconds=t_loop,
        speedup=t_loop / t_b,
        vmap_compile_seconds=max(first_b - t_b, 0.0),
        single_compile_seconds=max(first_s - t_loop / len(delays), 0.0),
        steps_per_delay=steps_single,
        max_rel_diff_vmap_vs_single=float(
            np.max(np.abs(np.asarray(ys_b)[:, :, 0:10:2] - ys_s[:, :, 0:10:2]) / AMPLITUDE)
        ),
        error_at_tau_0p2=rel_error(np.asarray(ys_b)[lane][:, 0:10:2], q_ref)
        if abs(delays[lane] - TAU) < 1e-12
        else float("nan"),
        all_successful=bool(not np.asarray(st_b)[..., 3].any()),
    )


# --------------------------------------------------------------------------------------------


def print_rows(rows, goals, t1, ref_seconds, scipy_1e6, ros2_1ms):
    c.print_table(
        ["tool", "setting", "error (rel.)", "time [s]", "compile [s]", "steps (rej.)", "result"],
        [
            [
                r["tool"],
                r["setting"],
                r["error"],
                r["seconds"],
                r.get("compile_seconds", ""),
                f"{r['steps']} ({r.get('rejected', '-')})" if "steps" in r else "",
                r.get("result", ""),
            ]
            for r in rows
        ],
        title=f"paper PID loop, tau = {TAU} s, T = {t1} s; error relative to the joint "
        f"amplitudes (reference Radau MoS rtol {REF_RTOL:g}, {ref_seconds:.0f} s)",
    )
    c.print_table(
        [
            "tool",
            "time at err<=1e-6",
            "x Radau (goal >= 10)",
            "time at err<=1e-3",
            "x ROS2 1 ms (goal >= 30)",
        ],
        [
            [
                g["tool"],
                g["seconds_at_1e6"],
                g["speedup_vs_radau_at_1e6"],
                g["seconds_at_1e3"],
                g["speedup_vs_ros2_1ms_at_1e3"],
            ]
            for g in goals
        ],
        title=f"goals (cheapest run meeting the error; Radau at <= 1e-6: {scipy_1e6:.3g} s, "
        f"ROS2 dt = 1 ms: {ros2_1ms:.3g} s)",
    )


def print_counts(counts):
    c.print_table(
        ["solver", "rtol", "steps", "f evals", "Jacobians", "f / step"],
        [
            [k["solver"], k["rtol"], k["steps"], k["f_evals"], k["jacobians"], k["f_per_step"]]
            for k in counts
        ],
        title="evaluations (counting copy)",
    )


def print_grad(g):
    print(f"\n## gradient d(loss)/d(Kp scale), {g['solver']} rtol {g['rtol']:g}")
    print(
        f"autodiff {g['dloss_dgain']:.8g}; central FD (h {g['fd_step']:g}) same rtol "
        f"{g['fd_same_rtol']:.8g}, rtol {g['fd_rtol']:g} {g['fd_tight_rtol']:.8g}; "
        f"rel. diff to the tight FD {g['rel_diff_fd_tight']:.2g}"
    )
    print(
        f"grad {g['grad_seconds']:.3g} s = {g['ratio']:.2f}x forward {g['forward_seconds']:.3g} s"
        f" (goal <= 4); compile forward {g['forward_compile_seconds']:.3g} s, grad "
        f"{g['grad_compile_seconds']:.3g} s; grad memory {g['grad_memory_mib']:.0f} MiB"
    )


def print_vmap(v):
    print(
        f"\n## vmap over {len(v['delays'])} delays in [0.05, 0.4], {v['solver']} rtol "
        f"{v['rtol']:g}, {v['n_seg']} segments for every delay"
    )
    print(
        f"vmap {v['vmap_seconds']:.3g} s vs a loop of single solves {v['loop_seconds']:.3g} s "
        f"({v['speedup']:.2f}x); compile vmap {v['vmap_compile_seconds']:.3g} s, single "
        f"{v['single_compile_seconds']:.3g} s; vmap vs single "
        f"{v['max_rel_diff_vmap_vs_single']:.2g}; error at tau = 0.2: {v['error_at_tau_0p2']:.3g}"
        f"; steps per delay {v['steps_per_delay']}"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 s horizon, fewer settings")
    parser.add_argument("--t1", type=float, default=None, help="horizon [s] (default 20)")
    parser.add_argument(
        "--solvers",
        default=None,
        help="comma-separated diffrax solvers (default Kvaerno3,Kvaerno5,KenCarp4;"
        " 'all' for every stiff one installed)",
    )
    parser.add_argument(
        "--skip", default="", help="comma-separated sections: rows,counts,gradient,vmap"
    )
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    t1 = args.t1 or (3.0 if args.quick else 20.0)
    if args.solvers == "all":
        solvers = diffrax_solvers()
    elif args.solvers == "none":
        solvers = []
    elif args.solvers:
        solvers = args.solvers.split(",")
    else:
        solvers = ["Kvaerno5"] if args.quick else ["Kvaerno3", "Kvaerno5", "KenCarp4"]
    skip = set(filter(None, args.skip.split(",")))
    samples = sample_times(t1)

    loop, y0 = p.paper_loop()
    f = jax.jit(lambda t, y, yd: loop(t, y, yd))
    jac = jax.jit(jax.jacfwd(lambda t, y, yd: loop(t, y, yd), argnums=1))
    (ref, ref_nfev), ref_seconds = c.timed(
        lambda: radau_method_of_steps(f, jac, y0, TAU, t1, samples, REF_RTOL, REF_RTOL * 1e-3)
    )
    q_ref = ref[:, 0:10:2]
    print(f"reference: Radau MoS rtol {REF_RTOL:g}, {ref_seconds:.1f} s", flush=True)
    result = dict(
        quick=args.quick,
        t1=t1,
        tau=TAU,
        diffrax=dfx.__version__,
        reference=f"scipy Radau method of steps, rtol {REF_RTOL:g}, atol "
        f"{REF_RTOL * 1e-3:g} ({ref_nfev} f evals)",
        reference_seconds=ref_seconds,
        error="max_j max_t |q_j - q_ref_j| / AMPLITUDE_j over t = 0.1, 0.2, ..., t1",
    )

    def save(**more):  # after every section, so that a stopped run keeps what it measured
        result.update(more)
        return c.write_json("stiff_adaptive", result, args.out)

    rows = []
    for cand in [] if "rows" in skip else candidates(t1, args.quick, solvers):
        rows += measure(cand, q_ref)
        save(rows=rows)

    scipy_1e6 = cheapest_at(rows, "scipy Radau (MoS)", 1e-6)
    ros2_1ms = next(
        (
            r["seconds"]
            for r in rows
            if r["tool"].startswith("jaxdelay ROS2") and r["setting"] == "dt=0.001"
        ),
        float("nan"),
    )
    goals = []
    for tool in dict.fromkeys(r["tool"] for r in rows):
        if tool.startswith(("scipy", "jaxdelay ROS2")):
            continue
        t6, t3 = cheapest_at(rows, tool, 1e-6), cheapest_at(rows, tool, 1e-3)
        goals.append(
            dict(
                tool=tool,
                seconds_at_1e6=t6,
                speedup_vs_radau_at_1e6=scipy_1e6 / t6,
                seconds_at_1e3=t3,
                speedup_vs_ros2_1ms_at_1e3=ros2_1ms / t3,
            )
        )
    save(goals=goals)
    print_rows(rows, goals, t1, ref_seconds, scipy_1e6, ros2_1ms)

    if not solvers:  # the diffrax studies below need a diffrax solver
        return
    study = "Kvaerno5" if "Kvaerno5" in solvers else solvers[0]
    t_vmap = min(t1, VMAP_T1)
    sections = dict(
        counts=(
            lambda: count_evaluations(
                study, t1, [1e-4, 1e-6] if args.quick else [1e-4, 1e-6, 1e-8]
            ),
            print_counts,
        ),
        gradient=(lambda: gradient_study(study, t1, 1e-6, 1e-8), print_grad),
        vmap=(
            lambda: vmap_study(
                study, t_vmap, 1e-6, VMAP_DELAYS, q_ref[: len(sample_times(t_vmap))]
            ),
            print_vmap,
        ),
    )
    for name, (compute, show) in sections.items():
        if name in skip:
            continue
        try:
            out = compute()
        except Exception as err:  # report and go on: the other sections still count
            out = dict(error=f"{type(err).__name__}: {err}"[:500])
            print(f"{name} failed: {out['error']}", flush=True)
        else:
            show(out)
        save(**{name: out})
    print(f"wrote {save()}")


if __name__ == "__main__":
    main()
