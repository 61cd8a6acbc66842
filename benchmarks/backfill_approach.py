"""Recompute the stored stages' approach paths with today's `approach_path`.

On 2026-12-25 `jaxvl.solve.sampling.approach_path` changed: a stage that takes another tool
comes straight down onto its own sampled pose instead of starting where the last tool was
(a board or knife checked at the pusher's pose met the particles the pusher touched); the
lift out of a tool's previous pose is not held against it (it starts in the particles it
worked), and the tool turns only once it is up, high enough for any angle. The approach is
recorded, never simulated (the tool is put at its sampled pose either way), so the stored
solves stand: only their `approach` and `approach_ok` came from the old path. Each is
recomputed here from what its stage started from, all of it stored: the task's key frame
for a run's first stage, else the previous stage's `solution.npz` (its final state and the
tool's last pose) and tool. A stage whose tool was kept or teleported (a one-pose approach)
is left alone, as is a stage of several sub-stages (their inner start states are not
stored). The replay log's entries of a rewritten summary get its new digest.

    python benchmarks/backfill_approach.py [--dry-run]

Idempotent: a second run changes nothing.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from backfill_stage_machine import follow_digests

from jaxvl.sim import get_tool
from jaxvl.solve.io import atomic_write_json, read_json
from jaxvl.solve.sampling import approach_path
from jaxvl.tasks import load_task

ROOT = Path(__file__).resolve().parent.parent


def _jsonable(waypoints) -> list:
    return [np.asarray(w, np.float32).tolist() for w in waypoints]


def recompute(stage: dict, x_start: np.ndarray, prev_tool: str | None,
              prev_q: np.ndarray | None) -> tuple[list, bool] | None:
    """The stage's approach by today's path, or None where it is left as stored."""
    if len(stage.get("tool") or []) != 1 or len(stage["approach"][0]) == 1:
        return None
    tool = stage["tool"][0]
    q_from = prev_q if prev_tool == tool else None
    way, ok = approach_path(get_tool(tool), q_from, np.asarray(stage["tool_q0"][0], np.float32),
                            x_start)
    return [_jsonable(way)], bool(ok)


def main(argv=None, root: Path = ROOT) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="print, write nothing")
    args = ap.parse_args(argv)
    solve = root / "benchmarks" / "results" / "solve"
    tasks_dir = root / "dataset" / "tasks"
    replay = root / "benchmarks" / "results" / "replay.json"
    log = read_json(replay) if replay.exists() else {}
    tasks: dict = {}
    renamed: dict[str, tuple[str, None]] = {}
    counts: Counter = Counter()
    n_changed = 0
    for f in sorted(solve.glob("*/*/summary.json")):
        s = read_json(f)
        before = f.read_bytes()
        changed = False
        prev_tool = prev_q = x = None
        for i, st in enumerate(s.get("stages") or []):
            sdir = f.parent / f"stage_{st['stage']:02d}"
            if i == 0:
                name = s["task"]
                if name not in tasks:
                    tasks[name] = load_task(tasks_dir / name)
                x = tasks[name].keyframes[st["stage"]].positions()
            new = None if x is None else recompute(st, x, prev_tool, prev_q)
            if new is None:
                counts["left as stored"] += 1
            else:
                counts[(st.get("approach_ok"), new[1])] += 1
                if (st["approach"], st.get("approach_ok")) != new:
                    st["approach"], st["approach_ok"] = new
                    changed = True
                    res = read_json(sdir / "result.json")
                    if (res.get("stage"), res.get("seconds")) != (st["stage"], st.get("seconds")):
                        raise SystemExit(f"{sdir}/result.json: not the stage its summary holds")
                    res["approach"], res["approach_ok"] = new
                    if not args.dry_run:
                        atomic_write_json(sdir / "result.json", res)
            sol = sdir / "solution.npz"
            if sol.exists():
                with np.load(sol) as z:
                    x, prev_q = z["x_final"], z["tool_q_final"]
                prev_tool = (st.get("tool") or [None])[-1]
            else:  # the next stage's start is not stored (a last stage, or an old result)
                x = prev_q = prev_tool = None
        n_changed += changed
        if changed and not args.dry_run:
            atomic_write_json(f, s)
            renamed[hashlib.sha256(before).hexdigest()[:16]] = (
                hashlib.sha256(f.read_bytes()).hexdigest()[:16], None)
    if not args.dry_run:
        follow_digests(replay, log, renamed)
    left = counts.pop("left as stored", 0)
    print(f"{sum(counts.values())} stages' approaches recomputed, {left} left as stored "
          f"(a kept or teleported tool, or a start not stored); {n_changed} results "
          + ("would be rewritten" if args.dry_run else "rewritten"))
    for (was, now), n in sorted(counts.items(), key=str):
        print(f"  approach_ok {was} -> {now}: {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
