"""`jaxvl check PROGRAM --task TASK [--stage K]`: parse, check and compile a program against a
task's key frames; prints `file:line:col: kind error: message` on a problem.

PROGRAM is a file, `-` for standard input, or the program's own text: an argument that is
not a file and has a parenthesis, `=` or line break in it is read as a program (named
`<argument>` in errors), so `jaxvl check "stage(...)" --task T` works as users type it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def read_program_arg(arg: str) -> tuple[str, str]:
    """A program from a command-line argument: (text, name for errors). `-` reads standard
    input; an argument that is not a file and is blank or has a parenthesis, an `=` or a
    line break in it is the program's text (so a broken program gets the checker's message, not "no such
    file"); anything else is a file. Raises OSError (with `strerror`) for an unreadable file."""
    path = Path(arg)
    if arg == "-":
        return sys.stdin.read(), "<stdin>"
    if not arg.strip() or (any(c in arg for c in "(=\n") and not path.exists()):
        return arg, "<argument>"  # "" is a program with nothing in it, not the folder "."
    data = path.read_bytes()
    try:
        return data.decode("utf-8-sig"), str(path)  # a BOM (Windows editors) is no token
    except UnicodeDecodeError as e:  # an OSError, as callers report unreadable files
        import errno

        raise OSError(errno.EILSEQ, f"not UTF-8 text (byte {e.start}: "
                      f"{data[e.start:e.start + 1]!r})", str(path)) from None


def run(args) -> int:
    from jaxvl.cli.solve import resolve_task_path
    from jaxvl.dsl import DSLError, compile_program
    from jaxvl.tasks import load_task

    try:
        text, name = read_program_arg(args.program)
    except OSError as e:
        print(f"jaxvl check: cannot read {args.program}: {e.strerror}", file=sys.stderr)
        return 2
    task = load_task(resolve_task_path(args.task))
    k = args.stage
    if not 0 <= k < len(task.stages):
        print(f"jaxvl check: task {task.name!r} has stages 0..{len(task.stages) - 1}",
              file=sys.stderr)
        return 2
    try:
        prog = compile_program(text, task.keyframes[k], task.keyframes[k + 1])
    except DSLError as e:
        print(e.format(name), file=sys.stderr)
        if not args.quiet and e.source_line:  # the line itself, a caret under the spot
            print(str(e).split("\n", 1)[1], file=sys.stderr)
        return 1
    for st in prog.stages:
        # constraints narrow the box the poses are drawn from; conditions score the draws
        cons = ", ".join(c.kind for c in st.sample.constraints) or "none"
        conds = ", ".join(st.sample.score_terms)
        print(f"stage {st.index} (line {st.line}): tool {st.tool}; pose constraints: {cons}; "
              + (f"pose conditions (scored): {conds}; " if conds else "")
              + f"terms: {', '.join(st.term_names)}")
    from jaxvl.dsl import lint

    for w in lint(prog.checked):
        print(f"{name}:{w} (warning)", file=sys.stderr)
    print(f"{name}: ok ({len(prog.stages)} stage(s))")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="check a DSL program against a task's key frames")
    p.add_argument("program", help="program file, '-' for standard input, or the program's text")
    p.add_argument("--task", required=True, help="task directory or dataset task name")
    p.add_argument("--stage", type=int, default=0, help="stage whose key frames to use")
    p.add_argument("--quiet", action="store_true",
                   help="on an error, only its file:line:col line (no source line under it)")
    p.set_defaults(func=run)
