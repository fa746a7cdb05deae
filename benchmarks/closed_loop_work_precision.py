"""Work-precision on the paper's stiff PID closed loop (15 states, tau = 0.2 s, 20 s).

The loop of ``_problems.paper_loop`` (actuator poles down to -4e7 1/s). Error: max abs error of
the joint positions q (m or rad) at t = 0.1, 0.2, ..., T against a reference from scipy Radau by
the method of steps (segments of length tau, each with the previous segment's dense output as
the delayed state; exact Jacobian by ``jax.jacfwd``) at rtol 1e-9, atol 1e-12 (``REF_RTOL``).

Compared: jaxdelay ROS2 at several steps (and RK4 at dt = 1e-3, which the stiffness breaks);
scipy Radau method of steps at looser tolerances (the jitted JAX vector field called from
Python). jitcdde needs a symbolic (symengine) right-hand side and cannot take the JAX plant;
it is run instead on the loop LINEARISED at the initial state (same eigenvalues), over a short
horizon, to show what its explicit adaptive Bogacki-Shampine stepper does with this stiffness.
ddeint (scipy ``ode`` between grid points, linear history interpolation rebuilt every point) is
run over a short horizon with the JAX vector field. Peers are timed once (they are slow).

    python benchmarks/closed_loop_work_precision.py [--quick]
"""

from __future__ import annotations

import argparse
import time

import _common as c
import _problems as p
import jax
import numpy as np
from scipy.integrate import solve_ivp

import jaxdelay as jd

TAU = 0.2
REF_RTOL = 1e-9


def radau_method_of_steps(f, jac, y0, tau, t1, samples, rtol, atol):
    prev, y, nfev = None, np.asarray(y0, float), 0
    out = np.empty((len(samples), len(y)))
    for m in range(round(t1 / tau)):
        ta, tb = m * tau, (m + 1) * tau
        if prev is None:

            def delayed(s):
                return np.asarray(y0)
        else:

            def delayed(s, prev=prev):
                return prev(s - tau)

        sol = solve_ivp(
            lambda s, yy, d=delayed: np.asarray(f(s, yy, d(s))),
            (ta, tb),
            y,
            method="Radau",
            rtol=rtol,
            atol=atol,
            dense_output=True,
            jac=lambda s, yy, d=delayed: np.asarray(jac(s, yy, d(s))),
        )
        nfev += sol.nfev
        sel = (samples >= ta - 1e-12) & (samples <= tb + 1e-12)
        out[sel] = sol.sol(samples[sel]).T
        y, prev = sol.y[:, -1], sol.sol
    return out, nfev


