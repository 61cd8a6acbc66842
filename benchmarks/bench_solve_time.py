"""Time of one solver iteration (rollout + objective + gradient + Adam) at CPU and paper scale.

Paper scale: 64^3 grid, dt 1e-4, 80 env steps x 20 substeps, ~10k particles, a gripper and
the EMD objective, 300 iterations (the paper: 10 minutes on an RTX 2080). CPU scale: the
task set's config (32^3, 10 substeps) with ~1k particles and 30 env steps. Each is measured
as the steady-state time of the jit-compiled update (median of a few iterations, compile
apart) and extrapolated to 300 iterations. On an accelerator the paper scale runs all 300 iterations
(the first, compiling, one included) and records the whole as `measured_300_iters_s`.

On a GPU the same script runs unchanged. It imports no more than jax, optax and numpy, so
on a machine with those it runs from a checkout without installing (`PYTHONPATH=src`).

Writes benchmarks/results/solve_time.json, merging: each row records the device it ran on,
and a run replaces only the rows of the scales and the device it measured, so a GPU run
adds its rows beside the CPU ones and `--quick` (`make bench`: on a CPU the paper scale,
about 3 minutes, is left out) keeps the last full run's paper-scale row.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl.eval.run import machine_info
from jaxvl.sim import SimConfig, get_tool, init_state, materials_from_names, rollout
from jaxvl.solve.io import atomic_write_json
from jaxvl.solve.optimize import make_update_fn
from jaxvl.solve.stage import emd_objective


def block(n_side: int, centre, half: float) -> np.ndarray:
    g = np.linspace(-half, half, n_side, dtype=np.float32)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(
        centre, np.float32)


def measure(name: str, cfg: SimConfig, n_side: int, horizon: int, iters: int) -> dict:
    x = block(n_side, (0.5, 0.06 + 0.05, 0.5), 0.05)
    goal = x + np.float32([0.03, 0.0, 0.0])
    spec = get_tool("gripper")
    state = init_state(jnp.asarray(x), spec, jnp.asarray([0.5, 0.11, 0.5, 0, 0, 0, 0.16]))
    mat = materials_from_names(["dough"] * len(x))
    obj = emd_objective(goal)

    def loss_fn(a):
        _, traj = rollout(cfg, spec, mat, state, a)
        return obj(traj)

    _, update = make_update_fn(loss_fn, 0.02)
    import optax

    a = jnp.zeros((horizon, spec.action_dim), jnp.float32)
    s = optax.adam(0.02).init(a)
    t0 = time.perf_counter()
    out = update(a, s)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
    ts = []
    a, s = out[0], out[1]
    for _ in range(iters):
        t0 = time.perf_counter()
        a, s, loss, _, ok = update(a, s)
        jax.block_until_ready(a)
        ts.append(time.perf_counter() - t0)
    it = float(np.median(ts))
    row = {"scale": name, "particles": len(x), "n_grid": cfg.n_grid, "env_steps": horizon,
           "substeps": cfg.substeps, "compile_s": compile_s, "iteration_s": it,
           "iterations_measured": iters, "extrapolated_300_iters_s": compile_s + 300 * it,
           "finite": bool(ok), "loss": float(loss)}
    if iters + 1 >= 300:  # the whole solve was run, not extrapolated: first call included
        row["measured_300_iters_s"] = compile_s + float(np.sum(ts[:299]))
    return row


OUT = ROOT / "benchmarks" / "results" / "solve_time.json"


def _device_of(row: dict, legacy: dict) -> tuple:
    m = row.get("machine", legacy)
    return (m.get("platform"), m.get("device"))


def merge_rows(old: dict | None, new_rows: list[dict]) -> list[dict]:
    """new_rows, plus the old rows of any (scale, device) that new_rows did not measure.
    Rows from before rows carried their machine take the file's top-level one."""
    legacy = (old or {}).get("machine", {})
    measured = {(r["scale"],) + _device_of(r, legacy) for r in new_rows}
    kept = []
    for r in (old or {}).get("rows", []):
        if (r["scale"],) + _device_of(r, legacy) not in measured:
            kept.append(r if "machine" in r else {**r, "machine": legacy})
    return kept + new_rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--skip-paper", action="store_true", help="CPU scale only")
    ap.add_argument("--quick", action="store_true",
                    help="on a CPU, CPU scale only (the paper scale takes minutes there)")
    ap.add_argument("--paper-iters", type=int, default=None,
                    help="paper-scale iterations to time after the first (default: 299 on an "
                         "accelerator, so the 300-iteration solve is measured whole; 2 on a "
                         "CPU, where it is extrapolated from their median)")
    args = ap.parse_args(argv)
    machine = machine_info()
    stamp = {"machine": machine,
             "measured": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}
    cpu_cfg = SimConfig.reduced(checkpoint_substeps=False)
    rows = [{**measure("cpu", cpu_cfg, 10, 30, 5), **stamp}]
    if not (args.skip_paper or (args.quick and machine["platform"] == "cpu")):
        paper_cfg = SimConfig()  # 64^3, dt 1e-4, 20 substeps, nested checkpointing
        n_it = args.paper_iters or (2 if machine["platform"] == "cpu" else 299)
        rows.append({**measure("paper", paper_cfg, 22, 80, n_it), **stamp})
    old = json.loads(OUT.read_text()) if OUT.exists() else None
    info = {"machine": machine, "rows": merge_rows(old, rows)}
    atomic_write_json(OUT, info)
    print(f"solver iteration time on {info['machine']['device']} "
          f"({info['machine']['cpu_count']} cores)")
    print(f"{'device':8s} {'scale':6s} {'N':>6s} {'grid':>5s} {'steps':>5s} {'sub':>4s} "
          f"{'compile s':>9s} {'iter s':>8s} {'300 iters':>10s}")
    for r in info["rows"]:
        print(f"{r['machine']['device']:8s} {r['scale']:6s} {r['particles']:6d} "
              f"{r['n_grid']:5d} {r['env_steps']:5d} {r['substeps']:4d} {r['compile_s']:9.1f} "
              f"{r['iteration_s']:8.2f} "
              f"{r.get('measured_300_iters_s', r['extrapolated_300_iters_s']) / 60:8.1f} min"
              f"{'' if 'measured_300_iters_s' in r else ' (extrapolated)'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
