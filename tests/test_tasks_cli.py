"""`jaxvl tasks list` and `jaxvl tasks validate` on a small saved task."""

import shutil

import pytest

from jaxvl.cli.main import main
from jaxvl.tasks import save_task


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    from test_tasks_format import _task

    task = _task()
    # a program that the DSL accepts for the toy scene
    for s in task.stages:
        s.program = (
            'ball = get("ball")\n'
            f'stage(sample("{s.tool}"), optimize(require(similar(ball, goal("ball")))))\n'
        )
    r = tmp_path_factory.mktemp("cli")
    save_task(task, r / "toy")
    return r


def test_list(root, capsys):
    assert main(["tasks", "list", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert "toy" in out and "move" in out and "gripper, knife" in out


def test_validate_ok_and_failures(root, tmp_path, capsys):
    assert main(["tasks", "validate", str(root / "toy")]) == 0
    assert "ok" in capsys.readouterr().out
    bad = tmp_path / "bad"
    shutil.copytree(root / "toy", bad)
    (bad / "keyframe_001.npz").write_bytes(b"junk")
    assert main(["tasks", "validate", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "keyframe_001.npz" in out
    # a program the checker rejects is reported, unless --no-programs
    prog = tmp_path / "prog"
    shutil.copytree(root / "toy", prog)
    text = (prog / "task.json").read_text().replace('get(\\"ball\\")', 'get(\\"teapot\\")')
    (prog / "task.json").write_text(text)
    assert main(["tasks", "validate", str(prog)]) == 1
    assert "teapot" in capsys.readouterr().out
    assert main(["tasks", "validate", "--no-programs", str(prog)]) == 0
