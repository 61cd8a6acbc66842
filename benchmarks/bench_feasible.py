"""What the feasible-first ranking costs per iteration: one task's update with and without it.

    python benchmarks/bench_feasible.py [TASK] [--iters N]

The task (default wind_post, whose program keeps a rope whole) is compiled from key frame
0 towards key frame 1 at the task set's CPU scale, the tool at the pose its stored
500-iteration result sampled (`<task>/ours_500it`, else the tool's default). The
jit-compiled update (rollout + objective + gradient + Adam) is built twice, once with the
compiled stage's `feasible` test in its terms (`select="feasible"`, the default) and once
without (`select="loss"`); each is timed as the compile of the first call and the median
of N more, the two in the same process, alternating. Writes
benchmarks/results/feasible_cost.json with the machine.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from jaxvl.eval.run import _compile, machine_info, sim_config_of
from jaxvl.sim import get_tool, init_state
from jaxvl.solve.io import atomic_write_json, read_json
from jaxvl.solve.optimize import FEASIBLE_KEY, make_update_fn
from jaxvl.solve.stage import _rollout_loss
from jaxvl.tasks import load_task

OUT = REPO / "benchmarks" / "results" / "feasible_cost.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("task", nargs="?", default="wind_post")
    ap.add_argument("--iters", type=int, default=5, help="timed iterations per variant")
    args = ap.parse_args(argv)
    task = load_task(REPO / "dataset" / "tasks" / args.task)
    f0, f1 = task.keyframes[0], task.keyframes[1]
    cs = _compile(task.stages[0], f0, f1).stages[0]
    if cs.feasible is None:
        raise SystemExit(f"{args.task}: its first stage has no no_break to keep; nothing to time")
    spec = get_tool(cs.tool)
    stored = REPO / "benchmarks" / "results" / "solve" / args.task / "ours_500it" / "stage_00"
    q0 = (np.asarray(read_json(stored / "result.json")["tool_q0"][0], np.float32)
          if (stored / "result.json").exists() else np.asarray(spec.default_pose, np.float32))
    state0 = init_state(jnp.asarray(f0.positions()), spec, jnp.asarray(q0))
    cfg, mat = sim_config_of(task), f0.materials()
    horizon = task.stages[0].horizon
    a0 = jnp.zeros((horizon, spec.action_dim), jnp.float32)
    variants = {}
    for name, feas in (("feasible", cs.feasible), ("loss", None)):
        _, update = make_update_fn(_rollout_loss(cfg, spec, mat, cs.objective, feas), 0.02)
        s0 = optax.adam(0.02).init(a0)
        t0 = time.perf_counter()
        out = jax.block_until_ready(update(a0, s0, 1.0, state0))
        variants[name] = {"update": update, "state": (out[0], out[1]),
                          "compile_s": time.perf_counter() - t0, "times": [],
                          "reports": FEASIBLE_KEY in out[3]}
    for _ in range(args.iters):  # alternate, so a change of load hits both alike
        for v in variants.values():
            a, s = v["state"]
            t0 = time.perf_counter()
            out = jax.block_until_ready(v["update"](a, s, 1.0, state0))
            v["times"].append(time.perf_counter() - t0)
            v["state"] = (out[0], out[1])
    rows = {k: {"compile_s": round(v["compile_s"], 2),
                "iteration_s": round(float(np.median(v["times"])), 4),
                "reports_feasibility": v["reports"]} for k, v in variants.items()}
    ratio = rows["feasible"]["iteration_s"] / rows["loss"]["iteration_s"]
    pairs = sum(int(np.sum(valid)) for _, valid in cs.no_break_pairs)
    record = {"task": args.task, "horizon": horizon, "particles": int(f0.n),
              "no_break_pairs": pairs, "iterations_timed": args.iters, "variants": rows,
              "iteration_ratio_feasible_over_loss": round(ratio, 4),
              "machine": machine_info(),
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    atomic_write_json(OUT, record)
    print(json.dumps(record, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
