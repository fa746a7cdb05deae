"""README table "Exact FTS as a design objective": eq. (19), learned without and with the FTS term.

Finite-time stability in the paper's own sense (Definition 3): initial functions bounded
pointwise, ``|phi(s)|_W <= alpha``, must keep ``|x(t)|_W < beta`` on ``[0, T]``
(:class:`~jaxdelay.stability.SupNorm`, ``|v|_W = max_i w_i |v_i|``, the robot weight
``state_weight(amplitude, 10 rad/s)``).

Without: the learned gains of ``jaxdelay compare --config experiments/compare.toml`` (tracking
only; :data:`jaxdelay.paper.fts_table.LEARNED_PD`). With: the run of
``jaxdelay optimize --config experiments/fts_design.toml --out runs/fts_design`` (same problem
and optimiser, plus the ``fts`` term: the smooth sup-norm hinge on ``[0, fts_target]`` at
``beta / alpha``; its weight is the one ``experiments/fts_front.py`` found). Each gain set is
evaluated on the step at ``eval_dt`` (tracking), the linearised loop (spectral abscissa,
critical delay, Theorem 1 at ``alpha``, ``beta``) and exact sup-norm FTS at ``beta / alpha``:
the horizon ``T*`` on ``[0, max(T, 5 s)]`` (polished, and on the refined mesh), the state that
reaches its bound first, max ``G`` and the margin over ``[0, T]``; beside it the M2 horizon
(L2 history, :class:`~jaxdelay.stability.M2` by :class:`~jaxdelay.stability.MethodOfSteps`) on
``[0, T]``, which is not Definition 3. Writes ``<run>/fts_table.json`` and prints a markdown
table.

    python experiments/fts_design.py --learned runs/fts_design
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdelay.app.commands.common import Problem  # noqa: E402
from jaxdelay.app.config import resolve  # noqa: E402
from jaxdelay.control import DelayedPD  # noqa: E402
from jaxdelay.design import FTS_BANDWIDTH  # noqa: E402
from jaxdelay.design.sweep import critical_delays  # noqa: E402
from jaxdelay.paper.fts_table import LEARNED_PD, state_name  # noqa: E402
from jaxdelay.stability import (  # noqa: E402
    M2,
    MethodOfSteps,
    RadauSteps,
    SupNorm,
    fts,
    state_weight,
)

#: the sup-norm horizon is computed on [0, max(T, EVAL_T_MAX)] so that one beyond T shows
EVAL_T_MAX = 5.0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--learned", default="runs/fts_design")
    parser.add_argument("--config", default=str(Path(__file__).parent / "fts_design.toml"))
    args = parser.parse_args(argv)
    config = resolve(args.config)
    problem = Problem.of(config)
    design = problem.design("step", dt=config.problem.eval_dt)
    pd = lambda g: DelayedPD(jnp.asarray(g["Kp"]), jnp.asarray(g["Kv"]))  # noqa: E731
    with np.load(Path(args.learned) / "stages" / "optimize.npz") as learned:
        with_fts = pd(learned)
    sets = {
        "eq. (19)": problem.formula_gains(),
        "learned, tracking only": pd(LEARNED_PD),
        "learned, tracking + FTS": with_fts,
    }
    tc = critical_delays(design, list(sets.values()))
    R = state_weight(problem.robot.amplitude, FTS_BANDWIDTH)
    o = config.objective
    T = o.fts_target
    t_max = max(T, EVAL_T_MAX)
    table = {}
    for i, (name, c) in enumerate(sets.items()):
        m = design.metrics(c)
        lin = design.linearize(c)
        sup, fine = (
            fts(lin.A0, lin.A1, design.tau, o.alpha, o.beta, norm=SupNorm(), weight=R,
                t_max=t_max, t_final=T, method=k)
            for k in (RadauSteps(), RadauSteps().refined())
        )  # fmt: skip
        m2 = fts(lin.A0, lin.A1, design.tau, o.alpha, o.beta, norm=M2(), weight=R, t_max=T,
                 method=MethodOfSteps())  # fmt: skip
        inside = np.asarray(sup.ts) <= T
        horizon = float(sup.horizon)
        table[name] = {
            "Kp": np.asarray(c.Kp).tolist(),
            "Kv": np.asarray(c.Kv).tolist(),
            "tracking": float(np.mean(m.tracking)),
            "abscissa": float(m.abscissa),
            "critical_delay": float(tc[i]),
            "theorem1_horizon": float(m.theorem1_horizon),
            "fts_horizon": horizon,
            "fts_horizon_refined": float(fine.horizon),
            "fts_bound_reached_by": (
                state_name(int(sup.worst_row), problem.robot.n) if math.isfinite(horizon) else "-"
            ),
            "fts_max_growth": float(np.max(np.asarray(sup.growth)[inside])),
            "fts_margin": float(sup.margin),
            "fts_margin_refined": float(fine.margin),
            "m2_horizon": float(m2.horizon),
        }
    cols = [k for k in next(iter(table.values())) if k not in ("Kp", "Kv")]
    fmt = lambda v: v if isinstance(v, str) else f"{v:.3g}"  # noqa: E731
    print(
        f"sup-norm FTS (Definition 3, robot weight) at beta/alpha = {o.beta / o.alpha:g}: T* on "
        f"[0, {t_max:g}] s, max G and margin on [0, {T:g}] s; M2 T* on [0, {T:g}] s"
    )
    print("| gains | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 1) + "|")
    for name, row in table.items():
        print(f"| {name} | " + " | ".join(fmt(row[c]) for c in cols) + " |")
    for name, row in table.items():
        print(name, "Kp", np.round(row["Kp"], 4), "Kv", np.round(row["Kv"], 4))
    out = Path(args.learned) / "fts_table.json"
    # JSON has no inf: write it as the string "inf"
    clean = {
        s: {
            k: (v if not isinstance(v, float) or math.isfinite(v) else str(v)) for k, v in r.items()
        }
        for s, r in table.items()
    }
    out.write_text(json.dumps(clean, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
