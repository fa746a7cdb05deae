"""Today's dense spectral abscissa against the certified small-degree solve and continuation.

Issue 19, items 4 and 5, everything in one process (the machine is shared: ratios of runs in
the same process, interleaved, and the load average are what to read):

* one ``spectral_abscissa`` call on the paper loops (eq. 19 PD, PID, computed torque, learned
  PD, linearised from the model; and the printed A_L0, A_L1) at tau = 0.2 s: today's dense
  N = 24 ``geev`` (``DenseGenerator``) against ``PolishedGenerator`` (degrees 6 and 12, Newton
  on the exact equation, certificate, dense fallback). Goal <= 10 ms, same abscissa to 1e-9;
* the stability part of a sweep over ``T`` delays of the PD loop: one vmapped dense solve per
  delay (today) against root continuation (``continued_roots``), on [0, 0.4] s and [0.1, 0.4] s.
  Goal >= 2000 delays/s, same abscissae to 1e-9;
* the whole ``delay_sweep`` of the gain-design problem of ``design.py`` (paper robot, PD, 2 s at
  4 ms): today's dense solve per delay (in a fresh process), the polished default per delay,
  and ``continuation=True``. Goal >= 200 delays/s on 2 cores.

Writes ``benchmarks/results/polished_abscissa.json`` and prints tables.

    python benchmarks/polished_abscissa.py [--repeats 15] [--delays 256] [--quick]
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import _common as c  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxdelay as jd  # noqa: E402
import jaxdelay.stability as st  # noqa: E402
from jaxdelay.stability.polished_abscissa import PolishedGenerator  # noqa: E402
from jaxdelay.stability.root_continuation import continued_roots  # noqa: E402
from jaxdelay.stability.spectrum import DenseGenerator, one_lapack_thread  # noqa: E402


def loops():
    from jaxdelay.paper.fts_table import learned_pd, loop_matrices
    from jaxdelay.paper.model_stability_section import build_controllers

    plant, q0 = jd.paper_plant(), jd.paper.PAPER_Q0
    ctrls = build_controllers(plant, q0)
    out = {
        "eq. (19) PD": loop_matrices(plant, ctrls["pd"], q0)[:2],
        "PID": loop_matrices(plant, ctrls["pid"], q0)[:2],
        "computed torque": loop_matrices(plant, ctrls["computed-torque"], q0)[:2],
        "learned PD": loop_matrices(plant, learned_pd(), q0)[:2],
        "printed A_L0, A_L1": tuple(np.asarray(a) for a in jd.paper.paper_matrices()),
    }
    return {k: (jnp.asarray(a), jnp.asarray(b)) for k, (a, b) in out.items()}


def _interleaved(fns: dict, repeats: int) -> dict:
    """Min and median wall time of each ``fn()`` (already compiled), calls interleaved."""
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t)
    return {k: {"min_s": min(v), "median_s": float(np.median(v))} for k, v in times.items()}


def single_calls(systems, tau, repeats):
    methods = {"dense N=24 (today)": DenseGenerator(), "polished 6/12": PolishedGenerator()}
    rows, out = [], {}
    for name, (A0, A1) in systems.items():
        fns, vals, dense_flag, compile_s = {}, {}, None, {}
        for label, m in methods.items():
            f = jax.jit(lambda a, b, t, m=m: st.spectral_abscissa(a, b, t, method=m))
            info = jax.jit(lambda a, b, t, m=m: st.rightmost_roots_info(a, b, t, 1, method=m).dense)
            _, compile_s[label] = c.timed(lambda f=f, a=A0, b=A1: c.block(f(a, b, tau)))
            vals[label] = float(f(A0, A1, tau))
            if label.startswith("polished"):
                dense_flag = bool(info(A0, A1, tau))
            fns[label] = lambda f=f, a=A0, b=A1: c.block(f(a, b, tau))
        t = _interleaved(fns, repeats)
        d, p = (t[k]["min_s"] for k in methods)
        diff = abs(vals["polished 6/12"] - vals["dense N=24 (today)"])
        out[name] = dict(
            n=int(A0.shape[0]),
            times=t,
            compile_s=compile_s,
            abscissa=vals,
            abs_diff=diff,
            polished_fell_back=dense_flag,
        )
        rows.append([name, A0.shape[0], d * 1e3, p * 1e3, d / p, diff, dense_flag])
    c.print_table(
        ["loop", "n", "dense [ms]", "polished [ms]", "ratio", "|diff|", "fallback"],
        rows,
        title=f"one spectral_abscissa at tau = {tau} s (min of {repeats}, goal <= 10 ms)",
    )
    return out


def sweeps(systems, T, repeats):
    rows, out = [], {}
    with one_lapack_thread():
        for name in ("eq. (19) PD", "learned PD"):
            A0, A1 = systems[name]
            for lo in (0.0, 0.1):
                taus = np.linspace(lo, 0.4, T)
                per_delay = jax.jit(
                    jax.vmap(
                        lambda t, a=A0, b=A1: st.spectral_abscissa(a, b, t, method=DenseGenerator())
                    )
                )
                today = np.asarray(per_delay(jnp.asarray(taus)))
                res = continued_roots(A0, A1, taus)
                fns = {
                    "per delay, dense (today)": lambda p=per_delay, t=taus: c.block(
                        p(jnp.asarray(t))
                    ),
                    "continuation": lambda t=taus, a=A0, b=A1: continued_roots(a, b, t),
                }
                t = _interleaved(fns, repeats)
                a, b = (t[k]["min_s"] for k in fns)
                diff = float(np.nanmax(np.abs(res.abscissa - today)))
                key = f"{name}, tau in [{lo}, 0.4]"
                out[key] = dict(
                    delays=T,
                    times=t,
                    delays_per_s={k: T / v["min_s"] for k, v in t.items()},
                    max_abs_diff=diff,
                    global_solves=int(res.global_solve.sum()),
                    redone=int(res.redone.sum()),
                    crossings=None if res.crossings is None else res.crossings.tolist(),
                )
                rows.append([key, T / a, T / b, a / b, diff, int(res.global_solve.sum())])
    c.print_table(
        ["sweep", "today [delays/s]", "continuation [delays/s]", "ratio", "max |diff|", "globals"],
        rows,
        title=f"stability part of a sweep over {T} delays (goal >= 2000 delays/s)",
    )
    return out


def whole_sweep(T, repeats, dense_default=False):
    """``delay_sweep`` per delay (the default) and with ``continuation=True``; with
    ``dense_default`` only the per-delay sweep, with today's dense solve (``DEFAULT_METHOD``)."""
    from design import problem as design_problem

    import jaxdelay.stability.spectrum as spectrum
    from jaxdelay.control import DelayedPD
    from jaxdelay.design import with_max_delay
    from jaxdelay.design.sweep import delay_sweep

    if dense_default:
        spectrum.DEFAULT_METHOD = DenseGenerator()
    _, _, design, gains = design_problem()
    prob = with_max_delay(design, 0.4).problem
    ctrl = DelayedPD(gains["Kp"], gains["Kv"])
    taus = np.linspace(0.0, 0.4, T)
    per = "per delay, dense N=24 (today)" if dense_default else "per delay, polished (default)"
    runs = {per: lambda: delay_sweep(prob, ctrl, taus)}
    if not dense_default:
        runs["continuation=True"] = lambda: delay_sweep(prob, ctrl, taus, continuation=True)
    compile_s, outs = {}, {}
    for k, f in runs.items():
        outs[k], compile_s[k] = c.timed(f)
    t = _interleaved(runs, repeats)
    return dict(
        delays=T,
        devices=len(jax.devices()),
        times=t,
        compile_s=compile_s,
        delays_per_s={k: T / v["min_s"] for k, v in t.items()},
        abscissa={k: v.metrics.abscissa.tolist() for k, v in outs.items()},
        stable={k: v.metrics.stable.tolist() for k, v in outs.items()},
    )


