"""Tool-pose sampler speed: candidate poses scored per second (one jit-compiled vmap).

Scores K candidates of each tool against a scene of N particles (the collision test is
the min SDF of every body over every particle, so the work is K x N x bodies SDFs), for
K in {1000, 10000} and N in {2k, 10k}. Compile time apart, median of 5 repeats.
Writes benchmarks/results/sampler.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from jaxvl.eval.run import machine_info
from jaxvl.sim import get_tool
from jaxvl.solve.io import atomic_write_json
from jaxvl.solve.sampling import make_score_fn, param_dim, pose_box


class _Spec:
    def __init__(self, tool):
        self.tool, self.constraints, self.score_fn = tool, (), None


def bench(tool: str, k: int, n: int, repeats: int = 5) -> dict:
    rng = np.random.default_rng(0)
    x = rng.uniform(0.35, 0.65, (n, 3)).astype(np.float32)
    x[:, 1] = rng.uniform(0.05, 0.2, n)
    spec = get_tool(tool)
    box = pose_box(spec, (), x)
    cand = jnp.asarray(rng.uniform(box.lo, box.hi, (k, param_dim(spec))), jnp.float32)
    f = jax.jit(jax.vmap(make_score_fn(spec, _Spec(tool), jnp.asarray(x), 0.005)))
    t0 = time.perf_counter()
    jax.block_until_ready(f(cand))
    compile_s = time.perf_counter() - t0
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(cand))
        ts.append(time.perf_counter() - t0)
    med = float(np.median(ts))
    return {"tool": tool, "candidates": k, "particles": n, "compile_s": compile_s,
            "seconds": med, "candidates_per_s": k / med,
            "sdf_evals_per_s": k * n * spec.n_bodies / med}


def main() -> int:
    rows = [bench(t, k, n) for t in ("gripper", "knife", "rolling_pin")
            for k in (1000, 10000) for n in (2000, 10000)]
    info = {"machine": machine_info(), "rows": rows}
    atomic_write_json(ROOT / "benchmarks" / "results" / "sampler.json", info)
    print(f"pose sampler on {info['machine']['device']} ({info['machine']['cpu_count']} cores)")
    print(f"{'tool':12s} {'K':>6s} {'N':>6s} {'compile s':>9s} {'s':>8s} {'cand/s':>10s} {'SDF/s':>10s}")
    for r in rows:
        print(f"{r['tool']:12s} {r['candidates']:6d} {r['particles']:6d} {r['compile_s']:9.2f} "
              f"{r['seconds']:8.4f} {r['candidates_per_s']:10.0f} {r['sdf_evals_per_s']:10.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
