"""Simulator benchmark: particle-substeps per second, forward and forward+backward.

Scene: a block of N particles (random, ~8 per cell) on the floor of the 64^3 DiffVL grid, a
box pusher pressing into it from above; 50 substeps (5 env steps x 10 substeps, dt 1e-4);
loss = a fixed weighted sum of the final positions; the gradient is taken with respect to
the actions. Reported per N: compile time (apart), median steady-state time of forward and
forward+backward, particle-substeps/s, the XLA temp buffer size of the backward pass for
three checkpoint settings (none / per env step / per env step + per substep) and the peak
RSS of a child process running it, and the same forward in Taichi (CPU, same threads) run
back to back in this process, as a JAX/Taichi speed ratio (> 1: JAX faster). Also the
reduced config (`SimConfig.reduced()`, 32^3) on a 30-env-step rollout of ~3000 particles.

    .venv/bin/python benchmarks/bench_sim.py [--sizes 5000 20000 80000] [--repeats 3]

Writes benchmarks/results/sim.json. The machine is shared: the load average at start and
end is recorded next to the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl import atomic, sim

HERE = Path(__file__).resolve().parent
OUT = HERE / "results" / "sim.json"
CKPT = {"none": (False, False), "step": (True, False), "nested": (True, True)}


def scene(n: int, cfg: sim.SimConfig, seed: int = 0):
    """N particles in a cube on the floor (8 per cell), pusher touching its top centre."""
    rng = np.random.default_rng(seed)
    side = (n / 8.0) ** (1 / 3) * cfg.dx
    lo = np.array([0.5 - side / 2, cfg.lower, 0.5 - side / 2])
    x = (lo + rng.uniform(0, side, size=(n, 3))).astype(np.float32)
    spec = sim.get_tool("pusher")
    half_y = spec.bodies[0].size[1]
    q = np.array([0.5, cfg.lower + side + half_y - 0.01, 0.5, 0, 0, 0], np.float32)
    w = rng.normal(size=(n, 3)).astype(np.float32)
    return spec, x, q, w


def make_fns(cfg, spec, x, q, w):
    n = len(x)
    mat = sim.Materials.uniform(n, "dough")
    st = sim.init_state(x, spec, q)
    wj = jnp.asarray(w)

    def loss(actions):
        final, _ = sim.rollout(cfg, spec, mat, st, actions)
        return jnp.sum(final.x * wj)

    def final_x(actions):
        return sim.rollout(cfg, spec, mat, st, actions)[0].x

    return jax.jit(loss), jax.jit(jax.value_and_grad(loss)), jax.jit(final_x)


def timed(fn, *args, repeats=3):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts))
    return out, med, max(first - med, 0.0)


def actions_for(cfg_env_steps: int):
    a = np.zeros((cfg_env_steps, 6), np.float32)
    a[:, 1] = -1.0  # press down at 0.015 per env step
    return jnp.asarray(a)


def bench_cfg(substeps=10):
    return sim.SimConfig(substeps=substeps)


def child_memory(n: int, mode: str, execute: bool = True) -> dict:
    """Run in a subprocess: compile (+ run) the backward once, report sizes and peak RSS."""
    ck, ck_sub = CKPT[mode]
    cfg = bench_cfg().replace(checkpoint=ck, checkpoint_substeps=ck_sub)
    spec, x, q, w = scene(n, cfg)
    _, grad, _ = make_fns(cfg, spec, x, q, w)
    acts = actions_for(5)
    compiled = grad.lower(acts).compile()
    mem = compiled.memory_analysis()
    rss_compiled = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss = None
    if execute:
        jax.block_until_ready(compiled(acts))
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {
        "n": n,
        "mode": mode,
        "xla_temp_mib": mem.temp_size_in_bytes / 2**20 if mem is not None else None,
        "peak_rss_mib": rss,
        "rss_after_compile_mib": rss_compiled,
    }


# Above this size the un-checkpointed backward (~11 GB at 80k, PERF_NOTES.md) is only
# compiled, not run, on this shared 24 GB machine: its XLA buffer size is still reported.
_MAX_RUN_NONE = 20000


def run_child(n: int, mode: str) -> dict:
    execute = mode != "none" or n <= _MAX_RUN_NONE
    cmd = [sys.executable, __file__, "--child-memory", str(n), mode, str(int(execute))]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError) as e:
        return {"n": n, "mode": mode, "error": str(e)[-300:]}


def taichi_forward(cfg, spec, x, q, w, actions, repeats):
    try:
        sys.path.insert(0, str(HERE))
        import taichi_ref
    except ImportError as e:  # the bench extra is not installed
        return {"error": f"taichi unavailable: {e}"}
    S = cfg.substeps
    scale = np.asarray(spec.action_scale[:3], np.float32)
    path = [q[:3].astype(np.float32)]
    for a in np.asarray(actions):
        start = path[-1]
        for k in range(1, S + 1):
            path.append(start + (k / S) * scale * a[:3])
    path = np.stack(path)
    m = taichi_ref.TaichiMPM(cfg, len(x), spec.bodies[0].size, spec.friction)
    p = sim.MATERIALS["dough"]
    n = len(x)

    def go():
        m.load(x, np.full(n, p.E), np.full(n, p.nu), np.full(n, p.yield_stress))
        return m.run(path)

    t0 = time.perf_counter()
    go()
    first = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        xf = go()
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts))
    return {
        "fwd_s": med,
        "compile_s": max(first - med, 0.0),
        "loss": float(np.sum(xf * w)),
        "x": xf,
    }


def bench_reduced(repeats):
    cfg = sim.SimConfig.reduced()
    spec, x, q, w = scene(3000, cfg)
    fwd, grad, _ = make_fns(cfg, spec, x, q, w)
    acts = actions_for(30)
    _, t_f, c_f = timed(fwd, acts, repeats=repeats)
    _, t_b, c_b = timed(grad, acts, repeats=repeats)
    ps = 3000 * 30 * cfg.substeps
    return {
        "config": "SimConfig.reduced() (32^3, dt 2e-4, 10 substeps)",
        "n": 3000,
        "env_steps": 30,
        "fwd_s": t_f,
        "fwdbwd_s": t_b,
        "compile_fwd_s": c_f,
        "compile_fwdbwd_s": c_b,
        "fwd_Mps": ps / t_f / 1e6,
        "fwdbwd_Mps": ps / t_b / 1e6,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 80000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-taichi", action="store_true")
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--child-memory", nargs=3, metavar=("N", "MODE", "EXECUTE"))
    ap.add_argument("--quick", action="store_true", help="same as the default")
    ap.add_argument("--full", action="store_true", help="same as the default")
    args = ap.parse_args(argv)
    if args.child_memory:
        n, mode, execute = args.child_memory
        print(json.dumps(child_memory(int(n), mode, bool(int(execute)))))
        return 0

    cfg = bench_cfg()
    acts = actions_for(5)
    n_sub = 5 * cfg.substeps
    machine = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "device": jax.devices()[0].device_kind,
        "load_avg_start": os.getloadavg(),
    }
    rows = []
    for n in args.sizes:
        spec, x, q, w = scene(n, cfg)
        fwd, grad, fx_fn = make_fns(cfg, spec, x, q, w)
        loss, t_f, c_f = timed(fwd, acts, repeats=args.repeats)
        (_, g), t_b, c_b = timed(grad, acts, repeats=args.repeats)
        row = {
            "n": n,
            "substeps": n_sub,
            "fwd_s": t_f,
            "fwdbwd_s": t_b,
            "compile_fwd_s": c_f,
            "compile_fwdbwd_s": c_b,
            "fwd_Mps": n * n_sub / t_f / 1e6,
            "fwdbwd_Mps": n * n_sub / t_b / 1e6,
            "loss": float(loss),
            "grad_finite": bool(np.all(np.isfinite(np.asarray(g)))),
        }
        if not args.no_taichi:
            tr = taichi_forward(cfg, spec, x, q, w, acts, args.repeats)
            if "x" in tr:
                xj = np.asarray(fx_fn(acts))
                tr["max_abs_x_diff"] = float(np.abs(tr.pop("x") - xj).max())
            row["taichi"] = tr
            if "fwd_s" in tr:
                row["ratio_fwd_jax_over_taichi_speed"] = tr["fwd_s"] / t_f
                row["loss_rel_diff_vs_taichi"] = abs(tr["loss"] - row["loss"]) / abs(row["loss"])
        if not args.no_memory:
            row["memory"] = [run_child(n, mode) for mode in CKPT]
        rows.append(row)
        print(json.dumps(row), flush=True)
    reduced = bench_reduced(args.repeats)
    machine["load_avg_end"] = os.getloadavg()
    result = {"machine": machine, "rows": rows, "reduced": reduced}
    atomic.write_text(OUT, json.dumps(result, indent=1))

    print(
        f"\njaxvl.sim on {machine['processor']} x{machine['cpu_count']} ({machine['device']}), "
        f"load avg {machine['load_avg_start'][0]:.1f} -> {machine['load_avg_end'][0]:.1f}"
    )
    print("64^3 grid, 50 substeps (5 env steps x 10), pusher pressing a dough block, float32")
    hdr = (
        "N",
        "fwd s",
        "M p-sub/s",
        "fwd+bwd s",
        "M p-sub/s",
        "compile f/b s",
        "taichi fwd s",
        "JAX/Taichi",
    )
    print("| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        tf = r.get("taichi", {}).get("fwd_s")
        ratio = r.get("ratio_fwd_jax_over_taichi_speed")
        print(
            f"| {r['n']} | {r['fwd_s']:.2f} | {r['fwd_Mps']:.2f} | {r['fwdbwd_s']:.2f} | "
            f"{r['fwdbwd_Mps']:.2f} | {r['compile_fwd_s']:.1f}/{r['compile_fwdbwd_s']:.1f} | "
            f"{'-' if tf is None else f'{tf:.2f}'} | {'-' if ratio is None else f'{ratio:.2f}'} |"
        )
    if any("memory" in r for r in rows):
        print("\nbackward memory: XLA temp MiB / child peak RSS MiB, by checkpointing")
        print("| N | none | per env step | env step + substep |")
        print("|---|---|---|---|")
        for r in rows:
            cells = []
            for m in r.get("memory", []):
                if "error" in m:
                    cells.append("failed")
                else:
                    rss = m["peak_rss_mib"]
                    rss = "not run" if rss is None else f"{rss:.0f}"
                    cells.append(f"{m['xla_temp_mib']:.0f} / {rss}")
            print(f"| {r['n']} | " + " | ".join(cells) + " |")
    red = reduced
    print(
        f"\nreduced config, {red['n']} particles, {red['env_steps']} env steps: fwd "
        f"{red['fwd_s']:.2f} s, fwd+bwd {red['fwdbwd_s']:.2f} s "
        f"(compile {red['compile_fwd_s']:.1f} / {red['compile_fwdbwd_s']:.1f} s)"
    )
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
