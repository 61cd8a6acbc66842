"""What a stage solved again from another start state pays to compile its update.

    python benchmarks/bench_compile_reuse.py [--task deform_press]

A stage is solved again from another start whenever a stage before it was re-solved, and
CPDeform solves each round from where the last one ended. The solver's update takes the
start state (particles and tool pose) as an argument, so both lower to the program the
first solve compiled, and the persistent compile cache (`jaxvl.compile_cache`) loads it.
The peer is the same update with the start state closed over, as it was before
2026-12-20: a constant in the program, so every new start compiles again.

For each of the two, in one process with a fresh persistent cache: the update of the
task's first stage (its program, at the task set's CPU scale) is built as a solve builds
it, lowered and compiled from key frame 0, then built again (new closures, as a new solve
makes) and lowered and compiled from a start 5 mm higher. Lowering (tracing) is timed
apart from compiling; the second compile of the argument form is a cache load. Both forms
are checked to compute the same loss to the last bit.

Writes benchmarks/results/compile_reuse.json (the machine recorded).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl import compile_cache
from jaxvl.eval.run import _compile, machine_info, sim_config_of
from jaxvl.sim import get_tool, init_state, rollout
from jaxvl.solve.io import atomic_write_json
from jaxvl.solve.optimize import make_update_fn
from jaxvl.solve.stage import _rollout_loss
from jaxvl.tasks import load_task

OUT = ROOT / "benchmarks" / "results" / "compile_reuse.json"


def _constant_loss(cfg, spec, mat, state0, objective):
    """The peer: the start state closed over (a constant of the lowered program)."""
    def loss_fn(actions):
        _, traj = rollout(cfg, spec, mat, state0, actions)
        return objective(traj)

    return loss_fn


def _time_update(loss_fn, actions, data, lr):
    """Build the update as a solve does, then time its lowering and its compile apart."""
    opt, update = make_update_fn(loss_fn, lr)
    args = (actions, opt.init(actions), np.float32(1.0))
    if data is not None:
        args += (data,)
    t0 = time.perf_counter()
    lowered = update.lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    loss = float(compiled(*args)[2])
    return {"lower_s": round(t1 - t0, 2), "compile_s": round(t2 - t1, 2)}, loss


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="deform_press")
    args = ap.parse_args(argv)
    task = load_task(ROOT / "dataset" / "tasks" / args.task)
    f0, f1 = task.keyframes[0], task.keyframes[1]
    cs = _compile(task.stages[0], f0, f1).stages[0]
    spec, cfg, mat = get_tool(cs.tool), sim_config_of(task), f0.materials()
    horizon, lr = task.stages[0].horizon, 0.02
    q0 = jnp.asarray(spec.default_pose, jnp.float32)
    x0 = jnp.asarray(f0.positions())
    starts = [init_state(x0, spec, q0),
              init_state(x0 + jnp.float32([0.0, 0.005, 0.0]), spec, q0)]
    actions = jnp.zeros((horizon, spec.action_dim), jnp.float32)
    # A fresh cache of its own, not the user's (JAX_COMPILATION_CACHE_DIR included), so
    # each form's first compile is a compile; settings as compile_cache.enable's.
    cache = Path(tempfile.mkdtemp(prefix="jaxvl-bench-cache-"))
    jax.config.update("jax_compilation_cache_dir", str(cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    assert compile_cache.in_use() == cache
    rows, losses = {}, {}
    for form in ("argument", "constant"):
        rows[form] = []
        for k, st in enumerate(starts):
            if form == "argument":
                t, loss = _time_update(_rollout_loss(cfg, spec, mat, cs.objective), actions, st, lr)
            else:
                t, loss = _time_update(_constant_loss(cfg, spec, mat, st, cs.objective), actions,
                                       None, lr)
            rows[form].append({"start": k, **t})
            losses.setdefault(k, []).append(loss)
            print(f"{form:8s} start {k}: lower {t['lower_s']:6.2f} s, compile {t['compile_s']:6.2f} s",
                  flush=True)
    same = all(a == b for a, b in losses.values())
    second = {f: rows[f][1]["lower_s"] + rows[f][1]["compile_s"] for f in rows}
    out = {
        "task": args.task, "particles": int(x0.shape[0]), "horizon": horizon,
        "n_grid": cfg.n_grid, "substeps": cfg.substeps,
        "rows": rows, "same_loss_bit_for_bit": same,
        "second_start_s": {f: round(v, 2) for f, v in second.items()},
        "second_start_ratio_constant_over_argument": round(second["constant"] / second["argument"], 2),
        "machine": machine_info(), "date": datetime.date.today().isoformat(),
    }
    atomic_write_json(OUT, out)
    print(json.dumps({k: out[k] for k in ("second_start_s", "second_start_ratio_constant_over_argument",
                                          "same_loss_bit_for_bit")}))
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
