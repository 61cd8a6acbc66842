"""`jaxvl tasks list` and `jaxvl tasks validate` on a small saved task."""

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from jaxvl.cli.main import main
from jaxvl.solve.io import exclusive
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


def test_a_closed_pipe_ends_the_listing_without_a_traceback(root):
    # `jaxvl tasks list | head -1`: the reader closes the pipe before the command writes
    # (here, before it has even started), so its first write meets a closed pipe. Python
    # ignores SIGPIPE, so without the handler that is a BrokenPipeError traceback on
    # stderr after the lines the reader wanted, and a status of 1.
    r, w = os.pipe()
    os.close(r)
    proc = subprocess.run([sys.executable, "-m", "jaxvl", "tasks", "list", "--root", str(root)],
                          stdout=w, stderr=subprocess.PIPE, text=True, timeout=120, check=False)
    os.close(w)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert proc.returncode == 141  # 128 + SIGPIPE, what a shell reports for a piped tool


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
    capsys.readouterr()
    # the stage says one tool and its program samples another: which one is the task's?
    tool = tmp_path / "tool"
    shutil.copytree(root / "toy", tool)
    text = (tool / "task.json").read_text().replace('sample(\\"knife', 'sample(\\"rolling pin')
    (tool / "task.json").write_text(text)
    assert main(["tasks", "validate", str(tool)]) == 1
    out = capsys.readouterr().out
    assert "stage 1: the stage's tool is 'knife' but its program samples 'rolling_pin'" in out
    # a dataset task's name, as `jaxvl solve` takes it
    assert main(["tasks", "validate", "--no-programs", "move_push"]) == 0
    assert "move_push (move, 1 stage, " in capsys.readouterr().out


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
    # A goal that records no tool pose (the format allows it) is simulated with the tool
    # parked clear of the scene: the resting goal still passes, the floating one fails.
    import jax.numpy as jnp

    from jaxvl.scene.validate import parked_tool_pose
    from jaxvl.sim import get_tool
    from jaxvl.sim.tools import tool_sdf
    from jaxvl.tasks.rest import PAD_CLEARANCE

    spec = get_tool(t.stages[0].tool)
    q = parked_tool_pose(spec, goal.positions(), t.sim_config())
    gap = np.asarray(tool_sdf(spec, jnp.asarray(q), jnp.asarray(goal.positions()))).min()
    assert gap > PAD_CLEARANCE / t.sim_config().n_grid
    capsys.readouterr()
    for name, frame, code in (("resting", goal, 0), ("floating2", t.keyframes[1], 1)):
        t.keyframes[1] = frame.replace(tool_q=None)
        save_task(t, tmp_path / name)
        assert main(["tasks", "validate", "--rest", str(tmp_path / name)]) == code, name
    out = capsys.readouterr().out
    assert "Traceback" not in out and f"ok   {tmp_path / 'resting'}" in out
    assert f"FAIL {tmp_path / 'floating2'}" in out and "'cube'" in out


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
    # The warning says when the threshold is out of reach for any solution that keeps the
    # object where it was: the goal with that object put back scores below it (checked here
    # with the metric itself). The box is a large part of move_stack's scene: 0.05 does it.
    from jaxvl.cli.tasks import kept_in_place_ceiling
    from jaxvl.eval.metrics import scene_iou

    box = goal.object_ids() == [o.name for o in goal.objects].index("box")
    y = x.copy()
    y[box] = t.keyframes[0].positions()[box]
    want = scene_iou(y, x, t.sim_config().n_grid)
    assert kept_in_place_ceiling(t, 0, box) == pytest.approx(want)
    assert want < t.stages[0].threshold
    (line,) = check_fixed_objects(t)
    assert line.endswith(f"no solution that keeps it there can pass: with every other "
                         f"particle where the goal has it, the scene scores {want:.3f} for "
                         f"a threshold of {t.stages[0].threshold}")
    # Shipped tasks: multi_tower's red cube moves 0.035 but a solution keeping it can still
    # pass (0.870 for 0.82). wind_post's program kept the post in place until 2026-12-24,
    # while its rope drags it 0.099: with that program back, the warning says no solution
    # could pass (0.609 for 0.62), which is why the program was changed; as shipped, none.
    import dataclasses

    tasks = Path(__file__).resolve().parents[1] / "dataset" / "tasks"
    (tower,) = check_fixed_objects(load_task(tasks / "multi_tower"))
    assert "'red'" in tower and "no solution" not in tower
    assert tower.endswith("can still pass: with every other particle where the goal has it, "
                          "the scene scores 0.870 for a threshold of 0.82")
    wind = load_task(tasks / "wind_post")
    assert check_fixed_objects(wind) == []
    st = wind.stages[0]
    old = st.program.replace('require(similar(post, goal("post"))),', "keep(fix_place(post)),")
    assert old != st.program
    wind.stages[0] = dataclasses.replace(st, program=old)
    (post,) = check_fixed_objects(wind)
    assert "'post'" in post and post.endswith("scores 0.609 for a threshold of 0.62")


