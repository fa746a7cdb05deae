"""Gradients through the adaptive Rodas4 solve (issue 19 item 1): replay vs forward mode.

Problem: the paper PID loop of ``_problems.paper_loop`` (15 states), tau = 0.2 s, 5 s, step at
t = 1 s (``jump_times``), rtol 1e-6 (atol 1e-9), output every 4 ms (1251 times);
loss = ``_problems.tracking_loss``; parameters: per-joint scales of Kp and Ki (10 leaves, 1.0).

Candidates, each ``jax.jit``-ed, timed in this process against one forward adaptive solve
(``solve_dde(dt=None)``), best of repeats after compile:

* ``replay``: ``solve_adaptive(gradient="replay")`` + ``jax.value_and_grad`` (the stop-gradient
  adaptive solve fixes the steps, a loop re-runs Rodas4 on exactly them, and its discrete
  adjoint runs them backwards, one VJP per step);
* ``forward``: ``solve_adaptive(gradient="forward")`` + ``adaptive_jacfwd`` (10 tangents
  through the ``lax.while_loop``);
* ``while`` (``--with-while``): today's reverse mode through the checkpointed while loop.

Accuracy: each gradient against (i) central finite differences of the adaptive loss at
rtol 1e-10 (step 1e-4 in the scales), (ii) central differences of the replayed loss on the
frozen rtol-1e-6 mesh (the discrete solution's own derivative), (iii) the converged fixed-step
ROS2 gradient (Richardson of dt = 1e-3 and 5e-4; ``--skip-fixed`` leaves it out).

    python benchmarks/adaptive_gradient.py [--repeats 3] [--with-while] [--skip-fixed]
"""

from __future__ import annotations

import argparse
import os
import time

import _common as c
import _problems as p
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd
import jaxdelay.solver.adaptive_gradient as ag
from jaxdelay.solver.adaptive_gradient import adaptive_jacfwd, replay_solve, solve_adaptive
from jaxdelay.solver.history import ConstantHistory

TAU, T1, RTOL = 0.2, 5.0, 1e-6
TS = jnp.linspace(0.0, T1, 1251)
JUMPS = jnp.asarray([1.0])


def _mem_mib(compiled):
    try:
        m = compiled.memory_analysis()
        return (m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes) / 2**20
    except Exception:  # pragma: no cover
        return float("nan")


def scaled_loop(scales):
    loop, y0 = p.paper_loop()
    pid = loop.controller
    pid = eqx.tree_at(lambda c_: (c_.Kp, c_.Ki), pid, (scales[:5] * pid.Kp, scales[5:] * pid.Ki))
    return eqx.tree_at(lambda lp: lp.controller, loop, pid), y0


def adaptive_loss(gradient, rtol=RTOL):
    def loss(scales):
        loop, y0 = scaled_loop(scales)
        if gradient is None:  # the plain forward solve of today's API
            sol = jd.solve_dde(loop, y0, TAU, T1, saveat=TS, jump_times=JUMPS, rtol=rtol,
                               throw=False)  # fmt: skip
        else:
            sol = solve_adaptive(loop, y0, TAU, T1, saveat=TS, jump_times=JUMPS, rtol=rtol,
                                 gradient=gradient)  # fmt: skip
        return p.tracking_loss(loop, TS, sol.xs)

    return loss


def frozen_mesh_loss(mesh):
    """The loss of the replay over a fixed mesh (its central differences: the discrete
    solution's derivative on that mesh)."""

    def loss(scales):
        loop, y0 = scaled_loop(scales)
        tau = jnp.asarray(TAU)
        dense, _, _ = replay_solve(loop, ConstantHistory(y0), tau, None, mesh, t0=0.0, t1=T1,
                                   jump_times=JUMPS)  # fmt: skip
        return p.tracking_loss(loop, TS, dense.evaluate(TS))

    return loss


def fixed_loss(dt):
    def loss(scales):
        loop, y0 = scaled_loop(scales)
        sol = jd.solve_dde(loop, y0, TAU, T1, dt, method="ros2", max_delay=TAU, throw=False)
        # the fixed grid holds the 4 ms output times (dt divides 4 ms): read them off it
        stride = round(0.004 / dt)
        return p.tracking_loss(loop, sol.ts[::stride], sol.xs[::stride])

    return loss


def central_differences(fn, x, h):
    f = jax.jit(fn)
    c.block(f(x))
    out = []
    for i in range(x.shape[0]):
        e = jnp.zeros_like(x).at[i].set(h)
        out.append((float(f(x + e)) - float(f(x - e))) / (2 * h))
    return np.asarray(out)


def timed_first(fn, x):
    start = time.perf_counter()
    out = c.block(fn(x))
    return out, time.perf_counter() - start


def rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--with-while", action="store_true")
    ap.add_argument("--skip-fixed", action="store_true")
    ap.add_argument("--skip-references", action="store_true")
    ap.add_argument("--only", nargs="*", help="candidates whose names start so")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    x = jnp.ones(10)
    load_before = os.getloadavg()

    fwd = jax.jit(adaptive_loss(None))
    value, fwd_first = timed_first(fwd, x)
    t_fwd = c.best_time(lambda: c.block(fwd(x)), 2 * args.repeats)
    loop, y0 = scaled_loop(x)
    steps = int(jd.solve_dde(loop, y0, TAU, T1, saveat=TS, jump_times=JUMPS, rtol=RTOL).num_steps)
    forward_row = dict(case="forward adaptive solve (solve_dde)", seconds=t_fwd,
                       compile_seconds=fwd_first - t_fwd, ratio=1.0, loss=float(value),
                       memory_mib=_mem_mib(fwd.lower(x).compile()))  # fmt: skip

    def replay_full_jacobian(scales):
        # the replay with the plain reverse mode of the step's whole Jacobian (traced here)
        ag.LOW_RANK_JACOBIAN_VJP = False
        try:
            return jax.value_and_grad(adaptive_loss("replay"))(scales)
        finally:
            ag.LOW_RANK_JACOBIAN_VJP = True

    candidates = {
        "replay (discrete adjoint)": jax.jit(jax.value_and_grad(adaptive_loss("replay"))),
        "replay, full-Jacobian VJP": jax.jit(replay_full_jacobian),
        "forward mode (jacfwd, 10 tangents)": jax.jit(
            lambda s: adaptive_jacfwd(adaptive_loss("forward"), s)
        ),
    }
    if args.with_while:
        candidates["while (checkpointed while loop, today)"] = jax.jit(
            jax.value_and_grad(adaptive_loss("while"))
        )
    rows, grads = [forward_row], {}
    for name, fn in candidates.items():
        if args.only and not any(name.startswith(o) for o in args.only):
            continue
        (v, g), first = timed_first(fn, x)
        # the forward solve and the gradient alternate, so that a change of load (other jobs on
        # the shared cores) hits both; forward mode costs 20-50 s a run: timed once
        reps = 1 if name.startswith("forward") else args.repeats
        t_f, t_g = [], []
        for _ in range(reps):
            t_f.append(c.best_time(lambda: c.block(fwd(x)), 1))
            t_g.append(c.best_time(lambda fn=fn: c.block(fn(x)), 1))
        t_g, t_f_here = min(t_g), min(t_f)
        grads[name] = np.asarray(g)
        rows.append(dict(case=name, seconds=t_g, compile_seconds=first - t_g,
                         ratio=t_g / t_f_here, forward_seconds_alternated=t_f_here,
                         loss=float(v), memory_mib=_mem_mib(fn.lower(x).compile())))  # fmt: skip
        ratio = t_g / t_f_here
        print(f"{name}: {t_g:.3f} s ({ratio:.2f}x), compile {first - t_g:.1f} s", flush=True)

    # --- references ------------------------------------------------------------------------
    refs = {}
    if args.skip_references:
        args.skip_fixed = True
    else:
        refs["central FD, adaptive rtol 1e-10"] = central_differences(adaptive_loss(None, 1e-10), x,
                                                                 1e-4)  # fmt: skip
        mesh = jd.solve_dde(loop, y0, TAU, T1, saveat=TS, jump_times=JUMPS, rtol=RTOL).dense
        refs["central FD, frozen rtol-1e-6 mesh"] = central_differences(
            frozen_mesh_loss(mesh), x, 1e-4
        )
        tight = jax.jit(jax.value_and_grad(adaptive_loss("replay", 1e-10)))
        refs["replay gradient at rtol 1e-10"] = np.asarray(tight(x)[1])
    if not args.skip_fixed:
        g1 = np.asarray(jax.jit(jax.grad(fixed_loss(1e-3)))(x))
        g2 = np.asarray(jax.jit(jax.grad(fixed_loss(5e-4)))(x))
        refs["fixed-step ROS2 dt 1e-3"] = g1
        refs["fixed-step ROS2 dt 5e-4"] = g2
        refs["fixed-step ROS2, Richardson (1e-3, 5e-4)"] = (4 * g2 - g1) / 3
    errors = {name: {ref: rel(g, r) for ref, r in refs.items()} for name, g in grads.items()}
    if "replay gradient at rtol 1e-10" in refs:
        errors["replay gradient at rtol 1e-10"] = {
            ref: rel(refs["replay gradient at rtol 1e-10"], r) for ref, r in refs.items()
        }
    names = [n for n in grads if n != "replay (discrete adjoint)"]
    if "replay (discrete adjoint)" in grads:
        refs_vs = grads["replay (discrete adjoint)"]
        for n in names:
            errors[n]["replay (discrete adjoint)"] = rel(grads[n], refs_vs)
    load_after = os.getloadavg()

    print(f"\nload average {load_before} -> {load_after}; {steps} accepted steps at rtol {RTOL}")
    c.print_table(
        [
            "case",
            "run [s]",
            "forward, alternated [s]",
            "/ forward (goal <= 4)",
            "compile [s] (goal <= 15)",
            "XLA MiB",
        ],
        [
            [
                r["case"],
                r["seconds"],
                r.get("forward_seconds_alternated", r["seconds"]),
                r["ratio"],
                r["compile_seconds"],
                r["memory_mib"],
            ]
            for r in rows
        ],  # fmt: skip
        title="paper PID loop, 5 s, tau 0.2 s, rtol 1e-6: d loss / d (Kp, Ki scales)",
    )
    names = sorted({r for e in errors.values() for r in e})
    c.print_table(
        ["gradient", *names],
        [[g, *(errors[g].get(r, "") for r in names)] for g in errors],
        title="relative error (2-norm) of each gradient against each reference",
    )
    path = c.write_json(
        "adaptive_gradient",
        dict(
            load_before=load_before,
            load_after=load_after,
            accepted_steps=steps,
            rows=rows,
            gradients={k: v.tolist() for k, v in grads.items()},
            references={k: np.asarray(v).tolist() for k, v in refs.items()},
            errors=errors,
        ),  # fmt: skip
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
