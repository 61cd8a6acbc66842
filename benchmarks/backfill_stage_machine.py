"""Give the stored stage results stored before 2026-12-25 the machine each was solved on.

Since 2026-12-25 a stage's `result.json` (and its entry in `summary.json`) records the
machine that solved it. Before, only the summary did, and it names the machine of the last
run that solved a stage: for a chain whose earlier stages a later run read back (eight
`multi_snowman` chains and six `multi_rope_u` ones, whose first stages were solved on
another processor), that is not the machine of every stage.

The machine of each stage is recovered from the results' git history: the first commit
whose `summary.json` holds the stage as it is stored now (the same IoU and the same
optimisation seconds, which no two solves share) was written by the run that solved it,
and its `machine` is that run's. A stage whose first summary records no processor takes
the processor that a later summary of the same solve names if the replay log has it
replayed bit for bit there (a replay on another processor never has been), and gets
`"cpu": null` otherwise: stored before processors were recorded, and what a later run that
only read it back wrote over the summary is not evidence. The replay log's entries for a summary that
this changes get its new digest: only the metadata changed, not the actions they replayed.

    python benchmarks/backfill_stage_machine.py [--dry-run]

Idempotent: a stage that records its machine is left alone.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

from jaxvl.solve.io import atomic_write_json, read_json, result_processor

ROOT = Path(__file__).resolve().parent.parent


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, check=True, capture_output=True,
                          text=True).stdout


def _mark(st: dict) -> tuple:
    """What tells one solve of a stage from another."""
    return (st.get("stage"), (st.get("metrics") or {}).get("iou"), st.get("seconds"))


def first_machines(root: Path, summary_path: Path, stages: list[dict]
                   ) -> tuple[list[dict | None], list[dict | None]]:
    """For each stage of a stored summary, the machine of the oldest commit of an unbroken
    run of commits back from the newest whose summary holds that stage as it is now, and the
    oldest of that run's machines that names a processor (None: none does)."""
    rel = summary_path.relative_to(root).as_posix()
    commits = _git(root, "log", "--format=%H", "--", rel).split()
    found: list[dict | None] = [None] * len(stages)
    named: list[dict | None] = [None] * len(stages)
    live = set(range(len(stages)))
    for c in commits:  # newest first
        try:
            old = json.loads(_git(root, "show", f"{c}:{rel}"))
        except (subprocess.CalledProcessError, json.JSONDecodeError):
            break
        marks = {_mark(st): st for st in old.get("stages") or []}
        for k in list(live):
            if _mark(stages[k]) in marks:
                found[k] = old.get("machine")
                if isinstance(found[k], dict) and found[k].get("cpu"):
                    named[k] = found[k]
            else:
                live.discard(k)  # changed here: the newer commit's machine stands
        if not live:
            break
    return found, named


def follow_digests(replay: Path, log: dict, renamed: dict) -> None:
    """Give the replay log's entries of the summaries rewritten in place their new digest:
    `renamed` maps a summary's old digest to (its new one, its processors in words or None
    to keep the entry's). A rewrite that changed only what was recorded about a solve, not
    the actions a replay simulates, leaves the replays standing."""
    if not (renamed and replay.exists()):
        return
    for sec in (log.get("processors") or {}).values():
        for e in sec.get("results", {}).values():
            if e.get("summary_sha") in renamed:
                new, who = renamed[e["summary_sha"]]
                e["summary_sha"] = new
                if who is not None:
                    e["solved_on"] = who
    atomic_write_json(replay, log)


def _replays_bit_for_bit(replay: dict, rel: str, cpu: str) -> bool:
    """Whether the replay log has the result `rel` replayed bit for bit on `cpu`."""
    sec = ((replay.get("processors") or {}).get(cpu) or {}).get("results") or {}
    return bool((sec.get(rel) or {}).get("bit_for_bit"))


def main(argv=None, root: Path = ROOT) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="print, write nothing")
    args = ap.parse_args(argv)
    solve = root / "benchmarks" / "results" / "solve"
    replay = root / "benchmarks" / "results" / "replay.json"
    tracked = set(_git(root, "ls-files", "benchmarks/results/solve").split())
    log = read_json(replay) if replay.exists() else {}
    renamed: dict[str, str] = {}  # old summary digest -> new
    n_stages = n_set = n_unknown = 0
    mixed = []
    for f in sorted(solve.glob("*/*/summary.json")):
        if f.relative_to(root).as_posix() not in tracked:
            print(f"{f.parent.relative_to(solve)}: not committed, skipped", file=sys.stderr)
            continue
        s = read_json(f)
        # (a stage marked as not recorded is looked at again: the replay log may have
        # grown the evidence below since)
        todo = [k for k, st in enumerate(s["stages"])
                if not (isinstance(st.get("machine"), dict) and st["machine"].get("cpu"))]
        if not todo:
            continue
        got, named = first_machines(root, f, s["stages"])
        rel = f.parent.relative_to(solve).as_posix()
        before = f.read_bytes()
        changed = False
        for k in todo:
            n_stages += 1
            m = got[k]
            if not (isinstance(m, dict) and m.get("cpu")):
                n2 = named[k]
                if n2 is not None and _replays_bit_for_bit(log, rel, n2["cpu"]):
                    # First stored without a processor, and named by a later commit whose
                    # processor replays it bit for bit (no replay on another processor
                    # has been: 0 of the 194 AVX2 results on the AVX-512 EPYC): solved
                    # there. (Seven
                    # results solved on the AVX2 EPYC on 2026-12-17 got their processor
                    # by hand, "solved this session on this machine".)
                    m = n2
                    n_set += 1
                else:
                    # solved before processors were recorded: say so, where the summary
                    # may name the processor of a later run that only read it back
                    m = {**(m if isinstance(m, dict) else {}), "cpu": None}
                    n_unknown += 1
            else:
                n_set += 1
            if s["stages"][k].get("machine") == m:
                continue
            s["stages"][k]["machine"] = m
            changed = True
            r = f.parent / f"stage_{s['stages'][k]['stage']:02d}" / "result.json"
            if r.exists() and not args.dry_run:
                res = read_json(r)
                if _mark(res) != _mark(s["stages"][k]):
                    raise SystemExit(f"{r}: not the stage its summary holds")
                res["machine"] = m
                atomic_write_json(r, res)
        if not changed:
            continue
        who = result_processor(s)
        if ";" in (who or ""):
            mixed.append(f"{f.parent.relative_to(solve)}: {who}")
        if not args.dry_run:
            atomic_write_json(f, s)
            renamed[hashlib.sha256(before).hexdigest()[:16]] = (
                hashlib.sha256(f.read_bytes()).hexdigest()[:16], who)
    follow_digests(replay, log, renamed)
    print(f"{n_stages} stages without a processor: {n_set} given their own, {n_unknown} "
          f"marked as not recorded (their first summary records none, nor a replay bit for bit a later one's)")
    print(f"{len(mixed)} results solved on more than one processor:")
    for line in mixed:
        print("  " + line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