def test_validate_warns_where_a_moved_object_has_no_goal_in_the_program(tmp_path, capsys):
    """multi_snowman's push named the base alone until 2026-12-25, and at 500 iterations
    the loss put the base on its key frame and the ball 0.11 off (0.596 for 0.61). With
    that program back, validate warns that the goal moves the ball and the program gives
    it no goal, with the ball's centre displacement and the scene's IoU with the ball
    left where the stage starts it (both recomputed here with NumPy and the metric); as
    shipped, no line for that stage. others_goals("base") names the ball too. The shipped
    set's other such stages are listed, so a program change that adds or removes one is
    seen."""
    import dataclasses
    from pathlib import Path

    from jaxvl.cli.tasks import check_goalless_objects, kept_in_place_ceiling
    from jaxvl.eval.metrics import scene_iou
    from jaxvl.tasks import load_task

    tasks = Path(__file__).resolve().parents[1] / "dataset" / "tasks"
    snow = load_task(tasks / "multi_snowman")
    assert check_goalless_objects(snow) == []
    st = snow.stages[2]
    ask = 'require(similar(get("ball"), goal("ball"))),'
    assert ask in st.program
    snow.stages[2] = dataclasses.replace(st, program=st.program.replace(ask, ""))
    (line,) = check_goalless_objects(snow)
    start, goal = snow.keyframes[2], snow.keyframes[3]
    ball = start.object_ids() == [o.name for o in start.objects].index("ball")
    d = np.linalg.norm(goal.positions()[ball].mean(0) - start.positions()[ball].mean(0))
    y = goal.positions().copy()
    y[ball] = start.positions()[ball]
    left = scene_iou(y, goal.positions(), snow.sim_config().n_grid)
    assert kept_in_place_ceiling(snow, 2, ball) == pytest.approx(left)
    assert line.startswith(f"stage 2: its goal moves 'ball' by {d:.3f} (tolerance 0.02), "
                           "but the program gives it no goal")
    assert line.endswith(f"left where the stage starts it, the scene scores {left:.3f} for "
                         "a threshold of 0.61")
    # a goal for every object but the base names the ball
    others = 'require(similar(others("base"), others_goals("base"))),'
    snow.stages[2] = dataclasses.replace(st, program=st.program.replace(ask, others))
    assert check_goalless_objects(snow) == []
    save_task(dataclasses.replace(snow, stages=[*snow.stages[:2], dataclasses.replace(
        st, program=st.program.replace(ask, ""))]), tmp_path / "snow")
    assert main(["tasks", "validate", str(tmp_path / "snow")]) == 0  # a warning, no failure
    assert "warn" in capsys.readouterr().out
    # the shipped set: objects the demonstration moves by 0.02-0.08 that the program aims
    # nowhere (the filling in the folded dough, a cube nudged by a push, the rope inside
    # the mat that is pressed and cut); warnings to weigh, left as they are for now
    found = set()
    for p in sorted(tasks.iterdir()):
        for w in check_goalless_objects(load_task(p)):
            found.add((p.name, w.split(":")[0], w.split("'")[1]))
    assert found == {("multi_dumpling", "stage 2", "filling"), ("multi_sort", "stage 1", "red"),
                     ("multi_sort", "stage 2", "blue"), ("multi_wrap_press_cut", "stage 1", "rope"),
                     ("multi_wrap_press_cut", "stage 2", "rope")}



