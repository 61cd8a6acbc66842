"""What each tool costs the simulator: one gradient of a rollout, per tool preset.

The grid contact runs on a static window of nodes around each body (`jaxvl.sim.contact`,
`window_size`: the body's bounding sphere plus two cells, since the body may turn any
way), so a tool's cost grows with its bodies' size, not with how much of them touches the
object. This measures it at the task set's scale: the task set's SimConfig (32^3 grid,
dt 2e-4, 10 substeps), a block of dough of about 400 particles on the floor (the size of
the tasks' objects), each tool touching it (a pair's plates on either side), and the
value and gradient with respect to the actions of a 20-env-step rollout (one solver
iteration's simulation; the loss is a fixed weighted sum of the final positions). The
actions are small and random, the same for every tool. Reported per tool: its window's
nodes (all bodies), the fastest of `--repeats` runs of the forward rollout and of the
value and gradient (compile time apart; on a machine shared with other work some runs
are slowed, and the fastest is the least disturbed), and the gradient's time over the
pusher's, the smallest tool. The finger is the pusher's body under another name, so
their two figures show how far the machine moved the times in that run.

Each tool is timed with both contact settings (`SimConfig.contact`): "window", the rule
on every node of each body's window (the default, and every stored result's), and
"band", the rule on the window's acting nodes alone (at most `band_capacity` of them).
Reported for "band": its acting-node capacity (all bodies), its value and gradient time,
the window's time over it, and how far its final positions and gradient are from the
window's (they differ by float rounding only). The two gradients are compiled first and
then run in turn, so that a slow spell of a shared machine slows both.

    .venv/bin/python benchmarks/bench_tools.py [--repeats 5] [--env-steps 20]

Writes benchmarks/results/tools.json, with the machine and the load average at start and end.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl import sim
from jaxvl.eval.run import machine_info
from jaxvl.sim.contact import band_capacity, window_size
from jaxvl.solve.io import atomic_write_json

OUT = ROOT / "benchmarks" / "results" / "tools.json"
# The task set's simulator settings (dataset/make_tasks.py writes them into every task).
TASK_SET_SIM = {"n_grid": 32, "dt": 2e-4, "substeps": 10}


def block(cfg: sim.SimConfig, n: int = 400, seed: int = 0) -> np.ndarray:
    """n particles in a 0.2 x 0.1 x 0.2 block on the floor, centred at x = z = 0.5."""
    rng = np.random.default_rng(seed)
    lo = np.array([0.4, cfg.lower, 0.4])
    return (lo + rng.uniform(0, 1, (n, 3)) * np.array([0.2, 0.1, 0.2])).astype(np.float32)


def touching_pose(spec: sim.ToolSpec, x: np.ndarray) -> np.ndarray:
    """A pose at which the tool touches the block: on its top, or (a pair) on its sides."""
    q = np.array(spec.default_pose, np.float32)
    lo, hi = x.min(0), x.max(0)
    mid = 0.5 * (lo + hi)
    if spec.layout == "pair":  # the plates' thin side (x) against the block's x faces
        half = spec.bodies[0].size[0]
        q[0:3] = (lo[0] - half, mid[1], mid[2])
        q[6:9] = (hi[0] + half, mid[1], mid[2])
        return q
    if spec.layout == "gripper":  # fingers on either side of the block, as in a grasp
        q[:3] = (mid[0], mid[1] + 0.02, mid[2])
        q[6] = (hi[0] - lo[0]) + 2.0 * spec.bodies[0].size[0]
        return q
    body = spec.bodies[0]
    # the body's extent along world y at the preset's rotation (the rolling pin lies flat)
    rot = np.asarray(sim.tool_body_poses(spec, jnp.asarray(q))[1][0])
    if body.kind == "box":
        reach = float(np.abs(rot[1]) @ np.asarray(body.size))
    else:
        reach = float(body.size[0])
    # 0.002 into the top layer, so the round pin too reaches particles not under its axis
    q[:3] = (mid[0], hi[1] + reach - 0.002, mid[2])
    return q


def _timed(fn, args, repeats: int):
    """(the first call's result, its compile time, the fastest of `repeats` calls)."""
    t0 = time.perf_counter()
    got = jax.block_until_ready(fn(args))
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(args))
        ts.append(time.perf_counter() - t0)
    best = float(np.min(ts))
    return got, max(first - best, 0.0), best


