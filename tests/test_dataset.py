"""The committed task set: loads, matches its README table, programs check, and the
generator reproduces one (small) task."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxvl import dsl
from jaxvl.cli.tasks import check_programs
from jaxvl.tasks import CATEGORIES, list_tasks, load_task, tasks_equal

ROOT = Path(__file__).resolve().parents[1] / "dataset"
TASKS = list_tasks(ROOT / "tasks")


def _make_tasks():
    spec = importlib.util.spec_from_file_location("make_tasks", ROOT / "make_tasks.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["make_tasks"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def mt():
    return _make_tasks()


@pytest.fixture(scope="module")
def tasks():
    return {p.name: load_task(p) for p in TASKS}


def test_task_set_shape(tasks):
    single = [t for t in tasks.values() if len(t.stages) == 1]
    multi = [t for t in tasks.values() if len(t.stages) >= 3]
    assert len(single) == 20 and len(multi) >= 10
    for cat in CATEGORIES[:5]:  # the paper's five single-stage categories, 4 tasks each
        assert sum(t.category == cat for t in single) == 4, cat
    assert all(t.category == "multistage" for t in multi)
    # multi-stage tasks switch tools
    assert all(len(set(t.tools)) >= 2 for t in multi)
    for name, t in tasks.items():
        assert t.name == name
        assert 200 <= t.n_particles <= 3000, name  # CPU scale: a few thousand at most
        for s in t.stages:
            assert 10 <= s.horizon <= 150 and s.horizon % 10 == 0
            assert 0.0 < s.threshold < 1.0


def test_files_are_small():
    total = sum(f.stat().st_size for f in (ROOT / "tasks").rglob("*") if f.is_file())
    assert total < 8e6  # compressed; the issue asks for a few MB


def test_thresholds_follow_the_demonstrations(tasks, mt):
    """threshold = i0 + 0.5 (1 - i0), i0 = IoU of a stage's start with its goal; every
    stage changes the scene (i0 < 1), and the padded IoU the generator uses equals the
    evaluation's `scene_iou`."""
    from jaxvl.eval.metrics import scene_iou

    t = tasks[min(tasks)]
    a, b = t.keyframes[0], t.keyframes[1]
    n_grid = t.sim_config().n_grid
    assert mt._iou(a, b) == pytest.approx(
        scene_iou(a.positions(), b.positions(), n_grid), abs=1e-6
    )  # float32 ratio of node counts
    for name, t in tasks.items():
        for k, s in enumerate(t.stages):
            i0 = mt._iou(t.keyframes[k], t.keyframes[k + 1])
            assert i0 < 0.95, (name, k, i0)  # the stage does something visible on the grid
            want = round(i0 + mt.THRESHOLD_FRACTION * (1.0 - i0), 2)
            assert s.threshold == pytest.approx(want, abs=1e-9), (name, k)


def test_reference_programs_check(tasks):
    for name, t in tasks.items():
        assert check_programs(t) == [], name
        for s in t.stages:  # and each names the stage's tool
            prog = dsl.parse(s.program)
            assert prog is not None


def test_readme_lists_every_task():
    text = (ROOT / "README.md").read_text()
    for p in TASKS:
        assert f"| {p.name} |" in text, p.name


def test_readme_is_the_generator_s_and_keeps_its_pictures(tasks, mt, tmp_path):
    """The committed README is what make_tasks.py writes for the committed tasks, the
    pictures' section (render_pictures.py) after it; writing it again keeps that section
    as it is (`make_tasks.py --only X` used to drop it)."""
    order = sorted(tasks.values(), key=lambda t: (mt.CATEGORIES.index(t.category), t.name))
    text = (ROOT / "README.md").read_text()
    assert mt.PICTURES in text
    head, pictures = text.split(mt.PICTURES, 1)
    assert head == mt.readme(order) + "\n"
    out = tmp_path / "README.md"
    out.write_text("stale text\n\n" + mt.PICTURES + pictures)
    mt.write_readme(order, out)
    assert out.read_text() == text
    fresh = tmp_path / "fresh.md"  # no pictures yet: the table alone
    mt.write_readme(order, fresh)
    assert fresh.read_text() == mt.readme(order)


@pytest.mark.slow
def test_generator_reproduces_one_task(tasks, mt):
    """Regenerate the smallest single-stage task and compare it with the committed one."""
    name = min(
        (n for n, t in tasks.items() if len(t.stages) == 1),
        key=lambda n: tasks[n].n_particles * tasks[n].stages[0].horizon,
    )
    fresh = mt.build(mt.PLANS[name])
    assert tasks_equal(tasks[name], fresh, atol=mt.CHECK_ATOL) == []
    np.testing.assert_allclose(
        fresh.keyframes[-1].positions(), tasks[name].keyframes[-1].positions(), atol=mt.CHECK_ATOL
    )


