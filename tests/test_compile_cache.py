"""The persistent compilation cache: where it lives, how it is turned off, and that a solve
whose executables are loaded from it gives exactly the solve that compiled them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxvl import compile_cache

PROGRAM = """
c = get('red cube')
stage(sample('pusher', touch(c)),
      optimize(keep(touch(c), end=0.5), require(similar(c, goal('red cube')))))
"""

# Two solves of one task in one fresh process, the CLI's cache on. The second builds new
# closures, so JAX's in-memory jit cache cannot answer it: only the persistent cache can.
SCRIPT = r"""
import json, sys
import jax
from jaxvl.cli.main import main
hits = []
jax.monitoring.register_event_listener(
    lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
task, out = sys.argv[1], sys.argv[2]
assert main(["solve", task, "--iters", "2", "--samples", "64", "--no-picture", "--out", out + "/a"]) == 0
cold = len(hits)
assert main(["solve", task, "--iters", "2", "--samples", "64", "--no-picture", "--out", out + "/b"]) == 0
print(json.dumps({"cold_hits": cold, "warm_hits": len(hits) - cold,
                  "dir": jax.config.jax_compilation_cache_dir}))
"""


def _env(tmp_path, **extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_PERSISTENT_CACHE")
           and k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(JAXVL_CACHE_DIR=str(tmp_path / "cache"), JAX_PLATFORMS="cpu", **extra)
    return env


@pytest.mark.slow
def test_a_solve_from_the_cache_is_the_solve_that_filled_it(tmp_path, monkeypatch):
    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.tasks import Stage, Task, save_task

    obj = cube("block", (0.45, 0.25, 0.5), 0.1, color="red", density=4e4)
    goal = Scene([obj.replace(x=obj.x + np.array([0.04, 0.0, 0.0], np.float32))])
    task = Task("tiny_push", "move", [Scene([obj]), goal],
                [Stage("Push the red cube right.", PROGRAM, "pusher", horizon=3, threshold=0.05)],
                sim={"n_grid": 16, "dt": 4e-4, "substeps": 4})
    save_task(task, tmp_path / "task")
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "task"), str(tmp_path)],
                       env=_env(tmp_path), capture_output=True, text=True, timeout=900, check=False)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads(r.stdout.strip().splitlines()[-1])
    folder = Path(info["dir"])
    # the default folder, under JAXVL_CACHE_DIR, named by processor and JAX version
    monkeypatch.setenv("JAXVL_CACHE_DIR", str(tmp_path / "cache"))
    assert folder == compile_cache.default_dir() and folder.parent == tmp_path / "cache" / "xla"
    assert any(folder.iterdir())
    assert info["warm_hits"] > 0 and info["warm_hits"] > info["cold_hits"]
    a = np.load(tmp_path / "a" / "stage_00" / "solution.npz")
    b = np.load(tmp_path / "b" / "stage_00" / "solution.npz")
    for key in ("actions_0", "losses_0", "x_final"):  # loaded executables compute bit for bit the same
        np.testing.assert_array_equal(a[key], b[key])
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["machine"]["compile_cache"] is True


def test_off_leaves_jax_alone(monkeypatch, tmp_path):
    import jax

    for word in ("off", "0", "False"):
        monkeypatch.setenv("JAXVL_COMPILE_CACHE", word)
        before = jax.config.jax_compilation_cache_dir
        assert compile_cache.enable(tmp_path / "x") is None
        assert jax.config.jax_compilation_cache_dir == before and not (tmp_path / "x").exists()


def test_a_folder_already_set_is_kept(monkeypatch, tmp_path):
    import jax

    monkeypatch.delenv("JAXVL_COMPILE_CACHE", raising=False)
    current = jax.config.jax_compilation_cache_dir  # the test run's own (conftest)
    assert current and compile_cache.enable(tmp_path / "y") == Path(current)
    assert not (tmp_path / "y").exists()


def test_default_dir_follows_the_environment(monkeypatch, tmp_path):
    import jax

    monkeypatch.setenv("JAXVL_CACHE_DIR", str(tmp_path / "c"))
    d = compile_cache.default_dir()
    assert d.parent == tmp_path / "c" / "xla" and d.name.endswith(f"-jax{jax.__version__}")
    assert " " not in d.name and "(" not in d.name
    monkeypatch.delenv("JAXVL_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert compile_cache.default_dir().parent == tmp_path / "x" / "jaxvl" / "xla"
