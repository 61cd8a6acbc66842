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



def test_the_contact_benchmark_finds_a_stored_pose_for_each_of_its_stages():
    """benchmarks/bench_contact.py starts each stage at the pose a committed "ours" solve
    sampled, so a fresh clone can run it: every default stage has one, a pose of its tool
    within the grid, and the stages cover every tool the task set uses."""
    spec_ = importlib.util.spec_from_file_location("bench_contact",
                                                   REPO / "benchmarks" / "bench_contact.py")
    mod = importlib.util.module_from_spec(spec_)
    spec_.loader.exec_module(mod)
    from jaxvl.tasks import load_task

    tools = set()
    for s in mod.STAGES:
        name, k = s.split(":")
        stage = load_task(mod.TASKS / name).stages[int(k)]
        spec = sim.get_tool(stage.tool)
        q = mod.sampled_pose(name, int(k), spec.pose_dim)
        assert q.shape == (spec.pose_dim,) and np.all((q[:3] > 0) & (q[:3] < 1)), s
        tools.add(spec.name)
    used = {st.tool for t in sorted(mod.TASKS.iterdir()) if (t / "task.json").exists()
            for st in load_task(t).stages}
    assert {sim.get_tool(t).name for t in used} <= tools
