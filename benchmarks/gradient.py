"""Reverse-mode gradient cost and memory: d(loss)/d(tau, gain) vs one forward run.

Cases (each: ``jax.jit`` of the loss vs ``jax.jit(jax.grad(loss, (0, 1)))``, best of repeats):

1. 10-state linear DDE, RK4, ``x' = A0 x + g A1 x(t - tau)``, tau = 1, T = 20, dt = 0.01;
   loss = sum of squared states times dt; gradient w.r.t. (tau, g).
2. The paper's PID closed loop (``_problems.paper_loop``), ROS2, tau = 0.2 s, 5 s at
   dt = 1e-3 (2 s at 2e-3 with --quick; a 20 s gradient costs minutes on 2 cores);
   loss = integral of the squared joint tracking error; gradient w.r.t. (tau, a scale of Kp).
3. 1e6 steps: the linear DDE with dt = 0.01 over T = 1e4 (tau = 1, buffer 103 points), and the
   compiled memory analysis (no run) of T = 20 at dt = 2e-5 (tau = 1 is then 50 000 grid points:
   the ring buffer is 8 MB per checkpoint) with the default and a larger ``checkpoint_every``.
   Peak memory: XLA's compiled ``memory_analysis()`` (temp + argument + output bytes) and the
   process's ``ru_maxrss`` growth.

Goal: gradient time / forward time <= 4; the 1e6-step gradient fits in memory.

    python benchmarks/gradient.py [--quick] [--repeats 5]
"""

from __future__ import annotations

import argparse
import resource
import time

import _common as c
import _problems as p
import jax
import jax.numpy as jnp

import jaxdelay as jd


def _mem(compiled):
    try:
        m = compiled.memory_analysis()
        return dict(
            temp_bytes=int(m.temp_size_in_bytes),
            argument_bytes=int(m.argument_size_in_bytes),
            output_bytes=int(m.output_size_in_bytes),
            total_mib=(m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes)
            / 2**20,
        )
    except Exception as err:  # pragma: no cover
        return dict(error=f"{type(err).__name__}: {err}")


def _maxrss_mib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def linear_loss(t1, dt, checkpoint_every=None):
    a0, a1 = c.linear_system()
    A0, A1 = jnp.asarray(a0), jnp.asarray(a1)
    x0 = jnp.asarray(c.linear_x0())

    def vf(t, x, xd, g):
        return A0 @ x + g * (A1 @ xd)

    def loss(tau, g):
        sol = jd.solve_dde(
            vf, x0, tau, t1, dt, args=g, max_delay=1.0, checkpoint_every=checkpoint_every
        )
        return jnp.sum(sol.xs**2) * sol.dt

    return loss


def loop_loss(t1, dt):
    def loss(tau, g):
        loop, y0 = p.paper_loop(g)
        sol = jd.solve_dde(loop, y0, tau, t1, dt, method="ros2", max_delay=0.2)
        return p.tracking_loss(loop, sol.ts, sol.xs)

    return loss


def compare(name, loss, tau, g, repeats):
    fwd = jax.jit(loss)
    grad = jax.jit(jax.grad(loss, argnums=(0, 1)))
    args = (jnp.asarray(tau), jnp.asarray(g))
    start = time.perf_counter()
    c.block(fwd(*args))
    fwd_compile = time.perf_counter() - start
    start = time.perf_counter()
    dtau, dg = c.block(grad(*args))
    grad_compile = time.perf_counter() - start
    t_f = c.best_time(lambda: c.block(fwd(*args)), repeats)
    t_g = c.best_time(lambda: c.block(grad(*args)), repeats)
    mem_g = _mem(grad.lower(*args).compile())
    return dict(
        case=name,
        forward_seconds=t_f,
        grad_seconds=t_g,
        ratio=t_g / t_f,
        forward_compile_seconds=max(fwd_compile - t_f, 0.0),
        grad_compile_seconds=max(grad_compile - t_g, 0.0),
        dloss_dtau=float(dtau),
        dloss_dgain=float(dg),
        grad_memory=mem_g,
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    repeats = 2 if args.quick else args.repeats

    rows = [compare("linear DDE, RK4, 2000 steps", linear_loss(20.0, 0.01), 1.0, 1.0, repeats)]
    loop_t1, loop_dt = (2.0, 2e-3) if args.quick else (5.0, 1e-3)
    rows.append(
        compare(
            f"paper PID loop, ROS2, {round(loop_t1 / loop_dt)} steps",
            loop_loss(loop_t1, loop_dt),
            0.2,
            1.0,
            min(repeats, 2),
        )
    )

    # 1e6 steps (1e5 in --quick): run it, and measure memory
    big_t1 = 1e3 if args.quick else 1e4
    rss0 = _maxrss_mib()
    big = compare(
        f"linear DDE, RK4, {round(big_t1 / 0.01)} steps (T = {big_t1:g}, dt = 0.01)",
        linear_loss(big_t1, 0.01),
        1.0,
        1.0,
        1,
    )
    big["maxrss_growth_mib"] = _maxrss_mib() - rss0
    rows.append(big)

    # memory analysis only: 1e6 steps with a 50 000-point history
    mem_rows = []
    for every in (None, 20000):
        loss = linear_loss(20.0, 2e-5, checkpoint_every=every)
        args_ = (jnp.asarray(1.0), jnp.asarray(1.0))
        start = time.perf_counter()
        compiled = jax.jit(jax.grad(loss, argnums=(0, 1))).lower(*args_).compile()
        mem_rows.append(
            dict(
                case="linear DDE, 1e6 steps, dt = 2e-5, tau = 1 (M = 50003)",
                checkpoint_every=every or "default (1000)",
                compile_seconds=time.perf_counter() - start,
                grad_memory=_mem(compiled),
            )
        )

    c.print_table(
        [
            "case",
            "forward [ms]",
            "grad [ms]",
            "grad/forward (goal <= 4)",
            "grad compile [s]",
            "grad peak (XLA) [MiB]",
        ],
        [
            [
                r["case"],
                r["forward_seconds"] * 1e3,
                r["grad_seconds"] * 1e3,
                r["ratio"],
                r["grad_compile_seconds"],
                r["grad_memory"].get("total_mib", "n/a"),
            ]
            for r in rows
        ],
        title="reverse-mode gradient w.r.t. (tau, gain)",
    )
    print(f"ru_maxrss growth during the long run: {big['maxrss_growth_mib']:.0f} MiB")
    c.print_table(
        ["case", "checkpoint_every", "grad peak (XLA) [MiB]"],
        [
            [r["case"], r["checkpoint_every"], r["grad_memory"].get("total_mib", "n/a")]
            for r in mem_rows
        ],
        title="compiled memory of a 1e6-step gradient (not run)",
    )
    ratios = [r["ratio"] for r in rows]
    path = c.write_json(
        "gradient",
        dict(
            quick=args.quick,
            rows=rows,
            memory_only=mem_rows,
            goal=dict(
                goal="grad / forward <= 4", worst_ratio=max(ratios), reached=max(ratios) <= 4.0
            ),
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
