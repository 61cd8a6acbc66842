"""How well does translation reproduce the task set's reference programs?

For every stage of every task under a root (`dataset/tasks/*/task.json`), the stage's
instruction is translated against key frame k (goals: key frame k+1) and the result is
compared with the stage's reference program after normalisation
(`jaxvl.llm.normalize.canonical`: layout, comments, quotes, term order, inlined
variables, defaults and aliases do not count). A task matches when all of its stages
do. The report is a JSON document and a text table:

    {"model": str, "prompt_version": str, "tasks_root": str,
     "summary": {"n_tasks", "n_stages", "n_valid", "n_match", "n_token_match",
                 "n_tasks_match", "valid_rate", "match_rate", "task_match_rate",
                 "mean_attempts", "n_unanswered"},
     "tasks": [{"task": str, "match": bool, "stages": [
         {"stage": int, "instruction": str, "reference": str, "program": str | null,
          "valid": bool, "match": bool, "token_match": bool, "attempts": int,
          "cached_attempts": int, "reference_valid": bool, "error": str | null,
          "unanswered": true (only where the API failed)}]}]}

Rates are fractions in [0, 1] (0 when there is nothing to count). Answers come from the
response cache when present, so a repeated evaluation is offline and gives the same
report. Run it as `python -m jaxvl.llm.evaluate [--tasks-root DIR] [--out FILE]` or
`scripts/eval_translation.py`; it needs an API key only for answers not yet cached.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jaxvl import atomic
from jaxvl.llm.client import resolve_model
from jaxvl.llm.errors import APIKeyError, LLMTransportError, TranslationError
from jaxvl.llm.normalize import NormalizeError, canonical, tokens
from jaxvl.llm.prompt import PROMPT_VERSION
from jaxvl.llm.translation import dsl_validate, invalid_program_errors, translate

REPORT_FORMAT = 1


def _compare(program: str, reference: str) -> tuple[bool, bool]:
    """(canonical match, token-stream match); False where either does not normalise."""
    try:
        match = canonical(program) == canonical(reference)
    except NormalizeError:
        match = False
    try:
        token_match = tokens(program) == tokens(reference)
    except NormalizeError:
        token_match = False
    return match, token_match


def evaluate_stage(task, k: int, *, translate_fn: Callable = translate, **options) -> dict:
    """Translate stage k of `task` and compare it with the reference program.

    Args:
        task: a `jaxvl.tasks.Task`.
        k: the stage index.
        translate_fn: the translator (default `translate`), called as
            `translate_fn(instruction, scene, goal_scene=..., **options)`.
        **options: passed on (model, cache_dir, use_cache, client, max_attempts, ...).

    Returns:
        The stage's report entry (see the module docstring).

    Raises:
        APIKeyError: no key and the answer is not cached (the whole evaluation stops).
    """
    stage = task.stages[k]
    scene, goal = task.keyframes[k], task.keyframes[k + 1]
    entry: dict[str, Any] = {
        "stage": k,
        "instruction": stage.instruction,
        "reference": stage.program,
        "program": None,
        "valid": False,
        "match": False,
        "token_match": False,
        "attempts": 0,
        "cached_attempts": 0,
        "reference_valid": True,
        "error": None,
    }
    try:
        dsl_validate(stage.program, scene, goal)
    except invalid_program_errors():
        entry["reference_valid"] = False
    try:
        result = translate_fn(stage.instruction, scene, goal_scene=goal, **options)
    except TranslationError as e:
        entry["attempts"] = len(e.attempts)
        entry["cached_attempts"] = sum(a.cached for a in e.attempts)
        last = e.attempts[-1] if e.attempts else None
        entry["program"] = last.program if last else None
        entry["error"] = str(e)
        return entry
    except LLMTransportError as e:  # no verdict on the model: left out of the rates
        entry["attempts"] = len(e.attempts)
        entry["error"] = str(e)
        entry["unanswered"] = True
        return entry
    entry["program"] = result.program
    entry["valid"] = True
    entry["attempts"] = result.n_attempts
    entry["cached_attempts"] = sum(a.cached for a in result.attempts)
    entry["match"], entry["token_match"] = _compare(result.program, stage.program)
    return entry


def evaluate(
    tasks_root="dataset/tasks",
    *,
    names: list[str] | None = None,
    translate_fn: Callable = translate,
    model: str | None = None,
    **options,
) -> dict:
    """Translate every stage of every task under `tasks_root` and score the matches.

    Args:
        tasks_root: the directory of task directories.
        names: only these task names (directory names); None: all.
        translate_fn: the translator (default `translate`).
        model: the model name (default as in `translate`).
        **options: passed to `translate_fn` (cache_dir, use_cache, client, max_attempts,
            time_limit_s, ...).

    Returns:
        The report (see the module docstring).

    Raises:
        FileNotFoundError: no such root, or a named task is missing.
        APIKeyError: an answer is needed and no API key is configured.
    """
    from jaxvl.tasks import list_tasks, load_task

    root = Path(tasks_root)
    dirs = list_tasks(root)
    if names is not None:
        by_name = {d.name: d for d in dirs}
        missing = [n for n in names if n not in by_name]
        if missing:
            raise FileNotFoundError(
                f"task(s) {missing} not found under {root}; tasks there: {sorted(by_name)}"
            )
        dirs = [by_name[n] for n in names]
    model = resolve_model(model)
    tasks_out = []
    for d in dirs:
        task = load_task(d)
        stages = [
            evaluate_stage(task, k, translate_fn=translate_fn, model=model, **options)
            for k in range(len(task.stages))
        ]
        tasks_out.append(
            {
                "task": task.name,
                "match": bool(stages) and all(s["match"] for s in stages),
                "stages": stages,
            }
        )
    return {
        "format": REPORT_FORMAT,
        "model": model,
        "prompt_version": PROMPT_VERSION,
        "tasks_root": str(root),
        "summary": summarize(tasks_out),
        "tasks": tasks_out,
    }


def summarize(tasks_out: list[dict]) -> dict:
    """Counts and rates over the task entries of a report. A stage the API never
    answered (a transport failure) says nothing about the translation: it is counted as
    `n_unanswered` and left out of every rate, and so is a task with such a stage."""
    n_unanswered = sum(bool(s.get("unanswered")) for t in tasks_out for s in t["stages"])
    tasks_out = [t for t in tasks_out if not any(s.get("unanswered") for s in t["stages"])]
    stages = [s for t in tasks_out for s in t["stages"]]
    n, n_tasks = len(stages), len(tasks_out)

    def rate(k: int, total: int) -> float:
        return k / total if total else 0.0

    n_valid = sum(s["valid"] for s in stages)
    n_match = sum(s["match"] for s in stages)
    n_tasks_match = sum(t["match"] for t in tasks_out)
    return {
        "n_tasks": n_tasks,
        "n_stages": n,
        "n_valid": n_valid,
        "n_match": n_match,
        "n_token_match": sum(s["token_match"] for s in stages),
        "n_tasks_match": n_tasks_match,
        "valid_rate": rate(n_valid, n),
        "match_rate": rate(n_match, n),
        "task_match_rate": rate(n_tasks_match, n_tasks),
        "mean_attempts": rate(sum(s["attempts"] for s in stages), n),
        "n_unanswered": n_unanswered,
    }


def format_table(report: dict) -> str:
    """The report as a text table: one row per stage, then the rates."""
    rows = [("task", "stage", "attempts", "cached", "valid", "match", "tokens", "note")]
    for t in report["tasks"]:
        for s in t["stages"]:
            note = "" if s["reference_valid"] else "reference does not check"
            if s["error"]:
                note = (note + "; " if note else "") + s["error"].splitlines()[0]
            rows.append(
                (
                    t["task"],
                    str(s["stage"]),
                    str(s["attempts"]),
                    str(s["cached_attempts"]),
                    "yes" if s["valid"] else "no",
                    "yes" if s["match"] else "no",
                    "yes" if s["token_match"] else "no",
                    note[:60],
                )
            )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(widths[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    m = report["summary"]
    lines.append(
        f"model {report['model']}, prompt {report['prompt_version']}: "
        f"{m['n_match']}/{m['n_stages']} stages match ({m['match_rate']:.1%}), "
        f"{m['n_tasks_match']}/{m['n_tasks']} tasks ({m['task_match_rate']:.1%}), "
        f"{m['n_valid']}/{m['n_stages']} valid ({m['valid_rate']:.1%}), "
        f"{m['mean_attempts']:.2f} attempts per stage"
        + (f"; {m['n_unanswered']} stage(s) unanswered by the API, left out"
           if m.get("n_unanswered") else "")
    )
    return "\n".join(lines)


def write_report(report: dict, path) -> Path:
    """Write the report as JSON atomically (`jaxvl.atomic`)."""
    return atomic.write_text(path, json.dumps(report, indent=2, ensure_ascii=False) + "\n")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="eval_translation",
        description="Translate the task set's instructions and compare with the reference "
        "programs.",
    )
    p.add_argument("--tasks-root", default="dataset/tasks", help="directory of task dirs")
    p.add_argument("--task", action="append", default=None, help="only this task (repeatable)")
    p.add_argument("--model", default=None, help="model name (default $JAXVL_MODEL or built-in)")
    p.add_argument("--cache-dir", default=None, help="response cache directory")
    p.add_argument("--no-cache", action="store_true", help="ask the API even if cached")
    p.add_argument("--max-attempts", type=int, default=4)
    p.add_argument("--time-limit", type=float, default=120.0, help="seconds per stage")
    p.add_argument("--out", default=None, help="write the JSON report here")
    p.add_argument("--json", action="store_true", help="print the JSON report, not the table")
    return p


def main(argv: list[str] | None = None, *, translate_fn: Callable = translate, client=None) -> int:
    """The command line; returns the exit code (0 done, 2 no API key / SDK, 3 some stage
    got no answer from the API, 4 bad input)."""
    args = build_parser().parse_args(argv)
    options: dict[str, Any] = {
        "cache_dir": args.cache_dir,
        "use_cache": not args.no_cache,
        "max_attempts": args.max_attempts,
        "time_limit_s": args.time_limit,
    }
    if client is not None:
        options["client"] = client
    try:
        report = evaluate(
            args.tasks_root,
            names=args.task,
            translate_fn=translate_fn,
            model=args.model,
            **options,
        )
    except (APIKeyError, ImportError) as e:
        print(f"eval_translation: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, ValueError) as e:
        print(f"eval_translation: {e}", file=sys.stderr)
        return 4
    if args.out:
        write_report(report, args.out)
    print(json.dumps(report, indent=2) if args.json else format_table(report))
    if args.out:
        print(f"report written to {args.out}", file=sys.stderr)
    if report["summary"]["n_unanswered"]:
        print(f"eval_translation: {report['summary']['n_unanswered']} stage(s) got no answer "
              "from the API (see the notes); the rates leave them and their tasks out. Run "
              "again: the answers received are cached", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
