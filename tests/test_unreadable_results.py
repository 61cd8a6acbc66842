"""Stored results that exist but cannot be read (cut short by a copy, edited by hand, a
merge's conflict markers): a message that names the file and what is wrong, never a
traceback, and nothing deleted. The unreadable file is renamed beside itself and the work
it stood for is done again."""

import json
import os
import shutil
import subprocess
import sys
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.cli.main import main as cli_main
from jaxvl.eval.run import StaleResultError, run_task
from jaxvl.solve.io import UnreadableFileError, atomic_write_npz, read_json, read_npz, set_aside
from jaxvl.solve.optimize import OptimConfig, optimize_actions
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import Task, load_task

SCFG = SolveConfig(iters=3, n_samples=64, progress=False)


def _cut(path, keep=40):
    """Cut a file short, as an interrupted copy leaves it."""
    data = path.read_bytes()
    path.write_bytes(data[:keep])


def test_reading_names_the_file_and_the_fault(tmp_path):
    j = tmp_path / "result.json"
    j.write_text('{"metrics": {"iou": 0.5,\n<<<<<<< HEAD\n')
    with pytest.raises(UnreadableFileError, match=r"result.json: not valid JSON \(.* line 2, "
                                                  r"column 1\)") as e:
        read_json(j)
    assert e.value.path == j and isinstance(e.value, ValueError)
    (tmp_path / "ctl.json").write_text('{"note": "a\tb"}')  # a raw tab inside a string
    with pytest.raises(UnreadableFileError) as e:
        read_json(tmp_path / "ctl.json")
    assert "(Invalid control character at line 1, column 12)" in str(e.value)  # one "at"
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe{}")
    with pytest.raises(UnreadableFileError, match="not UTF-8 text"):
        read_json(tmp_path / "bin.json")
    z = tmp_path / "a.npz"
    atomic_write_npz(z, x=np.arange(1000.0))
    assert read_npz(z)["x"].shape == (1000,)
    _cut(z)
    with pytest.raises(UnreadableFileError, match=r"a.npz: not a readable .npz archive"):
        read_npz(z)
    # np.load takes whatever is not a zip for a pickle ("contains pickled (object) data"):
    # a JSON file or an .npy named as an .npz is said to be what it is.
    (tmp_path / "j.npz").write_text('{"iou": 0.5}')
    with pytest.raises(UnreadableFileError, match=r"j.npz: .*starts with b'\{.iou.'"):
        read_npz(tmp_path / "j.npz")
    np.save(tmp_path / "a.npy", np.arange(3))
    with pytest.raises(UnreadableFileError, match="an .npy array, not an .npz archive"):
        read_npz(tmp_path / "a.npy")
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(UnreadableFileError, match="an empty file"):
        read_npz(tmp_path / "empty.npz")
    # A missing file is not "unreadable": callers tell "never written" from "damaged".
    with pytest.raises(FileNotFoundError):
        read_json(tmp_path / "none.json")
    with pytest.raises(FileNotFoundError):
        read_npz(tmp_path / "none.npz")


def test_set_aside_never_overwrites(tmp_path):
    f = tmp_path / "result.json"
    moved = []
    for text in ("one", "two", "three"):
        f.write_text(text)
        moved.append(set_aside(f))
    assert [m.name for m in moved] == ["result.json.unreadable", "result.json.unreadable-2",
                                       "result.json.unreadable-3"]
    assert [m.read_text() for m in moved] == ["one", "two", "three"] and not f.exists()


TARGET = jnp.asarray(np.linspace(-0.5, 0.5, 12).reshape(4, 3), jnp.float32)


def quad(a):
    d = jnp.sum((a - TARGET) ** 2)
    return d, {"d": d}


