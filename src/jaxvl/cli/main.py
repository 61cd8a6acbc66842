"""The jaxvl command line: solve tasks, check and translate programs, render, annotate.

Each subcommand lives in its own module of this package and exposes
`register(subparsers)`; modules whose optional dependencies are missing still register,
and say what to install when run.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module, purpose); each module defines register(subparsers).
_COMMANDS = ["demo", "solve", "check", "compile", "render", "annotate", "tasks"]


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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    _compile_cache()
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
