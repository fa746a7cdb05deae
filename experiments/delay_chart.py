"""Stability charts of the paper loop with two delays instead of one (issue 20, item 3).

The paper's robot at rest on q0 under eq. (19)'s PD and PID (``build_controllers``), linearised
once (:func:`jaxdelay.linearize`, eqs. 12-13); then, with :func:`delay_plane_chart`:

* **sensing against actuation delay** (:meth:`Linearization.sensing_and_actuation`): the state
  measured ``tau_s`` late and the command applied ``tau_a`` late. Every feedback path runs
  through both delays, so the characteristic equation depends on ``tau_s + tau_a`` only; the
  chart shows it, and the script checks it against the one-delay abscissa at the sum.
* **a sensing delay per joint group** (:meth:`Linearization.joint_delays`): the prismatic joints
  1-3 measured ``tau_1`` late, the revolute joints 4-5 ``tau_2`` late: a genuinely
  two-dimensional chart, whose boundary is the set of critical delay pairs.

Writes ``<out>/delay_chart.json`` and the figure ``<out>/delay_chart.png``; prints a table.

    python experiments/delay_chart.py --out experiments/results/delay_chart [--points 21]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxdelay as jd  # noqa: E402
from jaxdelay.paper.model_stability_section import build_controllers  # noqa: E402
from jaxdelay.reference import JointStep  # noqa: E402
from jaxdelay.stability.charts import delay_plane_chart, tau_chart  # noqa: E402


def sensing_actuation(a, b):
    """``(tau_s, tau_a) -> (tau_a, tau_s, tau_s + tau_a)``, the order of
    :meth:`Linearization.sensing_and_actuation`."""
    return jnp.stack([b, a, a + b])


def two_groups(a, b):
    return jnp.stack([a, b])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="experiments/results/delay_chart")
    parser.add_argument("--points", type=int, default=21)
    parser.add_argument("--tau-max", type=float, default=0.4)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plant, q0 = jd.paper_plant(), jnp.asarray(jd.paper.PAPER_Q0)
    controllers = build_controllers(plant, q0)
    grid = np.linspace(0.0, args.tau_max, args.points)
    results, charts = {}, {}
    for name in ("pd", "pid"):
        lin = jd.linearize(jd.ClosedLoop(plant, controllers[name], JointStep(q0, q0, 0.0)))
        t0 = time.perf_counter()
        A0s, A1s = lin.sensing_and_actuation()
        sa = delay_plane_chart(A0s, A1s, grid, grid, sensing_actuation)
        A0g, A1g = lin.joint_delays([[0, 1, 2], [3, 4]])
        jg = delay_plane_chart(A0g, A1g, grid, grid, two_groups)
        seconds = time.perf_counter() - t0
        # the sum rule: the (tau_s, tau_a) chart against the one-delay abscissa at tau_s + tau_a
        S, T = np.meshgrid(grid, grid)
        one = np.asarray(tau_chart(lin.A0, lin.A1, (S + T).ravel()).abscissa).reshape(S.shape)
        sum_rule = float(np.nanmax(np.abs(np.asarray(sa.abscissa) - one)))
        crit = float(jd.stability.critical_delay(lin.A0, lin.A1))
        results[name] = {
            "critical_delay_one_delay_s": crit,
            "sum_rule_max_abs_difference": sum_rule,
            "chart_seconds": seconds,
            "grid_s": grid.tolist(),
            "sensing_actuation_abscissa": np.asarray(sa.abscissa).tolist(),
            "joint_groups_abscissa": np.asarray(jg.abscissa).tolist(),
        }
        charts[name] = (sa, jg, crit)
        print(
            f"{name}: critical delay {crit:.4f} s; (tau_s, tau_a) chart minus one-delay abscissa "
            f"at tau_s + tau_a: max {sum_rule:.1e} 1/s; two charts of {args.points}^2 points "
            f"in {seconds:.1f} s"
        )
    (out / "delay_chart.json").write_text(json.dumps(results, indent=2))
    _figure(charts, out / "delay_chart.png")
    print(f"wrote {out / 'delay_chart.json'} and {out / 'delay_chart.png'}")


def _figure(charts, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(9, 8), constrained_layout=True)
    titles = {"pd": "eq. (19) PD", "pid": "eq. (19) PID"}
    for row, (name, (sa, jg, crit)) in enumerate(charts.items()):
        for col, (chart, xl, yl, what) in enumerate(
            (
                (sa, "sensing delay tau_s [s]", "actuation delay tau_a [s]", "sensing/actuation"),
                (jg, "joints 1-3 delay [s]", "joints 4-5 delay [s]", "per joint group"),
            )
        ):
            ax = axes[row, col]
            a = np.asarray(chart.abscissa)
            lim = np.nanmax(np.abs(a))
            mesh = ax.pcolormesh(
                np.asarray(chart.x), np.asarray(chart.y), a, cmap="RdBu_r", vmin=-lim,
                vmax=lim, shading="nearest",
            )  # fmt: skip
            ax.contour(np.asarray(chart.x), np.asarray(chart.y), a, levels=[0.0], colors="k")
            top = float(np.max(np.asarray(chart.x)))
            if crit <= top and col == 0:  # the sum rule: tau_s + tau_a = critical delay
                ax.plot([0, crit], [crit, 0], "--", color="0.3", lw=1, label="sum = critical")
            elif crit <= top:  # equal delays: the one-delay critical delay on the diagonal
                ax.plot([crit], [crit], "o", color="0.3", label="equal delays: critical")
            else:
                ax.text(0.02, 0.95, f"critical delay {crit:.0f} s", transform=ax.transAxes)
            ax.set(xlabel=xl, ylabel=yl, title=f"{titles[name]}: {what}")
            if crit <= top:
                ax.legend(loc="upper right", fontsize=8)
            fig.colorbar(mesh, ax=ax, label="spectral abscissa [1/s] (black: 0)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
