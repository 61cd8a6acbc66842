"""Strict JAX settings for every test: silent rank promotion is an error.

The tests share one persistent compilation cache (`jaxvl.compile_cache`), fresh for each
run: many tests solve the same small programs, and a hit loads the executable instead of
compiling it again. It is set through the environment so that the CLI and notebook
subprocesses share it too; it is removed when the run ends.
"""

import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _xla_cache = tempfile.mkdtemp(prefix="jaxvl-test-xla-")
    atexit.register(shutil.rmtree, _xla_cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _xla_cache
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")


# The small push task that several test files solve. They share one definition so that
# their solves lower to the same programs, which the run's compile cache then serves to
# whichever file solves it second (in either test process) instead of compiling it again.
TINY_PROGRAM = """
c = get('red cube')
stage(sample('pusher', touch(c)),
      optimize(keep(touch(c), end=0.5), require(similar(c, goal('red cube')))))
"""

# tiny_push's program with a no_break kept: the program of one's own that the CLI test
# solves, the no-break ranking test's and the edited stage 0 of the multi-stage tests, so
# the three share one compiled update.
NO_BREAK_PROGRAM = TINY_PROGRAM.replace("keep(touch(c), end=0.5),",
                                        "keep(touch(c), end=0.5), keep(no_break(c)),")
assert NO_BREAK_PROGRAM != TINY_PROGRAM


@pytest.fixture(scope="session")
def tiny_push(tmp_path_factory):
    """A saved one-stage task, a 0.1 cube pushed 0.04 to the right in four env steps on a
    16-cell grid. Its solves use SolveConfig(iters=3, n_samples=64), so they share programs."""
    import numpy as np

    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.tasks import Stage, Task, save_task

    obj = cube("block", (0.45, 0.25, 0.5), 0.1, color="red", density=4e4)
    goal = Scene([obj.replace(x=obj.x + np.array([0.04, 0.0, 0.0], np.float32))])
    task = Task(name="tiny_push", category="move", keyframes=[Scene([obj]), goal],
                stages=[Stage("Push the red cube to the right with the pusher.", TINY_PROGRAM,
                              "pusher", horizon=4, threshold=0.05)],
                sim={"n_grid": 16, "dt": 4e-4, "substeps": 5})
    return save_task(task, tmp_path_factory.mktemp("tiny") / "tiny_push")



# The board press that follows tiny_push in the two-stage task (below).
PRESS_PROGRAM = ("c = get('red cube')\n"
                 "stage(sample('board', above(c)), optimize(keep(touch(c)), "
                 "require(similar(c, goal('red cube')))))")


@pytest.fixture(scope="session")
def push_press(tiny_push, tmp_path_factory):
    """A saved two-stage task: tiny_push, then a board pressing the pushed cube 0.01 down in
    two env steps; the tool changes between its stages. `push_press_ours` solves it once
    for the multi-stage and the replay tests."""
    import numpy as np

    from jaxvl.tasks import Stage, Task, load_task, save_task

    t = load_task(tiny_push)
    pushed = t.keyframes[-1]
    pressed = pushed.with_positions(pushed.positions() + np.float32([0.0, -0.01, 0.0]))
    stages = [t.stages[0], Stage("Press the cube down with the board.", PRESS_PROGRAM,
                                 "board", horizon=2, threshold=0.1)]
    task = Task("push_press", "multistage", [*t.keyframes, pressed], stages, t.sim)
    return save_task(task, tmp_path_factory.mktemp("push_press") / "push_press")


@pytest.fixture(scope="session")
def push_press_ours(push_press, tmp_path_factory):
    """push_press solved once with "ours" and SolveConfig(iters=2, n_samples=64) for the
    multi-stage and the replay tests (one group, so one process): (results directory,
    summary, the start state each stage's solve was given). Tests copy the directory
    before changing anything in it."""
    import numpy as np

    from jaxvl.eval import run as run_mod
    from jaxvl.solve.stage import SolveConfig
    from jaxvl.tasks import load_task

    starts = []
    real = run_mod.solve_stage

    def spy(cfg, mat, x_start, *a, **k):
        starts.append(np.array(x_start))
        return real(cfg, mat, x_start, *a, **k)

    out = tmp_path_factory.mktemp("push_press_ours") / "ours"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_mod, "solve_stage", spy)
        s = run_mod.run_task(load_task(push_press), "ours", out,
                             SolveConfig(iters=2, n_samples=64, progress=False))
    return out, s, starts


# ---------------------------------------------------------------- scheduling (make test)
# `make test` runs `pytest -n auto --dist loadgroup --no-loadscope-reorder`: each group of
# tests below goes whole to one test process, and groups are handed out in this order.
#
# - The files that solve tiny_push or push_press with the shared settings form one group,
#   so that their programs are compiled once, in one process, and loaded from the cache by
#   the rest. As separate files, two processes often compiled the same update at once
#   (about 25 s each on the 2-core CI machine).
# - Every other file is a group of its own, as with --dist loadfile (module fixtures are
#   built once).
# - The longest groups go first and the many short files fill in behind them, so that
#   the processes finish together. xdist's default order (most tests first) left the
#   single-test, minute-long files for last, one process running them while the other idled.
TINY_SOLVES = ("test_solve_task", "test_replay", "test_solve_multistage",
               "test_unreadable_results", "test_results_lock", "test_guide_examples")
LONGEST_FIRST = ("tiny_solves", "test_examples", "test_solve_stage", "test_dataset",
                 "test_geom_emd", "test_sim_grad", "test_compile_cache", "test_sim_core",
                 "test_contact_band", "test_dsl_compile", "test_annotator_browser", "test_geom_grid",
                 "test_solve_warmstart", "test_eval_metrics", "test_sim_physics")


def _group(item) -> str:
    stem = item.path.stem
    return "tiny_solves" if stem in TINY_SOLVES else stem


def pytest_collection_modifyitems(config, items):
    rank = {g: i for i, g in enumerate(LONGEST_FIRST)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(_group(item)))
    # a stable sort: tests keep their order within a group, the other files theirs
    items.sort(key=lambda item: rank.get(_group(item), len(rank)))
