"""Profile the loss around a stored single-stage result's best actions.

    python benchmarks/descent_check.py benchmarks/results/solve/cut_left/ours_500it

Rebuilds the stage's loss (the task's program, compiled from key frame 0 towards key
frame 1, the stored sampled tool pose) and prints `jaxvl.solve.diagnose.descent_profile`
at the stored best actions as JSON: whether the adjoint gradient is a descent direction,
and for how far. The account of cut_left's 500-iteration miss in benchmarks/RESULTS.md
comes from it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax.numpy as jnp

from jaxvl.eval.run import _compile, sim_config_of
from jaxvl.sim import get_tool, init_state
from jaxvl.solve.diagnose import descent_profile
from jaxvl.solve.io import read_json, read_npz
from jaxvl.solve.stage import _rollout_loss
from jaxvl.tasks import load_task

REPO = Path(__file__).resolve().parents[1]


def stage_loss(result_dir: Path):
    """(loss, best actions, stored best loss) of a stored single-stage 'ours' result."""
    summary = read_json(result_dir / "summary.json")
    if summary["method"] not in ("ours", "no-sample"):
        raise SystemExit(f"{result_dir}: method {summary['method']!r} does not optimise the "
                         f"task's program; this checks 'ours' (or 'no-sample') results")
    task = load_task(REPO / "dataset" / "tasks" / summary["task"])
    if len(task.stages) != 1:
        raise SystemExit(f"{result_dir}: {task.name} has {len(task.stages)} stages; "
                         f"this checks single-stage results")
    sdir = result_dir / "stage_00"
    res, sol = read_json(sdir / "result.json"), read_npz(sdir / "solution.npz")
    if len(res["tool"]) != 1:
        raise SystemExit(f"{result_dir}: a stage with {len(res['tool'])} sub-stages")
    f0, f1 = task.keyframes[0], task.keyframes[1]
    cs = _compile(task.stages[0], f0, f1).stages[0]
    spec = get_tool(cs.tool)
    state0 = init_state(jnp.asarray(f0.positions()), spec,
                        jnp.asarray(res["tool_q0"][0], jnp.float32))
    loss_fn = _rollout_loss(sim_config_of(task), spec, f0.materials(), cs.objective)
    return (lambda a: loss_fn(a, state0)[0]), sol["actions_0"], float(res["best_loss"][0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("result", type=Path, help="a results directory (with summary.json)")
    args = ap.parse_args(argv)
    loss, actions, stored = stage_loss(args.result)
    p = descent_profile(loss, actions)
    p["stored_best_loss"] = stored
    json.dump(p, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