def test_validate_warns_where_the_tool_cannot_be_where_a_require_wants_it_in_time(tmp_path,
                                                                                  capsys):
    """multi_wrap_press_cut's cut wanted the knife's centre below the mat's top by a fifth
    of its 40 env steps until 2026-12-25: 8 steps of at most 0.015, 0.120, while
    `above(mat)` puts the knife's centre 0.005 to 0.040 above the mat's top plus its own
    half height (0.1), so 0.105 from the box's nearest edge and 0.1225 from its middle
    (the numbers recomputed here from the sampler's rule and the tool preset). At 500
    iterations the knife was still above the roll at that frame. With that program back
    it is warned of; as shipped (0.3) and given half the stage, no line; given a
    twentieth (2 steps), it cannot be met from any pose. No shipped stage is warned of."""
    import dataclasses
    from pathlib import Path

    from jaxvl.cli.tasks import check_tool_deadlines
    from jaxvl.sim import get_tool
    from jaxvl.tasks import load_task

    tasks = Path(__file__).resolve().parents[1] / "dataset" / "tasks"
    wrap = load_task(tasks / "multi_wrap_press_cut")
    knife = get_tool("knife")
    half_y = max(float(np.asarray(b.size)[1]) for b in knife.bodies)
    reach = 8 * knife.action_scale[1]
    near, mid = half_y + 0.005, half_y + 0.5 * (0.005 + 0.04)
    assert check_tool_deadlines(wrap) == []
    st = wrap.stages[2]
    assert "end=0.3)," in st.program
    wrap.stages[2] = dataclasses.replace(st, program=st.program.replace("end=0.3),", "end=0.2),"))
    (line,) = check_tool_deadlines(wrap)
    assert line.startswith("stage 2: require(lt) (line 7) wants the tool's centre at y < its "
                           f"bound by 0.2 of the stage (env step 8 of 40), when the tool can "
                           f"have moved at most {reach:.3f} along y; from the middle of the "
                           f"sampler's box it is {mid:.3f} away, {mid / reach:.0%} of that "
                           f"(from the box's nearest edge {near:.3f})")
    for end, expect in (("0.5", None), ("0.05", "it cannot be met")):
        wrap.stages[2] = dataclasses.replace(st, program=st.program.replace(
            "end=0.3),", f"end={end}),", 1))
        got = check_tool_deadlines(wrap)
        assert (got == []) if expect is None else (expect in got[0] and len(got) == 1), got
    found = [(p.name, w.split(":")[0]) for p in sorted(tasks.iterdir())
             for w in check_tool_deadlines(load_task(p))]
    assert found == []
    wrap.stages[2] = dataclasses.replace(st, program=st.program.replace("end=0.3),", "end=0.2),"))
    save_task(wrap, tmp_path / "wrap")
    assert main(["tasks", "validate", str(tmp_path / "wrap")]) == 0  # a warning, no failure
    assert "wants the tool's centre at y < its bound" in capsys.readouterr().out

