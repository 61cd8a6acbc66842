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


def test_validate_rest_fails_a_goal_in_mid_air(tmp_path, capsys):
    """`--rest` simulates every goal briefly: the shipped move_stack passes; the same task
    with its goal's cube two cells above the box (where a bounce once left it) fails,
    naming the key frame and the object."""
    from pathlib import Path

    from jaxvl.tasks import load_task

    src = Path(__file__).resolve().parents[1] / "dataset" / "tasks" / "move_stack"
    assert main(["tasks", "validate", "--rest", str(src)]) == 0
    capsys.readouterr()
    t = load_task(src)
    goal = t.keyframes[1]
    x = goal.positions().copy()
    x[goal.object_ids() == [o.name for o in goal.objects].index("cube"), 1] += 2.0 / 32
    t.keyframes[1] = goal.with_positions(x)
    save_task(t, tmp_path / "floating")
    assert main(["tasks", "validate", "--rest", str(tmp_path / "floating")]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "key frame 1" in out and "not at rest" in out and "'cube'" in out


def test_validate_warns_where_a_program_contradicts_its_goal(tmp_path, capsys):
    """move_stack's program keeps the box in place (fix_place(box)) and its goal does:
    no warning. Move the box in the goal by 0.05 and validate warns, naming the stage and
    the object, without failing (the task still loads and its programs check)."""
    from pathlib import Path

    from jaxvl.cli.tasks import check_fixed_objects
    from jaxvl.tasks import load_task

    src = Path(__file__).resolve().parents[1] / "dataset" / "tasks" / "move_stack"
    t = load_task(src)
    assert check_fixed_objects(t) == []
    goal = t.keyframes[1]
    x = goal.positions().copy()
    x[goal.object_ids() == [o.name for o in goal.objects].index("box"), 0] += 0.05
    t.keyframes[1] = goal.with_positions(x)
    save_task(t, tmp_path / "moved")
    assert main(["tasks", "validate", str(tmp_path / "moved")]) == 0
    out = capsys.readouterr().out
    assert "warn" in out and "stage 0" in out and "'box'" in out and "0.050" in out
