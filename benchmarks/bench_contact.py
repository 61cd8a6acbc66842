"""The two contact settings on the task set's own stages: one solver iteration each.

`SimConfig.contact` chooses where the tool contact runs: "window" (every node of a static
cube around each body; the default, and every stored result's) or "band" (the window's
acting nodes alone). `bench_tools.py` times them on one scene per tool; this times them
where a user meets them, on a stage of the task set per tool: the stage's own program
compiled as the solver compiles it, its SimConfig as the solver chooses it
(`jaxvl.eval.run.sim_config_of`), the tool at the pose the stored "ours" solve sampled
(from `benchmarks/results/solve/`), and the solver's jit-compiled update (rollout,
objective, gradient, Adam). Both updates are compiled first, then run in turn
`--repeats` times (so that a slow spell of a shared machine slows both). Reported per
stage: the fastest of each setting's runs (the least disturbed), every run, the window's
time over the band's, and the loss of both (the same up to float rounding).

    .venv/bin/python benchmarks/bench_contact.py [--repeats 5] [--stages deform_press:0 ...]

Writes benchmarks/results/contact.json, with the machine and the load average at start and end.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import optax

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl.dsl import compile_program
from jaxvl.eval.run import machine_info, sim_config_of
from jaxvl.sim import get_tool, init_state
from jaxvl.solve.io import atomic_write_json
from jaxvl.solve.optimize import make_update_fn
from jaxvl.solve.stage import _rollout_loss
from jaxvl.tasks import load_task

OUT = ROOT / "benchmarks" / "results" / "contact.json"
TASKS = ROOT / "dataset" / "tasks"
SOLVES = ROOT / "benchmarks" / "results" / "solve"
# A stage per tool of the task set (task:stage), and a second double-pusher one.
STAGES = ("move_push:0", "deform_pinch:0", "deform_press:0", "cut_half:0", "deform_roll:0",
          "fold_wrap_core:0", "multi_dumpling:2")


def sampled_pose(task: str, k: int, pose_dim: int) -> np.ndarray:
    """The tool pose a stored "ours" solve of the stage started from."""
    for d in ("ours", "ours_100it", "ours_500it"):
        f = SOLVES / task / d / f"stage_{k:02d}" / "result.json"
        if f.exists():
            q = np.asarray(json.loads(f.read_text())["tool_q0"], np.float32).reshape(-1)
            return q[:pose_dim]
    raise SystemExit(f"bench_contact: no stored ours solve of {task} stage {k} under {SOLVES}")


def bench(stage_id: str, repeats: int) -> dict:
    name, k = stage_id.split(":")
    k = int(k)
    task = load_task(TASKS / name)
    stage = task.stages[k]
    compiled = compile_program(stage.program, task.keyframes[k], task.keyframes[k + 1]).stages[0]
    spec = get_tool(compiled.tool)
    x = task.keyframes[k].positions()
    mat = task.keyframes[k].materials()
    state0 = init_state(jnp.asarray(x), spec, jnp.asarray(sampled_pose(name, k, spec.pose_dim)))
    # small non-zero actions, the same for both settings: zeros would leave the tool still
    actions = jnp.asarray(0.3 * np.random.default_rng(0).uniform(
        -1, 1, (stage.horizon, spec.action_dim)), jnp.float32)
    opt_state = optax.adam(0.02).init(actions)
    base = sim_config_of(task)
    row = {"stage": stage_id, "tool": spec.name, "horizon": stage.horizon, "particles": len(x),
           "checkpoint_substeps": base.checkpoint_substeps}
    updates = {}
    for contact in ("window", "band"):
        cfg = dataclasses.replace(base, contact=contact)
        _, updates[contact] = make_update_fn(_rollout_loss(cfg, spec, mat, compiled.objective),
                                             0.02)
        t0 = time.perf_counter()
        out = jax.block_until_ready(updates[contact](actions, opt_state, 1.0, state0))
        row[f"{contact}_first_s"] = time.perf_counter() - t0  # compiling (or cache loading)
        row[f"{contact}_loss"] = float(out[2])
        row[f"{contact}_finite"] = bool(out[4])
    # the two settings in turn, so that a slow spell of a shared machine slows both
    ts = {c: [] for c in updates}
    for _ in range(repeats):
        for contact, update in updates.items():
            t0 = time.perf_counter()
            jax.block_until_ready(update(actions, opt_state, 1.0, state0))
            ts[contact].append(time.perf_counter() - t0)
    for contact, t in ts.items():
        row[f"{contact}_iter_s"] = float(np.min(t))
        row[f"{contact}_iter_all_s"] = [float(v) for v in t]
    row["window_over_band"] = row["window_iter_s"] / row["band_iter_s"]
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stages", nargs="+", default=list(STAGES), metavar="TASK:K")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--quick", action="store_true", help="same as the default")
    ap.add_argument("--full", action="store_true", help="same as the default")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    rows = []
    for s in args.stages:
        rows.append(bench(s, args.repeats))
        r = rows[-1]
        print(f"  {s} ({r['tool']}): window {r['window_iter_s']:.3f} s, band "
              f"{r['band_iter_s']:.3f} s", flush=True)
    info = {"machine": machine_info(), "load_avg_start": load_start,
            "load_avg_end": os.getloadavg(), "rows": rows}
    atomic_write_json(args.out, info)
    m = info["machine"]
    print(f"\none solver iteration per stage, {m['cpu']} x{m['cpu_count']} ({m['device']}), "
          f"load avg {load_start[0]:.1f} -> {info['load_avg_end'][0]:.1f}")
    print("| stage | tool | env steps | particles | window s | band s | window / band "
          "| loss window | loss band |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['stage']} | {r['tool']} | {r['horizon']} | {r['particles']} | "
              f"{r['window_iter_s']:.3f} | {r['band_iter_s']:.3f} | "
              f"{r['window_over_band']:.2f} | {r['window_loss']:.6g} | {r['band_loss']:.6g} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
