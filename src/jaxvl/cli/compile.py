"""`jaxvl compile "instruction" [--task TASK] [--stage K]`: instruction -> checked program.

With `--task`, the program is checked against key frame K of the task (its goals against
key frame K+1), and the scene's description goes into the prompt; the instruction may
then be left out to translate the stage's own instruction. Without a task the program is
only parsed. The program goes to stdout (or to `-o FILE`, written only once it checks);
the attempts and their errors to stderr.

Exit codes: 0 a valid program, 1 no valid program after the attempts, 2 no API key or no
SDK (nothing could be asked), 3 the API kept failing, 4 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

_REPO_TASKS = Path(__file__).resolve().parents[3] / "dataset" / "tasks"


def _task_dir(name: str) -> Path:
    """A task directory from a path, or a task name under the repository's dataset/tasks."""
    for candidate in (Path(name), _REPO_TASKS / name):
        if (candidate / "task.json").is_file():
            return candidate
    raise FileNotFoundError(
        f"no task at {name!r}: expected a directory holding task.json, or a task name in "
        f"{_REPO_TASKS}"
    )


def _print_attempts(attempts, out) -> None:
    for a in attempts:
        source = "cache" if a.cached else f"{a.seconds:.1f} s"
        print(f"--- attempt {a.index} ({source}, stop_reason {a.stop_reason}) ---", file=out)
        if a.program is not None:
            print("program:", file=out)
            print(a.program, file=out)
        else:
            print("answer:", file=out)
            print(a.answer if a.answer.strip() else "(empty)", file=out)
        print(f"error: {a.error}" if a.error else "ok: parses and checks", file=out)


def run(args: argparse.Namespace) -> int:
    """Run `jaxvl compile` with parsed arguments; returns the exit code."""
    from jaxvl.llm import APIKeyError, LLMTransportError, TranslationError, translate

    scene = goal_scene = None
    instruction = args.instruction
    if args.task is not None:
        from jaxvl.tasks import load_task

        try:
            task = load_task(_task_dir(args.task))
        except (FileNotFoundError, ValueError) as e:
            print(f"jaxvl compile: {e}", file=sys.stderr)
            return 4
        if not 0 <= args.stage < len(task.stages):
            print(
                f"jaxvl compile: --stage {args.stage} is out of range; task {task.name!r} has "
                f"stages 0..{len(task.stages) - 1}",
                file=sys.stderr,
            )
            return 4
        scene, goal_scene = task.keyframes[args.stage], task.keyframes[args.stage + 1]
        if instruction is None:
            instruction = task.stages[args.stage].instruction
    if not instruction or not instruction.strip():
        print("jaxvl compile: give an instruction (or --task to use a stage's)", file=sys.stderr)
        return 4
    try:
        result = translate(
            instruction,
            scene,
            goal_scene=goal_scene,
            model=args.model,
            max_attempts=args.max_attempts,
            time_limit_s=args.time_limit,
            cache_dir=args.cache_dir,
            use_cache=not args.no_cache,
        )
    except TranslationError as e:
        print(
            f"jaxvl compile: no valid program after {len(e.attempts)} attempt(s)", file=sys.stderr
        )
        _print_attempts(e.attempts, sys.stderr)
        n_cached = sum(a.cached for a in e.attempts)
        if n_cached:
            from jaxvl.llm.errors import CACHED_HINT

            print(f"jaxvl compile: {CACHED_HINT.format(n=n_cached, of=len(e.attempts))}",
                  file=sys.stderr)
        return 1
    except ValueError as e:  # bad --max-attempts / --time-limit
        print(f"jaxvl compile: {e}", file=sys.stderr)
        return 4
    except (APIKeyError, ImportError) as e:
        print(f"jaxvl compile: {e}", file=sys.stderr)
        return 2
    except LLMTransportError as e:
        print(f"jaxvl compile: {e}", file=sys.stderr)
        _print_attempts(e.attempts, sys.stderr)
        return 3
    text = (json.dumps(result.to_json(), indent=2) if args.json else result.program) + "\n"
    if args.out:
        from jaxvl import atomic

        atomic.write_text(Path(args.out), text)  # only a checked program, never half a file
        print(f"# wrote {args.out}", file=sys.stderr)
    else:
        print(text, end="")
    n_cached = sum(a.cached for a in result.attempts)
    print(
        f"# {result.n_attempts} attempt(s), {n_cached} from the cache; model {result.model}, "
        f"prompt {result.prompt_version}"
        + ("" if scene is not None else "; parsed only (no task)"),
        file=sys.stderr,
    )
    if args.verbose:
        _print_attempts(result.attempts, sys.stderr)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `compile` subcommand."""
    p = subparsers.add_parser(
        "compile",
        help="translate an instruction into a checked DSL program (Anthropic API, cached)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("instruction", nargs="?", default=None, help="the instruction to translate")
    p.add_argument("--task", default=None, help="task directory or name in dataset/tasks")
    p.add_argument("--stage", type=int, default=0, help="stage index K (0-based; default 0)")
    p.add_argument("--model", default=None, help="model name (default $JAXVL_MODEL or built-in)")
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="ask the API even when an answer is cached (the fresh answers replace it)",
    )
    p.add_argument("--cache-dir", default=None, help="response cache directory")
    p.add_argument("--max-attempts", type=int, default=4, help="requests at most (default 4)")
    p.add_argument("--time-limit", type=float, default=120.0, help="seconds in all, checked before each request (default 120; one request's "
             "retries can run past it)")
    p.add_argument(
        "--json", action="store_true", help="print the translation with attempts as JSON"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="also print every attempt")
    p.add_argument("-o", "--out", default=None, metavar="FILE",
                   help="write the program (with --json, the translation) to FILE, once it "
                   "checks; on a failure nothing is written (`> FILE` would leave it empty)")
    p.set_defaults(func=run)
