"""`jaxvl replay RESULTS_DIR`: simulate a result's stored actions again and check its figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _run(args) -> int:
    from jaxvl.cli.solve import resolve_task_path
    from jaxvl.eval.replay import ReplayError, replay_result
    from jaxvl.solve.io import read_json
    from jaxvl.tasks import load_task

    results = Path(args.results)
    if not results.is_dir():
        print(f"jaxvl replay: {results} is not a directory", file=sys.stderr)
        return 2
    try:
        name = args.task or read_json(results / "summary.json")["task"]
    except FileNotFoundError:
        print(f"jaxvl replay: {results} has no summary.json (not a results directory, or "
              f"its solve has not finished)", file=sys.stderr)
        return 2
    except (KeyError, TypeError):
        print(f"jaxvl replay: {results}/summary.json names no task; give --task",
              file=sys.stderr)
        return 2
    task = load_task(resolve_task_path(name))
    try:
        rep = replay_result(task, results)
    except ReplayError as e:
        print(f"jaxvl replay: {e}", file=sys.stderr)
        return 2
    print(rep.table())
    for s in rep.stages:
        for w in s.warnings:
            print(f"stage {s.stage}: the replay raised a simulator warning: {w}")
    if args.out or args.video:
        frames = task.keyframes[0]
        npz = Path(args.out) if args.out else results / "replay.npz"
        rep.save_trajectory(npz, frames.colors(), frames.object_ids())
        print(f"wrote {npz}")
        if args.video:
            from jaxvl.viz.results import render_result

            print(f"wrote {render_result(npz, args.video)}")
    same = rep.reproduces(args.tol)
    print(f"{'reproduces' if same else 'does not reproduce'} the stored result "
          f"(each stage's success, and its IoU within {args.tol:g})")
    return 0 if same else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay", help="re-simulate a result's stored actions and compare its metrics",
        description="Rolls each stage's stored best actions (solution.npz) out from its start "
        "state, chaining the stages as the solve did, and compares the recomputed IoU and "
        "success with the stored ones: seconds where the solve took minutes. On the "
        "processor that solved it the replay is bit for bit; elsewhere XLA rounds "
        "differently and the table shows the drift. Exit status 0 when it reproduces, 1 "
        "when it does not, 2 when it cannot be replayed.")
    p.add_argument("results", metavar="RESULTS_DIR", help="a directory `jaxvl solve` wrote")
    p.add_argument("--task", default=None,
                   help="task directory or name (default: the one its summary.json names)")
    p.add_argument("--tol", type=float, default=0.01,
                   help="largest IoU difference that still reproduces (default 0.01)")
    p.add_argument("--out", default=None, metavar="FILE.npz",
                   help="write the replayed frames (with the tool) to this archive")
    p.add_argument("--video", default=None, metavar="FILE",
                   help="animate the replay (.gif or .mp4); the archive goes to --out or "
                        "RESULTS_DIR/replay.npz")
    p.set_defaults(func=_run)
