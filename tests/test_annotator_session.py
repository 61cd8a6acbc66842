"""The annotator's editing logic, without a browser."""

import numpy as np
import pytest

from jaxvl.scene import SceneError
from jaxvl.tasks import TaskFormatError, load_task
from jaxvl.viz import AnnotatorSession
from jaxvl.viz.annotator import SHAPES

DENSITY = 6e4  # particles per unit volume: a 0.1 cube holds about 60 particles


def _session(**kw):
    return AnnotatorSession(name="t", category="move", density=DENSITY, **kw)


@pytest.mark.parametrize("shape", SHAPES)
def test_every_primitive_rests_on_the_floor(shape):
    s = _session()
    name = s.add_object(shape, size=0.12, color="green", material="rubber")
    o = s.scene.object(name)
    assert name == shape and s.selected == name and o.n > 10
    assert (o.color, o.material, o.shape) == ("green", "rubber", shape)
    # The lowest particle sits within one lattice spacing (~0.026 here) above the floor.
    spacing = DENSITY ** (-1 / 3)
    assert s.floor <= o.x[:, 1].min() <= s.floor + spacing + 0.005
    assert np.allclose(o.x.mean(axis=0)[[0, 2]], [0.5, 0.5], atol=spacing)


def test_names_are_unique_and_inputs_checked():
    s = _session()
    assert s.add_object("cube") == "cube"
    assert s.add_object("cube", center=(0.2, None, 0.2)) == "cube_2"
    with pytest.raises(SceneError, match="exists already"):
        s.add_object("sphere", name="cube")
    with pytest.raises(SceneError, match="unknown"):
        s.add_object("cone")
    with pytest.raises(SceneError, match="colour"):
        s.add_object("cube", color="mauve")
    with pytest.raises(SceneError, match="size"):
        s.add_object("cube", size=2.0)


def test_move_rotate_transform_keep_particles():
    s = _session()
    s.add_object("mat", size=0.3)
    n = s.scene.n
    c0 = s.center_of()
    s.move((0.1, 0.0, -0.05))
    assert np.allclose(s.center_of(), c0 + [0.1, 0.0, -0.05], atol=1e-5)
    s.set_center((0.4, 0.2, 0.6))
    assert np.allclose(s.center_of(), [0.4, 0.2, 0.6], atol=1e-5)
    x = s.scene.objects[0].x
    ext0 = x.max(0) - x.min(0)
    s.rotate((np.pi / 2, 0.0, 0.0))  # a quarter turn about x swaps the y and z extents
    x = s.scene.objects[0].x
    ext1 = x.max(0) - x.min(0)
    assert np.allclose(ext1[[1, 2]], ext0[[2, 1]], atol=1e-4)
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    s.transform(rz, (0.5, 0.3, 0.5))
    assert np.allclose(s.center_of(), [0.5, 0.3, 0.5], atol=1e-5)
    assert s.scene.n == n
    with pytest.raises(SceneError, match="rotation"):
        s.transform(2 * np.eye(3), (0.5, 0.3, 0.5))


def test_rename_recolor_material_delete_undo():
    s = _session()
    s.add_object("cube")
    s.add_object("sphere", center=(0.2, None, 0.2))
    s.select("cube")
    s.rename("dough")
    assert s.selected == "dough" and s.names == ["dough", "sphere"]
    s.recolor("yellow")
    s.set_material("iron")
    o = s.scene.object("dough")
    assert (o.color, o.material) == ("yellow", "iron")
    s.delete()
    assert s.names == ["sphere"] and s.selected is None
    assert s.undo() and s.names == ["dough", "sphere"]
    assert s.undo() and s.scene.object("dough").material == "dough"
    with pytest.raises(SceneError, match="no object is selected"):
        AnnotatorSession().delete()
    with pytest.raises(SceneError, match="no object named"):
        s.select("ghost")