def jitcdde_linearised(a0, a1, dy0, t_end, rtol, wall_cap):
    """jitcdde on d' = A0 d + A1 d(t - tau) from a constant offset; stops at ``wall_cap`` s."""
    from jitcdde import jitcdde, t, y

    n = a0.shape[0]
    f = [
        sum(float(a0[i, j]) * y(j) for j in range(n) if a0[i, j] != 0.0)
        + sum(float(a1[i, j]) * y(j, t - TAU) for j in range(n) if a1[i, j] != 0.0)
        for i in range(n)
    ]
    start = time.perf_counter()
    dde = jitcdde(f, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, verbose=False)
    compile_s = time.perf_counter() - start
    dde.constant_past(np.asarray(dy0, float), time=0.0)
    dde.set_integration_parameters(
        rtol=rtol, atol=rtol * 1e-3, first_step=1e-9, min_step=1e-14, max_step=TAU
    )
    dde.adjust_diff()
    start = time.perf_counter()
    reached, state = 0.0, None
    for target in np.linspace(t_end / 100, t_end, 100):
        state = dde.integrate(float(target))
        reached = float(target)
        if time.perf_counter() - start > wall_cap:
            break
    wall = time.perf_counter() - start
    return dict(
        compile_seconds=compile_s,
        reached_time=reached,
        seconds=wall,
        finite=bool(np.all(np.isfinite(state))),
        seconds_per_simulated_second=wall / reached if reached else float("nan"),
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--t1", type=float, default=None, help="horizon [s] (default 20)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    t1 = args.t1 or (2.0 if args.quick else 20.0)
    dts = [4e-3, 2e-3] if args.quick else [4e-3, 2e-3, 1e-3]
    repeats = 1

    loop, y0 = p.paper_loop()
    f = jax.jit(lambda t, y, yd: loop(t, y, yd))
    jac = jax.jit(jax.jacfwd(lambda t, y, yd: loop(t, y, yd), argnums=1))
    samples = np.round(np.arange(1, round(t1 / 0.1) + 1) * 0.1, 10)
    ref_start = time.perf_counter()
    ref, ref_nfev = radau_method_of_steps(f, jac, y0, TAU, t1, samples, REF_RTOL, REF_RTOL * 1e-3)
    ref_seconds = time.perf_counter() - ref_start
    ref_q = ref[:, 0:10:2]
    rows = []

    for method, dt in [("ros2", d) for d in dts] + [("rk4", 1e-3)]:

        def run(dt=dt, method=method):
            sol = jd.solve_dde(loop, y0, TAU, t1, dt, method=method)
            return c.block(sol)

        start = time.perf_counter()
        sol = run()
        first = time.perf_counter() - start
        best = min(first, c.best_time(run, repeats)) if method == "ros2" else first
        idx = np.rint(samples / sol.dt).astype(int)
        xs = np.asarray(sol.xs)
        err = float(np.max(np.abs(xs[idx][:, 0:10:2] - ref_q)))
        rows.append(
            dict(
                tool=f"jaxdelay {method}",
                setting=f"dt={dt:g}",
                error=err if np.isfinite(err) else float("inf"),
                seconds=best,
                compile_seconds=max(first - best, 0.0),
                result=jd.solver.RESULTS.describe(int(sol.result)),
                divergence_time=float(sol.divergence_time),
            )
        )

    for rtol in [1e-4, 1e-6]:
        start = time.perf_counter()
        out, nfev = radau_method_of_steps(f, jac, y0, TAU, t1, samples, rtol, rtol * 1e-3)
        rows.append(
            dict(
                tool="scipy Radau (method of steps)",
                setting=f"rtol={rtol:g}",
                error=float(np.max(np.abs(out[:, 0:10:2] - ref_q))),
                seconds=time.perf_counter() - start,
                nfev=nfev,
                result="successful",
            )
        )

    # ddeint: short horizon, JAX vector field called per evaluation
    try:
        from ddeint import ddeint

        y0n = np.asarray(y0)
        horizon = 0.02
        tt = np.linspace(0.0, horizon, 21)
        start = time.perf_counter()
        with np.errstate(all="ignore"):
            out = ddeint(lambda Y, s: np.asarray(f(s, Y(s), Y(s - TAU))), lambda s: y0n, tt)
        wall = time.perf_counter() - start
        rows.append(
            dict(
                tool="ddeint",
                setting=f"grid dt=1e-3, only {horizon} s",
                error=float("nan"),
                seconds=wall,
                result="finite" if np.all(np.isfinite(out)) else "non-finite",
                seconds_per_simulated_second=wall / horizon,
            )
        )
    except Exception as err:  # pragma: no cover
        rows.append(
            dict(
                tool="ddeint",
                setting="failed",
                error=float("nan"),
                seconds=float("nan"),
                result=f"{type(err).__name__}: {err}",
            )
        )

    # jitcdde: the linearised loop (cannot take the JAX plant symbolically)
    try:
        jac_d = jax.jit(jax.jacfwd(lambda t, y, yd: loop(t, y, yd), argnums=2))
        a0 = np.asarray(jac(0.0, y0, y0))
        a1 = np.asarray(jac_d(0.0, y0, y0))
        dy0 = np.zeros(len(y0))
        dy0[0:10:2] = -np.asarray(p.AMPLITUDE)  # the step's initial error
        info = jitcdde_linearised(
            a0,
            a1,
            dy0,
            t_end=0.2 if not args.quick else 0.05,
            rtol=1e-6,
            wall_cap=20.0 if not args.quick else 5.0,
        )
        rows.append(
            dict(
                tool="jitcdde (linearised loop)",
                setting="rtol=1e-6",
                error=float("nan"),
                result=f"reached t = {info['reached_time']:.3g} s, finite={info['finite']}",
                **info,
            )
        )
    except Exception as err:  # pragma: no cover
        rows.append(
            dict(
                tool="jitcdde (linearised loop)",
                setting="failed",
                error=float("nan"),
                seconds=float("nan"),
                result=f"{type(err).__name__}: {err}",
            )
        )

    c.print_table(
        ["tool", "setting", "max |q err|", "time [s]", "result"],
        [[r["tool"], r["setting"], r["error"], r["seconds"], r.get("result", "")] for r in rows],
        title=f"paper PID loop, tau = {TAU} s, T = {t1} s (reference: Radau MoS "
        f"rtol {REF_RTOL:g}, {ref_seconds:.0f} s)",
    )
    for r in rows:
        if "seconds_per_simulated_second" in r:
            print(
                f"{r['tool']}: {r['seconds_per_simulated_second']:.3g} s wall per simulated s"
                f" -> about {r['seconds_per_simulated_second'] * 20:.3g} s for 20 s"
            )
    path = c.write_json(
        "closed_loop_work_precision",
        dict(
            quick=args.quick,
            t1=t1,
            tau=TAU,
            reference=f"scipy Radau method of steps, rtol {REF_RTOL:g}, "
            f"atol {REF_RTOL * 1e-3:g} ({ref_nfev} f evals)",
            reference_seconds=ref_seconds,
            rows=rows,
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
