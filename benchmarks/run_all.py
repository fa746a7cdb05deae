"""Run every benchmark script (``--quick`` settings, JSON to results/quick/, by default).

python benchmarks/run_all.py            # all, quick settings (a few minutes on 2 cores)
python benchmarks/run_all.py --full     # the settings of benchmarks/README.md (long)
python benchmarks/run_all.py --only gradient batch_delays
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
SCRIPTS = [
    "plant_throughput",
    "linear_work_precision",
    "batch_delays",
    "delay_overhead",
    "gradient",
    "design",
    "closed_loop_work_precision",
    "stiff_adaptive",
]
NO_QUICK = {"plant_throughput"}  # has no --quick flag; its defaults are already short


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="full settings instead of --quick")
    parser.add_argument("--only", nargs="*", default=None, help="a subset of " + ", ".join(SCRIPTS))
    args = parser.parse_args(argv)
    failed = []
    for name in args.only or SCRIPTS:
        cmd = [sys.executable, str(HERE / f"{name}.py")]
        if not args.full:
            # quick results go to results/quick/, so they never overwrite the full ones
            cmd += ["--out", str(HERE / "results" / "quick")]
            if name not in NO_QUICK:
                cmd.append("--quick")
        print(f"\n==== {' '.join(cmd[1:])}", flush=True)
        start = time.perf_counter()
        rc = subprocess.call(cmd, cwd=HERE.parent)
        print(f"==== {name}: exit {rc}, {time.perf_counter() - start:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