def test_carve_merge_split():
    s = _session()
    s.add_object("cube", size=0.2)
    n = s.scene.n
    top = s.center_of() + [0.0, 0.1, 0.0]
    removed = s.carve("sphere", top, 0.12)
    assert 0 < removed < n and s.scene.n == n - removed
    with pytest.raises(SceneError, match="misses"):
        s.carve("box", (0.9, 0.9, 0.9), 0.05)
    s.add_object("sphere", center=(0.2, None, 0.5), size=0.1)
    n_ball = s.scene.object("sphere").n
    s.select("cube")
    assert s.merge("sphere", new_name="lump") == "lump"
    assert s.names == ["lump"] and s.scene.n == n - removed + n_ball
    a, b = s.split("x")
    assert s.names == [a, b] and a == "lump"
    xa, xb = s.scene.object(a).x, s.scene.object(b).x
    assert xa[:, 0].max() <= xb[:, 0].min() + 1e-6  # the second part lies on the +x side
    with pytest.raises(SceneError, match="axis"):
        s.split("w", name=a)


def test_keyframes_keep_the_same_particles():
    s = _session()
    s.add_object("cube")
    assert s.save_keyframe() == 0 and s.stages == []
    s.move((0.1, 0.0, 0.0))
    assert s.save_keyframe() == 1 and len(s.stages) == 1
    s.carve("sphere", s.center_of(), 0.08)
    assert s.keyframe_problems()
    with pytest.raises(SceneError, match="particles"):
        s.save_keyframe()
    s.open_keyframe(0)
    assert np.allclose(s.scene.positions(), s.keyframes[0].positions())
    s.move((0.0, 0.0, 0.1))
    s.replace_keyframe(0)
    assert np.allclose(s.keyframes[0].positions(), s.scene.positions())
    s.delete_keyframe(1)
    assert len(s.keyframes) == 1 and s.stages == []
    with pytest.raises(ValueError, match="does not exist"):
        s.open_keyframe(3)


def test_stages_save_and_load_round_trip(tmp_path):
    s = _session()
    s.add_object("cube", color="blue")
    s.save_keyframe()
    s.move((0.1, 0.0, 0.0))
    s.set_tool("pusher")
    s.save_keyframe()
    assert s.stages[0].tool == "pusher" and "pusher" in s.stages[0].program
    with pytest.raises(ValueError, match="needs an instruction"):
        s.save(tmp_path / "task")
    with pytest.raises(ValueError, match="threshold"):
        s.set_stage(0, threshold=1.5)
    with pytest.raises(ValueError, match="unknown stage fields"):
        s.set_stage(0, colour="red")
    # refused when set, not at save (or never: 5.7 was cut to 5, "no" read as True)
    for field, bad in (("horizon", 5.7), ("horizon", 0), ("check_no_break", "no"),
                       ("check_split", 1), ("check_split", 2.5)):
        with pytest.raises(ValueError, match=field):
            s.set_stage(0, **{field: bad})
    assert s.set_stage(0, horizon=30.0).horizon == 30  # a number box's 30.0 is 30 steps
    s.set_stage(0, instruction="push the blue cube to the right", horizon=30, tool="rolling pin")
    path = s.save(tmp_path / "task")
    task = load_task(path)
    assert task.name == "t" and task.category == "move"
    assert task.stages[0].instruction == "push the blue cube to the right"
    assert task.stages[0].tool == "rolling_pin" and task.stages[0].horizon == 30
    assert np.allclose(task.keyframes[1].positions(), s.keyframes[1].positions())
    other = AnnotatorSession()
    other.load(path)
    assert other.names == ["cube"] and len(other.keyframes) == 2
    assert "push the blue cube" in other.describe_keyframes()
    bad = tmp_path / "bad"
    bad.mkdir()
    with pytest.raises(TaskFormatError):
        other.load(bad)
    # saving the same task again replaces it; another task into its folder (the page's
    # folder box keeps tasks/<first name>) is refused and the stored task kept
    assert other.save(path) == path
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    other.name = "another"
    with pytest.raises(ValueError, match=f"{path} holds the task 't', and saving 'another'"):
        other.save(path)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before


def test_task_needs_two_keyframes_and_a_known_category(tmp_path):
    s = _session()
    s.add_object("cube")
    s.save_keyframe()
    with pytest.raises(ValueError, match="two key frames"):
        s.to_task()
    s.save_keyframe()
    s.set_stage(0, instruction="keep it still")
    s.category = "juggle"
    with pytest.raises(ValueError, match="category"):
        s.to_task()


