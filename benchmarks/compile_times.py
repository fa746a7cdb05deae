"""Compile times a user waits on: first calls in a fresh process (issue 9, item 5).

Each measurement runs in its own subprocess with JAX's persistent compilation cache off, so no
cache from an earlier run hides a compile:

* ``simulate``: the first ``jd.simulate`` of the paper PID loop (``_problems.paper_loop``: 20 s,
  tau = 0.2 s, adaptive Rodas4 at the default rtol 1e-6, 201 output times), then the same call
  again (compiled; the difference is the compile);
* ``design_metrics`` / ``design_grad``: the first ``DesignProblem.metrics`` and the first
  ``jax.grad`` of ``DesignProblem.loss`` for the README's planar 2-link arm (tau = 0.05 s, 1 s at
  dt = 4 ms, fixed-step ROS2 as the design layer uses), then again;
* ``sweep_new_size``: ``delay_sweep`` of the paper design over 8 delays (compiles), then over 12
  delays (a batch size not seen before), then over 14 (the sweep pads batches to powers of two,
  so 12 and 14 share the bucket of 16).

For every call it records wall time and where the compile time went, from ``jax.monitoring``'s
compile events: tracing (Python -> jaxpr), lowering (jaxpr -> MLIR) and XLA's backend compile,
with the largest XLA compiles by function name.

* ``joints`` (issue 21): compile and run time against the number of joints n = 2, 6, 7, 12 of a
  spatial all-revolute arm (random axes, link vectors and full inertia tensors, as a URDF arm
  gives), for the forward kinematics on stacked link arrays (``stacked``, the code now)
  and as the Python loop unrolled at trace time (``unrolled``, the code before,
  ``OpenChain._frames_unrolled``), each in its own fresh process: XLA compile of the plant
  f(x, u) and of its Jacobian (process CPU and wall time, optimized HLO instruction count), and
  the cost per evaluation of the Jacobian inside a jitted ``lax.scan`` (best of 3). For the n of
  ``--calls`` (default 7) also the first ``jd.linearize``, ``jd.simulate`` (adaptive Rodas4, 3 s,
  tau = 0.1 s, 301 output times) and ``DesignProblem.metrics`` (1 s at dt = 4 ms), and the same
  first calls of the ``stacked`` code twice more with a fresh persistent compilation cache (the
  ``jaxdelay`` command line enables one, see ``jaxdelay.app.cli.compilation_cache_dir``): the
  first fills it, the second (another fresh process) is what a second CLI run pays.

    python benchmarks/compile_times.py [--only NAME ...] [--out DIR] [--joints 2 6 7 12]
        [--calls 7]

Writes ``results/compile_times.json`` and prints a table; the machine's load (``os.getloadavg``)
is recorded beside the numbers, since on a shared 2-core machine it dominates them. The process's
CPU time of each call (``cpu s``) moves much less with the load than its wall time does (XLA's
compile is mostly one thread), so it is the column to compare between runs on a busy machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).parent
MEASUREMENTS = ("simulate", "design_metrics", "design_grad", "sweep_new_size", "joints")
EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "xla_s",
}


class CompileLog:
    """Sums JAX's compile-stage events per call (registered once per process)."""

    def __init__(self):
        import jax

        self.reset()
        jax.monitoring.register_event_duration_secs_listener(self._on_event)

    def reset(self):
        self.stages = defaultdict(float)
        self.xla_by_name = defaultdict(float)
        self.n_xla = 0

    def _on_event(self, event, duration, **kwargs):
        if event in EVENTS:
            self.stages[EVENTS[event]] += duration
            if EVENTS[event] == "xla_s":
                self.n_xla += 1
                self.xla_by_name[str(kwargs.get("fun_name", "?"))] += duration

    def call(self, label, fn):
        import jax

        self.reset()
        t, cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        top = sorted(self.xla_by_name.items(), key=lambda kv: -kv[1])[:4]
        return {
            "call": label,
            "wall_s": wall,
            "cpu_s": cpu,
            **{k: self.stages.get(k, 0.0) for k in EVENTS.values()},
            "n_xla_compiles": self.n_xla,
            "largest_xla": [[name, round(s, 3)] for name, s in top],
        }