def whole_sweeps(T, repeats):
    """Today's per-delay dense sweep in a fresh process (so that no compiled sweep is shared),
    then the polished default and continuation here."""
    import json
    import subprocess
    import sys

    cmd = [sys.executable, __file__, "--whole-only", "--delays", str(T), "--repeats", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=True)
    today = json.loads(proc.stdout.strip().splitlines()[-1])
    here = whole_sweep(T, repeats)
    out = {k: {**today[k], **v} if isinstance(v, dict) else v for k, v in here.items()}
    ref = np.asarray(next(iter(today["abscissa"].values())))
    rows = []
    for k, v in out["times"].items():
        a = np.asarray(out["abscissa"][k])
        rows.append([k, v["min_s"], T / v["min_s"], float(np.nanmax(np.abs(a - ref)))])
    c.print_table(
        ["delay_sweep", "wall [s]", "delays/s", "max |diff| vs today"],
        rows,
        title=f"whole delay_sweep, {T} delays in [0, 0.4] s, {out['devices']} device(s) "
        "(goal >= 200 delays/s; today's row from a fresh process)",
    )
    out["max_abs_diff_vs_today"] = {r[0]: r[3] for r in rows}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--delays", type=int, default=256)
    ap.add_argument("--tau", type=float, default=0.2)
    ap.add_argument("--quick", action="store_true", help="3 repeats, 64 delays, no delay_sweep")
    ap.add_argument("--out", default=None)
    ap.add_argument("--whole-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.whole_only:  # the subprocess of whole_sweeps: today's dense per-delay sweep
        import json

        with one_lapack_thread():
            print(json.dumps(whole_sweep(args.delays, args.repeats, dense_default=True)))
        return
    repeats, T = (3, 64) if args.quick else (args.repeats, args.delays)
    load = {"start": os.getloadavg()}
    print(f"load average at start: {load['start']}, cpus {os.cpu_count()}")
    systems = loops()
    with one_lapack_thread():
        single = single_calls(systems, args.tau, repeats)
    sw = sweeps(systems, T, max(2, repeats // 5))
    whole = None if args.quick else whole_sweeps(T, 2)
    load["end"] = os.getloadavg()
    print(f"load average at end: {load['end']}")
    path = c.write_json(
        "polished_abscissa",
        dict(
            load_average=load,
            cpus=os.cpu_count(),
            tau=args.tau,
            repeats=repeats,
            single_abscissa=single,
            stability_sweep=sw,
            delay_sweep=whole,
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
