"""The `jaxdelay` command line: `reproduce`, `stability`, `optimize`, `sweep`, `compare`."""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys

from jaxdelay.io import check_output_dir


def _reproduce(args) -> int:
    from jaxdelay.app.reproduce import build_report

    check_output_dir(args.out)
    report = build_report(args.sections, out_dir=args.out, write=True)
    md, js = report.write(args.out)
    print(f"wrote {md} and {js}")
    for s in report.sections:
        c = s.counts()
        print(
            f"  {s.title}: {c.get('reproduced', 0)} reproduced, {c.get('differs', 0)} differ, "
            f"{c.get('not printed', 0)} not printed"
        )
    return 0


def _config(args):
    from jaxdelay.app.config import parse_override, resolve

    overrides = [parse_override(o) for o in args.set]
    for flag, section, key in _SHORTCUTS[args.command]:
        value = getattr(args, flag)
        if value is not None:
            overrides.append((section, key, value))
    return resolve(args.config, overrides)


def _stability(args) -> int:
    from jaxdelay.app.commands import stability

    check_output_dir(args.out)
    if args.tau is not None and not (args.tau >= 0 and args.tau < float("inf")):
        raise ValueError(f"--tau must be a finite delay >= 0 [s]; got {args.tau}")
    config = _config(args)
    from jaxdelay.app.commands.common import one_delay_only

    one_delay_only(config, "stability")  # it analyses one delay: a range is refused by name
    names = None if args.controller is None else [args.controller]
    report = stability.run(config, args.out, controllers=names, n_taus=args.n_taus)
    print(f"wrote {args.out}/report.md and report.json")
    for f in report.sections[0].findings:
        print(f"  - {f}")
    return 0


def _design_run(args) -> int:
    from jaxdelay.app.commands import COMMANDS

    config = _config(args)
    check_output_dir(args.out)
    metrics = COMMANDS[args.command].run(config, args.out, restart=args.restart, force=args.force)
    print(f"wrote {args.out}/report.md, metrics.json, arrays.npz and figures/")
    if args.command == "compare":
        base = metrics.get("controller", {}).get("baseline", "eq. (19)")
        for ref, r in metrics["tracking_ratio_learned_over_formula"].items():
            print(f"  {ref}: tracking error learned / {base} = {r:.3g}")
    opt = metrics.get("optimizer", {})
    if not opt.get("finite", True):  # written and reported, but not a design: say so, exit 3
        print(
            f"jaxdelay {args.command}: no finite loss, no design: {opt.get('reason', '')} "
            f"(see {args.out}/report.md)",
            file=sys.stderr,
        )
        return NO_FINITE_RESULT
    return 0


#: exit code of a design run that ended without a finite loss (its files are written)
NO_FINITE_RESULT = 3


#: (argparse dest, config section, config key) of each command's shortcut flags
_SHORTCUTS = {
    "optimize": [("tau", "problem", "tau"), ("steps", "optimize", "steps")],
    "compare": [("tau", "problem", "tau"), ("steps", "optimize", "steps")],
    "sweep": [("tau", "problem", "tau"), ("num", "sweep", "num")],
    "stability": [("tau", "problem", "tau")],
}

_DESIGN_HELP = {
    "optimize": (
        "learn the gains by gradient descent through the delayed loop",
        "Learn the gains of the [controller] law (default the delayed PD's Kp, Kv, eq. 18; or "
        "the PID's, the computed torque's) of the configured robot ([robot]: the paper's "
        "by default, or a URDF with its motors) at problem.tau by adam "
        "through the simulated loop (loss: [objective] weights), starting from the formula "
        "gains (eq. (19) for the PD) or [gains], and compare both gain sets on every metric, "
        "critical delay and delay margin included. Resumes from DIR/optimizer.ckpt.",
    ),
    "sweep": (
        "vmapped sweep over delays: tracking, spectral abscissa, Theorem 1, critical delay",
        "Evaluate the [controller] law's formula gains (eq. (19) for the PD) or [gains] (and "
        "sweep.learned's) at sweep.num delays in one jitted, "
        "vmapped call sharded over all devices: tracking error, spectral abscissa, stability, "
        "Theorem-1 horizon; critical delays; a (Kp, Kv) stability map; optionally gains "
        "re-optimised at sweep.reoptimize delays in one vmapped optimisation.",
    ),
    "compare": (
        "learned vs formula (or given) gains on trained and untrained references and over delays",
        "Learn the gains of the [controller] law at problem.tau on problem.reference, then "
        "compare them with the formula gains (eq. (19) for the PD) or [gains] on every metric "
        "(per joint), on each of compare.references, and over a delay sweep with critical "
        "delays.",
    ),
}


def _add_config_flags(cmd):
    cmd.add_argument(
        "--config", metavar="FILE", help="TOML configuration, [robot] included (see experiments/)"
    )
    cmd.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override one configuration key (repeatable), e.g. --set objective.effort=0.1 or "
        "--set robot.motors.N_v=100",
    )


