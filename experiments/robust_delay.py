"""README table "Robust design over a delay range": gains robust over tau in [0.05, 0.3] s against
gains tuned at 0.2 s and eq. (19).

Robust: ``jaxdelay optimize --config experiments/robust_delay.toml`` (the delayed PD learned
over 16 Gauss-Lobatto delays of [0.05, 0.3] s, smooth worst case of the per-delay tracking
losses, delay-margin hinge at the top of the range). Tuned at 0.2 s: the same command with
``problem.tau = 0.2`` and no delay-margin term (the problem of ``experiments/compare.toml``).
eq. (19): the formula gains at omega0 = 100 rad/s. Either run is made when its directory has no
finished result (``runs/robust_delay``, ``runs/robust_delay_tuned``; ``--rerun``: always).

Each gain set is evaluated on the step at ``problem.eval_dt`` (1 ms) at 20 equispaced delays of
[0.05, 0.3] s (one vmapped :meth:`~jaxdelay.design.DesignProblem.metrics` over a
:class:`~jaxdelay.design.DelaySet`): the mean normalised tracking ISE at each, its worst case;
and the exact certificate (:meth:`~jaxdelay.design.DesignProblem.certificate`: stable at
tau = 0 and critical delay >= 0.3 s, from the crossing frequencies). Writes
``<robust run>/robust_delay.md`` (the markdown table), ``robust_delay.json`` and
``robust_delay.png`` (ISE vs tau, the critical delays marked), and prints the table.

    python experiments/robust_delay.py [--out runs/robust_delay] [--rerun]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdelay.app.commands import optimize  # noqa: E402
from jaxdelay.app.commands.common import Problem  # noqa: E402
from jaxdelay.app.config import resolve  # noqa: E402
from jaxdelay.control import DelayedPD  # noqa: E402
from jaxdelay.design import DelaySet, DesignProblem  # noqa: E402

#: the evaluation delays: 20 equispaced across the range (not the 16 training nodes)
EVAL_TAUS = np.linspace(0.05, 0.3, 20)
TUNED_AT = 0.2


def learned(config, out: Path, rerun: bool) -> DelayedPD:
    """The learned PD of an ``optimize`` run in ``out`` (run first when not finished)."""
    stage = out / "stages" / "optimize.npz"
    if rerun or not (out / "metrics.json").is_file():
        t = time.perf_counter()
        optimize.run(config, out, restart=rerun, force=True)
        print(f"optimize -> {out}: {time.perf_counter() - t:.1f} s")
    with np.load(stage) as g:
        return DelayedPD(jnp.asarray(g["Kp"]), jnp.asarray(g["Kv"]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(Path(__file__).parent / "robust_delay.toml"))
    parser.add_argument("--out", default="runs/robust_delay")
    parser.add_argument("--rerun", action="store_true")
    parser.add_argument("--replot", action="store_true", help="redraw the figure from the JSON")
    args = parser.parse_args(argv)
    out = Path(args.out)
    config = resolve(args.config)
    lo, hi = config.problem.tau
    if args.replot:
        data = json.loads((out / "robust_delay.json").read_text())
        sets = {s: r | {"critical_delay": float(r["critical_delay"])}
                for s, r in data["sets"].items()}  # fmt: skip
        figure(np.asarray(data["taus"]), sets, (lo, hi), out / "robust_delay.png")
        return
    tuned_config = resolve(
        args.config, [("problem", "tau", TUNED_AT), ("objective", "delay_margin", 0.0)]
    )
    problem = Problem.of(config)
    sets = {
        f"robust over [{lo:g}, {hi:g}] s": learned(config, out, args.rerun),
        f"tuned at {TUNED_AT:g} s": learned(
            tuned_config, out.with_name(out.name + "_tuned"), args.rerun
        ),
        "eq. (19)": problem.formula_gains(),
    }
    p = config.problem
    single = problem.design(p.reference, dt=p.eval_dt, robust=False)
    evaluation = DesignProblem(
        single.plant, single.reference, DelaySet(EVAL_TAUS), single.t1, p.eval_dt, single.terms,
        N=single.N,
    )  # fmt: skip
    t = time.perf_counter()
    table = {}
    for name, c in sets.items():
        m = evaluation.metrics(c, p.eval_dt)
        ise = np.asarray(m.tracking, float).mean(axis=1)
        ise = np.where(np.asarray(m.failed, bool), np.nan, ise)
        cert = evaluation.certificate(c)
        worst = int(np.nanargmax(ise))
        table[name] = {
            "Kp": np.asarray(c.Kp).tolist(),
            "Kv": np.asarray(c.Kv).tolist(),
            "ise": ise.tolist(),
            "ise_worst": float(ise[worst]),
            "tau_worst": float(EVAL_TAUS[worst]),
            "ise_mean": float(np.nanmean(ise)),
            "critical_delay": cert.critical_delay,
            "crossing_frequency": cert.crossing_frequency,
            "certified": cert.holds,
        }
    seconds = time.perf_counter() - t
    names = list(table)
    fmt = lambda v: "-" if not math.isfinite(v) else f"{v:.4g}"  # noqa: E731
    lines = [
        f"Mean normalised tracking ISE on the step at dt = {p.eval_dt:g} s (rows: delay tau [s]), "
        f"its worst case over the {len(EVAL_TAUS)} delays, and the exact certificate on "
        f"[0, {hi:g}] s (critical delay from the crossing frequencies).",
        "",
        "| tau [s] | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for i, tau in enumerate(EVAL_TAUS):
        lines.append(f"| {tau:.4g} | " + " | ".join(fmt(table[s]["ise"][i]) for s in names) + " |")
    lines += [
        "| **worst case** | " + " | ".join(
            f"**{fmt(table[s]['ise_worst'])}** (tau = {table[s]['tau_worst']:.3g})" for s in names
        ) + " |",
        "| mean over the 20 | " + " | ".join(fmt(table[s]["ise_mean"]) for s in names) + " |",
        "| critical delay tau_c [s] | " + " | ".join(
            fmt(table[s]["critical_delay"]) for s in names) + " |",
        f"| stable for every tau in [0, {hi:g}] s | " + " | ".join(
            "yes" if table[s]["certified"] else "**no**" for s in names) + " |",
    ]  # fmt: skip
    text = "\n".join(lines)
    print(text)
    for s in names:
        print(s, "Kp", np.round(table[s]["Kp"], 3), "Kv", np.round(table[s]["Kv"], 4))
    print(f"evaluation of {len(names)} gain sets at {len(EVAL_TAUS)} delays: {seconds:.1f} s")
    out.mkdir(parents=True, exist_ok=True)
    (out / "robust_delay.md").write_text(text + "\n")
    clean = {
        s: {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in r.items()}
        for s, r in table.items()
    }  # fmt: skip
    (out / "robust_delay.json").write_text(
        json.dumps({"taus": EVAL_TAUS.tolist(), "sets": clean}, indent=2)
    )
    figure(EVAL_TAUS, table, (lo, hi), out / "robust_delay.png")
    print(f"wrote {out / 'robust_delay.md'}, robust_delay.json, robust_delay.png")


def figure(taus, table, span, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the axis shows the range and the critical delays up to twice its top; a farther one (eq.
    # (19)'s, about 128 s) is in the legend only
    tcs = [float(r["critical_delay"]) for r in table.values()]
    near = [t for t in tcs if math.isfinite(t) and t <= 2 * span[1]]
    right = max([span[1] * 1.1] + [t * 1.08 for t in near])
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for (name, r), color in zip(table.items(), ("C0", "C1", "C2"), strict=False):
        tc = float(r["critical_delay"])
        ax.semilogy(taus, r["ise"], "o-", color=color, ms=3.5, label=f"{name} (tau_c {tc:.4g} s)")
        if math.isfinite(tc) and tc <= right:
            ax.axvline(tc, color=color, ls="--", lw=1)
            ax.annotate(f"tau_c {tc:.3g} s", (tc, 0.97), xycoords=("data", "axes fraction"),
                        rotation=90, va="top", ha="right", color=color, fontsize=8)  # fmt: skip
    ax.axvspan(*span, color="0.92", zorder=0, label=f"design range [{span[0]:g}, {span[1]:g}] s")
    ax.set_xlim(0, right)
    ax.set_xlabel("delay tau [s]")
    ax.set_ylabel("mean normalised tracking ISE (step)")
    ax.set_title("Robust vs tuned-at-0.2 s vs eq. (19) gains; dashed: critical delays")
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
