"""`jaxvl render`: pictures of a task, a solve result or a positions archive."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def _run(args) -> int:
    from jaxvl.cli.solve import REPO_DATASET
    from jaxvl.tasks import TaskFormatError
    from jaxvl.viz.results import render_result, render_task

    path = Path(args.path)
    if not path.exists() and (REPO_DATASET / args.path / "task.json").is_file():
        path = REPO_DATASET / args.path  # a task name, as `jaxvl solve` takes it
    if not path.exists():
        print(f"jaxvl render: {args.path} is neither a file or directory nor a task in "
              f"{REPO_DATASET}", file=sys.stderr)
        return 2
    try:
        if path.is_dir() and (path / "task.json").is_file():
            out = render_task(path, args.out, view=args.view, frame=args.frame)
        else:
            if args.frame is not None:
                print("jaxvl render: --frame applies to task directories only", file=sys.stderr)
                return 2
            out = render_result(path, args.out, view=args.view)
    except OSError as e:
        if e.filename is None:  # our own "does not exist" / "no .npz in it", a whole sentence
            print(f"jaxvl render: {e}", file=sys.stderr)
        else:  # the system's: a folder that cannot be made, no permission, a full disk
            print(f"jaxvl render: cannot use {os.fsdecode(e.filename)!r}: {e.strerror or e}",
                  file=sys.stderr)
        return 2
    except (TaskFormatError, ValueError) as e:
        print(f"jaxvl render: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


def register(subparsers) -> None:
    """Add the `render` subcommand."""
    from jaxvl.viz.camera import VIEWS

    p = subparsers.add_parser(
        "render",
        help="draw a task's key frames or a result (final state vs goal) to PNG/GIF",
        description="A task directory (with task.json), or a task's name in the "
        "repository's dataset, gives its key-frame strip with the "
        "stage instructions; a results directory (final_state.npz, or as committed its last "
        "stage's solution.npz) gives the final state next to the goal; an .npz with positions 'x' of shape (T+1, n, 3) gives an animation.",
    )
    p.add_argument("path", metavar="TASK|RESULTS_DIR|FILE.npz")
    p.add_argument("--out", metavar="FILE", help="output .png (.gif or .mp4 for trajectories)")
    p.add_argument("--view", choices=sorted(VIEWS), default="iso", help="camera preset")
    p.add_argument("--frame", type=int, default=None, help="draw only this key frame of a task")
    p.set_defaults(func=_run)
