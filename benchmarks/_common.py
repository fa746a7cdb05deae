"""Shared helpers of the benchmark scripts (not a benchmark itself).

Problem definitions (the 10-state linear DDE, the paper's PID closed loop), timing, JSON output,
and the peers: scipy ``solve_ivp`` method of steps, jitcdde and ddeint. Every peer is optional: a
missing package is reported as such in the results instead of failing the script.
"""

from __future__ import annotations

import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

RESULTS_DIR = Path(__file__).parent / "results"

# --------------------------------------------------------------------------------------------
# timing and output
# --------------------------------------------------------------------------------------------


def best_time(fn, repeats: int = 5, min_total: float = 0.0) -> float:
    """Best wall time of ``fn()`` over ``repeats`` calls (``fn`` must block until done).

    With ``min_total > 0`` it keeps repeating until that many seconds were spent in total.
    """
    times = []
    spent = 0.0
    while len(times) < repeats or spent < min_total:
        t = time.perf_counter()
        fn()
        dt = time.perf_counter() - t
        times.append(dt)
        spent += dt
        if len(times) > 10 * max(repeats, 1) and spent >= min_total:
            break
    return min(times)


def timed(fn):
    """``(result, seconds)`` of one call of ``fn()``."""
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def block(x):
    return jax.block_until_ready(x)


def versions() -> dict:
    info = {
        "machine": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "numpy": np.__version__,
    }
    for name in ("jaxlib", "equinox", "scipy", "jitcdde", "ddeint", "symengine"):
        try:
            mod = __import__(name)
            info[name] = getattr(mod, "__version__", "installed")
        except Exception as err:  # pragma: no cover - peers are optional
            info[name] = f"unavailable ({type(err).__name__}: {err})"
    return info


def write_json(name: str, payload: dict, out_dir=None) -> Path:
    out = Path(out_dir) if out_dir else RESULTS_DIR
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{name}.json"
    payload = {"benchmark": name, "versions": versions(), **payload}
    path.write_text(json.dumps(payload, indent=2, default=_jsonable) + "\n")
    return path


