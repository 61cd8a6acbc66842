"""Solve-quality table in the layout of the paper's Table 1, and the sampler's speed.

    python benchmarks/bench_solve.py --quick        # one task per category, reduced iterations
    python benchmarks/bench_solve.py --full         # every task and method, 500 iterations
    python benchmarks/bench_solve.py --full --shard 2/4   # a quarter of the full run
    python benchmarks/bench_solve.py --quick --seeds 0,1,2  # three draws per cell

Every (task, method) run writes its own results directory under
benchmarks/results/solve/<task>/<method>/ (atomic files, resumable: a run killed midway
continues where it stopped), so shards run on different machines merge by copying the
directories together; `--table-only` rebuilds the table from whatever results exist,
and `--all-tables` every stored table, each at its own settings (`--check`: only say which
the stored results no longer give).
The table (success rate / mean IoU per category and method) goes to
benchmarks/results/solve_table.{json,md}, with the machine, scale and config recorded.

Seeds: one solve per (task, method) is one draw of the pose sampler and of the float
rounding the optimiser then follows; on the contact-rich cut tasks draws differ by more
than the methods do. `--seeds` solves each cell once per seed (seed 0 keeps the plain
directories, seed k > 0 adds `_s<k>`), pools the runs in the table's cells, gives the
spread of each cell's mean IoU across seeds, and lists every seed's IoU per task.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl import atomic
from jaxvl.compile_cache import cpu_model
from jaxvl.eval.run import (
    init_unused,
    machine_info,
    progress,
    read_summary,
    run_task,
    solve_record,
    task_solve_config,
)
from jaxvl.solve.io import (
    LOCK_NAME,
    ResultsInUseError,
    UnreadableFileError,
    atomic_write_json,
    held_by,
    json_text,
    read_json,
    result_processor,
    stage_processors,
)
from jaxvl.solve.optimize import OptimConfig
from jaxvl.solve.stage import GRASP_ON_MISS, INIT_CHOICES, RANDOM_POSE_VERSION, SolveConfig
from jaxvl.tasks import load_task

RESULTS = ROOT / "benchmarks" / "results"
TASKS = ROOT / "dataset" / "tasks"
CATEGORIES = ("Deform", "Move", "Wind", "Fold", "Cut")
SINGLE_METHODS = ("ours", "no-sample", "no-optimize", "cpdeform")
MULTI_METHODS = ("ours", "single", "final-only", "no-sample", "no-actuator-sample")
# Solved only where --methods names them: "- Sample" with a random tool too, the paper's
# variant as written (`jaxvl.solve.random_tool`); without it in the defaults, `make
# bench`'s quick table keeps to its 30 minutes.
ON_REQUEST = ("no-sample-tool",)
SINGLE_ORDER = ("ours", "no-sample", "no-sample-tool", "no-optimize", "cpdeform")  # tables
ALL_METHODS = SINGLE_METHODS + MULTI_METHODS + ON_REQUEST
GRASP_LABEL = "+grasp"  # rows solved with SolveConfig(init="grasp"): "ours+grasp"
# the row label's suffix per warm start ("ours+grasp", "ours+grasp-on-miss")
INIT_LABELS = {"grasp": GRASP_LABEL, GRASP_ON_MISS: "+" + GRASP_ON_MISS}
LABELS = ("",) + tuple(INIT_LABELS.values())
# A "- Sample" result drawn with an earlier version of its random pose (one key on every
# task, so the same rotation everywhere; see jaxvl.solve.stage.RANDOM_POSE_VERSION) is
# marked in every table until it is solved again. `--verify` lists it as stale.
OLD_DRAW = "\u2020"  # a dagger
OLD_DRAW_NOTE = (f"{OLD_DRAW} a \"- Sample\" result drawn before version "
                 f"{RANDOM_POSE_VERSION} of its random pose, which drew from one key on every "
                 f"task (the same rotation on all of them); `--verify` lists it as stale, and "
                 f"solving it again replaces it.")


# A multi-stage result stored before each stage's final state was kept: its later stages'
# start cannot be read back, so the next run solves it again from stage 0 and `--replay`
# cannot check it. Marked in every table until it is solved again.
NO_STATES = "\u2021"  # a double dagger
NO_STATES_NOTE = (f"{NO_STATES} a multi-stage result stored before each stage's final state "
                  "and actions were kept (before 2026-12-17): `--replay` cannot check it, "
                  "`--verify` lists it as stale, and solving it again replaces it.")


def no_states(r: dict) -> bool:
    """Whether a table row is a multi-stage result without its stages' final states."""
    return bool(r.get("no_states"))


def mark(r: dict) -> str:
    """The row's footnote mark: an earlier random-pose draw, or no stage states."""
    return (OLD_DRAW if old_draw(r) else "") + (NO_STATES if no_states(r) else "")


def marks(rs) -> str:
    """The footnote marks of any of rows `rs`."""
    return ((OLD_DRAW if any(old_draw(r) for r in rs) else "")
            + (NO_STATES if any(no_states(r) for r in rs) else ""))


def missing_states(summary: dict, d: Path) -> bool:
    """Whether a stored result's stages but the last lack the solution.npz (the final
    state) that the next stage starts from, so that a run would solve it again."""
    done = [st.get("stage") for st in summary.get("stages", [])]
    return any(not isinstance(k, int) or not (d / f"stage_{k:02d}" / "solution.npz").is_file()
               for k in done[:-1])


def old_draw(r: dict) -> bool:
    """Whether a table row is a "- Sample" result of an earlier random-pose version (rows
    without a recorded "draw", such as other methods', are not)."""
    return r.get("draw") is not None and r["draw"] < RANDOM_POSE_VERSION


def all_tasks() -> list:
    return [load_task(d) for d in sorted(TASKS.iterdir()) if (d / "task.json").exists()]


def solve_cost(t) -> float:
    """Relative cost of one Adam iteration: env steps x (grid work + particle work)."""
    cfg_nodes = int(t.sim.get("n_grid", 64)) ** 3
    return sum(s.horizon for s in t.stages) * (cfg_nodes / 20.0 + t.keyframes[0].n)


def pick_quick(tasks) -> list:
    """One single-stage task per category: the cheapest to solve."""
    out = []
    for c in CATEGORIES:
        cand = [t for t in tasks if t.category.lower() == c.lower() and len(t.stages) == 1]
        if cand:
            out.append(min(cand, key=lambda t: (solve_cost(t), t.name)))
    return out