def _paper_simulate(log):
    import jax.numpy as jnp
    from _problems import paper_loop

    import jaxdelay as jd

    loop, y0 = paper_loop()
    saveat = jnp.linspace(0.0, 20.0, 201)

    def run():
        sim = jd.simulate(loop.plant, loop.controller, loop.reference, 0.2, 20.0, saveat=saveat)
        return sim.q

    return [log.call("first simulate", run), log.call("second simulate", run)]


def _two_link_design():
    import jax.numpy as jnp

    import jaxdelay as jd
    from jaxdelay.design import DesignProblem, Tracking

    chain = jd.OpenChain(  # the README's planar 2-link arm in the vertical plane
        "RR", axes=[[0, 0, 1]] * 2, link_vectors=[[0.5, 0, 0], [0.4, 0, 0]],
        com=[[0.2, 0, 0], [0.15, 0, 0]], masses=[1.3, 0.7], gravity=(0, -9.81, 0),
    )  # fmt: skip
    motors = jd.DCMotors(R_R=2.0, J_M=2e-5, N_v=50.0, C_M=0.05, C_E=0.2, N_m=50.0, n=2)
    plant = jd.Plant(chain, motors)
    q0 = jnp.array([0.3, 0.4])
    step = jd.reference.JointStep(q0, q0 + 0.1, 0.1)
    problem = DesignProblem(plant, step, 0.05, 1.0, 4e-3, (Tracking(0.1),))
    return problem, jd.control.DelayedPD(jnp.full(2, 80.0), jnp.full(2, 2.0))


def _design_metrics(log):
    problem, pd = _two_link_design()
    return [log.call(f"{k} metrics", lambda: problem.metrics(pd)) for k in ("first", "second")]


def _design_grad(log):
    import jax

    problem, pd = _two_link_design()
    grad = lambda: jax.grad(problem.loss)(pd)  # noqa: E731  (as a user writes it)
    return [log.call(f"{k} grad", grad) for k in ("first", "second")]


def _sweep_new_size(log):
    import numpy as np
    from design import problem

    from jaxdelay.design.sweep import delay_sweep

    _, _, design, gains = problem()
    out = []
    sizes = (("8 delays (first)", 8), ("12 delays (new size)", 12), ("14 delays", 14))
    for label, n in sizes:
        taus = np.linspace(0.0, 0.2, n)
        out.append(log.call(label, lambda t=taus: delay_sweep(design, gains, t, shard=False)))
    return out


class _UnrolledChain:  # filled in by _arm (the class needs jaxdelay, imported in the child)
    cls = None


def _arm(n: int, variant: str, seed: int = 0):
    """``(plant, controller, reference)``: an n-joint spatial all-revolute arm with DC motors, a
    delayed PD and a 0.1 rad step; ``variant`` ``"unrolled"`` gives the same chain with the
    forward kinematics unrolled at trace time (the code before issue 21)."""
    import jax.numpy as jnp
    import numpy as np

    import jaxdelay as jd

    rng = np.random.default_rng(seed)
    vectors = rng.uniform(-0.3, 0.3, size=(n, 3))
    a = rng.normal(size=(n, 3, 3)) * 0.05
    chain = jd.OpenChain(
        "R" * n, rng.normal(size=(n, 3)), vectors, 0.5 * vectors, rng.uniform(0.5, 3.0, n),
        np.einsum("nij,nkj->nik", a, a) + 1e-3 * np.eye(3),
    )  # fmt: skip
    if variant == "unrolled":
        if _UnrolledChain.cls is None:

            class Unrolled(jd.OpenChain):
                _frames = jd.OpenChain._frames_unrolled

            _UnrolledChain.cls = Unrolled
        c = chain
        chain = _UnrolledChain.cls(
            c.joint_types, c.axes, c.link_vectors, c.com_offsets, c.masses, c.inertias,
            c.gravity, c.base,
        )  # fmt: skip
    motors = jd.DCMotors(R_R=2.0, J_M=2e-5, N_v=100.0, C_M=0.05, C_E=0.2, N_m=1.0, n=n)
    q0 = jnp.full(n, 0.2)
    pd = jd.control.DelayedPD(jnp.full(n, 20.0), jnp.full(n, 1.0))
    return jd.Plant(chain, motors), pd, jd.reference.JointStep(q0, q0 + 0.1, 0.1)


