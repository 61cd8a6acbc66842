"""`jaxvl demo`: the main job on a fresh machine: solve a small sample task on the CPU."""

from __future__ import annotations

import argparse
from types import SimpleNamespace

DEMO_TASK = "cut_half"


def run(args) -> int:
    from jaxvl.cli.solve import run as solve_run

    ns = SimpleNamespace(task=args.task, out=args.out, method="ours", iters=args.iters,
                         samples=1000, seed=0, teleport=False, quiet=False, stage=None,
                         no_picture=False)
    return solve_run(ns)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a small sample task on the CPU (the main job)")
    p.add_argument("--task", default=DEMO_TASK, help=f"task to solve (default {DEMO_TASK})")
    p.add_argument("--iters", type=int, default=80, help="Adam iterations (default 80)")
    p.add_argument("--out", default="runs/demo")
    p.set_defaults(func=run)