def test_goals_pass_their_own_stage_checks(tasks):
    """The demonstration reaches every stage's goal: evaluated against itself it succeeds
    (IoU 1, no break where checked, the pieces where a split is checked)."""
    from jaxvl.eval.metrics import stage_metrics

    for name, t in tasks.items():
        for k, s in enumerate(t.stages):
            a, b = t.keyframes[k], t.keyframes[k + 1]
            n_grid = t.sim_config().n_grid
            m = stage_metrics(
                a.positions(), b.positions(), b.positions(), a.object_ids(), s, n_grid=n_grid
            )
            assert m.success, (name, k, m)


def test_rest_check_tells_a_falling_object_from_a_resting_one(mt):
    """The rest check (every saved goal must be at rest as the solver loads it): a cube
    two cells above the floor falls freely through REST_STEPS env steps (0.5 g t^2 =
    0.054 at g = 30, t = 0.06 s, short of the floor), over twice REST_TOL; the same cube
    resting on the floor moves less than REST_TOL."""
    from jaxvl import scene as S
    from jaxvl.scene import Scene
    from jaxvl.tasks.rest import REST_TOL, rest_motion

    far = np.float32([0.9, 0.5, 0.9, 0.0, 0.0, 0.0])  # a pusher pose away from the cube
    resting = Scene([mt.rest_on(S.cube("cube", (0.5, 0.3, 0.5), 0.07))], "pusher", far)
    lifted = resting.with_positions(resting.positions() + np.float32([0.0, 2.0 / 32, 0.0]))
    assert rest_motion(resting, "pusher", mt.SIM_CFG)["cube"] < REST_TOL
    assert rest_motion(lifted, "pusher", mt.SIM_CFG)["cube"] > 2 * REST_TOL


@pytest.mark.slow
def test_gripper_goals_are_at_rest(tasks):
    """Every goal a gripper stage puts something down in is at rest: the placed object
    sits on its support, not mid-bounce (move_stack's cube and multi_tower's base once
    were: put down at full speed, they were launched when the fingers opened)."""
    from jaxvl.tasks.rest import REST_TOL, rest_motion

    for name, t in tasks.items():
        for k, s in enumerate(t.stages):
            if s.tool != "gripper":
                continue
            moved = rest_motion(t.keyframes[k + 1], s.tool, t.sim_config())
            assert max(moved.values()) <= REST_TOL, (name, k, moved)


def test_rest_check_padding_leaves_the_scene_as_it_was(tasks):
    """The inert pad (one point in a free floor corner, at least 4 cells from the scene and
    the tool) shares no grid node with the scene, so the scene moves as unpadded: the
    same grid sums in the same order, so the same floats; 1e-6 allows only for XLA
    choosing another vectorisation for the longer arrays. Every gripper goal of the task
    set has a free corner, so none falls back to its own compile."""
    from jaxvl.sim import get_tool
    from jaxvl.tasks.rest import pad_spot, rest_motion

    t = tasks["move_pick_place"]  # 260 particles, padded to 512
    frame, cfg = t.keyframes[1], t.sim_config()
    padded = rest_motion(frame, "gripper", cfg)
    plain = rest_motion(frame, "gripper", cfg, pad=False)
    assert padded.keys() == plain.keys()
    for k in plain:
        assert abs(padded[k] - plain[k]) <= 1e-6, (k, padded[k], plain[k])
    for name, t in tasks.items():
        for k, s in enumerate(t.stages):
            if s.tool == "gripper":
                f = t.keyframes[k + 1]
                assert pad_spot(f.positions(), get_tool("gripper"), f.tool_q,
                                t.sim_config()) is not None, (name, k)


@pytest.mark.slow
def test_generator_reproduces_a_task_whose_program_follows_its_horizon(tasks, mt):
    """The knife stages' programs say when the knife must be down as a fraction of the
    horizon, which is known only after the demonstration has run: the generator must still
    reproduce the committed task, and the fraction must come after the knife's descent and
    leave the knife the time to come down from the middle of above()'s band at 80 % of its
    top speed (multi_wrap_press_cut's once did not: 8 steps for 0.1225), the first step of
    0.05 that does both."""
    import re

    name = "multi_wrap_press_cut"
    fresh = mt.build(mt.PLANS[name])
    assert tasks_equal(tasks[name], fresh, atol=mt.CHECK_ATOL) == []
    st = fresh.stages[2]
    assert "pitch() > 1.4" in st.program  # the blade is turned onto x for a cut along z
    end = float(re.search(r'require\(y\("knife"\) < .*end=([0-9.]+)\)', st.program).group(1))
    sp = mt.PLANS[name].stages[2](fresh.keyframes[2].replace(tool=None, tool_q=None))
    n_down = sp.segments[0][0]
    from jaxvl.cli.tasks import DEADLINE_SHARE
    from jaxvl.sim import get_tool
    from jaxvl.solve.sampling import ABOVE_BAND

    knife = get_tool("knife")
    need = max(float(np.asarray(b.size)[1]) for b in knife.bodies) + 0.5 * sum(ABOVE_BAND)

    def enough(f):  # after the demonstration's descent, and within reach from the band
        steps = int(np.floor(f * st.horizon + 1e-9))
        return (f >= (n_down + 1) / st.horizon - 1e-9
                and steps * knife.action_scale[1] * DEADLINE_SHARE >= need)

    assert enough(end) and not enough(round(end - 0.05, 2)), (end, n_down)