@pytest.mark.parametrize("damage", ["cut short", "not a checkpoint"])
def test_an_unreadable_checkpoint_is_set_aside_and_the_run_starts_afresh(tmp_path, damage):
    cfg = OptimConfig(iters=20, lr=0.05, checkpoint_every=5, progress=False)
    fresh = optimize_actions(quad, 4, 3, cfg)
    ck = tmp_path / "checkpoint_0.npz"
    optimize_actions(quad, 4, 3, dataclasses_replace(cfg, iters=10), checkpoint=ck)
    if damage == "cut short":
        _cut(ck)
    else:  # a readable .npz that is some other file
        atomic_write_npz(ck, actions=np.zeros((4, 3)))
    before = ck.read_bytes()
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        r = optimize_actions(quad, 4, 3, cfg, checkpoint=ck)
    msg = " ".join(str(x.message) for x in w)
    assert "set aside as checkpoint_0.npz.unreadable, starting afresh" in msg
    assert ("not a readable .npz" if damage == "cut short" else "no iteration, lr") in msg
    assert (tmp_path / "checkpoint_0.npz.unreadable").read_bytes() == before  # kept whole
    # Started afresh: the very run an empty directory gives, and a new checkpoint of it.
    np.testing.assert_array_equal(r.losses, fresh.losses)
    assert int(read_npz(ck)["iteration"]) == 20


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


@pytest.fixture(scope="module")
def tiny(tiny_push, tmp_path_factory):
    out = tmp_path_factory.mktemp("unreadable") / "solved"
    summary = run_task(load_task(tiny_push), "ours", out, SCFG)
    return tiny_push, out, summary


@pytest.mark.parametrize("name", ["result.json", "solution.npz"])
def test_an_unreadable_stage_result_is_named_then_set_aside_and_solved_again(tiny, tmp_path,
                                                                             name):
    task_dir, solved, summary = tiny
    out = shutil.copytree(solved, tmp_path / "r")
    f = out / "stage_00" / name
    if name == "result.json":
        f.write_text(f.read_text()[:200])  # cut mid-object
    else:
        _cut(f)
    damaged = f.read_bytes()
    task = load_task(task_dir)
    # --verify's question: the stage would be solved again, and why; nothing is touched.
    with pytest.raises(StaleResultError, match=rf"stage 0 would be solved again: its {name} "
                                               r"cannot be read: not "):
        run_task(task, "ours", out, SCFG, reuse_only=True)
    assert f.read_bytes() == damaged and not list(out.rglob("*.unreadable"))
    with pytest.warns(UserWarning, match=rf"set aside as {name}.unreadable, and stage 0 is "
                                         "solved again"):
        again = run_task(task, "ours", out, SCFG)
    assert (out / "stage_00" / f"{name}.unreadable").read_bytes() == damaged
    # Solved again from the stage's checkpoint, which holds the whole run: the same result.
    assert again["stages"][0]["metrics"] == summary["stages"][0]["metrics"]
    assert again["stages"][0]["best_loss"] == summary["stages"][0]["best_loss"]
    assert read_json(out / "stage_00" / "result.json")["metrics"] == summary["stages"][0]["metrics"]
    assert set(read_npz(out / "stage_00" / "solution.npz")) >= {"x_final", "tool_q_final"}


def test_a_result_json_that_is_no_stage_result_is_not_reused(tiny, tmp_path):
    task_dir, solved, _ = tiny
    out = shutil.copytree(solved, tmp_path / "r")
    (out / "stage_00" / "result.json").write_text(json.dumps({"note": "hand-edited"}))
    with pytest.raises(StaleResultError, match="not a stage result"):
        run_task(load_task(task_dir), "ours", out, SCFG, reuse_only=True)


def test_an_unreadable_stage_key_sets_its_checkpoints_aside_not_deleted(tiny, tmp_path):
    task_dir, solved, summary = tiny
    out = shutil.copytree(solved, tmp_path / "r")
    sdir = out / "stage_00"
    (sdir / "result.json").unlink()  # so that the stage is solved and its key looked at
    (sdir / "stage_key.json").write_text("{")
    ck = (sdir / "checkpoint_0.npz").read_bytes()
    with pytest.warns(UserWarning, match=r"stage_key.json: not valid JSON .* set aside with "
                                         r"the checkpoints beside it"):
        again = run_task(load_task(task_dir), "ours", out, SCFG)
    assert (sdir / "checkpoint_0.npz.unreadable").read_bytes() == ck
    assert read_json(sdir / "stage_key.json")["stage_key"] == again["stages"][0]["stage_key"]
    assert again["stages"][0]["metrics"] == summary["stages"][0]["metrics"]


