"""Which start a K-start probe picks on each single-stage task (`SolveConfig.starts`).

`jaxvl solve --starts K` hands the sampler's K best distinct poses to a short vmapped Adam
probe (`probe_iters` iterations each) and solves from the pose whose probe got lowest.
Where the probe picks the sampler's own best pose (index 0), the solve that follows starts
from the same pose with the same zeros, objective and settings as the single-start solve,
so it is that solve; only where it picks another pose can the result differ. This script
runs the sampler and the probe alone (no full optimisation) on every single-stage task of
the task set and records, per task: how many distinct starts the sampler offered, each
start's best probe loss, which one was chosen, and the seconds the probe took.

    .venv/bin/python benchmarks/probe_choice.py [--starts 4] [--tasks a,b]

Writes benchmarks/results/probe_choice_k<K>.json (merging by task, atomically).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl.dsl import compile_program
from jaxvl.eval.run import machine_info, sim_config_of
from jaxvl.sim import get_tool
from jaxvl.solve.io import UnreadableFileError, atomic_write_json, read_json
from jaxvl.solve.sampling import sample_pose
from jaxvl.solve.stage import SolveConfig, probe_starts
from jaxvl.tasks import load_task

TASKS = ROOT / "dataset" / "tasks"
RESULTS = ROOT / "benchmarks" / "results"


def probe_task(task, starts: int, scfg: SolveConfig) -> dict:
    """Sample and probe the first stage of `task` as `solve_stage` does for "ours"."""
    cfg = sim_config_of(task)
    st = task.stages[0]
    frames = task.keyframes
    mat = frames[0].materials()
    x0 = np.asarray(frames[0].positions(), np.float32)
    cs = compile_program(st.program, frames[0], frames[1]).stages[0]
    spec = get_tool(cs.tool)
    t0 = time.perf_counter()
    res = sample_pose(spec, cs.sample, x0, jax.random.PRNGKey(scfg.seed), n=scfg.n_samples,
                      refine_steps=scfg.refine_steps,
                      target_mask=getattr(cs, "touch_mask", None), n_starts=starts)
    row = {"task": task.name, "tool": cs.tool, "horizon": st.horizon,
           "sampler_best": np.asarray(res.q).tolist(),
           "offered": 1 + (0 if res.others is None else len(res.others))}
    if res.others is None or not len(res.others):
        row.update(chosen=0, probe_best_loss=None, seconds=time.perf_counter() - t0)
        return row
    _, info = probe_starts(cfg, spec, mat, x0, np.concatenate([res.q[None], res.others]),
                           cs.objective, st.horizon, scfg.probe_iters, scfg.lr)
    row.update(chosen=info["chosen"], probe_best_loss=info["probe_best_loss"],
               poses=info["poses"], seconds=time.perf_counter() - t0)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--tasks", default=None, help="comma-separated task names (default: "
                    "every single-stage task)")
    args = ap.parse_args(argv)
    if args.starts < 2:
        ap.error(f"--starts must be >= 2 (one start has nothing to choose); got {args.starts}")
    tasks = [load_task(p) for p in sorted(TASKS.iterdir()) if (p / "task.json").exists()]
    tasks = [t for t in tasks if len(t.stages) == 1]
    if args.tasks is not None:
        wanted = args.tasks.split(",")
        unknown = set(wanted) - {t.name for t in tasks}
        if unknown:
            ap.error(f"not single-stage tasks of the task set: {sorted(unknown)}")
        by_name = {t.name: t for t in tasks}
        tasks = [by_name[n] for n in dict.fromkeys(wanted)]  # in the order asked
    out = RESULTS / f"probe_choice_k{args.starts}.json"
    try:
        old = read_json(out)["rows"] if out.exists() else []
    except UnreadableFileError as e:  # a torn file is not merged into, nor lost: say so
        ap.error(f"{e}; move it away to start afresh")
    rows = {r["task"]: r for r in old}
    scfg = SolveConfig(progress=False, starts=args.starts)
    for t in tasks:
        r = probe_task(t, args.starts, scfg)
        rows[t.name] = r
        print(f"{t.name:18s} offered {r['offered']}  chosen {r['chosen']}  "
              f"probe {r['probe_best_loss']}  {r['seconds']:.0f} s", flush=True)
        atomic_write_json(out, {"machine": machine_info(), "starts": args.starts,
                                "probe_iters": scfg.probe_iters, "n_samples": scfg.n_samples,
                                "rows": sorted(rows.values(), key=lambda r: r["task"])})
    changed = sorted(r["task"] for r in rows.values() if r["chosen"] != 0)
    print(f"the probe chose another start than the sampler's best on {len(changed)} of "
          f"{len(rows)} tasks: {', '.join(changed) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