def _joints(log, n: int, variant: str, calls: bool, plant_costs: bool = True):
    """One (n, variant): compile and run time of the plant and its Jacobian; first calls."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxdelay as jd
    from jaxdelay.design import DesignProblem, Tracking

    plant, pd, ref = _arm(n, variant)
    x = jd.model.join_state(jnp.full(n, 0.2), jnp.zeros(n))
    u = jnp.full(n, 0.1)
    out = {"n": n, "variant": variant}
    jac = jax.jacfwd(lambda p, x, u: p(x, u), argnums=1)
    steps = 500

    def jac_chain(p, x0, u):  # each Jacobian feeds the next state (nothing is hoisted)
        def body(x, _):
            return x + 1e-9 * jac(p, x, u)[:, 0], None

        return jax.lax.scan(body, x0, None, length=steps)[0]

    for name, fn in (("f", lambda p, x, u: p(x, u)), ("jac", jac), ("jac_scan", jac_chain)):
        if not plant_costs:
            break
        lowered = jax.jit(fn).lower(plant, x, u)
        t, cpu = time.perf_counter(), time.process_time()
        compiled = lowered.compile()
        out[f"{name}_compile_s"] = time.perf_counter() - t
        out[f"{name}_compile_cpu_s"] = time.process_time() - cpu
        out[f"{name}_hlo_ops"] = sum(" = " in line for line in compiled.as_text().splitlines())
        if name == "jac_scan":
            best = np.inf
            for _ in range(3):
                t = time.perf_counter()
                jax.block_until_ready(compiled(plant, x, u))
                best = min(best, time.perf_counter() - t)
            out["jac_run_us"] = best / steps * 1e6
    if calls:
        loop = jd.ClosedLoop(plant, pd, ref)
        saveat = jnp.linspace(0.0, 3.0, 301)
        problem = DesignProblem(plant, ref, 0.05, 1.0, 4e-3, (Tracking(0.1),))
        out["calls"] = [
            log.call("first linearize", lambda: jd.linearize(loop, warn=False).A0),
            log.call(
                "first simulate",
                lambda: jd.simulate(plant, pd, ref, 0.1, 3.0, saveat=saveat, throw=False).q,
            ),  # fmt: skip
            log.call("first metrics", lambda: problem.metrics(pd)),
        ]
    return out


def _measure(name: str) -> dict:
    t = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    if os.environ.get("JAX_ENABLE_COMPILATION_CACHE", "false") == "false":
        jax.config.update("jax_enable_compilation_cache", False)
    else:  # the joints measurement's cache runs
        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    import jaxdelay  # noqa: F401

    import_s = time.perf_counter() - t
    log = CompileLog()
    if name.startswith("joints:"):  # joints:<n>:<variant>:<calls 0/1>:<plant costs 0/1>
        _, n, variant, calls, costs = name.split(":")
        r = _joints(log, int(n), variant, calls == "1", costs == "1")
        return {"measurement": "joints", "import_s": import_s, "load": os.getloadavg(), **r}
    fn = {
        "simulate": _paper_simulate,
        "design_metrics": _design_metrics,
        "design_grad": _design_grad,
        "sweep_new_size": _sweep_new_size,
    }[name]
    return {"measurement": name, "import_s": import_s, "calls": fn(log)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", nargs="*", choices=MEASUREMENTS, default=list(MEASUREMENTS))
    p.add_argument("--out", type=Path, default=HERE / "results")
    p.add_argument("--xla-flags", default="", help="XLA_FLAGS for the measured processes")
    p.add_argument("--joints", nargs="*", type=int, default=[2, 6, 7, 12], help="joints: n")
    p.add_argument("--calls", nargs="*", type=int, default=[7], help="joints: n with first calls")
    p.add_argument("--one", help=argparse.SUPPRESS)  # the child process
    args = p.parse_args(argv)
    if args.one:
        print("RESULT=" + json.dumps(_measure(args.one)), flush=True)
        return 0

    env = {**os.environ, "JAX_ENABLE_COMPILATION_CACHE": "false", "JAX_PLATFORMS": "cpu"}
    env["XLA_FLAGS"] = args.xla_flags
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
    results = {
        "load_before": os.getloadavg(),
        "cpus": os.cpu_count(),
        "xla_flags": args.xla_flags,
        "measurements": [],
    }

    def child(name, extra_env=None):
        r = subprocess.run(
            [sys.executable, __file__, "--one", name],
            env={**env, **(extra_env or {})}, capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        lines = [x for x in r.stdout.splitlines() if x.startswith("RESULT=")]
        if r.returncode != 0 or not lines:
            raise RuntimeError(f"{name} failed:\n{r.stderr[-3000:]}")
        return json.loads(lines[-1][len("RESULT=") :])

    for name in args.only:
        if name != "joints":
            results["measurements"].append(child(name))
            continue
        for n in args.joints:
            for variant in ("stacked", "unrolled"):  # alternate, so both see the same load
                m = child(f"joints:{n}:{variant}:{int(n in args.calls)}:1")
                results["measurements"].append(m)
        for n in args.calls:  # a persistent cache: the first process fills it, the second hits
            with tempfile.TemporaryDirectory(prefix="jaxdelay-bench-xla-") as cache:
                extra = {
                    "JAX_ENABLE_COMPILATION_CACHE": "true",
                    "JAX_COMPILATION_CACHE_DIR": cache,
                    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.2",
                }
                for label in ("stacked, cache cold", "stacked, cache warm"):
                    m = child(f"joints:{n}:stacked:1:0", extra)
                    m["variant"] = label
                    results["measurements"].append(m)
    results["load_after"] = os.getloadavg()
    args.out.mkdir(parents=True, exist_ok=True)
    name = "compile_times.json" if not args.xla_flags else "compile_times_flags.json"
    if args.only == ["joints"]:
        name = name.replace(".json", "_joints.json")
    (args.out / name).write_text(json.dumps(results, indent=2))

    print(
        f"XLA_FLAGS={args.xla_flags!r}; load average before {results['load_before']}, after "
        f"{results['load_after']} ({results['cpus']} CPUs)"
    )
    head = f"{'measurement':16s} {'call':24s} {'wall s':>8s} {'cpu s':>7s} {'trace':>7s} "
    print(head + f"{'lower':>7s} {'xla':>7s} {'#xla':>5s}  largest XLA compiles [s]")
    joints = [m for m in results["measurements"] if m["measurement"] == "joints"]
    if joints:
        _print_joints(joints)
    for m in results["measurements"]:
        if m["measurement"] == "joints":
            continue
        print(f"{m['measurement']:16s} {'import jaxdelay':24s} {m['import_s']:8.2f}")
        for c in m["calls"]:
            top = ", ".join(f"{n} {s}" for n, s in c["largest_xla"][:3])
            print(
                f"{'':16s} {c['call']:24s} {c['wall_s']:8.2f} {c['cpu_s']:7.2f} "
                f"{c['trace_s']:7.2f} {c['lower_s']:7.2f} {c['xla_s']:7.2f} "
                f"{c['n_xla_compiles']:5d}  {top}"
            )
    return 0


def _print_joints(rows):
    print("\ncompile and run time against the number of joints (fresh process each row)")
    print(
        f"{'n':>3s} {'variant':17s} {'load':>5s} {'f xla s':>8s} {'(cpu)':>6s} {'f ops':>6s} "
        f"{'jac xla s':>9s} {'(cpu)':>6s} {'jac ops':>7s} {'jac run us':>10s}  first calls wall s "
        "(cpu s): linearize, simulate, metrics"
    )
    for m in rows:
        calls = "  ".join(f"{c['wall_s']:.1f} ({c['cpu_s']:.1f})" for c in m.get("calls", []))
        if "f_compile_s" in m:
            cost = (
                f"{m['f_compile_s']:8.2f} {m['f_compile_cpu_s']:6.2f} {m['f_hlo_ops']:6d} "
                f"{m['jac_compile_s']:9.2f} {m['jac_compile_cpu_s']:6.2f} {m['jac_hlo_ops']:7d} "
                f"{m['jac_run_us']:10.1f}"
            )
        else:
            cost = f"{'':52s}"
        print(f"{m['n']:3d} {m['variant']:17s} {m['load'][0]:5.1f} {cost}  {calls}")
    print()


if __name__ == "__main__":
    sys.exit(main())
