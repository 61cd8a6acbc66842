"""Multi-stage solving: stages chain through their final states; the 'single' baseline."""

import numpy as np
import pytest

from jaxvl.eval.run import run_task
from jaxvl.scene import Scene
from jaxvl.scene.builders import cube
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import Stage, Task

PUSH = ("stage(sample('pusher', touch('cube')), optimize(keep(touch('cube')), "
        "require(similar('cube', goal('cube')))))")
PRESS = ("stage(sample('board', above('cube')), optimize(keep(touch('cube')), "
         "require(similar('cube', goal('cube')))))")


@pytest.fixture(scope="module")
def task():
    c = cube("cube", (0.45, 0.25, 0.5), 0.1, color="green", density=2e4)
    frames = [Scene([c]), Scene([c.replace(x=c.x + np.float32([0.03, 0, 0]))]),
              Scene([c.replace(x=c.x + np.float32([0.03, -0.01, 0]))])]
    stages = [Stage("push right", PUSH, "pusher", 2, 0.1), Stage("press", PRESS, "board", 2, 0.1)]
    return Task("two", "multistage", frames, stages, {"n_grid": 16, "dt": 4e-4, "substeps": 4})


def test_stages_chain_through_final_states(task, tmp_path, monkeypatch):
    from jaxvl.eval import run as run_mod

    starts = []
    real = run_mod.solve_stage

    def spy(cfg, mat, x_start, *a, **k):
        starts.append(np.array(x_start))
        return real(cfg, mat, x_start, *a, **k)

    monkeypatch.setattr(run_mod, "solve_stage", spy)
    s = run_task(task, "ours", tmp_path, SolveConfig(iters=2, n_samples=32, progress=False))
    assert [st["tool"] for st in s["stages"]] == [["pusher"], ["board"]]
    np.testing.assert_array_equal(starts[0], task.keyframes[0].positions())
    final0 = np.load(tmp_path / "stage_00" / "solution.npz")["x_final"]
    np.testing.assert_array_equal(starts[1], final0)  # stage 1 starts where stage 0 ended
    assert s["final"]["success"] == all(st["metrics"]["success"] for st in s["stages"])


def test_single_baseline_uses_only_the_final_goal(task, tmp_path):
    s = run_task(task, "single", None, SolveConfig(iters=2, n_samples=32, progress=False))
    assert len(s["stages"]) == 1  # one optimisation over the summed horizon
    assert s["config"]["method"] == "single"
    # The metrics of 'single' are against the last key frame.
    assert 0.0 <= s["final"]["iou"] <= 1.0
