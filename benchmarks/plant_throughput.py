"""Cost of one evaluation of the paper's plant x' = f(x, u) (eq. 10): single call vs vmapped batch.

Writes ``benchmarks/results/plant_throughput.json`` and prints a table. Ratios are measured in
one process against the single-call baseline; absolute times depend on the machine.

    python benchmarks/plant_throughput.py [--batch 1024] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxdelay as jd  # noqa: E402


def _best_time(fn, *args, repeats):
    jax.block_until_ready(fn(*args))  # compile
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = parser.parse_args(argv)

    plant = jd.paper_plant()
    rng = np.random.default_rng(0)
    xs = jnp.asarray(rng.normal(scale=0.1, size=(args.batch, 10)))
    us = jnp.asarray(rng.normal(size=(args.batch, 5)))
    single = eqx.filter_jit(lambda x, u: plant(x, u))
    batched = eqx.filter_jit(jax.vmap(lambda x, u: plant(x, u)))
    jacobian = eqx.filter_jit(jax.jacfwd(lambda x, u: plant(x, u)))
    t_single = _best_time(single, xs[0], us[0], repeats=args.repeats)
    t_batch = _best_time(batched, xs, us, repeats=args.repeats)
    t_jac = _best_time(jacobian, xs[0], us[0], repeats=args.repeats)
    rows = [
        ("f(x, u), one state", t_single, 1.0),
        (
            f"f(x, u), vmapped batch of {args.batch}, per state",
            t_batch / args.batch,
            t_batch / args.batch / t_single,
        ),
        ("df/dx (jacfwd), one state", t_jac, t_jac / t_single),
    ]
    result = {
        "machine": platform.platform(),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "batch": args.batch,
        "rows": [{"case": c, "seconds": s, "ratio_to_single": r} for c, s, r in rows],
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "plant_throughput.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"{'case':<48} {'time [us]':>12} {'ratio':>8}")
    for c, s, r in rows:
        print(f"{c:<48} {s * 1e6:>12.2f} {r:>8.3f}")


if __name__ == "__main__":
    main()