def test_show_describes_a_shipped_task_and_its_stored_results(tmp_path, capsys):
    """`tasks show cut_half` prints its object, stage, instruction and program, the IoU of
    doing nothing, and one row per stored results directory. The figures are checked
    against what the solver itself wrote: the doing-nothing IoU is the stage's
    `initial_iou` in a stored result (the same metric on the same grid, so to the printed
    three decimals), and the 500-iteration row shows that result's final IoU."""
    import json
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    stored = repo / "benchmarks" / "results" / "solve" / "cut_half" / "ours_500it"
    summary = json.loads((stored / "summary.json").read_text())
    m = summary["stages"][0]["metrics"]
    assert main(["tasks", "show", "cut_half"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("cut_half (cut, 1 stage, 750 particles, 32^3 grid)")
    assert 'sample("knife", above(dough), vertical())' in out
    assert "Hold the knife vertically" in out
    assert f"doing nothing: {m['initial_iou']:.3f}" in out
    row = next(ln for ln in out.splitlines() if ln.split()[:1] == ["ours_500it"])
    assert row.split()[1:5] == ["ours", "500", f"{m['iou']:.3f}", "yes"]
    assert row.split()[-1] == "yes"  # current: today's code reads it back whole

    # another results root: a finished run, an unfinished one, a corrupt one
    root = tmp_path / "results"
    (root / "cut_half" / "ours").mkdir(parents=True)
    (root / "cut_half" / "ours" / "summary.json").write_text(json.dumps(summary))
    (root / "cut_half" / "killed" / "stage_00").mkdir(parents=True)
    (root / "cut_half" / "torn").mkdir()
    (root / "cut_half" / "torn" / "summary.json").write_text('{"method": "ours", "fin')
    (root / "cut_half" / "stopped" / "stage_00").mkdir(parents=True)
    np.savez(root / "cut_half" / "stopped" / "stage_00" / "checkpoint_0.npz",
             iteration=np.int64(120))
    (root / "cut_half" / "running" / "stage_00").mkdir(parents=True)
    np.savez(root / "cut_half" / "running" / "stage_00" / "checkpoint_0.npz",
             iteration=np.int64(30))
    (root / "cut_half" / "retrying" / "stage_00" / "retry1").mkdir(parents=True)
    np.savez(root / "cut_half" / "retrying" / "stage_00" / "checkpoint_0.npz",
             iteration=np.int64(60))  # grasp-on-miss: the zeros attempt done, the retry on
    np.savez(root / "cut_half" / "retrying" / "stage_00" / "retry1" / "checkpoint_0.npz",
             iteration=np.int64(20))
    with exclusive(root / "cut_half" / "running"):  # as a solve holds it while it writes
        assert main(["tasks", "show", "cut_half", "--results", str(root)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(ln.split()[:3] == ["ours", "ours", "500"] for ln in lines)
    assert "  killed: no summary.json (unfinished?)" in lines
    # a summary without its stages' files is no result today's code can read back
    assert any(ln.startswith("  ours: not current: cut_half (ours): stage 0 would be solved "
                             "again: no stored result") for ln in lines), lines
    running = next(ln for ln in lines if ln.startswith("  running: "))
    assert running.startswith(f"  running: being solved now, by process {os.getpid()} on")
    assert running.endswith("; 0 stages done, the next one's checkpoint at iteration 30")
    assert ("  stopped: no summary.json: stopped part-way, 0 stages done, the next one's "
            "checkpoint at iteration 120; solving it again resumes there") in lines
    assert ("  retrying: no summary.json: stopped part-way, 0 stages done, the next one's "
            "checkpoint at iteration 60, its retry's at iteration 20; solving it again "
            "resumes there") in lines
    assert any(ln.startswith("  torn: summary.json unreadable:") for ln in lines)
    assert not any("being solved again" in ln for ln in lines)
    # a stored result being solved again: its row stays, and a line says by whom and how
    # far the new solve is (from what it wrote since, not the old stages)
    with exclusive(root / "cut_half" / "ours"):
        assert main(["tasks", "show", "cut_half", "--results", str(root)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert any(ln.split()[:3] == ["ours", "ours", "500"] for ln in lines)
    assert sum(ln.startswith(f"  ours: being solved again now, by process {os.getpid()} on ")
               for ln in lines) == 1
    assert main(["tasks", "show", "cut_half", "--no-results"]) == 0
    assert "stored results" not in capsys.readouterr().out


def test_show_multistage_reports_each_stage_and_the_whole(capsys):
    """A multi-stage task: every stage with its tool and checks, and the IoU of doing
    nothing against the last key frame (the 'no action' column of the README's table)."""
    assert main(["tasks", "show", "multi_rope_u", "--no-results"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("multi_rope_u (multistage, 3 stages")
    for k, tool in enumerate(["gripper", "gripper", "pusher"]):
        assert f"stage {k}: {tool}," in out
    assert "and no break" in out
    assert "doing nothing, against the last key frame: 0.000" in out


def test_validate_warns_where_a_stage_succeeds_doing_nothing(root, tmp_path, capsys):
    """A threshold at or below the start's own IoU with the goal makes the stage's success
    meaningless: validate warns (naming the stage and both numbers) and still passes; a
    threshold above it gets no warning. Stage 1 splits: doing nothing does not split."""
    from jaxvl.cli.tasks import check_idle_success
    from jaxvl.eval.metrics import scene_iou
    from jaxvl.tasks import load_task

    t = load_task(root / "toy")
    iou0 = scene_iou(t.keyframes[0].positions(), t.keyframes[1].positions(),
                     t.sim_config().n_grid)
    assert 0.05 < iou0 < 0.95
    t.stages[1].threshold = 0.0
    t.stages[0].threshold = round(iou0 + 0.01, 2)
    assert check_idle_success(t) == []
    t.stages[0].threshold = round(iou0 - 0.01, 2)
    save_task(t, tmp_path / "idle")
    capsys.readouterr()
    assert main(["tasks", "validate", str(tmp_path / "idle")]) == 0
    out = capsys.readouterr().out
    assert (f"warn {tmp_path / 'idle'}: stage 0 succeeds without doing anything: its start "
            f"has IoU {iou0:.3f} with its goal, threshold {t.stages[0].threshold}") in out
    assert "stage 1 succeeds" not in out  # (its program gives the dough no goal: warned)


def test_validate_warns_where_the_task_leaves_its_simulator_to_defaults(root, tmp_path, capsys):
    """A task's `sim` that leaves out dt and substeps still loads (SimConfig's defaults
    fill them in), but validate says which fields and what they default to."""
    from jaxvl.cli.tasks import check_sim_recorded
    from jaxvl.tasks import load_task

    t = load_task(root / "toy")
    assert check_sim_recorded(t) == []
    t.sim = {"n_grid": t.sim["n_grid"]}
    save_task(t, tmp_path / "bare")
    capsys.readouterr()
    assert main(["tasks", "validate", "--no-programs", str(tmp_path / "bare")]) == 0
    out = capsys.readouterr().out
    assert (f"warn {tmp_path / 'bare'}: sim does not record dt, substeps: simulated with the "
            "defaults (dt = 0.0001, substeps = 20)") in out


def test_validate_warns_where_objects_overlap_and_says_2_for_no_task(root, tmp_path, capsys):
    """Two objects sharing space (a ball inside the dough) passed every task-level check
    though `scene.validate` names it; validate now warns, per key frame. A path with no
    task is "could not look" (2), as the guide says, after the other paths are checked."""
    from jaxvl import scene as S
    from jaxvl.sim.config import SimConfig
    from jaxvl.tasks import Stage, Task, sim_dict

    dough = S.box("dough", (0.5, 0.2, 0.5), (0.2, 0.08, 0.2), density=5e4)
    apart = S.sphere("ball", (0.25, 0.2, 0.25), 0.04, color="blue", density=5e4)
    inside = S.sphere("ball", (0.5, 0.2, 0.5), 0.04, color="blue", density=5e4)
    start, goal = S.Scene([dough, apart]), S.Scene([dough, inside])
    stage = Stage("Push the ball into the dough.", "stage(sample('pusher'))", "pusher", 10, 0.5)
    save_task(Task("over", "move", [start, goal], [stage], sim_dict(SimConfig.reduced())),
              tmp_path / "over")
    capsys.readouterr()
    assert main(["tasks", "validate", "--no-programs", str(tmp_path / "over")]) == 0
    out = capsys.readouterr().out
    assert f"warn {tmp_path / 'over'}: key frame 1: objects 'dough' and 'ball' overlap" in out
    assert "key frame 0:" not in out
    # It counts each object's particles that close (checked by brute force here); the last
    # key frame, only ever a goal, says that pressed objects may come that close.
    import numpy as np

    from jaxvl.scene.validate import object_spacing

    d = np.linalg.norm(dough.x[:, None] - inside.x[None], axis=-1)
    lim = 0.5 * min(object_spacing(dough.x), object_spacing(inside.x))
    n_dough, n_ball = int((d.min(1) <= lim).sum()), int((d.min(0) <= lim).sum())
    assert n_ball >= 1
    assert (f"; {n_dough} of {dough.n} and {n_ball} of {inside.n} particles that close; "
            "merge them or move them apart") in out
    assert "(the last key frame is only a goal" in out
    # The same overlap in a start frame (frame 0 of two stages) gets no such note.
    save_task(Task("over0", "move", [goal, start, start], [stage, stage],
                   sim_dict(SimConfig.reduced())), tmp_path / "over0")
    capsys.readouterr()
    assert main(["tasks", "validate", "--no-programs", str(tmp_path / "over0")]) == 0
    out = capsys.readouterr().out
    assert "key frame 0: objects 'dough' and 'ball' overlap" in out
    assert "only a goal" not in out and "key frame 1:" not in out
    assert main(["tasks", "validate", str(tmp_path / "nope"), str(root / "toy")]) == 2
    cap = capsys.readouterr()
    assert f"no task at {str(tmp_path / 'nope')!r}" in cap.err and f"ok   {root / 'toy'}" in cap.out


def test_show_finds_what_jaxvl_solve_wrote_under_runs(tmp_path, capsys, monkeypatch):
    """`jaxvl solve X` writes to runs/X/<method> from where it runs; `tasks show X` looked
    only in benchmarks/results and said "no stored results". It now lists runs/ too."""
    import json
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    summary = json.loads((repo / "benchmarks" / "results" / "solve" / "cut_half" / "ours_500it"
                          / "summary.json").read_text())
    monkeypatch.chdir(tmp_path)
    assert main(["tasks", "show", "cut_half"]) == 0
    assert "runs/cut_half" not in capsys.readouterr().out  # nothing solved here yet
    (tmp_path / "runs" / "cut_half" / "mine").mkdir(parents=True)
    (tmp_path / "runs" / "cut_half" / "mine" / "summary.json").write_text(json.dumps(summary))
    assert main(["tasks", "show", "cut_half"]) == 0
    out = capsys.readouterr().out
    assert "stored results (runs/cut_half):" in out and "ours_500it" in out
    assert any(ln.split()[:3] == ["mine", "ours", "500"] for ln in out.splitlines())


def test_validate_warns_where_a_program_term_is_always_zero(root, tmp_path, capsys):
    from jaxvl.tasks import load_task

    t = load_task(root / "toy")
    t.stages[1].program = ('ball = get("ball")\n'
                           'stage(sample("knife"), optimize(require(similar(ball, ball))))\n')
    save_task(t, tmp_path / "zero")
    capsys.readouterr()
    assert main(["tasks", "validate", str(tmp_path / "zero")]) == 0  # a warning, not a fail
    out = capsys.readouterr().out
    assert (f"warn {tmp_path / 'zero'}: stage 1: line 2:41: similar(...) compares a value "
            "with itself") in out
    assert "stage 0: line" not in out
