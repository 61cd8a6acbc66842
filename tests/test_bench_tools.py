"""The per-tool simulator benchmark (benchmarks/bench_tools.py) times each tool in contact:
its scene puts every preset's every body against the dough block, not in the air (where
contact would cost the same but say nothing of a solve) and not deep inside it."""

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl import sim

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_tools",
                                                  REPO / "benchmarks" / "bench_tools.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name", sorted(sim.TOOLS))
def test_every_body_of_every_tool_touches_the_block(bench, name):
    cfg = sim.SimConfig(**bench.TASK_SET_SIM)
    x = bench.block(cfg)
    spec = sim.get_tool(name)
    d = np.asarray(sim.tool_sdf(spec, jnp.asarray(bench.touching_pose(spec, x)),
                                jnp.asarray(x)))
    assert d.shape == (spec.n_bodies, len(x))
    nearest = d.min(axis=1)
    # Within the contact band (influence > 0.1 needs d < ln(10) / softness = 0.0035), so
    # the first substep already acts on the block; and at most 0.0021 inside it (a
    # pressing tool is put 0.002 into the top layer, a side's plate or finger on the
    # block's extreme particle; 1e-4 more for float32 rounding).
    band = np.log(10.0) / cfg.softness
    assert np.all(nearest < band), (name, nearest)
    assert np.all(nearest > -0.0021), (name, nearest)

