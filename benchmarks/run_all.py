"""`make bench` / `make bench-full`: every benchmark, one after the other, each in its own
process (so peak-memory figures do not mix). Each script prints its table and writes JSON
under benchmarks/results/."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCRIPTS = [
    ("bench_sim.py", [], []),
    ("bench_tools.py", None, []),  # about 6 min: --full only (--quick stays under 30 min)
    ("bench_contact.py", None, []),  # about 8 min: --full only
    ("bench_geom.py", ["--quick"], []),
    ("bench_sampler.py", [], []),
    ("bench_solve_time.py", ["--quick"], []),
    ("bench_solve.py", ["--quick"], ["--full"]),
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true")
    mode.add_argument("--full", action="store_true")
    args = ap.parse_args(argv)
    failed = []
    for name, quick, full in SCRIPTS:
        path = HERE / name
        if not path.exists():
            print(f"-- {name}: missing, skipped", flush=True)
            continue
        args_ = full if args.full else quick
        if args_ is None:
            print(f"-- {name}: left out of this mode (run it alone, or with --full)", flush=True)
            continue
        t0 = time.perf_counter()
        print(f"\n===== {name} =====", flush=True)
        rc = subprocess.call([sys.executable, str(path)] + args_)
        print(f"----- {name}: exit {rc}, {time.perf_counter() - t0:.0f} s", flush=True)
        if rc:
            failed.append(name)
    if failed:
        print(f"failed: {failed}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
