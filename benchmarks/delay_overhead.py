"""Delay overhead: a jaxdelay RK4 DDE solve vs the same RK4 as a plain ``lax.scan`` ODE.

Both integrate the 10-state linear vector field ``f(t, x, xd) = A0 x + A1 xd`` with the same
step count and return the whole trajectory; the ODE baseline is a hand-written RK4 ``lax.scan``
with ``xd = x`` (no history, no buffer). Both are jitted (so jaxdelay's host-side checks run at
trace time only) and vmapped over the batch. Batch 1 and 256, several history-buffer sizes
(``max_delay`` / dt = 10 .. 1000 grid points); delays spread over ``[max_delay/2, max_delay]``.

Goal: DDE time / ODE time <= 1.25.

    python benchmarks/delay_overhead.py [--quick] [--steps 2000] [--repeats 7]
"""

from __future__ import annotations

import argparse

import _common as c
import jax
import jax.numpy as jnp
import numpy as np

import jaxdelay as jd


def ode_rk4(vf, x0, t1, n_steps):
    """Plain RK4 ``lax.scan`` of ``x' = vf(t, x, x, None)``; trajectory ``(n_steps + 1, n)``."""
    h = t1 / n_steps

    def step(x, k):
        t = k * h
        k1 = vf(t, x, x, None)
        x2 = x + 0.5 * h * k1
        k2 = vf(t + 0.5 * h, x2, x2, None)
        x3 = x + 0.5 * h * k2
        k3 = vf(t + 0.5 * h, x3, x3, None)
        x4 = x + h * k3
        k4 = vf(t + h, x4, x4, None)
        x_new = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x_new, x_new

    _, xs = jax.lax.scan(step, x0, jnp.arange(n_steps, dtype=x0.dtype))
    return jnp.concatenate([x0[None], xs])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    repeats = 3 if args.quick else args.repeats
    n_steps = 500 if args.quick else args.steps
    buffers = [10, 1000] if args.quick else [10, 100, 1000]
    batches = [1, 256]

    a0, a1 = c.linear_system()
    A0, A1 = jnp.asarray(a0), jnp.asarray(a1)
    t1 = 20.0
    h = t1 / n_steps

    def vf(t, x, xd, args):
        return A0 @ x + A1 @ xd

    rows = []
    for batch in batches:
        x0s = jnp.asarray(np.tile(c.linear_x0(), (batch, 1)))
        ode = jax.jit(jax.vmap(lambda x0: ode_rk4(vf, x0, t1, n_steps)))
        c.block(ode(x0s))
        t_ode = c.best_time(lambda ode=ode, x0s=x0s: c.block(ode(x0s)), repeats)
        for points in buffers:
            max_delay = points * h
            taus = jnp.asarray(np.linspace(0.5, 1.0, batch) * max_delay)
            dde = jax.jit(
                jax.vmap(
                    lambda x0, tau, md=max_delay: (
                        jd.solve_dde(vf, x0, tau, t1, h, method="rk4", max_delay=md).xs
                    )
                )
            )
            c.block(dde(x0s, taus))
            t_dde = c.best_time(
                lambda dde=dde, x0s=x0s, taus=taus: c.block(dde(x0s, taus)), repeats
            )
            rows.append(
                dict(
                    batch=batch,
                    buffer_points=points + 3,
                    max_delay=max_delay,
                    steps=n_steps,
                    ode_seconds=t_ode,
                    dde_seconds=t_dde,
                    ratio=t_dde / t_ode,
                    dde_us_per_step_per_traj=t_dde / n_steps / batch * 1e6,
                )
            )

    c.print_table(
        [
            "batch",
            "buffer M",
            "ODE scan [ms]",
            "DDE [ms]",
            "DDE/ODE (goal <= 1.25)",
            "DDE us/step/traj",
        ],
        [
            [
                r["batch"],
                r["buffer_points"],
                r["ode_seconds"] * 1e3,
                r["dde_seconds"] * 1e3,
                r["ratio"],
                r["dde_us_per_step_per_traj"],
            ]
            for r in rows
        ],
        title=f"RK4, n = 10, {n_steps} steps",
    )
    ratios = [r["ratio"] for r in rows]
    path = c.write_json(
        "delay_overhead",
        dict(
            quick=args.quick,
            rows=rows,
            goal=dict(
                goal="DDE / ODE <= 1.25",
                worst_ratio=max(ratios),
                best_ratio=min(ratios),
                reached=max(ratios) <= 1.25,
            ),
        ),
        args.out,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