def _jsonable(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def print_table(headers, rows, title=None):
    cells = [[_fmt(c) for c in r] for r in rows]
    widths = [
        max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)
    ]
    if title:
        print(f"\n## {title}")
    print("  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for r in cells:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


def _fmt(c):
    if isinstance(c, float):
        if c == 0.0 or not math.isfinite(c):
            return str(c)
        return f"{c:.3g}" if abs(c) < 1e4 else f"{c:.3e}"
    return str(c)


def interp_loglog(x_at, xs, ys):
    """log-log interpolation of ``y(x)`` at ``x_at`` from samples (``nan`` outside the range)."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = np.isfinite(xs) & np.isfinite(ys) & (xs > 0) & (ys > 0)
    xs, ys = xs[ok], ys[ok]
    if len(xs) < 2:
        return float("nan")
    order = np.argsort(xs)
    lx, ly = np.log(xs[order]), np.log(ys[order])
    t = np.log(x_at)
    if t < lx[0] or t > lx[-1]:
        return float("nan")
    return float(np.exp(np.interp(t, lx, ly)))


# --------------------------------------------------------------------------------------------
# the 10-state linear DDE  x' = A0 x + A1 x(t - tau),  x = 1 for t <= 0
# --------------------------------------------------------------------------------------------

N_LIN = 10


def linear_system(n: int = N_LIN, seed: int = 0):
    """A fixed random stable pair ``(A0, A1)`` (spectral abscissa about -0.1 at tau = 1).

    A0 = -0.6 I + 0.8 (skew part) + 0.1 (random part); A1 = 0.5 G / sqrt(n). Oscillatory and
    slowly decaying, so the states stay O(0.1-1) over T = 20.
    """
    rng = np.random.default_rng(seed)
    g = rng.normal(size=(n, n))
    skew = (g - g.T) / np.sqrt(2 * n)
    a0 = -0.6 * np.eye(n) + 0.8 * skew + 0.1 * rng.normal(size=(n, n)) / np.sqrt(n)
    a1 = 0.5 * rng.normal(size=(n, n)) / np.sqrt(n)
    return a0, a1


#: error metric: max abs error over these times (> 2 tau for every delay benchmarked, since
#: jitcdde is stepped exactly onto the breakpoints tau and 2 tau first)
LIN_T1 = 20.0
LIN_SAMPLES = np.arange(2.0, 21.0)


def linear_x0(n: int = N_LIN):
    return np.linspace(1.0, -1.0, n)


def scipy_method_of_steps(a0, a1, x0, tau, t1, sample_times, rtol, atol=None, method="DOP853"):
    """Method of steps for ``x' = A0 x + A1 x(t - tau)``, constant past ``x0``, by solve_ivp.

    Segment ``m`` covers ``[m tau, (m+1) tau]``; its delayed argument is the dense output of
    segment ``m - 1`` (the constant past for ``m = 0``). Breakpoints ``m tau`` are segment ends,
    so every segment's solution is smooth. Returns (states at ``sample_times``, n_fev).
    """
    atol = rtol * 1e-2 if atol is None else atol
    prev = None
    x = np.asarray(x0, float)
    out = np.empty((len(sample_times), len(x)))
    sample_times = np.asarray(sample_times, float)
    nfev = 0
    n_seg = math.ceil(t1 / tau - 1e-12)
    for m in range(n_seg):
        ta, tb = m * tau, min((m + 1) * tau, t1)
        if prev is None:
            forcing = a1 @ np.asarray(x0, float)

            def rhs(t, y, forcing=forcing):
                return a0 @ y + forcing
        else:

            def rhs(t, y, prev=prev):
                return a0 @ y + a1 @ prev(t - tau)

        sol = solve_ivp(rhs, (ta, tb), x, method=method, rtol=rtol, atol=atol, dense_output=True)
        nfev += sol.nfev
        sel = (sample_times >= ta) & (sample_times <= tb)
        if np.any(sel):
            out[sel] = sol.sol(sample_times[sel]).T
        x = sol.y[:, -1]
        prev = sol.sol
    return out, nfev


# --------------------------------------------------------------------------------------------
# jitcdde and ddeint (optional peers)
# --------------------------------------------------------------------------------------------


def jitcdde_linear(a0, a1, max_delay):
    """A compiled jitcdde module for the linear DDE with the delay as a control parameter.

    Returns ``(run, compile_seconds)`` where ``run(x0, tau, sample_times, rtol) -> states``; or
    raises ImportError when jitcdde is missing.
    """
    import symengine
    from jitcdde import jitcdde, t, y

    n = a0.shape[0]
    tau_s = symengine.Symbol("tau")
    f = [
        sum(float(a0[i, j]) * y(j) for j in range(n))
        + sum(float(a1[i, j]) * y(j, t - tau_s) for j in range(n))
        for i in range(n)
    ]
    start = time.perf_counter()
    dde = jitcdde(f, control_pars=[tau_s], max_delay=max_delay, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, verbose=False)
    compile_s = time.perf_counter() - start

    def run(x0, tau, sample_times, rtol, atol=None):
        atol = rtol * 1e-2 if atol is None else atol
        dde.purge_past()
        dde.constant_past(np.asarray(x0, float), time=0.0)
        dde.set_parameters(float(tau))
        dde.set_integration_parameters(
            rtol=rtol, atol=atol, first_step=min(1e-3, tau), max_step=max(tau, 1e-3), min_step=1e-12
        )
        # integrate exactly onto the breakpoints m tau (m = 1, 2) of the constant past, as
        # jitcdde's step_on_discontinuities does (it refuses delays given as control parameters)
        _step_onto(dde, [tau, 2.0 * tau])
        if min(sample_times) < dde.t - 1e-9:
            raise ValueError(f"sample times must be >= 2 tau = {2.0 * tau}")
        return np.array([dde.integrate(float(s)) for s in sample_times])

    return run, compile_s


def _step_onto(dde, targets):
    """Adaptive steps of jitcdde that land exactly on each of ``targets`` (absolute times)."""
    dde._initiate()
    dde.initial_discontinuities_handled = True
    for target in targets:
        while True:
            now = dde.DDE.get_t()
            if now >= target:
                break
            if dde.try_single_step(min(dde.dt, target - now)):
                dde.DDE.accept_step()


def ddeint_linear(a0, a1, x0, tau, ts):
    """ddeint (odeint on a grid, history from the grid by interpolation) on the linear DDE."""
    from ddeint import ddeint

    x0 = np.asarray(x0, float)

    def model(Y, t):
        return a0 @ Y(t) + a1 @ Y(t - tau)

    def past(t):
        return x0

    return ddeint(model, past, ts)
