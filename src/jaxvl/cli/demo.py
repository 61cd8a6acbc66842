"""`jaxvl demo`: the main job on a fresh machine: solve a small sample task on the CPU."""

from __future__ import annotations

import argparse

# A board pressing a ball of dough flat: 30 env steps, a few minutes on two cores, and far
# above its threshold (0.91 at 80 iterations for 0.75). `cut_half`, the demo until
# 2026-12-17, missed its threshold at 80 iterations on an AVX2 machine (0.764 for 0.77)
# where another processor had passed it: cuts are where solves differ most between
# processors' rounding.
DEMO_TASK = "deform_press"


def solve_args(task: str, iters: int, out: str, video: bool = True) -> argparse.Namespace:
    """`jaxvl solve TASK --iters N --out OUT [--video]` as the solve command itself parses
    it, so the demo gets every option's default from the one place that defines them (a
    namespace written out here fell behind when `solve` gained options)."""
    from jaxvl.cli import solve

    parser = argparse.ArgumentParser(prog="jaxvl")
    solve.register(parser.add_subparsers())
    return parser.parse_args(["solve", task, "--iters", str(iters), "--out", out]
                             + (["--video"] if video else []))


def run(args) -> int:
    from jaxvl.cli.solve import run as solve_run

    try:
        return solve_run(solve_args(args.task, args.iters, args.out, video=not args.no_video))
    except SystemExit as e:  # solve's refusals, said as this command's
        if isinstance(e.code, str) and e.code.startswith("jaxvl solve:"):
            raise SystemExit("jaxvl demo:" + e.code[len("jaxvl solve:"):]) from None
        raise


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a small sample task on the CPU (the main job)")
    p.add_argument("--task", default=DEMO_TASK, help=f"task to solve (default {DEMO_TASK})")
    p.add_argument("--iters", type=int, default=80, help="Adam iterations (default 80)")
    p.add_argument("--out", default="runs/demo", help="results directory (default runs/demo)")
    p.add_argument("--no-video", action="store_true",
                   help="skip the video of the solved trajectory (OUT/stage_00/trajectory.gif)")
    p.set_defaults(func=run)
