"""The jaxvl command line: solve tasks, check and translate programs, render, annotate.

Each subcommand lives in its own module of this package and exposes
`register(subparsers)`; modules whose optional dependencies are missing still register,
and say what to install when run.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

# (module, purpose); each module defines register(subparsers).
_COMMANDS = ["demo", "solve", "replay", "check", "compile", "render", "annotate", "tasks"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxvl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        try:
            mod = importlib.import_module(f"jaxvl.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"jaxvl.cli.{name}":
                continue  # subcommand not written yet
            raise
        mod.register(sub)
    return parser


def _compile_cache() -> None:
    """Solves reuse earlier compiles (`jaxvl.compile_cache`); `JAXVL_COMPILE_CACHE=off`
    turns this off. A cache folder that cannot be made costs only the speed-up."""
    from jaxvl import compile_cache

    try:
        compile_cache.enable()
    except OSError as e:
        print(f"jaxvl: compile cache off ({e})", file=sys.stderr)


# The errors that report bad input (a corrupt task file, a program that does not check, a
# missing API key, a NaN in the simulation, ...): their messages already say what and
# where, so the command line prints the message, not a traceback (JAXVL_TRACEBACK=1 keeps
# it). Looked up in sys.modules: a class whose module was never imported cannot be raised.
_USER_ERRORS = [
    ("jaxvl.tasks.format", "TaskFormatError"),
    ("jaxvl.scene.core", "SceneError"),
    ("jaxvl.dsl.errors", "DSLError"),
    ("jaxvl.llm.errors", "LLMError"),
    ("jaxvl.llm.prompt", "PromptFileError"),
    ("jaxvl.llm.normalize", "NormalizeError"),
    ("jaxvl.sim.state", "SimulationError"),
    ("jaxvl.eval.run", "StaleResultError"),
    ("jaxvl.eval.run", "OtherResultsError"),
    ("jaxvl.eval.replay", "ReplayError"),
    ("jaxvl.solve.io", "UnreadableFileError"),
    ("jaxvl.solve.io", "ResultsInUseError"),
]


def _is_user_error(e: BaseException) -> bool:
    classes = [getattr(sys.modules[m], c, None) for m, c in _USER_ERRORS if m in sys.modules]
    return any(isinstance(e, c) for c in classes if isinstance(c, type))


def stdout_closed() -> int:
    """The reader of stdout went away (`jaxvl tasks list | head -3`): say nothing more.

    Python ignores SIGPIPE, so the next write raises BrokenPipeError, and so would the
    flush of stdout at exit, with a traceback after the lines the reader already has.
    Pointing stdout at /dev/null first is the fix in Python's `signal` documentation.
    Returns 141 (128 + SIGPIPE), the status a shell reports for a tool killed by the pipe.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):  # no stdout file descriptor (an embedding host)
        pass
    return 141


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    _compile_cache()
    # jaxvl's own warnings (a checkpoint set aside, a result solved again) read as the
    # command's lines, not as a source line of the package; others keep Python's form.
    plain = warnings.formatwarning

    def formatwarning(message, category, filename, lineno, line=None):
        if category is UserWarning and f"{os.sep}jaxvl{os.sep}" in str(filename):
            return f"jaxvl {args.command}: warning: {message}\n"
        return plain(message, category, filename, lineno, line)

    warnings.formatwarning = formatwarning
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe raises here, not in Python's flush at exit
        return code
    except KeyboardInterrupt as e:  # a solve's says which checkpoint it saved
        print(f"jaxvl {args.command}: interrupted" + (f": {e}" if str(e) else ""),
              file=sys.stderr)
        # 128 + the signal, as a shell reports a tool the signal ended: SIGTERM (a solve
        # stopped by `kill` or a scheduler, which raises optimize.Terminated) or SIGINT
        return 143 if type(e).__name__ == "Terminated" else 130
    except BrokenPipeError:
        return stdout_closed()
    except SystemExit as e:
        # A command's `raise SystemExit("jaxvl solve: ...")`: bad arguments or input, said
        # in words. Python would print the words and exit 1; bad input exits 2 everywhere.
        if not isinstance(e.code, str):
            raise
        print(e.code, file=sys.stderr)
        return 2
    except OSError as e:
        # A path the command cannot make, read or write (a folder that is not there, no
        # permission, a full disk): the path and the system's reason, not a traceback.
        if e.filename is None or os.environ.get("JAXVL_TRACEBACK"):
            raise
        print(f"jaxvl {args.command}: cannot use {os.fsdecode(e.filename)!r}: "
              f"{e.strerror or e}", file=sys.stderr)
        return 2
    except Exception as e:
        if not _is_user_error(e) or os.environ.get("JAXVL_TRACEBACK"):
            raise
        print(f"jaxvl {args.command}: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = plain


if __name__ == "__main__":
    raise SystemExit(main())