def test_the_command_line_says_warning_and_error_in_its_own_words(tiny, tmp_path, capsys):
    task_dir, solved, _ = tiny
    out = shutil.copytree(solved, tmp_path / "r")
    (out / "summary.json").write_text("<<<<<<< HEAD\n")
    args = ["solve", str(task_dir), "--iters", "3", "--samples", "64", "--quiet",
            "--no-picture", "--out", str(out)]
    # In a process of its own: pytest records warnings in-process, a user's terminal does not.
    run = subprocess.run([sys.executable, "-m", "jaxvl", *args], capture_output=True, check=False,
                         text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"}, timeout=600)
    assert run.returncode == 0, run.stderr
    err = run.stderr
    assert "jaxvl solve: warning: " in err and "summary.json: not valid JSON" in err
    assert "set aside as summary.json.unreadable and written anew" in err
    assert "UserWarning" not in err and "Traceback" not in err
    assert read_json(out / "summary.json")["task"] == "tiny_push"
    _cut(out / "final_state.npz")
    assert cli_main(["render", str(out)]) == 2
    err = capsys.readouterr().err
    assert "jaxvl render: " in err and "final_state.npz: not a readable .npz archive" in err
    assert cli_main(["render", str(out / "summary.json")]) == 2  # a JSON file is no .npz
    err = capsys.readouterr().err
    assert "summary.json: not a readable .npz archive (it starts with b'{" in err
    assert "pickle" not in err


def test_check_stored_says_whether_a_result_is_current_and_why_not(tiny, tmp_path):
    from jaxvl.eval.run import check_stored, check_stored_stage

    task_dir, solved, _ = tiny
    task = load_task(task_dir)
    assert check_stored(task, solved) is None
    assert check_stored_stage(task, solved) == (None, len(task.stages))  # all read back
    out = shutil.copytree(solved, tmp_path / "r")
    _cut(out / "stage_00" / "solution.npz")
    assert check_stored(task, out).startswith("tiny_push (ours): stage 0 would be solved "
                                              "again: its solution.npz cannot be read")
    assert check_stored_stage(task, out)[1] == 0  # the first stage stale: none read back
    assert not list(out.rglob("*.unreadable"))  # asking changes nothing
    (out / "summary.json").write_text("{")
    assert check_stored(task, out).startswith("summary.json cannot be read: not valid JSON")
    other = Task(name="other", category="move", keyframes=task.keyframes, stages=task.stages,
                 sim=task.sim)
    assert check_stored(other, solved) == "it is a result of task 'tiny_push', not 'other'"
    assert check_stored(task, tmp_path) == "no summary.json"


@pytest.mark.parametrize("damage", ["<<<<<<< HEAD\n", "[1, 2]"])
def test_a_damaged_summary_is_set_aside_also_when_a_stage_is_solved_again(tiny, tmp_path,
                                                                          damage):
    """A stage solved in the same call used to write the new summary over one that could
    not be read (or was JSON but no summary), which only a call that solved nothing set
    aside."""
    task_dir, solved, summary = tiny
    out = shutil.copytree(solved, tmp_path / "r")
    (out / "summary.json").write_text(damage)
    (out / "stage_00" / "result.json").unlink()  # solved again, from its checkpoint
    with pytest.warns(UserWarning, match="set aside as summary.json.unreadable and written "
                                         "anew"):
        again = run_task(load_task(task_dir), "ours", out, SCFG)
    assert (out / "summary.json.unreadable").read_text() == damage
    assert read_json(out / "summary.json")["final"] == again["final"]
    assert again["stages"][0]["metrics"] == summary["stages"][0]["metrics"]