def build_table(rows: list[dict]) -> tuple[dict, str]:
    agg = defaultdict(lambda: defaultdict(list))
    for r in rows:
        agg[r["method"]][r["category"]].append(r)

    def spread(rs):
        """Sample standard deviation across seeds of the mean IoU over rs: None for one
        seed, and None unless every task of rs has the same seeds (a per-seed mean over
        other tasks would measure the tasks, not the draw)."""
        by_seed, seeds_of = defaultdict(list), defaultdict(set)
        for r in rs:
            by_seed[r.get("seed", 0)].append(r["iou"])
            seeds_of[r["task"]].add(r.get("seed", 0))
        if len(by_seed) < 2 or len({frozenset(v) for v in seeds_of.values()}) > 1:
            return None
        return float(np.std([np.mean(v) for v in by_seed.values()], ddof=1))

    def cell(rs, key):
        sr = float(np.mean([r["success"] for r in rs]))
        iou = float(np.mean([r["iou"] for r in rs]))
        sd = spread(rs)
        entry = {"success": sr, "iou": iou, "n": len(rs)}
        old, bare = sum(old_draw(r) for r in rs), sum(no_states(r) for r in rs)
        if old:
            entry["old_draw"] = old
        if bare:
            entry["no_states"] = bare
        if sd is not None:
            entry["iou_sd_across_seeds"] = sd
            entry["seeds"] = len({r.get("seed", 0) for r in rs})
        table.setdefault(m, {})[key] = entry
        return (f"{sr:.2f} / {iou:.3f}" + ("" if sd is None else f" ±{sd:.3f}")
                + f" ({len(rs)})" + marks(rs))
    cats = [c for c in CATEGORIES
            if any(r["stages"] == 1 and c.lower() == r["category"].lower() for r in rows)]
    multi = any(r["stages"] > 1 for r in rows)
    # Where both kinds are stored, "overall" is the single-stage tasks' (the paper's Table
    # 1) and the multi-stage column stands after it, outside it; a table of one kind has
    # that kind's overall.
    both = bool(cats) and multi
    order = [m + x for m in SINGLE_ORDER + MULTI_METHODS for x in LABELS]
    methods = list(dict.fromkeys(m for m in order if m in agg))
    table = {}
    head = cats + ["overall (single-stage)", "Multi-stage"] if both else (
        cats + ["Multi-stage"] * multi + ["overall"])
    lines = ["| method | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    for m in methods:
        cells, allr = [], []
        for c in cats + ["Multi-stage"] * multi:
            rs = [r for r in rows if r["method"] == m and (
                (c == "Multi-stage" and r["stages"] > 1) or
                (r["stages"] == 1 and r["category"].lower() == c.lower()))]
            if not (both and c == "Multi-stage"):
                allr += rs
            cells.append(cell(rs, c) if rs else "-")
        at = len(cats) if both else len(cells)  # overall before the multi-stage column
        cells.insert(at, cell(allr, "overall") if allr else "-")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return table, "\n".join(lines)


def build_paired_table(rows: list[dict]) -> tuple[dict, str]:
    """Ours against each baseline on the single-stage tasks both were solved on (one draw:
    the lowest seed of each). The category table's cells average over whatever tasks each
    method has results for, so two cells with different task counts do not compare; these
    rows do. "Ours higher / lower" counts the tasks by final IoU (equal IoUs in neither);
    "baseline ahead on" names the tasks where the baseline's IoU is higher."""
    single = [r for r in rows if r["stages"] == 1]
    first = {}
    for r in sorted(single, key=lambda r: r.get("seed", 0)):
        first.setdefault((r["task"], r["method"]), r)
    ours = {t: r for (t, m), r in first.items() if m == "ours"}
    table: dict = {}
    lines = [("| ours against | tasks | ours: success / mean IoU | baseline: success / mean IoU "
              "| ours higher / lower IoU | baseline ahead on |"), "|---" * 6 + "|"]
    for b in [m for m in SINGLE_ORDER if m != "ours"]:
        both = sorted(t for (t, m) in first if m == b and t in ours)
        if not both:
            continue
        a, z = [ours[t] for t in both], [first[(t, b)] for t in both]
        ahead = [t for t, x, y in zip(both, a, z) if y["iou"] > x["iou"]]
        higher = sum(x["iou"] > y["iou"] for x, y in zip(a, z))
        entry = {"tasks": both,
                 "ours": {"success": sum(x["success"] for x in a), "iou": float(np.mean(
                     [x["iou"] for x in a]))},
                 "baseline": {"success": sum(y["success"] for y in z), "iou": float(np.mean(
                     [y["iou"] for y in z]))},
                 "ours_higher": higher, "ours_lower": len(ahead), "baseline_ahead_on": ahead}
        old = sum(old_draw(y) for y in z)
        if old:
            entry["old_draw"] = old
        table[b] = entry
        n = len(both)
        lines.append(f"| {b}{OLD_DRAW if old else ''} | {n} | {entry['ours']['success']}/{n} / {entry['ours']['iou']:.3f} "
                     f"| {entry['baseline']['success']}/{n} / {entry['baseline']['iou']:.3f} "
                     f"| {higher} / {len(ahead)} | "
                     + (", ".join(f"`{t}`" for t in ahead) or "none") + " |")
    return table, "\n".join(lines) if table else ""


def build_task_table(rows: list[dict], tasks) -> tuple[dict, str]:
    """Every single-stage task with a result: its final IoU under each method (one draw:
    the lowest seed), "(miss)" where the stage did not succeed, the task's best in bold,
    "-" where the method has not been run on it. The category and paired tables summarise
    this one; a reader checking a claim about one task needs it."""
    by_name = {t.name: t for t in tasks}
    first = {}
    for r in sorted((r for r in rows if r["stages"] == 1), key=lambda r: r.get("seed", 0)):
        first.setdefault((r["task"], r["method"]), r)
    order = [m + x for m in SINGLE_ORDER for x in LABELS]
    methods = [m for m in order if any(mm == m for (_, mm) in first)]
    cat_rank = {c.lower(): i for i, c in enumerate(CATEGORIES)}
    task_rank = {t.name: i for i, t in enumerate(tasks)}
    names = sorted({t for (t, _) in first},
                   key=lambda n: (cat_rank.get(by_name[n].category.lower(), len(cat_rank)),
                                  task_rank[n]))
    table: dict = {}
    lines = ["| task (threshold) | " + " | ".join(methods) + " |", "|---" * (len(methods) + 1)
             + "|"]
    for n in names:
        got = {m: first[(n, m)] for m in methods if (n, m) in first}
        best = max(r["iou"] for r in got.values())
        cells = []
        for m in methods:
            r = got.get(m)
            if r is None:
                cells.append("-")
                continue
            v = f"{r['iou']:.3f}"
            cells.append((f"**{v}**" if r["iou"] == best else v)
                         + ("" if r["success"] else " (miss)") + (OLD_DRAW if old_draw(r) else ""))
        threshold = by_name[n].stages[0].threshold
        table[n] = {"threshold": threshold, **{m: {"iou": r["iou"], "success": r["success"]}
                                                for m, r in got.items()}}
        lines.append(f"| `{n}` ({threshold:.2f}) | " + " | ".join(cells) + " |")
    return table, "\n".join(lines) if table else ""


MULTI_ORDER = ("ours", "ours" + GRASP_LABEL, "ours" + INIT_LABELS[GRASP_ON_MISS], "final-only",
               "no-sample", "no-sample-tool", "no-actuator-sample", "single")


def build_multi_table(rows: list[dict], tasks) -> tuple[dict, str]:
    """The multi-stage table: final IoU per task and method, and the stages each passed.

    A cell is the final IoU against the last key frame (the task's best in bold); "no
    action" is the first key frame's IoU against the last. "Stages passed" counts the
    stages whose own key frame was reached; "single" has one stage (the whole task towards
    the last frame), so it is left out of that count. Final IoU alone rewards skipping
    the key frames, which is why the count is beside it.
    """
    from jaxvl.eval.metrics import scene_iou
    from jaxvl.eval.run import sim_config_of

    by_name = {t.name: t for t in tasks}
    multi = sorted({r["task"] for r in rows if r["stages"] > 1})
    present = [m for m in MULTI_ORDER if any(r["method"] == m and r["stages"] > 1 for r in rows)]
    passing = [m for m in present if m != "single"]
    table: dict = {"tasks": {}, "stages_passed": {}}
    head = ("| task | no action | " + " | ".join(present) + " | stages passed: "
            + " / ".join(passing) + " |")
    lines = [head, "|---" * (len(present) + 3) + "|"]
    totals = {m: [0, 0] for m in passing}
    for name in multi:
        t = by_name[name]
        f = t.keyframes
        noop = scene_iou(f[0].positions(), f[-1].positions(), sim_config_of(t).n_grid)
        got = {r["method"]: r for r in rows if r["task"] == name and r["method"] in present}
        best = max((r["iou"] for r in got.values()), default=None)
        cells = []
        for m in present:
            r = got.get(m)
            cells.append("-" if r is None else
                         (f"**{r['iou']:.3f}**" if r["iou"] == best else f"{r['iou']:.3f}")
                         + mark(r))
        passed = []
        for m in passing:
            r = got.get(m)
            passed.append("-" if r is None else str(r["stages_passed"]))
            if r is not None:
                totals[m][0] += r["stages_passed"]
                totals[m][1] += r["stages_run"]
        table["tasks"][name] = {"no_action": noop, **{m: {
            "iou": r["iou"], "success": r["success"], "stages_passed": r["stages_passed"],
            "stages_run": r["stages_run"]} for m, r in got.items()}}
        lines.append(f"| `{name}` | {noop:.3f} | " + " | ".join(cells) + " | "
                     + " / ".join(passed) + f" of {len(t.stages)} |")
    table["stages_passed"] = {m: {"passed": a, "run": b} for m, (a, b) in totals.items()}
    lines.append("")
    lines.append("Stages passed in all: " + ", ".join(
        f"{m} {a} of {b}" for m, (a, b) in totals.items()) + ".")
    return table, "\n".join(lines)


def build_multi_paired(rows: list[dict]) -> tuple[dict, str]:
    """Ours against each other method on the multi-stage draws both were solved on: a
    draw is a (task, seed), so a second seed doubles the evidence where the one-draw
    table shows one chain each. A cell of the multi-stage table moves by up to 0.28
    from one draw to the next, so a lead is read off these counts, not off one cell.
    "Solved whole" counts the draws where every stage reached its key frame, "last
    reached" those whose last stage reached the last key frame (the one goal final-only
    and single aim at, so the success all of them are judged by alike); "stages passed"
    is left out against "single", whose one stage is the whole task."""
    multi = [r for r in rows if r["stages"] > 1]
    runs = {(r["task"], r.get("seed", 0), r["method"]): r for r in multi}
    ours = {(t, k): r for (t, k, m), r in runs.items() if m == "ours"}
    several = len({k for (_, k) in ours}) > 1
    table: dict = {}
    lines = [("| ours against | draws | ours: solved whole / last reached / mean final IoU "
              "/ stages passed | other: solved whole / last reached / mean final IoU / "
              "stages passed "
              "| ours higher / lower final IoU | other ahead on |"), "|---" * 6 + "|"]
    for b in [m for m in MULTI_ORDER if m != "ours"]:
        both = sorted(d for d in ours if (*d, b) in runs)
        if not both:
            continue
        a, z = [ours[d] for d in both], [runs[(*d, b)] for d in both]
        ahead = [d for d, x, y in zip(both, a, z) if y["iou"] > x["iou"]]
        higher = sum(x["iou"] > y["iou"] for x, y in zip(a, z))

        def side(rs, count_stages=b != "single"):
            e = {"solved_whole": sum(r["success"] for r in rs),
                 "last_reached": sum(bool(r.get("last_passed")) for r in rs),
                 "iou": float(np.mean([r["iou"] for r in rs]))}
            if count_stages:
                e["stages_passed"] = sum(r["stages_passed"] for r in rs)
                e["stages_run"] = sum(r["stages_run"] for r in rs)
            return e

        entry = {"draws": [list(d) for d in both], "ours": side(a), "other": side(z),
                 "ours_higher": higher, "ours_lower": len(ahead),
                 "other_ahead_on": [list(d) for d in ahead]}
        table[b] = entry
        n = len(both)

        def cell(e, n=n):
            return (f"{e['solved_whole']}/{n} / {e['last_reached']}/{n} / {e['iou']:.3f} / "
                    + (f"{e['stages_passed']} of {e['stages_run']}"
                       if "stages_passed" in e else "-"))

        lines.append(f"| {b} | {n} | {cell(entry['ours'])} | {cell(entry['other'])} "
                     f"| {higher} / {len(ahead)} | "
                     + (", ".join(f"`{t}`" + (f" (seed {k})" if several else "")
                                  for t, k in ahead) or "none") + " |")
    return table, "\n".join(lines) if table else ""


def build_seed_table(rows: list[dict]) -> str:
    """Every seed's final IoU per (task, method), for the cells solved with several seeds:
    whether a cell's lead is larger than one task's spread across draws."""
    groups = defaultdict(dict)
    for r in rows:
        groups[(r["task"], r["method"])][r.get("seed", 0)] = r
    seeds = sorted({r.get("seed", 0) for r in rows})
    lines = ["| task | method | " + " | ".join(f"seed {k}" for k in seeds)
             + " | mean | success |", "|---" * (len(seeds) + 4) + "|"]
    for (task, method), by in sorted(groups.items()):
        if len(by) < 2:
            continue
        ious = [by[k]["iou"] for k in seeds if k in by]
        lines.append(f"| `{task}` | {method}{marks(by.values())} | " + " | ".join(
            f"{by[k]['iou']:.3f}" if k in by else "-" for k in seeds)
            + f" | {np.mean(ious):.3f} | {sum(by[k]['success'] for k in by)}/{len(by)} |")
    return "\n".join(lines)


def collect(tasks, methods) -> list[dict]:
    by_name = {t.name: t for t in tasks}
    rows = []
    for d in sorted((RESULTS / "solve").glob("*/*/summary.json")):
        try:
            s = read_summary(d)
        except UnreadableFileError as e:  # left out of the table, said so, not a crash
            print(f"bench_solve: left out of the tables: {e}", file=sys.stderr)
            continue
        t = by_name.get(s["task"])
        if t is None or s["method"] not in methods:
            continue
        label = s["method"] + INIT_LABELS.get(s["config"]["solve"].get("init"), "")
        rows.append({"task": s["task"], "category": t.category, "method": label,
                     "stages": len(t.stages), "success": bool(s["final"]["success"]),
                     "iou": float(s["final"]["iou"]),
                     "stages_passed": sum(bool(st["metrics"]["success"])
                                          for st in s.get("stages", [])),
                     "stages_run": len(s.get("stages", [])),
                     # the last stage's own test: the last key frame reached, whatever
                     # the stages before it did (what final-only and single aim at)
                     "last_passed": bool(s["stages"][-1]["metrics"]["success"])
                     if s.get("stages") else False,
                     "iters": s["config"]["solve"]["iters"],
                     "seed": int(s["config"]["solve"].get("seed", 0)),
                     "max_iters": s["config"]["solve"].get("max_iters"),
                     "patience": s["config"]["solve"].get("patience"),
                     "starts": int(s["config"]["solve"].get("starts", 1)),
                     "hinge_width": float(s["config"]["solve"].get("hinge_width", 0.0)),
                     "lr_schedule": s["config"]["solve"].get("lr_schedule", "constant"),
                     # Iterations actually run, summed over stages (None for results
                     # stored before they were recorded).
                     "iters_run": (sum(sum(st["iters_run"]) for st in s.get("stages", []))
                                   if s.get("stages") and all("iters_run" in st
                                                              for st in s["stages"]) else None),
                     "seconds": s["final"]["seconds"],
                     # the processor it was solved on, or each stage's where they differ
                     # (None: stored before it was recorded)
                     "cpu": result_processor(s),
                     # the code that solved it (None: stored before it was recorded)
                     "commit": (s.get("code") or {}).get("commit"),
                     # "- Sample"'s random-pose version (1: stored before it was recorded)
                     "draw": (int(s["config"]["solve"].get("sample_version", 1))
                              if s["method"] == "no-sample" else None),
                     # a multi-stage result without its stages' final states (None: one
                     # stage, which needs none)
                     "no_states": (missing_states(s, d.parent) if len(t.stages) > 1
                                   else None)})
    return rows


def solved_on(rows) -> str:
    """Which processors a table's rows were solved on, with how many rows each: XLA's CPU
    code, and with it a long solve's trajectory, differs between processors."""
    from collections import Counter

    n = Counter(r.get("cpu") or "a processor not recorded" for r in rows)
    return "; ".join(f"{c} ({k})" for c, k in sorted(n.items()))


def budget_tag(iters: int, max_iters: int | None = None) -> str:
    """A budget's name: "500it", or "60to300it" for at least 60 and at most 300 iterations
    a stage, stopping once the stage's key frame is reached (`SolveConfig.max_iters`)."""
    return f"{iters}it" if max_iters is None else f"{iters}to{max_iters}it"


def result_dir(task: str, method: str, iters: int, init: str = "zero",
               max_iters: int | None = None, seed: int = 0,
               patience: int | None = None, starts: int = 1, hinge_width: float = 0.0,
               lr_schedule: str = "constant") -> Path:
    """Where one (task, method, budget, warm start) solve keeps its results.

    The quick budget (60 iterations) keeps the plain <task>/<method> directory; every
    other budget, the paper's 500 included, gets <method>_<iters>it, and a warm start other
    than zeros <method>-<init>, so runs at different settings never overwrite each other
    (a 500-iteration `--full` run once shared the quick table's directories on the five
    quick tasks and would have replaced their results). A budget that stops on reaching
    the key frame is <method>_<iters>to<max_iters>it. Restarts on a plateau of P
    iterations (`SolveConfig.patience`) add _p<P>, K > 1 probed starts
    (`SolveConfig.starts`) _k<K>, rounded hinges of width W (`SolveConfig.hinge_width`)
    _h<W>, a step schedule other than the constant one (`SolveConfig.lr_schedule`) _<name>
    (_cosine), and a seed k other than 0 _s<k>.
    """
    name = method if init == "zero" else f"{method}-{init}"
    plain = (iters == 60 and max_iters is None and patience is None and starts == 1
             and not hinge_width and lr_schedule == "constant")
    d = name if plain else f"{name}_{budget_tag(iters, max_iters)}"
    if patience is not None:
        d += f"_p{int(patience)}"
    if starts != 1:
        d += f"_k{int(starts)}"
    if hinge_width:
        d += f"_h{float(hinge_width):g}"
    if lr_schedule != "constant":
        d += f"_{lr_schedule}"
    return RESULTS / "solve" / task / (d if seed == 0 else f"{d}_s{int(seed)}")


def verify_results(tasks) -> list[str]:
    """Stored results that today's tasks and code would solve again (one line each).

    Every summary under results/solve is re-derived stage by stage with
    `run_task(reuse_only=True)`, which solves nothing: a stage whose program, tools, start
    or goal changed since it was stored, or a task that no longer exists, is reported. A
    table built from such a result would show a figure nobody can reproduce.
    """
    from jaxvl.eval.run import check_stored

    by_name = {t.name: t for t in tasks}
    stale = []
    for f in sorted((RESULTS / "solve").glob("*/*/summary.json")):
        try:
            name = read_summary(f)["task"]
        except UnreadableFileError as e:
            stale.append(f"{f.parent}: {e.path.name} cannot be read: {e.reason}")
            continue
        if name not in by_name:
            stale.append(f"{f.parent}: task {name!r} is not in the task set")
            continue
        why = check_stored(by_name[name], f.parent)
        if why is not None:
            stale.append(f"{f.parent}: {why}")
    return stale


REPLAY_LOG_FORMAT = 2  # {"format", "processors": {cpu: {"machine", "results"}}}


def read_replay_log(out: Path) -> dict:
    """The replay log as {processor: {"machine": ..., "results": {results dir: entry}}}.
    Each processor keeps its own section, so a replay on another machine adds to the log
    instead of replacing what this one found. A log of the first format (one "results"
    object, each entry naming its `replayed_on`) is read into sections by that name. A log
    that cannot be read raises UnreadableFileError."""
    log = read_json(out)
    if isinstance(log, dict) and isinstance(log.get("processors"), dict):
        secs = log["processors"]
        if all(isinstance(v, dict) and isinstance(v.get("results"), dict)
               for v in secs.values()):
            return secs
        raise UnreadableFileError(out, "a processor's section has no 'results' object")
    if not isinstance(log, dict) or not isinstance(log.get("results", {}), dict):
        raise UnreadableFileError(out, "not a replay log (no 'results' object)")
    secs: dict = {}
    machine = log.get("machine", {})
    for rel, e in log.get("results", {}).items():
        cpu = str(e.get("replayed_on", machine.get("cpu")))
        sec = secs.setdefault(cpu, {"machine": machine if machine.get("cpu") == cpu
                                    else {"cpu": cpu}, "results": {}})
        sec["results"][rel] = e
    return secs


def replay_results(tasks, names=None, out: Path | None = None, again: bool = False,
                   fresh: set | None = None) -> dict:
    """Every stored result's actions simulated again (`jaxvl.eval.replay`), its IoUs
    compared with the stored ones: {results dir: entry} for this processor, written to
    `out` after each result (atomically, in this processor's section of the log; the
    other processors' sections are kept as they are) and read back from it so an
    interrupted run goes on where it stopped. An entry read back is kept only if it was
    replayed from the summary.json stored now: a changed result is replayed again
    (`again`: every result is). `fresh` collects the results replayed in this call.
    """
    import hashlib

    from jaxvl.eval.replay import ReplayError, replay_result
    from jaxvl.sim import SimulationError

    by_name = {t.name: t for t in tasks}
    secs: dict = {}
    if out is not None and out.exists():
        try:
            secs = read_replay_log(out)
        except UnreadableFileError as e:  # never replaced unseen: set aside, said so
            moved = atomic.set_aside(out)
            print(f"bench_solve: the replay log {e.path} cannot be read ({e.reason}); set "
                  f"aside as {moved.name}, and every result is replayed", file=sys.stderr)
            secs = {}
    cpu = machine_info()["cpu"]
    secs.setdefault(cpu, {"machine": machine_info(), "results": {}})
    done = secs[cpu]["results"]

    def save():
        if out is not None:
            secs[cpu]["machine"] = machine_info()
            atomic_write_json(out, {"format": REPLAY_LOG_FORMAT, "processors": secs})

    stored = sorted((RESULTS / "solve").glob("*/*/summary.json"))
    present = {str(f.parent.relative_to(RESULTS / "solve")) for f in stored}
    gone = False
    for sec in secs.values():  # results removed since, from every processor's section
        for k in [k for k in sec["results"] if k not in present]:
            del sec["results"][k]
            gone = True
    if gone:
        save()
    for f in stored:
        rel = str(f.parent.relative_to(RESULTS / "solve"))
        if names is not None and rel.split("/")[0] not in names:
            continue
        digest = hashlib.sha256(f.read_bytes()).hexdigest()[:16]
        prev = done.get(rel, {})
        if not again and prev.get("summary_sha") == digest and prev.get("replayed_on") == cpu:
            continue
        entry = {"summary_sha": digest, "replayed_on": cpu}
        try:
            s = read_summary(f)
            entry["solved_on"] = result_processor(s)
            task = by_name.get(s["task"])
            if task is None:
                raise ReplayError(f"task {s['task']!r} is not in the task set")
            t0 = time.perf_counter()
            rep = replay_result(task, f.parent)
            entry.update(
                state="replayed", seconds=time.perf_counter() - t0,
                bit_for_bit=all(st.max_dx == 0.0 and st.d_iou == 0.0 for st in rep.stages),
                same_success=all(st.success == st.success_stored for st in rep.stages),
                max_abs_d_iou=max(abs(st.d_iou) for st in rep.stages),
                stages=[{"stage": st.stage, "iou_stored": st.iou_stored, "iou": st.iou,
                         "success_stored": st.success_stored, "success": st.success,
                         "max_dx": st.max_dx} for st in rep.stages])
        except ReplayError as e:
            entry.update(state="not replayable", why=str(e))
        except (UnreadableFileError, SimulationError, KeyError) as e:
            entry.update(state="failed", why=f"{type(e).__name__}: {e}")
        done[rel] = entry
        if fresh is not None:
            fresh.add(rel)
        print(f"{rel}: {entry['state']}" + (
            ", bit for bit" if entry.get("bit_for_bit") else
            f", max |dIoU| {entry['max_abs_d_iou']:.4f}" if entry["state"] == "replayed"
            else f" ({entry['why']})"), flush=True)
        save()
    return done


def _replay_counts(done: dict) -> str:
    """One processor's replays counted: how many bit for bit, how many within 0.01 IoU
    with the same success (and how far the farthest of those drifted), how many not."""
    rep = [e for e in done.values() if e["state"] == "replayed"]
    bit = [e for e in rep if e["bit_for_bit"]]
    close = [e for e in rep if not e["bit_for_bit"] and e["max_abs_d_iou"] <= 0.01
             and e["same_success"]]
    drift = ""
    if close:
        dx = max(st["max_dx"] for e in close for st in e["stages"])
        drift = (f" (at most {max(e['max_abs_d_iou'] for e in close):.4f} IoU and {dx:.1e} "
                 f"in a particle's position apart)")
    states = [e["state"] for e in done.values()]
    return (f"{len(done)} stored results: {len(rep)} replayed, {len(bit)} of them bit for "
            f"bit, {len(close)} more within 0.01 IoU with the same success{drift}, "
            f"{len(rep) - len(bit) - len(close)} further off; "
            f"{states.count('not replayable')} without actions to replay, "
            f"{states.count('failed')} failed")


def replay_summary(done: dict, fresh: set | None = None, others: dict | None = None) -> str:
    """The replay log in words; with `fresh` (replay_results'), it also says how many
    entries this run simulated and how many it read back from the log; with `others`
    ({processor: section}, read_replay_log's but this processor's), one line for each
    other processor's replays of the same results."""
    lines = [_replay_counts(done)]
    # Solved on this processor at every stage (`solved_on` names each stage's processor
    # where they differ): a forward rollout of the stored actions should give them bit for
    # bit, and one that does not is named
    same = {k: e for k, e in done.items()
            if e["state"] == "replayed" and e.get("solved_on") == e.get("replayed_on")}
    if same:
        off = sorted(k for k, e in same.items() if not e["bit_for_bit"])
        lines.append(f"  {len(same)} of the replayed were solved on this processor at every "
                     f"stage: {len(same) - len(off)} of them bit for bit"
                     + (f"; not: {', '.join(off)}" if off else ""))
    if fresh is not None:
        lines.append(f"  {len(fresh)} of the {len(done)} simulated in this run"
                     + (f"; the other {len(done) - len(fresh)} as the log records them "
                        f"(from the summary.json stored now; --again simulates every one)"
                        if len(fresh) < len(done) else ""))
    for k, e in sorted(done.items()):
        if e["state"] == "replayed" and not e["bit_for_bit"] and not (
                e["max_abs_d_iou"] <= 0.01 and e["same_success"]):
            lines.append(f"  {k}: max |dIoU| {e['max_abs_d_iou']:.4f}, success "
                         f"{'kept' if e['same_success'] else 'changed'} (solved on "
                         f"{e.get('solved_on')}, replayed on {e['replayed_on']})")
        elif e["state"] == "failed":
            lines.append(f"  {k}: {e['why']}")
    for cpu, sec in sorted((others or {}).items()):
        if sec["results"]:
            lines.append(f"  replayed on {cpu}, as the log records it: "
                         + _replay_counts(sec["results"]))
    return "\n".join(lines)


def record_changes(stored: dict, record: dict) -> list[str]:
    """The solver settings a stored summary's `config.solve` has otherwise than `record`
    (today's `solve_record` of the same cell), one "key: stored X, now Y" each."""
    now = json.loads(json.dumps(record, default=str))  # as the summary stores it
    return [f"{k}: stored {stored.get(k, 'none')}, now {now.get(k, 'none')}"
            for k in sorted(set(stored) | set(now)) if stored.get(k) != now.get(k)]


def _stored_why(task, d: Path) -> tuple[str | None, int]:
    """Why today's run of `task` would solve the stored result in `d` again although its
    solver settings are today's (`check_stored`, which solves nothing), or None; and how
    many leading stages that run reads back rather than solves."""
    from jaxvl.eval.run import check_stored_stage

    why, reused = check_stored_stage(task, d)
    if why is None:
        return None, reused
    # "task (method): stage 0 would be solved again: why (d/stage_00)" -> "stage 0: why"
    # (the line that shows it names the task, the method and that it is solved again)
    if why.startswith(f"{task.name} (") and "): " in why:
        why = why.split("): ", 1)[1].replace(" would be solved again: ", ": ", 1)
        rest, _, where = why.rpartition(" (")
        why = rest if rest and where.startswith(f"{d}/") and where.endswith(")") else why
    return why, reused


def cell_progress(d: Path, n_stages: int, method: str, iters: int,
                  record: dict | None = None, task=None) -> dict:
    """How far the solve that writes results directory `d` has come, from its files alone.

    Returns {"state": ...}: "done" (with iou, success, seconds from its summary.json),
    "outdated" (done, but stored with other solver settings than `record`, today's for
    the cell, so the next run solves it again: `why` names them; e.g. a "- Sample" result
    of an earlier random-pose version; or, given today's `task`, a stage that the run
    would solve again although the settings agree, `check_stored`'s reason: an edited
    program, a changed start or goal, a stage without the solution.npz the next one
    starts from; `stages_done`: the leading stages that run reads back, all earlier than
    the first one `check_stored` finds stale, and `stage_seconds`: what each stage took
    when it was stored),
    "unreadable" (a summary.json that does not parse: `why`), "running" (a process holds
    the directory now: `holder`), "stopped" (stage results or checkpoints, and nobody at
    work on them: the next run resumes there) or "missing". The two unfinished states
    carry `stages_done` and `stage_frac`, the share of the current stage's iterations its
    checkpoints have reached (CPDeform's rounds summed; a checkpoint of an edited program
    counts too, although the solve will drop it).
    """
    if (d / "summary.json").is_file():
        try:
            s = read_summary(d / "summary.json")
            got = {"state": "done", "iou": float(s["final"]["iou"]),
                   "success": bool(s["final"]["success"]),
                   "seconds": float(s["final"]["seconds"]),
                   "cpu": result_processor(s), "stage_cpus": stage_processors(s)}
            why, reused = None, 0
            if record is not None:
                why = record_changes(s["config"]["solve"], record)
                why = "stored with other settings (" + "; ".join(why) + ")" if why else None
            if why is None and task is not None:
                why, reused = _stored_why(task, d)
            if why:
                got.update(state="outdated", why=why, stages_done=min(reused, n_stages),
                           stage_frac=0.0,
                           stage_seconds=[float(st.get("seconds", "nan"))
                                          for st in s.get("stages") or []])
                holder = held_by(d)
                if holder:  # being solved again now: how far, from the files written since
                    try:
                        since = (d / LOCK_NAME).stat().st_mtime  # the holder wrote it then
                    except OSError:
                        since = float("inf")
                    return {"state": "running", "holder": holder, "again": why,
                            "seconds": got["seconds"], "cpu": got["cpu"],  # the old solve's
                            "stage_cpus": got["stage_cpus"],
                            "stage_seconds": got["stage_seconds"],
                            **_how_far(progress(d, since, reused=reused), n_stages, method,
                                       iters)}
            return got
        except UnreadableFileError as e:
            return {"state": "unreadable", "why": f"{e.path.name}: {e.reason}"}
        except (KeyError, TypeError, ValueError) as e:
            return {"state": "unreadable", "why": f"summary.json: no final metrics ({e!r})"}
    p = progress(d)
    got = _how_far(p, n_stages, method, iters)
    holder = p["held_by"]
    state = "running" if holder else ("stopped" if got["stages_done"] or p["iterations"]
                                      else "missing")
    return {"state": state, "holder": holder, **got}


def _how_far(p: dict, n_stages: int, method: str, iters: int) -> dict:
    """`progress`'s counts as the stages done and the share of the next one's iterations."""
    rounds = SolveConfig().cpdeform_rounds if method == "cpdeform" else 1
    full = max(1, (iters // rounds) * rounds)
    if "retry" in p:  # the stage's second attempt (grasp-on-miss), as long as the first
        return {"stages_done": min(p["stages_done"], n_stages), "retry": True,
                "stage_frac": min(1.0, p["retry"] / full), "iterations": p["retry"],
                "stage_full": full, "ck_seconds": p.get("retry_seconds")}
    return {"stages_done": min(p["stages_done"], n_stages),
            "stage_frac": min(1.0, p["iterations"] / full), "iterations": p["iterations"],
            "stage_full": full, "ck_seconds": p.get("seconds")}


# A stage's own pace counts from this many iterations on (the first periodic checkpoint):
# its first iteration's seconds hold the compile (a checkpoint that SIGTERM left after one
# iteration of multi_tower's last stage read 17 s an iteration, and 2.4 h for the stage)
LIVE_PACE_MIN_ITERS = 25


def runs_of(method: str, n_stages: int) -> int:
    """How many optimisations a method runs on a chain of `n_stages`: "single" one, over
    the whole horizon with the last key frame as its goal; every other method one a stage."""
    return 1 if method == "single" else n_stages


def stage_weights(task_dir: Path, n_stages: int) -> list[float] | None:
    """How long each stage of a task's chain takes per iteration against the others, from
    its stored results (every method, budget and processor: the ratios carry over where the
    seconds do not): the median over them of each stage's optimisation seconds per
    iteration, over the whole's. None where none of them records its iterations."""
    per: list[list[float]] = [[] for _ in range(n_stages)]
    for f in sorted(Path(task_dir).glob("*/summary.json")):
        try:
            stages = read_summary(f).get("stages") or []
            rates = [float(st["seconds"]) / sum(st["iters_run"]) for st in stages]
        except (UnreadableFileError, KeyError, TypeError, ValueError, ZeroDivisionError):
            continue
        if len(rates) == n_stages and all(np.isfinite(rates)) and sum(rates) > 0:
            for j, r in enumerate(rates):
                per[j].append(r / sum(rates))
    if not all(per):
        return None
    return [float(np.median(v)) for v in per]


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 7200 else f"{seconds / 60:.0f} min"


def status_report(cells: list[tuple[str, str, int, Path, int]], iters: int,
                  max_iters: int | None = None, records: dict | None = None,
                  tasks: dict | None = None,
                  others: list[tuple[str, str, int, Path, int]] = (),
                  plain: list[tuple[str, str, int, Path, int]] = (),
                  plain_what: str = "the default settings") -> str:
    """What `--status` prints: every (task, method, seed) of the selection as done,
    outdated (the next run solves it again: stored with other settings than `records`,
    results dir -> today's solve record, or a stage that today's task, from `tasks`, name
    -> Task, would solve again), being solved (and how far), stopped part-way, or not started,
    and an estimate of the solve time left from the stored results' time per stage (the
    same method's median, else every method's; an outdated result's time counts too).
    Where the selection has none stored, the pace is taken from `plain`: the selection's
    own tasks, methods and seeds at this budget without its opt-in settings (`plain_what`
    names them: a 4-start solve costs about what a 1-start solve of the same task does,
    where another task's 4-start solve can take three times as long per stage), else from
    `others`: cells outside it at the same settings (other tasks or methods), and the last
    line says which."""
    records = records or {}
    tasks = tasks or {}
    prog = [(t, m, k, d, n, cell_progress(d, n, m, iters, records.get(d), tasks.get(t)))
            for t, m, k, d, n in cells]
    by_state = defaultdict(list)
    for c in prog:
        by_state[c[5]["state"]].append(c)
    # seconds per stage of the stored cells: the same method's on this processor, else
    # every method's on it (another processor's pace can be half or twice this one's),
    # else the same method's anywhere, else every method's
    stored = by_state["done"] + by_state["outdated"] + [  # an outdated one being redone too
        c for c in by_state["running"] if "seconds" in c[5]]
    elsewhere = ""
    mine = {d for *_, d, _ in cells}
    for pool, what in ((plain, f"the same tasks' and methods' solves at {plain_what}"),
                       (others, "other tasks', methods' or seeds' solves at these settings")):
        if stored:
            break
        # then the same cells without the opt-ins, or other tasks' solves at this budget,
        # read as stored
        stored = [(t, m, k, d, n, p) for t, m, k, d, n in pool if d not in mine
                  if (p := cell_progress(d, n, m, iters))["state"] in ("done", "outdated")]
        elsewhere = what if stored else ""
    here_cpu = cpu_model()
    pace = {True: defaultdict(list), False: defaultdict(list)}  # on this processor?
    for t, m, k, d, n, p in stored:
        pace[bool(p.get("cpu")) and p.get("cpu") == here_cpu][m].append(p["seconds"] / n)
    of_all = {h: [s for v in pace[h].values() for s in v] for h in (True, False)}
    n_here = sum(bool(p.get("cpu")) and p.get("cpu") == here_cpu for *_, p in stored)

    def per_stage(m):
        return pace[True].get(m) or of_all[True] or pace[False].get(m) or of_all[False]

    every = of_all[True] + of_all[False]
    left = 0.0
    n_live = n_unknown = 0
    for t, m, k, d, n, p in prog:
        if p["state"] == "done":
            continue
        i, frac = p.get("stages_done", 0), p.get("stage_frac", 0.0)
        own = p.get("stage_seconds") or []
        on_here = p.get("stage_cpus") or []
        live = p.get("ck_seconds") if p.get("iterations", 0) >= LIVE_PACE_MIN_ITERS else None
        if (len(own) == n and i < n and len(on_here) == n
                and all(c == here_cpu for c in on_here[i:]) and np.isfinite(own).all()):
            # a stored result solved again from stage i, its stages from i on solved on this
            # processor (the ones before may have been solved elsewhere): their own
            # stages' times (a push after a roll and a place takes a third of their time,
            # where the median stage would count it as long as they are)
            left += sum(own[i:]) - frac * own[i]
        elif live and i < runs_of(m, n) and p["state"] in ("running", "stopped"):
            # a stage under way: its own pace so far (its checkpoints' seconds per
            # iteration, on whatever this machine is doing beside it), and the stages after
            # it at that pace weighed by the task's stored ratio between stages (the first
            # 50 iterations of a tower's first stage took 13 s each at 500, where the median
            # stage gave the whole chain 77 min; its third stage takes 0.4 of its first's
            # time per iteration)
            rate = live / p["iterations"]
            w = stage_weights(d.parent, n) if runs_of(m, n) > 1 else None
            w = [1.0] * n if w is None or w[i] <= 0 else w
            left += rate * (max(0, p["stage_full"] - p["iterations"])
                            + p["stage_full"] * sum(w[j] / w[i]
                                                    for j in range(i + 1, runs_of(m, n))))
            n_live += 1
        elif every:
            # (the pace per stage is a stored solve's seconds over the task's stages, for
            # "single" too, whose one optimisation spans them all)
            left += float(np.median(per_stage(m))) * n * (1.0 - (i + frac) / runs_of(m, n))
        else:
            n_unknown += 1
    counts = ", ".join(f"{len(by_state[s])} {s}" for s in
                       ("done", "outdated", "running", "stopped", "missing", "unreadable")
                       if by_state[s])
    lines = [f"{len(prog)} solves ({budget_tag(iters, max_iters)} each): {counts}"]

    def where(state, t, m, k, p, n):
        seed = f" seed {k}" if k else ""
        beyond = max_iters is not None and p.get("iterations", 0) > iters
        at = (f"stage {p['stages_done'] + 1} of {n}, " if runs_of(m, n) > 1 else "") + \
            ("its retry with the grasp script, " if p.get("retry") else "") + \
            (f"{p['iterations']} of up to {max_iters} iterations (not at its key frame "
             f"after {iters})" if beyond else f"{100 * p['stage_frac']:.0f} % of its iterations")
        if p.get("ck_seconds") and p.get("iterations", 0) >= LIVE_PACE_MIN_ITERS:  # its pace
            at += f" at {p['ck_seconds'] / p['iterations']:.1f} s an iteration"
        if p.get("again"):
            at = f"being solved again ({p['again']}): {at}"
        return f"  {state:8s} {t:24s} {m:12s}{seed} {at}"

    on_past = max_iters is not None and any(
        c[5].get("iterations", 0) > iters for c in by_state["running"] + by_state["stopped"])
    for t, m, k, d, n, p in by_state["running"]:
        lines.append(where("running", t, m, k, p, n) + f" (by {p['holder']})")
    for t, m, k, d, n, p in by_state["stopped"]:
        lines.append(where("stopped", t, m, k, p, n) + "; the next run resumes it")
    for t, m, k, d, n, p in by_state["outdated"]:
        kept = p.get("stages_done", 0)
        kept = (f" from stage {kept + 1} of {n} (it reads back the first {kept})"
                if 0 < kept < n else "")
        lines.append(f"  outdated {t:24s} {m:12s}{f' seed {k}' if k else ''} {p['why']}; "
                     f"the next run solves it again{kept}")
    for t, m, k, d, n, p in by_state["unreadable"]:
        lines.append(f"  unreadable {t} {m}: {d}: {p['why']}")
    missing = defaultdict(list)
    for t, m, k, d, n, p in by_state["missing"]:
        missing[m].append(t + (f" (seed {k})" if k else ""))
    for m, ts in missing.items():
        lines.append(f"  not started, {m} ({len(ts)}): {', '.join(ts)}")
    if len(by_state["done"]) < len(prog):
        live_what = (f"{n_live} under way at {'its' if n_live == 1 else 'their'} own pace "
                     f"so far (seconds per iteration from {'its' if n_live == 1 else 'their'} "
                     "checkpoints, the stages after weighed by the task's stored stage "
                     "times)")
        n_rest = len(prog) - len(by_state["done"]) - n_live
        if every and n_rest:
            lines.append(
                f"about {_duration(left)} of solve time left (one solve after another) at "
                + (f"{live_what}, the rest at " if n_live else "")
                + (f"the pace of the {n_here} of the {len(stored)} {_ones(len(stored))} "
                   "solved on this processor" if n_here else
                   f"the pace of the {len(stored)} {_ones(len(stored))}, none solved on "
                   "this processor")
                + (f" (none of the selection is stored: {elsewhere})" if elsewhere else "")
                + ": the same method's median time per stage, or every method's where it "
                "has none" + (f"; a stage running on past its {iters} iterations (up to "
                              f"{max_iters}) counts as done" if on_past else ""))
        elif n_live:
            lines.append(f"about {_duration(left)} of solve time left (one solve after "
                         f"another) at {live_what}" + (
                             f"; {n_unknown} more with no stored solve at this budget to "
                             "estimate from" if n_unknown else ""))
        else:
            lines.append("no stored solve at this budget to estimate the time left from")
    return "\n".join(lines)


def _ones(n: int) -> str:
    return "stored one" if n == 1 else "stored ones"


# jaxlib reads XLA_CLIENT_MEM_FRACTION, and the older XLA_PYTHON_CLIENT_MEM_FRACTION too
ALLOCATOR_VARS = ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_CLIENT_MEM_FRACTION",
                  "XLA_PYTHON_CLIENT_MEM_FRACTION", "XLA_PYTHON_CLIENT_ALLOCATOR")


def worker_env(jobs: int, environ) -> dict[str, str]:
    """What the worker processes' environment adds. On a GPU each JAX process reserves
    75 % of the device's memory when its backend starts (JAX's documentation names several
    processes on one GPU as the common cause of running out of memory), so of two workers
    the second would find a quarter left; each gets 90 % / jobs instead, unless the user
    has chosen the allocator's settings. A CPU ignores these variables."""
    if jobs <= 1 or any(v in environ for v in ALLOCATOR_VARS):
        return {}
    return {"XLA_CLIENT_MEM_FRACTION": f"{0.9 / jobs:.3f}"}


# Set while a worker runs a job (`_in_worker`): its watcher waits for the job to end.
_BUSY = threading.Event()


def _exit_with_parent(parent: int, every: float = 1.0, grace: float = 600.0) -> None:
    """A worker's initializer: end the worker once `parent` (the bench) is gone.

    A bench killed (SIGKILL, or SIGTERM, whose default ends it at once) left its workers
    solving on, re-parented, holding their results directories' locks, so the next run
    skipped those cells as in use. A daemon thread looks at the worker's parent every
    `every` s; once it is not `parent` it sends the worker SIGTERM, which a solve in its
    optimisation takes as a stop after the current iteration with a checkpoint of it
    (`optimize.Terminated`), and anywhere else ends the worker at once. Once the job run
    through `_in_worker` has ended so, or `grace` s later (an iteration that never ends),
    the worker ends as a kill would end it; its executor would wait for work from the
    bench for ever. Either way its results are written atomically and the next run
    resumes from its last checkpoint.
    """
    import os
    import signal

    def watch():
        while os.getppid() == parent:
            time.sleep(every)
        print(f"bench_solve: worker {os.getpid()}: the bench (process {parent}) has ended; "
              "stopping too, after the current iteration with a checkpoint (the next run "
              "resumes from it)", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + grace
        while _BUSY.is_set() and time.monotonic() < deadline:
            time.sleep(every)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _in_worker(fn, *args):
    """`fn(*args)` in a worker, marked as running for `_exit_with_parent`'s watcher."""
    _BUSY.set()
    try:
        return fn(*args)
    finally:
        _BUSY.clear()


def _run_job(job) -> str:
    """One (task, method) solve in a worker process (results go to disk)."""
    (path, method, iters, init, max_iters, seed, patience, starts, hinge_width,
     lr_schedule) = job
    task = load_task(path)
    out = result_dir(task.name, method, iters, init, max_iters, seed, patience, starts,
                     hinge_width, lr_schedule)
    t0 = time.perf_counter()
    try:
        s = run_task(task, method, out, SolveConfig(iters=iters, progress=False, init=init,
                                                    max_iters=max_iters, seed=seed,
                                                    patience=patience, starts=starts,
                                                    hinge_width=hinge_width,
                                                    lr_schedule=lr_schedule))
    except ResultsInUseError as e:  # another bench (or shard) is solving it: leave it be
        return f"{task.name:18s} {method:12s} seed {seed} skipped: {e}"
    return (f"{task.name:18s} {method:12s} seed {seed} IoU {s['final']['iou']:.3f} "
            f"success {s['final']['success']!s:5s} {time.perf_counter() - t0:6.0f} s")


class TableSettings(NamedTuple):
    """What a solve table is of: the mode's task set and the solver settings its rows were
    solved at (a table holds the stored results at exactly these)."""

    full: bool
    iters: int
    max_iters: int | None = None
    patience: int | None = None
    starts: int = 1
    hinge_width: float = 0.0
    lr_schedule: str = "constant"
    seeds: tuple = (0,)

    @classmethod
    def of_table(cls, info: dict) -> TableSettings:
        """The settings a stored solve_table_*.json records."""
        return cls(info["mode"] == "full", info["iters"], info["max_iters"],
                   info["patience"], info["starts"], info["hinge_width"],
                   info["lr_schedule"], tuple(info.get("seeds", [0])))

    @property
    def tag(self) -> str:
        """The tables' file tag: the mode, then each setting that differs from its
        default, so a reduced or opt-in run never overwrites (or is mistaken for) the
        full-budget one."""
        default_budget = (self.iters == (500 if self.full else 60)
                          and self.max_iters is None and self.patience is None
                          and self.starts == 1 and not self.hinge_width
                          and self.lr_schedule == "constant")
        tag = "full" if self.full else "quick"
        if not default_budget:
            tag += f"_{budget_tag(self.iters, self.max_iters)}"
        if self.patience is not None:
            tag += f"_p{self.patience}"
        if self.starts != 1:
            tag += f"_k{self.starts}"
        if self.hinge_width:
            tag += f"_h{self.hinge_width:g}"
        if self.lr_schedule != "constant":
            tag += f"_{self.lr_schedule}"
        if list(self.seeds) != [0]:  # several draws (or another one): their own files
            tag += "_seeds" + "-".join(str(k) for k in self.seeds)
        return tag

    def budget(self) -> str:
        """The budget in words, for the tables' headers."""
        text = (f"{self.iters} Adam iterations per stage" if self.max_iters is None else
                f"{self.iters} to {self.max_iters} Adam iterations per stage, stopping at "
                f"the key frame")
        if self.patience is not None:
            text += (f", back to the best with half the step after {self.patience} "
                     f"iterations without a new best")
        if self.starts != 1:
            text += (f", solved from the best of {self.starts} sampled poses after "
                     f"{SolveConfig().probe_iters} probe iterations each")
        if self.hinge_width:
            text += f", comparisons' hinges rounded over {self.hinge_width:g}"
        if self.lr_schedule != "constant":
            text += (f", a {self.lr_schedule} step from {SolveConfig().lr:g} down to "
                     f"{OptimConfig().min_lr:g}")
        return text


# Fields of a table's JSON that name the machine that built it, not what it holds.
BUILT_ON = ("machine", "jax_devices")


def build_tables(all_rows: list[dict], tasks, names: set, st: TableSettings,
                 built_on: dict | None = None) -> dict:
    """The solve table's files at settings `st` over the tasks `names`, from `all_rows`
    (collect's rows of every stored result): {file name: JSON object or Markdown text}.
    A table is a function of the stored results and of the machine that builds it
    (`built_on`: its BUILT_ON fields; this one's by default), no run time in it, so
    building it again from the same results on the same machine gives the same bytes."""
    built_on = built_on or {"machine": machine_info(), "jax_devices": str(jax.devices())}
    seeds = list(st.seeds)
    rows = [r for r in all_rows
            if r["task"] in names and r["iters"] == st.iters and r["max_iters"] == st.max_iters
            and r["patience"] == st.patience and r["starts"] == st.starts
            and r["hinge_width"] == st.hinge_width and r["lr_schedule"] == st.lr_schedule
            and r["seed"] in seeds]
    table, md = build_table(rows)
    info = {"machine": built_on["machine"], "mode": "full" if st.full else "quick",
            "iters": st.iters, "max_iters": st.max_iters, "patience": st.patience,
            "starts": st.starts, "hinge_width": st.hinge_width,
            "lr_schedule": st.lr_schedule, "seeds": seeds,
            "tasks": sorted(names), "rows": rows, "table": table,
            "jax_devices": built_on["jax_devices"]}
    tag, budget = st.tag, st.budget()
    header = (f"Solve quality ({tag}: {len(names)} tasks, {budget}, "
              f"task-set CPU scale) on {info['machine']['device']} "
              f"({info['machine']['cpu_count']} cores); solved on {solved_on(rows)}; "
              f"cells: success rate / mean final IoU (runs)"
              + (f", pooled over seeds {', '.join(map(str, seeds))}, ± the standard "
                 f"deviation of the cell's mean IoU across seeds" if len(seeds) > 1 else "")
              + "\n\n")
    paired, pmd = build_paired_table(rows)
    info["paired"] = paired
    if pmd:
        md += ("\n\nOurs against each baseline on the single-stage tasks both were solved "
               "on (the cells above average over different tasks):\n\n" + pmd)
    info["per_task"], tmd = build_task_table(rows, tasks)
    files = {f"solve_table_{tag}.json": info}
    if tmd:
        md += ("\n\nEvery single-stage task: final IoU (lowest seed; best in bold, "
               "\"(miss)\" below the task's threshold or torn where it must stay whole, "
               "\"-\" not run):\n\n" + tmd)
    if len(seeds) > 1:
        md += "\n\nEvery seed's final IoU:\n\n" + build_seed_table(rows)
    if any(old_draw(r) for r in rows):
        md += "\n\n" + OLD_DRAW_NOTE
    if any(no_states(r) for r in rows):
        md += "\n\n" + NO_STATES_NOTE
    files[f"solve_table_{tag}.md"] = header + md + "\n"
    if any(r["stages"] > 1 for r in rows):
        # one draw per cell: the multi-stage table shows the lowest seed's runs
        rows_multi = [r for r in rows if r["seed"] == seeds[0]]
        mtable, mmd = build_multi_table(rows_multi, tasks)
        mpaired, ppmd = build_multi_paired(rows)
        files[f"solve_multi_{tag}.json"] = {**info, "table": mtable, "multi_paired": mpaired}
        mheader = (f"Multi-stage tasks ({tag}: {budget}, task-set CPU scale) on "
                   f"{info['machine']['device']}; solved on "
                   f"{solved_on([r for r in rows_multi if r['stages'] > 1])}; "
                   + (f"seed {seeds[0]}; " if len(seeds) > 1 else "") +
                   "cells: final IoU against the last key frame "
                   "(best in bold); no action: the first key frame against the last\n\n")
        if ppmd:
            mmd += ("\n\nOurs against each other method on the draws (task, seed) both "
                    "were solved on" + (f" (seeds {', '.join(map(str, seeds))})"
                                        if len(seeds) > 1 else "")
                    + "; a multi-stage cell is one draw of a chain, and the counts "
                    "weigh a lead:\n\n" + ppmd)
        if any(old_draw(r) for r in rows_multi if r["stages"] > 1):
            mmd += "\n\n" + OLD_DRAW_NOTE
        if any(no_states(r) for r in rows_multi):
            mmd += "\n\n" + NO_STATES_NOTE
        files[f"solve_multi_{tag}.md"] = mheader + mmd + "\n"
    return files


def write_tables(files: dict) -> None:
    """Write build_tables' files into RESULTS, each atomically."""
    for name, content in files.items():
        if name.endswith(".json"):
            atomic_write_json(RESULTS / name, content)
        else:
            atomic.write_text(RESULTS / name, content)


def table_names(tasks, settings: TableSettings, stored: list | None = None) -> set:
    """The tasks a table at `settings` covers: its mode's task set (every task for
    --full, one per category for --quick), with any other tasks a stored table named."""
    mode = tasks if settings.full else pick_quick(tasks)
    known = {t.name for t in tasks}
    return {t.name for t in mode} | (set(stored or ()) & known)


def stale_tables(tasks, rewrite: bool = False) -> list[str]:
    """Every stored solve table (solve_table_*.json and the solve_multi_* beside it)
    built again from the stored results at the settings it records, as the machine it
    records would build it; the names of the files that would change, and with `rewrite`
    those tables written anew on this machine. A table goes stale when a result it holds
    is solved again by a run at other settings (a seed-0 cell re-solved at 60 iterations
    is in the three-seed table at 60 too), or when the code that builds it changes."""
    all_rows = collect(tasks, set(ALL_METHODS))
    stale = []
    for path in sorted(RESULTS.glob("solve_table_*.json")):
        stored = read_json(path)
        settings = TableSettings.of_table(stored)
        names = table_names(tasks, settings, stored.get("tasks"))
        files = build_tables(all_rows, tasks, names, settings,
                             {k: stored.get(k) for k in BUILT_ON})
        changed = [name for name, content in files.items()
                   if not (RESULTS / name).exists()
                   or (RESULTS / name).read_text() != (
                       json_text(content) if name.endswith(".json") else content)]
        stale += changed
        if rewrite and changed:
            write_tables(build_tables(all_rows, tasks, names, settings))
    return stale


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true")
    mode.add_argument("--full", action="store_true")
    ap.add_argument("--iters", type=int, default=None)
    ap.add_argument("--max-iters", type=int, default=None,
                    help="let a stage that has not reached its key frame after --iters go on "
                         "to this many iterations (it stops once it has); own results/table")
    ap.add_argument("--patience", type=int, default=None,
                    help="go back to the best actions with half the step after this many "
                         "iterations without a new best (SolveConfig.patience); own "
                         "results/table")
    ap.add_argument("--starts", type=int, default=1,
                    help="probe this many of the sampler's best distinct poses for a few "
                         "iterations and solve from the best (SolveConfig.starts; the "
                         "methods that sample a pose); own results/table")
    ap.add_argument("--hinge-width", type=float, default=0.0,
                    help="round the kink of the programs' comparisons over this width "
                         "(SolveConfig.hinge_width; 0: the original's relu); own "
                         "results/table")
    ap.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                    help="the step over each stage's iterations (SolveConfig.lr_schedule; "
                         "'constant': the original's); own results/table")
    ap.add_argument("--shard", default="1/1", help="i/n: run every n-th (task, method) from i")
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--all-tables", action="store_true",
                    help="rebuild every stored solve table from the stored results, each "
                         "at the settings it records (its own --iters, --seeds, ...)")
    ap.add_argument("--check", action="store_true",
                    help="with --all-tables: write nothing; list the tables that would "
                         "change and exit 1 if any would")
    ap.add_argument("--verify", action="store_true",
                    help="solve nothing: list the stored results that today's tasks and code "
                         "would solve again (exit 1 if any)")
    ap.add_argument("--replay", action="store_true",
                    help="solve nothing: simulate every stored result's actions again (those "
                         "of --tasks only, if given) and compare its IoUs with the stored "
                         "ones; resumable, into this processor's section of "
                         "results/replay.json: a result replayed on this processor since it "
                         "last changed is not simulated again")
    ap.add_argument("--again", action="store_true",
                    help="with --replay: simulate every result again, even those the log "
                         "has from this processor")
    ap.add_argument("--status", action="store_true",
                    help="solve nothing: say which of the selected solves are done, being "
                         "solved (how far), stopped part-way or not started, and about how "
                         "much solve time is left")
    ap.add_argument("--methods", default=None,
                    help="comma-separated subset of the methods (default: all of them)")
    ap.add_argument("--stages", choices=("all", "single", "multi"), default="all",
                    help="solve only the single-stage or only the multi-stage tasks (the "
                    "table keeps every stored task)")
    ap.add_argument("--tasks", default=None, help="comma-separated subset of the task names")
    ap.add_argument("--init", choices=INIT_CHOICES, default="zero",
                    help="the optimiser's first actions (see jaxvl.solve.warmstart; "
                         "'grasp-on-miss': zeros, and a stage that misses again with the "
                         "grasp script); a run with another than 'zero' solves only the "
                         "methods it changes (jaxvl.eval.run.init_unused), into results "
                         "and table rows of their own")
    ap.add_argument("--seeds", default="0",
                    help="comma-separated seeds: each (task, method) is solved once per seed "
                         "and the table pools them (default 0: one draw, the stored results)")
    ap.add_argument("--jobs", type=int, default=2,
                    help="solves run in parallel processes (small XLA CPU programs are "
                         "latency-bound, so two processes on two cores nearly double throughput)")
    args = ap.parse_args(argv)
    full = args.full
    iters = args.iters or (500 if full else 60)
    if args.max_iters is not None and args.max_iters < iters:
        ap.error(f"--max-iters {args.max_iters} is below --iters {iters}")
    if args.patience is not None and args.patience < 1:
        ap.error(f"--patience must be >= 1; got {args.patience}")
    if args.starts < 1:
        ap.error(f"--starts must be >= 1; got {args.starts}")
    if args.again and not args.replay:
        ap.error("--again goes with --replay")
    if args.check and not args.all_tables:
        ap.error("--check goes with --all-tables")
    if not args.hinge_width >= 0:
        ap.error(f"--hinge-width must be >= 0; got {args.hinge_width}")
    try:
        seeds = sorted({int(v) for v in args.seeds.split(",")})
    except ValueError:
        ap.error(f"--seeds must be comma-separated integers; got {args.seeds!r}")
    if any(k < 0 for k in seeds):
        ap.error(f"--seeds must be >= 0; got {args.seeds!r}")
    tasks = all_tasks()
    if args.verify:
        stale = verify_results(tasks)
        for line in stale:
            print("stale:", line)
        n = len(list((RESULTS / "solve").glob("*/*/summary.json")))
        print(f"{n - len(stale)} of {n} stored results are current")
        return 1 if stale else 0
    if args.all_tables:
        stale = stale_tables(tasks, rewrite=not args.check)
        n = len(list(RESULTS.glob("solve_table_*.json")))
        for name in stale:
            print(("stale: " if args.check else "rebuilt: ") + name)
        print(f"{n} stored tables: {len(stale)} file(s) "
              + ("stale" if args.check else "rebuilt") + (", the rest current" if stale
                                                          else ", all current"))
        return 1 if stale and args.check else 0
    if args.replay:
        names = None if args.tasks is None else set(args.tasks.split(","))
        fresh: set = set()
        log = RESULTS / "replay.json"
        done = replay_results(tasks, names, log, again=args.again, fresh=fresh)
        cpu = machine_info()["cpu"]
        others = ({k: v for k, v in read_replay_log(log).items() if k != cpu}
                  if log.exists() else {})
        print(replay_summary(done, fresh, others))
        return 0
    todo = tasks if full else pick_quick(tasks)
    # The table covers the mode's whole task set from whatever results exist; --stages and
    # --tasks only pick which of them to (re)solve now, so re-running a few tasks updates
    # the table instead of replacing it with a table of those few. (A --stages multi run
    # at 500 iterations once rewrote solve_table_full.* with the multi-stage tasks alone,
    # dropping the 80 single-stage results of the same budget from it.)
    table_tasks = list(todo)
    if args.stages != "all":
        todo = [t for t in todo if (len(t.stages) == 1) == (args.stages == "single")]
    if args.tasks is not None:
        names_wanted = args.tasks.split(",")
        unknown_t = set(names_wanted) - {t.name for t in tasks}
        if unknown_t:
            ap.error(f"unknown task(s) {sorted(unknown_t)}")
        todo = [t for t in tasks if t.name in names_wanted
                and (args.stages == "all" or (len(t.stages) == 1) == (args.stages == "single"))]
        table_tasks += [t for t in todo if t.name not in {u.name for u in table_tasks}]
    wanted = None if args.methods is None else set(args.methods.split(","))
    unknown = (wanted or set()) - set(ALL_METHODS)
    if unknown:
        ap.error(f"unknown method(s) {sorted(unknown)}; known: {sorted(set(ALL_METHODS))}")
    # A warm start that cannot change a method's solve would only store its zeros solve
    # again under another key: by default such methods are left out, and naming one is
    # an error.
    unused = {m: why for m in sorted(wanted or ()) if (why := init_unused(m, args.init))}
    if unused:
        ap.error(f"--init {args.init} does not apply to "
                 + "; ".join(f"{m}: {why}" for m, why in unused.items()))
    jobs = []
    for t in todo:
        for m in (SINGLE_METHODS if len(t.stages) == 1 else MULTI_METHODS) + ON_REQUEST:
            asked = (wanted is None and m not in ON_REQUEST) or (wanted and m in wanted)
            if asked and init_unused(m, args.init) is None:
                jobs.append((t, m))
    i, n = (int(v) for v in args.shard.split("/"))
    jobs = jobs[i - 1 :: n]
    def cells_of(pairs, ks=seeds):
        return [(t.name, m, k, result_dir(t.name, m, iters, args.init, args.max_iters, k,
                                          args.patience, args.starts, args.hinge_width,
                                          args.lr_schedule),
                 len(t.stages))
                for t, m in pairs for k in ks]

    cells = cells_of(jobs)
    # every task's and method's cell at these settings, at these seeds and seed 0: the
    # pace of the time left where none of the selection is stored yet (read only then)
    others = cells_of([(t, m) for t in tasks
                       for m in (SINGLE_METHODS if len(t.stages) == 1 else MULTI_METHODS)
                       + ON_REQUEST if init_unused(m, args.init) is None],
                      sorted(set(seeds) | {0}))
    # today's solver settings per cell, so a result stored with others shows as outdated,
    # and today's tasks, so does one whose stages the run would solve again
    by_name = {t.name: t for t, _ in jobs}
    records = {d: solve_record(task_solve_config(m, SolveConfig(
        iters=iters, progress=False, init=args.init, max_iters=args.max_iters, seed=k,
        patience=args.patience, starts=args.starts, hinge_width=args.hinge_width,
        lr_schedule=args.lr_schedule)))
        for _, m, k, d, _ in cells}
    # the selection's own cells without its opt-in settings: the pace where none of the
    # selection is stored (a --starts 4 run's first --status)
    opt_ins = [f"--{k} {v}" for k, v, default in (
        ("patience", args.patience, None), ("starts", args.starts, 1),
        ("hinge-width", args.hinge_width, 0.0), ("lr-schedule", args.lr_schedule, "constant"))
        if v != default]
    plain = [(t.name, m, k, result_dir(t.name, m, iters, args.init, args.max_iters, k),
              len(t.stages)) for t, m in jobs for k in seeds] if opt_ins else []
    plain_what = "this budget without " + " ".join(opt_ins)
    if args.status:
        print(status_report(cells, iters, args.max_iters, records, by_name, others, plain,
                            plain_what))
        return 0
    t0 = time.perf_counter()
    if not args.table_only:
        work = [(str(TASKS / t.name), m, iters, args.init, args.max_iters, k, args.patience,
                 args.starts, args.hinge_width, args.lr_schedule)
                for t, m in jobs for k in seeds]
        report = status_report(cells, iters, args.max_iters, records, by_name,
                               others, plain, plain_what).splitlines()
        # what is stored is read back, not solved again; say so, and what is left
        print(f"{report[0]}; {args.jobs} process(es)"
              + (f"\n{report[-1]}" if report[-1].startswith(("about", "no stored")) else ""),
              flush=True)
        if args.jobs <= 1:
            for w in work:
                print(_run_job(w), flush=True)
        else:
            import multiprocessing as mp
            import os
            from concurrent.futures import ProcessPoolExecutor, as_completed

            os.environ.update(worker_env(args.jobs, os.environ))  # the workers inherit it

            with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn"),
                                     initializer=_exit_with_parent,
                                     initargs=(os.getpid(),)) as ex:
                for f in as_completed([ex.submit(_in_worker, _run_job, w) for w in work]):
                    print(f.result(), flush=True)
    # Like --tasks, --methods picks what to solve now, not what the table shows: the table
    # keeps every method's stored results, so re-solving one method updates its row only.
    settings = TableSettings(full, iters, args.max_iters, args.patience, args.starts,
                             args.hinge_width, args.lr_schedule, tuple(seeds))
    print(f"this run: {time.perf_counter() - t0:.0f} s", flush=True)
    files = build_tables(collect(tasks, set(ALL_METHODS)), tasks,
                         {t.name for t in table_tasks}, settings)
    write_tables(files)
    print(files[f"solve_table_{settings.tag}.md"], end="")
    multi_md = files.get(f"solve_multi_{settings.tag}.md")
    if multi_md is not None:
        print("\n" + multi_md, end="")
    return 0

if __name__ == "__main__":
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:  # `--status | head`: the reader has what it wanted
        from jaxvl.cli.main import stdout_closed

        code = stdout_closed()
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM in a solve (optimize.Terminated):
        # the solve saved its iteration's checkpoint and says where; the next run resumes
        print("bench_solve: interrupted" + (f": {e}" if str(e) else ""), file=sys.stderr)
        code = 143 if type(e).__name__ == "Terminated" else 130
    raise SystemExit(code)