def test_tool_pose_and_nudge():
    s = _session()
    s.set_tool("gripper")
    spec = s.tool_spec()
    assert np.allclose(s.scene.tool_q, spec.default_pose)
    s.nudge_tool([0, -1, 0, 0, 0, 0, 0], steps=2)
    assert s.scene.tool_q[1] == pytest.approx(spec.default_pose[1] - 2 * spec.action_scale[1])
    with pytest.raises(ValueError, match="7-vector"):
        s.set_tool_pose(np.zeros(3))
    s.set_tool(None)
    with pytest.raises(ValueError, match="no tool"):
        s.tool_spec()


def test_stability_check_finds_overlap_without_simulating():
    s = _session()
    assert s.check_stability() == ["the scene is empty"]
    s.add_object("cube")
    s.add_object("sphere")  # at the same place: the two overlap
    problems = s.check_stability()
    assert problems and "overlap" in " ".join(problems).lower()


def test_magic_push_moves_the_object_with_physics(tmp_path):
    s = _session()
    s.add_object("cube", size=0.1)
    c0 = s.center_of()
    report = s.simulate(4, push=(0.04, 0.0, 0.0))
    # Dragged by 0.04 along x over the run; the floor's friction and the elastic response
    # hold some particles back, so the centre moves by most, not all, of it.
    dx = s.center_of()[0] - c0[0]
    assert 0.02 < dx < 0.05, dx
    assert report.errors == [] and report.frames.shape == (5, s.scene.n, 3)
    assert "simulated 4 steps" in report.summary()
    with pytest.raises(ValueError, match="steps"):
        s.simulate(0)
    import imageio.v3 as iio

    gif = s.save_last_run(tmp_path / "run.gif")
    assert iio.imread(gif, index=None).shape[0] == 5  # frames 0..4


def test_annotate_command_reports_a_bad_task(tmp_path, capsys):
    from jaxvl.cli.main import main

    bad = tmp_path / "not_a_task"
    bad.mkdir()
    assert main(["annotate", "--task", str(bad), "--port", "0"]) == 2
    assert "cannot open the task" in capsys.readouterr().err


def test_missing_viser_names_the_gui_extra(monkeypatch):
    import importlib
    import sys

    monkeypatch.setitem(sys.modules, "viser", None)
    monkeypatch.delitem(sys.modules, "jaxvl.viz.annotator.app", raising=False)
    with pytest.raises(ImportError, match=r"'gui' extra"):
        importlib.import_module("jaxvl.viz.annotator.app")
    from jaxvl.viz import run_annotator

    with pytest.raises(ImportError, match="pip install"):
        run_annotator(block=False)


def test_programs_are_checked_before_saving(tmp_path):
    s = _session()
    s.add_object("cube", color="red")
    s.save_keyframe()
    s.move((0.05, 0.0, 0.0))
    s.save_keyframe()
    s.set_stage(0, instruction="move it", program='stage(sample("gripper"), optimize(keep('
                'touch("green ball"))))')
    problems = s.check_programs()
    assert len(problems) == 1 and "green ball" in problems[0]
    with pytest.raises(ValueError, match="not saved"):
        s.save(tmp_path / "task")
    assert not (tmp_path / "task").exists()
    s.set_stage(0, program='stage(sample("knife"), optimize(require(similar("all", goal("all")))))')
    assert "knife" in s.check_programs()[0]
    s.set_stage(0, tool="knife")
    assert s.check_programs() == []


def test_carve_with_the_tools_bodies():
    s = _session()
    s.add_object("mat", size=0.3)
    n = s.scene.n
    c = s.center_of()
    with pytest.raises(ValueError, match="no tool"):
        s.carve_with_tool()
    s.set_tool("knife", (c[0], c[1], c[2], 0.0, 0.0, 0.0))  # a vertical blade through the mat
    removed = s.carve_with_tool()
    assert 0 < removed < n
    x = s.scene.objects[0].x
    # The knife's half thickness along x is 0.02: no particle is left inside the blade.
    assert not np.any((np.abs(x[:, 0] - c[0]) < 0.02 - 1e-6) & (np.abs(x[:, 2] - c[2]) < 0.2))