def bench(name: str, env_steps: int, repeats: int) -> dict:
    spec = sim.get_tool(name)
    cfg = sim.SimConfig(**TASK_SET_SIM)
    x = block(cfg)
    mat = sim.Materials.uniform(len(x), "dough")
    st = sim.init_state(x, spec, touching_pose(spec, x))
    rng = np.random.default_rng(1)
    w = jnp.asarray(rng.normal(size=x.shape).astype(np.float32))
    actions = jnp.asarray(0.2 * rng.uniform(-1, 1, (env_steps, spec.action_dim)), jnp.float32)

    def loss(a, c):
        final, _ = sim.rollout(c, spec, mat, st, a)
        return jnp.sum(final.x * w), final.x

    out = {"tool": name, "bodies": spec.n_bodies,
           "window_nodes": int(sum(window_size(b, cfg.n_grid) ** 3 for b in spec.bodies)),
           "band_capacity": int(sum(band_capacity(b, cfg.n_grid, cfg.softness)
                                    for b in spec.bodies)),
           "grid_nodes": cfg.n_grid ** 3, "particles": len(x), "env_steps": env_steps}
    got, grads = {}, {}
    for contact, prefix in (("window", ""), ("band", "band_")):
        c = dataclasses.replace(cfg, contact=contact)
        fwd = jax.jit(lambda a, c=c: loss(a, c)[0])
        grads[contact] = jax.jit(jax.value_and_grad(lambda a, c=c: loss(a, c), has_aux=True))
        _, out[f"{prefix}compile_fwd_s"], out[f"{prefix}fwd_s"] = _timed(fwd, actions, repeats)
        t0 = time.perf_counter()
        (val, xf), g = jax.block_until_ready(grads[contact](actions))
        out[f"{prefix}first_grad_s"] = time.perf_counter() - t0  # compiling it
        got[contact] = np.asarray(xf), np.asarray(g)
        if contact == "window":
            out["grad_finite"] = bool(np.all(np.isfinite(np.asarray(g))))
            out["moved"] = float(val) != float(jnp.sum(jnp.asarray(x) * w))
    # the two gradients in turn, so that a slow spell of a shared machine slows both
    ts = {c: [] for c in grads}
    for _ in range(repeats):
        for contact, fn in grads.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(actions))
            ts[contact].append(time.perf_counter() - t0)
    out["grad_s"], out["band_grad_s"] = float(np.min(ts["window"])), float(np.min(ts["band"]))
    out["band_speedup"] = out["grad_s"] / out["band_grad_s"]
    out["band_max_dx"] = float(np.abs(got["band"][0] - got["window"][0]).max())
    gw = got["window"][1]
    out["band_grad_rel_diff"] = float(np.abs(got["band"][1] - gw).max() / np.abs(gw).max())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--env-steps", type=int, default=20)
    ap.add_argument("--tools", nargs="+", default=sorted(sim.TOOLS))
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--quick", action="store_true", help="same as the default")
    ap.add_argument("--full", action="store_true", help="same as the default")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    rows = []
    for name in args.tools:
        rows.append(bench(name, args.env_steps, args.repeats))
        print(f"  {name}: {rows[-1]['grad_s']:.3f} s", flush=True)
    base = {r["tool"]: r["grad_s"] for r in rows}.get("pusher")
    for r in rows:
        r["grad_over_pusher"] = r["grad_s"] / base if base else None
    info = {"machine": machine_info(), "load_avg_start": load_start,
            "load_avg_end": os.getloadavg(), "sim": TASK_SET_SIM, "rows": rows}
    atomic_write_json(args.out, info)
    m = info["machine"]
    print(f"\nper tool, {m['cpu']} x{m['cpu_count']} ({m['device']}), load avg "
          f"{load_start[0]:.1f} -> {info['load_avg_end'][0]:.1f}; 32^3 grid, 10 substeps, "
          f"{rows[0]['particles']} particles, {args.env_steps} env steps, float32")
    print("| tool | window nodes (of 32768) | fwd s | value+grad s | value+grad / pusher's "
          "| band capacity | band value+grad s | window / band | band grad rel. diff |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: r["grad_s"]):
        ratio = "-" if r["grad_over_pusher"] is None else f"{r['grad_over_pusher']:.2f}"
        print(f"| {r['tool']} | {r['window_nodes']} | {r['fwd_s']:.3f} | {r['grad_s']:.3f} | "
              f"{ratio} | {r['band_capacity']} | {r['band_grad_s']:.3f} | "
              f"{r['band_speedup']:.2f} | {r['band_grad_rel_diff']:.1e} |")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
