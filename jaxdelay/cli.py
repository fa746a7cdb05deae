"""The `jaxdelay` command line: `jaxdelay reproduce [--out DIR]`."""

from __future__ import annotations

import argparse
import sys


def _reproduce(args) -> int:
    from jaxdelay.paper.reproduce import build_report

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
    return parser


def main(argv=None) -> int:
    """Entry point of the `jaxdelay` console script."""
    import jax

    jax.config.update("jax_enable_x64", True)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ValueError as e:
        print(f"jaxdelay {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
