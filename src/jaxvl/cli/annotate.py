"""`jaxvl annotate`: the browser task annotator (a local viser server)."""

from __future__ import annotations

import sys


def _run(args) -> int:
    try:
        from jaxvl.viz.annotator import AnnotatorSession
        from jaxvl.viz.annotator.app import AnnotatorApp
    except ImportError as e:
        print(f"jaxvl annotate: {e}", file=sys.stderr)
        return 2
    if args.task:
        from jaxvl.tasks import TaskFormatError, load_task

        try:
            session = AnnotatorSession(load_task(args.task))
        except TaskFormatError as e:
            print(f"jaxvl annotate: cannot open the task: {e}", file=sys.stderr)
            return 2
    else:
        session = AnnotatorSession(name=args.name, category=args.category)
    out = args.out or args.task
    app = AnnotatorApp(session, host=args.host, port=args.port, out_dir=out)
    print(f"jaxvl annotator running at {app.url}  (open it in a browser; Ctrl-C stops)",
          flush=True)
    app.serve_forever()
    return 0


def register(subparsers) -> None:
    """Add the `annotate` subcommand."""
    p = subparsers.add_parser(
        "annotate",
        help="build or edit a task in the browser (needs the 'gui' extra)",
        description="Start the task annotator: a local web page (served by viser) where you "
        "add and edit soft objects, drive tools, run the simulator, save key frames, write "
        "the stage instructions and save the task in the jaxvl task format.",
    )
    p.add_argument("--task", metavar="DIR", help="open this task directory for editing")
    p.add_argument("--port", type=int, default=8080, help="port of the page (default 8080)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; 0.0.0.0 for other machines)")
    p.add_argument("--out", metavar="DIR",
                   help="task folder the page saves to (default: --task, else tasks/<name>)")
    p.add_argument("--name", default="new_task", help="name of a new task")
    p.add_argument("--category", default="deform", help="category of a new task")
    p.set_defaults(func=_run)