def _add_design_command(sub, name: str):
    short, long = _DESIGN_HELP[name]
    cmd = sub.add_parser(
        name,
        help=short,
        description=long + " Configuration: defaults < --config FILE < --set / flags. Output: "
        "DIR/config.toml (resolved), metrics.json, arrays.npz, figures/, report.md, stages/. A "
        "rerun with the same configuration and DIR resumes.",
    )
    cmd.add_argument("--out", required=True, metavar="DIR", help="output directory of this run")
    _add_config_flags(cmd)
    cmd.add_argument("--tau", type=float, help="delay [s] (problem.tau)")
    if name == "sweep":
        cmd.add_argument("--num", type=int, help="number of delays (sweep.num)")
    else:
        cmd.add_argument("--steps", type=int, help="adam step budget (optimize.steps)")
    cmd.add_argument(
        "--restart",
        action="store_true",
        help="recompute from scratch in DIR: remove the stages, checkpoint and results an "
        "earlier run wrote there (nothing else), e.g. after an input file changed",
    )
    cmd.add_argument(
        "--force",
        action="store_true",
        help="take over DIR's lock file when it holds no process id (damaged) or one of another "
        "host, which cannot be checked; never the lock of a live run on this host",
    )
    cmd.set_defaults(func=_design_run)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxdelay",
        description="Differentiable models, delayed closed loops and stability for robot "
        "manipulators (reproducing Buzurovic et al.'s 5-DOF robot with latency).",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser(
        "reproduce",
        help="recompute every number the paper prints and write report.md / report.json",
        description="Rebuild the paper's robot from its tables (the built-in preset), recompute "
        "each printed number and write DIR/report.md and DIR/report.json.",
    )
    rep.add_argument(
        "--out", default="results", metavar="DIR", help="output directory (default: results)"
    )
    rep.add_argument(
        "--sections",
        nargs="+",
        default=None,
        metavar="NAME",
        help="only these report sections (default: all)",
    )
    rep.set_defaults(func=_reproduce)
    stab = sub.add_parser(
        "stability",
        help="linearise the configured robot under a controller and analyse eq. (21)",
        description="Linearise the configured robot ([robot] of --config: the paper's, Tables "
        "1-2, by default, or a URDF with its motors; at rest on q0) under the delayed "
        "PD with eq. (19) gains, the PID or the delayed computed torque, each with the "
        "gravity term, bandwidth and saturation of [controller], or under the [gains] of "
        "controller.kind (eqs. 12-13 by autodiff); report the spectral abscissa and "
        "rightmost roots at TAU, the critical delay, Theorem 1 and a tau chart. Writes "
        "DIR/report.md, DIR/report.json and DIR/figures/.",
    )
    stab.add_argument(
        "--out", default="results", metavar="DIR", help="output directory (default: results)"
    )
    _add_config_flags(stab)
    stab.add_argument(
        "--tau", type=float, default=None, help="delay to examine [s], >= 0 (problem.tau: 0.2)"
    )
    stab.add_argument(
        "--controller",
        default=None,
        metavar="NAME",
        help="pd, pid or computed-torque (default: all three, each built from [controller]; "
        "with [gains]: controller.kind alone)",
    )
    stab.add_argument(
        "--n-taus",
        type=int,
        default=48,
        metavar="T",
        help="points of the tau chart, log-spaced in [1e-4, 300] s (default: 48)",
    )
    stab.set_defaults(func=_stability)
    for name in ("optimize", "sweep", "compare"):
        _add_design_command(sub, name)
    return parser


#: environment variable naming the CLI's XLA compilation cache folder ("off": no cache)
CACHE_ENV = "JAXDELAY_XLA_CACHE"


def compilation_cache_dir() -> str | None:
    """The folder of the CLI's persistent XLA compilation cache, or ``None`` for none.

    ``$JAXDELAY_XLA_CACHE`` if set (``off``, ``0``, ``false`` or empty: no cache), else
    ``$XDG_CACHE_HOME/jaxdelay/xla`` (``~/.cache/jaxdelay/xla``). A ``JAX_COMPILATION_CACHE_DIR``
    already set is left to JAX (``None`` here).
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    path = os.environ.get(CACHE_ENV)
    if path is not None:
        return None if path.strip().lower() in ("", "0", "off", "false", "no") else path
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxdelay", "xla")


def _enable_compilation_cache(jax) -> None:
    """JAX's persistent compilation cache for this process: a second run of the same
    command on the same robot loads its compiled programs instead of compiling them again (the
    cache is keyed by the program itself and the XLA version, so a hit gives the executable a
    fresh compile would). A folder that cannot be made just leaves the cache off."""
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", path)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        # the programs of a run compile in 0.2-10 s each; JAX's default floor of 1 s skips many
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def main(argv=None) -> int:
    """Entry point of the `jaxdelay` console script."""
    import jax

    jax.config.update("jax_enable_x64", True)
    _enable_compilation_cache(jax)
    args = build_parser().parse_args(argv)
    # Ctrl-C raises KeyboardInterrupt (handled below) even when the parent started this process
    # with SIGINT ignored (Python then keeps it ignored: background shells, some test runners)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return args.func(args)
    except OSError as e:  # a file that cannot be read or written: its path is in the message
        # (first: a damaged file of a run is an OSError and, as it was before, a ValueError)
        text = re.sub(r"^\[Errno \w+\] ", "", str(e))  # "[Errno 28]" says less than strerror
        print(f"jaxdelay {args.command}: error: {text}", file=sys.stderr)
        return 1
    except ValueError as e:
        print(f"jaxdelay {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(args, hard_exit=argv is None)


def _interrupted(args, hard_exit: bool) -> int:
    """Ctrl-C: one line, the finished files kept (each was written atomically), exit code 130."""
    kept = (
        f"the finished stages in {args.out}/stages are kept; the same command resumes"
        if args.command in ("optimize", "sweep", "compare")
        else "files already written are complete"
    )
    print(f"\njaxdelay {args.command}: interrupted (Ctrl-C); {kept}", file=sys.stderr)
    run_directory = sys.modules.get("jaxdelay.app.run_directory")
    if run_directory is not None:
        run_directory.release_locks()
    if hard_exit:  # the console script: skip the interpreter's teardown, which once crashed
        sys.stdout.flush()  # (SIGSEGV) when the interrupt came during XLA's first compile
        sys.stderr.flush()
        os._exit(130)
    return 130


if __name__ == "__main__":
    sys.exit(main())
