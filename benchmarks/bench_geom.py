"""Benchmark of jaxvl.geom: our Sinkhorn divergence vs ott-jax, and SDF / splat / IoU throughput.

EMD: value + gradient of the debiased Sinkhorn divergence (p = 1, blur 0.01, float32) of
two clouds of n points each, ours (blocked, O(n + m) memory, envelope VJP) against ott-jax
0.6.0's dense Sinkhorn (`ott.tools.sinkhorn_divergence.sinkdiv`, its default threshold
1e-3 and ours tol 1e-3, both an L1 marginal error), n = 2k, 4k, 8k, 16k. Each (impl, n)
runs in its own subprocess so that its peak RSS (resource.ru_maxrss) is its own; compile
time is reported apart from the steady-state median of repeated calls (block_until_ready).
Accuracy is compared on the values (ott's value read from a plain forward call: under
value_and_grad ott-jax 0.6.0 reports a different value for this cost) and the gradients.
ott-jax dense needs several n x n float32 matrices (1 GiB each at 16k), so it is skipped
above --ott-max (8192 by default).

Usage: python benchmarks/bench_geom.py [--quick] [--sizes 2048,4096] [--repeats 3]
Writes benchmarks/results/geom.json (geom_quick.json with --quick, so `make bench` never
replaces the full sizes) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxvl import atomic

HERE = Path(__file__).resolve().parent
BLUR = 0.01


def _machine() -> dict:
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax

    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "device": jax.devices()[0].device_kind,
        "python": platform.python_version(),
    }


def _clouds(n: int, seed: int = 0):
    """A flat slab and a ball, overlapping a little: a typical 'similar' pair."""
    rng = np.random.default_rng(seed)
    x = np.array([0.30, 0.05, 0.40]) + rng.uniform(0, 1, (n, 3)) * np.array([0.3, 0.08, 0.2])
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    y = np.array([0.5, 0.15, 0.5]) + 0.1 * d * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
    return x.astype(np.float32), y.astype(np.float32)


def _maxrss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _timed(fn, args, repeats):
    import jax

    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return out, float(np.median(ts)), ts


def _worker_emd(impl: str, n: int, repeats: int, grad_out: str) -> dict:
    import jax
    import jax.numpy as jnp

    x, y = (jnp.asarray(a) for a in _clouds(n))
    jax.block_until_ready((x, y))
    rss0 = _maxrss_mib()
    if impl == "ours":
        from jaxvl.geom import sinkhorn_divergence

        def loss(x, y):
            return sinkhorn_divergence(x, y, p=1, blur=BLUR)

        value_fn = None
    else:
        from ott.geometry import costs
        from ott.tools.sinkhorn_divergence import sinkdiv

        def loss(x, y):
            with jax.numpy_rank_promotion("allow"):
                return sinkdiv(
                    x, y, cost_fn=costs.Euclidean(), epsilon=BLUR,
                    solve_kwargs={"threshold": 1e-3, "max_iterations": 2000},
                )[0]

        value_fn = jax.jit(loss)
    vg = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
    t0 = time.perf_counter()
    with jax.numpy_rank_promotion("allow"):
        compiled = vg.lower(x, y).compile()
    t_compile = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    (v, (gx, gy)), t_med, ts = _timed(compiled, (x, y), repeats + 1)  # first call warms up
    t_med = float(np.median(ts[1:]))
    if value_fn is not None:
        v = value_fn(x, y)
    np.savez(grad_out, gx=np.asarray(gx), gy=np.asarray(gy))
    return {
        "impl": impl,
        "n": n,
        "value": float(v),
        "compile_s": t_compile,
        "value_grad_s": t_med,
        "times_s": ts[1:],
        "peak_rss_mib": _maxrss_mib(),
        "baseline_rss_mib": rss0,
        "xla_temp_mib": (mem.temp_size_in_bytes / 2**20) if mem is not None else None,
    }


def _worker_kernels(repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxvl.geom import euler_to_matrix, iou, sdf_box, sdf_in_frame, soft_iou, splat

    rng = np.random.default_rng(0)
    out = {}
    n_pts = 1_000_000
    pts = jnp.asarray(rng.uniform(0, 1, (n_pts, 3)), jnp.float32)
    pos, rot = jnp.array([0.5, 0.4, 0.5]), euler_to_matrix(jnp.array([0.1, 0.2, 0.3]))
    half = jnp.array([0.02, 0.1, 0.2])
    one = lambda p: sdf_in_frame(sdf_box, p, pos, rot, half)
    sdf_fwd = jax.jit(jax.vmap(one))
    sdf_grad = jax.jit(jax.vmap(jax.value_and_grad(one)))
    for name, fn in (("sdf_box_in_frame_fwd", sdf_fwd), ("sdf_box_in_frame_value_grad", sdf_grad)):
        jax.block_until_ready(fn(pts))
        _, t, _ = _timed(fn, (pts,), repeats)
        out[name] = {"n": n_pts, "s": t, "points_per_s": n_pts / t}
    n_p = 20_000
    xa = jnp.asarray(0.5 + rng.uniform(-0.1, 0.1, (n_p, 3)), jnp.float32)
    xb = jnp.asarray(0.52 + rng.uniform(-0.1, 0.1, (n_p, 3)), jnp.float32)
    w = jnp.ones(n_p, jnp.float32)
    probe = jnp.asarray(rng.normal(size=(64,) * 3), jnp.float32)
    fns = {
        "splat_64_fwd": (jax.jit(lambda x, w: splat(x, w, 64)), (xa, w)),
        "splat_64_value_grad": (
            jax.jit(jax.value_and_grad(lambda x, w: jnp.sum(probe * splat(x, w, 64)))), (xa, w)
        ),
        "iou_64": (jax.jit(lambda a, b: iou(a, None, b, None, 64)), (xa, xb)),
        "soft_iou_64_value_grad": (
            jax.jit(jax.value_and_grad(lambda a, b: soft_iou(a, None, b, None, 64))), (xa, xb)
        ),
    }
    for name, (fn, args) in fns.items():
        jax.block_until_ready(fn(*args))
        _, t, _ = _timed(fn, args, repeats)
        out[name] = {"n": n_p, "s": t, "particles_per_s": n_p / t}
    return out


def _spawn(args: list[str]) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), *args]
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2k and 4k only, 2 repeats")
    ap.add_argument("--sizes", default=None, help="comma-separated cloud sizes")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--ott-max", type=int, default=8192, help="largest n run with ott-jax")
    ap.add_argument("--out", default=None,
                    help="default benchmarks/results/geom.json, geom_quick.json with --quick")
    ap.add_argument("--worker", choices=["emd", "kernels"], help=argparse.SUPPRESS)
    ap.add_argument("--impl", choices=["ours", "ott"], help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--grad-out", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    repeats = a.repeats or (2 if a.quick else 3)

    if a.worker == "emd":
        print(json.dumps(_worker_emd(a.impl, a.n, repeats, a.grad_out)))
        return {}
    if a.worker == "kernels":
        print(json.dumps(_worker_kernels(repeats)))
        return {}

    sizes = [int(s) for s in a.sizes.split(",")] if a.sizes else (
        [2048, 4096] if a.quick else [2048, 4096, 8192, 16384]
    )
    load_before = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            row = {"n": n}
            for impl in ("ours", "ott"):
                if impl == "ott" and n > a.ott_max:
                    row["ott"] = {"skipped": f"n > --ott-max {a.ott_max} (dense n x n matrices)"}
                    continue
                g = os.path.join(tmp, f"{impl}_{n}.npz")
                r = _spawn(["--worker", "emd", "--impl", impl, "--n", str(n),
                            "--repeats", str(repeats), "--grad-out", g])
                r["grad_file"] = g
                row[impl] = r
                print(f"  n={n} {impl}: {r.get('value_grad_s', r.get('error'))}", flush=True)
            o, t = row["ours"], row.get("ott", {})
            if "value_grad_s" in o and "value_grad_s" in t:
                go, gt = np.load(o["grad_file"]), np.load(t["grad_file"])
                num = np.sqrt(np.sum((go["gx"] - gt["gx"]) ** 2) + np.sum((go["gy"] - gt["gy"]) ** 2))
                den = np.sqrt(np.sum(gt["gx"] ** 2) + np.sum(gt["gy"] ** 2))
                row["value_rel_diff"] = abs(o["value"] - t["value"]) / abs(t["value"])
                row["grad_rel_diff"] = float(num / den)
                row["speedup"] = t["value_grad_s"] / o["value_grad_s"]
                row["memory_ratio"] = t["peak_rss_mib"] / o["peak_rss_mib"]
            rows.append(row)
    for row in rows:
        for impl in ("ours", "ott"):
            row.get(impl, {}).pop("grad_file", None)
    kernels = _spawn(["--worker", "kernels", "--repeats", str(repeats)])
    result = {
        "benchmark": "geom",
        "machine": _machine(),
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "note": (f"times are medians of {repeats}; the load average (1, 5, 15 min) before and "
                 f"after says how busy the machine was"),
        "settings": {"p": 1, "blur": BLUR, "dtype": "float32", "ours_tol": 1e-3,
                     "ott_threshold": 1e-3, "repeats": repeats},
        "emd": rows,
        "kernels": kernels,
    }
    _print_table(result)
    out = Path(a.out or HERE / "results" / ("geom_quick.json" if a.quick else "geom.json"))
    atomic.write_text(out, json.dumps(result, indent=2))  # a killed run leaves the last one
    print(f"wrote {out}")
    return result


def _fmt(v, spec):
    width = int(spec.split(".")[0])
    return format(v, spec) if isinstance(v, (int, float)) else "-".rjust(width)


def _print_table(result: dict) -> None:
    m = result["machine"]
    print(f"\nmachine: {m['cpu']}, {m['cores']} cores, jax {m['jax']} ({m['device']}); "
          f"load avg before {result['load_average_before'][0]:.1f}, "
          f"after {result['load_average_after'][0]:.1f}")
    print("EMD value+grad, p=1, blur 0.01, float32: median s; RSS = peak RSS MiB of the process,"
          " +RSS = above its RSS before the first compile (jax runtime excluded)")
    hdr = (f"{'n':>6} | {'ours s':>7} {'compile':>7} {'RSS':>6} {'+RSS':>6} | {'ott s':>7} "
           f"{'compile':>7} {'RSS':>6} {'+RSS':>6} | {'speedup':>7} {'mem x':>5} | "
           f"{'dvalue':>8} {'dgrad':>8}")
    print(hdr)
    print("-" * len(hdr))
    for r in result["emd"]:
        o, t = r["ours"], r.get("ott", {})
        for d in (o, t):
            if "peak_rss_mib" in d:
                d["extra_rss_mib"] = d["peak_rss_mib"] - d["baseline_rss_mib"]
        print(f"{r['n']:>6} | {_fmt(o.get('value_grad_s'), '7.3f')} "
              f"{_fmt(o.get('compile_s'), '7.2f')} {_fmt(o.get('peak_rss_mib'), '6.0f')} "
              f"{_fmt(o.get('extra_rss_mib'), '6.0f')} | "
              f"{_fmt(t.get('value_grad_s'), '7.3f')} {_fmt(t.get('compile_s'), '7.2f')} "
              f"{_fmt(t.get('peak_rss_mib'), '6.0f')} {_fmt(t.get('extra_rss_mib'), '6.0f')} | "
              f"{_fmt(r.get('speedup'), '7.2f')} "
              f"{_fmt(r.get('memory_ratio'), '5.2f')} | {_fmt(r.get('value_rel_diff'), '8.1e')} "
              f"{_fmt(r.get('grad_rel_diff'), '8.1e')}"
              + ("   (ott skipped: dense)" if "skipped" in t else ""))
    print("\nkernels (median s per call)")
    for name, k in result["kernels"].items():
        if isinstance(k, dict):
            rate = k.get("points_per_s", k.get("particles_per_s"))
            print(f"  {name:<30} n={k['n']:>8}  {k['s'] * 1e3:8.2f} ms  {rate / 1e6:8.2f} M/s")


if __name__ == "__main__":
    main()
