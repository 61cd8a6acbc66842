"""A whole task through the runner: DSL program -> sample -> Adam -> metrics -> files -> resume."""

import json

import numpy as np
import pytest
from conftest import NO_BREAK_PROGRAM

from jaxvl.cli.main import main as cli_main
from jaxvl.eval import run as run_mod
from jaxvl.eval.run import run_task
from jaxvl.solve.io import read_npz
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import Task, load_task, save_task


def cli_refuses(capsys, argv: list[str]) -> str:
    """The command line's answer to bad input: exit status 2 and its message on stderr
    (the message, not a traceback)."""
    capsys.readouterr()
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.fixture(scope="module")
def solved(tiny_push, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    task = load_task(tiny_push)
    summary = run_task(task, "ours", out, SolveConfig(iters=3, n_samples=64, progress=False))
    return out, summary


@pytest.mark.slow
def test_no_sample_tool_solves_the_program_with_a_drawn_tool(tiny_push, tmp_path, monkeypatch):
    """The paper's "- Sample" as written: a random tool at a random pose, optimising the
    stage's program compiled for that tool. Seed 5 draws the finger where the program
    samples the pusher (a box of the same size and friction, so its update is the pusher's
    and comes from the compile cache). The result names the drawn tool, reads back, and
    replays bit for bit; a drawn tool of another shape gets the program compiled for it."""
    from jaxvl.dsl import compile_program
    from jaxvl.eval.replay import replay_result
    from jaxvl.sim import get_tool
    from jaxvl.solve.stage import random_pose, random_tool, stream_key

    task = load_task(tiny_push)
    drawn = random_tool(5, "tiny_push/stage 0")
    assert drawn == "finger" != task.stages[0].tool
    scfg = SolveConfig(iters=2, n_samples=64, progress=False, seed=5)
    s = run_task(task, "no-sample-tool", tmp_path, scfg)
    st = s["stages"][0]
    assert s["config"]["solve"]["method"] == "no-sample" and st["tool"] == [drawn]
    want, _ = random_pose(get_tool(drawn), task.keyframes[0].positions(),
                          stream_key(5, "tiny_push/stage 0"), n=64)
    np.testing.assert_array_equal(np.float32(st["tool_q0"][0]), want)
    sol = read_npz(tmp_path / "stage_00" / "solution.npz")
    # the program's own terms, not the EMD-only objective
    assert {k for k in sol if k.startswith("term_0_")} == {
        "term_0_keep(touch)", "term_0_require(similar)"}
    calls = []
    monkeypatch.setattr(run_mod, "solve_stage", lambda *a, **k: calls.append(k) or 1 / 0)
    assert run_task(task, "no-sample-tool", tmp_path, scfg)["final"] == s["final"]
    assert calls == []
    rep = replay_result(task, tmp_path)
    assert rep.stages[0].tools == [drawn] and rep.reproduces(iou_tol=0.0)

    # the gripper (seed 4's draw): the program compiled for it reads its 7-entry pose
    frames = task.keyframes
    prog = compile_program(task.stages[0].program, frames[0], frames[1])
    cs = run_mod._recompile(prog, 0, frames[0], frames[1], tool=random_tool(4, "tiny_push/stage 0"))
    assert cs.tool == "gripper" and prog.stages[0].tool == "pusher"
    traj = type("T", (), {"x": np.stack([frames[0].positions()] * 5),
                          "tool_q": np.zeros((5, 6), np.float32)})
    with pytest.raises(ValueError, match="stage's tool 'gripper'"):
        cs.objective(traj)


def test_summary_and_files(solved, tiny_push):
    from jaxvl.eval.metrics import scene_iou

    out, s = solved
    st = s["stages"][0]
    task = load_task(tiny_push)
    # the stage's IoU is its final state's against the next key frame, as stored
    x_final = read_npz(out / "stage_00" / "solution.npz")["x_final"]
    assert st["tool"] == ["pusher"] and st["metrics"]["iou"] == scene_iou(
        x_final, task.keyframes[1].positions(), task.sim_config().n_grid)
    assert np.isfinite(st["best_loss"][0])
    for f in ("summary.json", "final_state.npz", "stage_00/result.json",
              "stage_00/solution.npz", "stage_00/checkpoint_0.npz"):
        assert (out / f).exists(), f
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["task"] == "tiny_push" and on_disk["machine"]["platform"] == "cpu"
    assert on_disk["machine"]["cpu"]  # the processor, whose XLA code sets the rounding
    # and each stage its own (a later run may read it back and solve the next elsewhere)
    stage_json = json.loads((out / "stage_00" / "result.json").read_text())
    assert stage_json["machine"] == on_disk["stages"][0]["machine"] == on_disk["machine"]
    code = on_disk["code"]
    assert code["version"] == __import__("jaxvl").__version__
    assert code == run_mod.CODE  # the code this process imported, not HEAD at the call
    assert code == on_disk["stages"][0]["code"] == st["code"]
    assert on_disk["final"]["success"] == st["metrics"]["success"]
    assert st["select"] == "feasible" and st["feasible"] == [None]  # no no_break to keep
    assert st["feasible_iters"] == [None]
    assert not any(k.startswith("feasible") for k in read_npz(out / "stage_00" / "solution.npz"))
    assert on_disk["stages"][0]["metrics"]["success"] == (
        st["metrics"]["iou"] >= 0.05)  # threshold of the stage
    # the trajectory keeps the tool's pose frame for frame, from the sampled pose on
    traj = read_npz(out / "stage_00" / "trajectory.npz")
    assert str(traj["tool_0"]) == "pusher" and traj["tool_q_0"].shape[0] == traj["x"].shape[0]
    np.testing.assert_allclose(traj["tool_q_0"][0], st["tool_q0"][0], atol=1e-6)


def test_finished_stage_is_not_solved_again(solved, tiny_push, monkeypatch, capsys):
    """Whether the progress bar is shown changes nothing that is solved: a result solved
    quietly is read back by a run that shows it (`jaxvl solve` without --quiet), which
    says so."""
    out, s = solved

    def boom(*a, **k):
        raise AssertionError("a finished stage was solved again")

    monkeypatch.setattr(run_mod, "solve_stage", boom)
    for progress in (False, True):
        again = run_task(load_task(tiny_push), "ours", out,
                         SolveConfig(iters=3, n_samples=64, progress=progress))
        assert again["stages"][0]["metrics"] == s["stages"][0]["metrics"]
    assert capsys.readouterr().err == f"tiny_push stage 0: solved before, read back from " \
                                      f"{out / 'stage_00'}\n"


def test_another_tasks_or_methods_results_are_never_solved_over(solved, tiny_push, tmp_path,
                                                                 monkeypatch, capsys):
    """A results directory names its task and method (summary.json); a solve of another
    task or with another method into it is refused before anything is read or written,
    from Python and from the command line (exit 2), and every file stays as it was."""
    import dataclasses

    from jaxvl.eval.run import OtherResultsError

    out, _ = solved
    before = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    def boom(*a, **k):
        raise AssertionError("solved into another task's results")

    monkeypatch.setattr(run_mod, "solve_stage", boom)
    other = dataclasses.replace(load_task(tiny_push), name="other_push")
    with pytest.raises(OtherResultsError, match="holds the results of task 'tiny_push' solved "
                                                "with 'ours'"):
        run_task(other, "ours", out, SolveConfig(iters=3, n_samples=64, progress=False))
    with pytest.raises(OtherResultsError, match="solving 'tiny_push' with 'no-optimize'"):
        run_task(load_task(tiny_push), "no-optimize", out, SolveConfig(iters=3, n_samples=64))
    save_task(other, tmp_path / "other_push")
    msg = cli_refuses(capsys, ["solve", str(tmp_path / "other_push"), "--out", str(out),
                               "--quiet"])
    assert f"OtherResultsError: {out} holds the results of task 'tiny_push'" in msg
    assert {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before


def test_a_stored_result_about_to_be_replaced_is_said_first(solved, tiny_push, tmp_path,
                                                            monkeypatch, capsys):
    """Another task of the same name (a copied folder) or an edited one: its stage keys
    differ, so the stored stage is solved again and replaced. That is said before the
    solve starts, while Ctrl-C can still keep the stored result."""
    import dataclasses
    import shutil

    out, _ = solved
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    stored = (mine / "stage_00" / "result.json").read_bytes()
    task = load_task(tiny_push)
    goal = task.keyframes[1]
    twin = dataclasses.replace(task, keyframes=[task.keyframes[0], goal.with_positions(
        goal.positions() + np.float32(0.01))])

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    monkeypatch.setattr(run_mod, "solve_stage", stop)
    capsys.readouterr()
    with pytest.raises(Stop):
        run_task(twin, "ours", mine, SolveConfig(iters=3, n_samples=64, progress=True))
    err = capsys.readouterr().err
    assert (f"tiny_push stage 0: the result stored in {mine / 'stage_00'} is solved again and "
            "will be replaced: its program, tools, start or goal changed") in err
    assert (mine / "stage_00" / "result.json").read_bytes() == stored


def test_cli_solve_prints_the_table(solved, tiny_push, capsys):
    out, _ = solved  # same config: the CLI resumes from the finished results
    rc = cli_main(["solve", str(tiny_push), "--iters", "3", "--samples", "64", "--out", str(out),
                   "--quiet", "--no-picture"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "IoU end" in text and "tiny_push" in text and "pusher" in text


def test_the_table_says_what_each_attempt_at_a_retried_stage_got():
    """grasp-on-miss keeps one of two attempts at a missed gripper stage; the table's row
    is the kept one, and a line under it says what both got and which was kept."""
    from jaxvl.cli.solve import format_summary

    def stage(k, iou, success, attempts=None, attempt=0):
        m = {"initial_iou": 0.5, "iou": iou, "success": success, "broken": None,
             "pieces": None}
        return {"stage": k, "tool": ["gripper"], "metrics": m, "best_loss": [0.1],
                "iters_run": [60], "seconds": 10.0,
                **({"attempts": attempts, "attempt": attempt} if attempts else {})}

    summary = {"task": "t", "method": "ours", "config": {"solve": {"init": "grasp-on-miss"}},
               "final": {"iou": 0.9, "success": False, "seconds": 30.0}, "stages": [
                   stage(0, 0.95, True, [{"init": "zero", "iou": 0.72, "success": False},
                                         {"init": "grasp", "iou": 0.95, "success": True}], 1),
                   stage(1, 0.6, False, [{"init": "zero", "iou": 0.6, "success": False},
                                         {"init": "grasp", "skipped": "too short"}]),
                   stage(2, 0.9, True, [{"init": "zero", "iou": 0.9, "success": True}])]}
    lines = format_summary(summary).splitlines()
    assert lines[-3:] == [
        "stage 0 attempts: zero 0.720 (miss), grasp 0.950 (pass); kept grasp",
        "stage 1 attempts: zero 0.600 (miss), grasp not used (too short); kept zero",
        "task t (ours, init grasp-on-miss): final IoU 0.900, success no, 30 s"]
    del summary["config"]
    assert format_summary(summary).endswith("task t (ours): final IoU 0.900, success no, 30 s")


@pytest.mark.slow
def test_cli_demo_solves_and_draws(tiny_push, tmp_path, capsys):
    """`jaxvl demo` (the README's main job) end to end on a small task: it solves with the
    solve command's defaults, prints the table and writes results, the picture and the
    video of the trajectory."""
    out = tmp_path / "demo"
    rc = cli_main(["demo", "--task", str(tiny_push), "--iters", "2", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "IoU end" in text and "tiny_push" in text
    s = json.loads((out / "summary.json").read_text())
    assert s["config"]["solve"]["iters"] == 2 and s["config"]["solve"]["n_samples"] == 1000
    assert (out / "final_vs_goal.png").stat().st_size > 0
    assert (out / "stage_00" / "trajectory.gif").stat().st_size > 0


def test_a_task_directory_is_no_results_directory(tiny_push, tmp_path, capsys):
    """`jaxvl solve tasks/X --out tasks/X` put final_state.npz among the key frames, and
    the task then failed validation; it is refused before anything is written."""
    import shutil

    task_dir = tmp_path / "task"
    shutil.copytree(tiny_push, task_dir)
    before = sorted(p.name for p in task_dir.iterdir())
    err = cli_refuses(capsys, ["solve", str(task_dir), "--iters", "1", "--out", str(task_dir)])
    assert "is a task directory (it holds task.json)" in err
    assert sorted(p.name for p in task_dir.iterdir()) == before


def test_demo_refusals_name_the_demo(tiny_push, tmp_path, capsys):
    """`jaxvl demo` runs the solve command; its refusals name the command the user typed
    (they said "jaxvl solve:"), before anything is solved or written."""
    out = tmp_path / "demo"
    err = cli_refuses(capsys, ["demo", "--task", str(tiny_push), "--iters", "0",
                               "--out", str(out)])
    assert err.startswith("jaxvl demo: ") and "--iters" in err and "jaxvl solve" not in err
    assert not out.exists()


def test_bad_stage_and_method_are_clear_errors(tiny_push, capsys):
    task = load_task(tiny_push)
    with pytest.raises(ValueError, match="stages 0..0"):
        run_task(task, "ours", None, stages=[3])
    with pytest.raises(ValueError, match="method 'magic' is unknown"):
        run_task(task, "magic", None)
    assert "no task at" in cli_refuses(capsys, ["solve", "no/such/task"])


def test_corrupt_task_file_is_a_message_not_a_traceback(tiny_push, tmp_path, capsys,
                                                        monkeypatch):
    """The command line prints what is wrong and where (exit 2); the error is still
    raised whole for JAXVL_TRACEBACK=1, and from the Python API."""
    import shutil

    from jaxvl.tasks.format import TaskFormatError

    bad = shutil.copytree(tiny_push, tmp_path / "bad")
    text = (bad / "task.json").read_text()
    (bad / "task.json").write_text(text[: len(text) // 2])
    assert cli_main(["solve", str(bad), "--iters", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxvl solve: TaskFormatError: ") and "task.json" in err
    assert "invalid JSON" in err and "Traceback" not in err
    monkeypatch.setenv("JAXVL_TRACEBACK", "1")
    with pytest.raises(TaskFormatError, match="invalid JSON"):
        cli_main(["solve", str(bad), "--iters", "1"])


@pytest.mark.parametrize("threshold, iters_run, stopped", [(0.05, 3, True), (1.01, 9, False)])
def test_max_iters_goes_on_until_the_key_frame_is_reached(tiny_push, tmp_path, threshold,
                                                          iters_run, stopped):
    """With max_iters the stage's own success test decides: a stage whose threshold its
    first `iters` already meet stops there; one that cannot be met (IoU > 1) runs all of
    max_iters. The config records the budget, so a plain run's results are not reused."""
    import dataclasses

    task = load_task(tiny_push)
    task = dataclasses.replace(task, stages=[dataclasses.replace(task.stages[0],
                                                                 threshold=threshold)])
    scfg = SolveConfig(iters=3, n_samples=64, progress=False, max_iters=9, check_every=3)
    s = run_task(task, "ours", tmp_path / "o", scfg)
    st = s["stages"][0]
    assert st["iters_run"] == [iters_run] and st["stopped"] == [stopped]
    assert st["metrics"]["success"] == stopped
    assert s["config"]["solve"]["max_iters"] == 9
    sol = read_npz(tmp_path / "o" / "stage_00" / "solution.npz")
    assert sol["losses_0"].shape == (iters_run,)
    # The default budget is not recorded, so results stored before max_iters existed
    # keep their config hash.
    assert "max_iters" not in run_mod.solve_record(SolveConfig(iters=3))
    # what the stop test sees is recorded (version 1 saw less: its results are redone)
    from jaxvl.solve.optimize import STOP_VERSION

    assert s["config"]["solve"]["stop_version"] == STOP_VERSION == 2
    assert "stop_version" not in run_mod.solve_record(SolveConfig(iters=3))
    if stopped:  # a stage that passes at `iters` ends as the plain `iters` run, to the bit,
        # so the next stage starts from the same scene
        run_task(task, "ours", tmp_path / "p", SolveConfig(iters=3, n_samples=64,
                                                          progress=False))
        plain = read_npz(tmp_path / "p" / "stage_00" / "solution.npz")
        for k in ("actions_0", "x_final", "losses_0"):
            np.testing.assert_array_equal(sol[k], plain[k])


def test_settings_that_change_nothing_solved_do_not_change_the_key():
    """A result is keyed by what was solved: the progress bar, the probes' length with one
    start, CPDeform's rounds for ours and the check interval without early stopping are
    left out of it; each keys the result where the run uses it."""
    rec = run_mod.solve_record
    base = rec(SolveConfig(iters=5))
    assert base["progress"] is False  # as every stored benchmark result has it
    for unused in ({"progress": True}, {"probe_iters": 3}, {"cpdeform_rounds": 5},
                   {"check_every": 7}):
        assert rec(SolveConfig(iters=5, **unused)) == base, unused
    assert rec(SolveConfig(iters=5, starts=2, probe_iters=3)) != rec(
        SolveConfig(iters=5, starts=2))
    assert rec(SolveConfig(iters=5, method="cpdeform", cpdeform_rounds=5)) != rec(
        SolveConfig(iters=5, method="cpdeform"))
    assert rec(SolveConfig(iters=5, max_iters=9, check_every=7)) != rec(
        SolveConfig(iters=5, max_iters=9))


def test_patience_restarts_are_recorded_and_keyed(tiny_push, tmp_path, capsys):
    """A run with plateau restarts records them and its settings; the constant step's
    record has neither, so results stored before restarts existed keep their keys."""
    rc = cli_main(["solve", str(tiny_push), "--iters", "8", "--samples", "64", "--patience",
                   "2", "--out", str(tmp_path / "o"), "--quiet", "--no-picture"])
    assert rc == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    rec = s["config"]["solve"]
    assert rec["patience"] == 2 and rec["plateau"] == {"decay": 0.5, "min_lr": 1e-3}
    st = s["stages"][0]
    losses = read_npz(tmp_path / "o" / "stage_00" / "solution.npz")["losses_0"]
    # The restarts recorded are the ones the rule gives on the recorded loss curve (here,
    # measured: one, at iteration 5 of a nearly flat curve), and each evaluates the best
    # actions so far again.
    want, best, since, lr = [], np.inf, 0, 0.02
    for it, v in enumerate(losses):
        if v < best:
            best, since = v, it
        if it - since >= 2 and lr / 2 >= 1e-3 and it + 1 < len(losses):
            want.append(it + 1)
            since, lr = it + 1, lr / 2
    assert st["restarts"] == [want]
    for i in want:
        assert losses[i] == pytest.approx(np.nanmin(losses[:i]), rel=1e-5)
    plain = run_mod.solve_record(SolveConfig(iters=8))
    assert "patience" not in plain and "plateau" not in plain
    assert "--patience must be >= 1" in cli_refuses(capsys, ["solve", str(tiny_push),
                                                           "--patience", "0"])


def test_hinge_width_reaches_the_compiled_program_and_keys_only_where_set(tiny_push, capsys):
    """SolveConfig.hinge_width is what the runner compiles the stage's program with, and
    only a width other than 0 is recorded (so the stored results keep their keys)."""
    import dataclasses

    import jax.numpy as jnp

    from jaxvl.sim import Trajectory

    task = load_task(tiny_push)
    # x(com(c)) is about 0.45 (the cube's sampled particles), over 0.4 by z ~ 0.05: relu z,
    # Huber at width 0.5 z^2 / 1, each times the temporal weight 20.
    st = dataclasses.replace(task.stages[0], program=(
        "c = get('red cube')\nstage(sample('pusher'), optimize(require(x(com(c)) < 0.4)))"))
    x = task.keyframes[0].positions()
    traj = Trajectory(x=jnp.asarray(x)[None], tool_q=jnp.zeros((1, 6), jnp.float32))
    z = float(np.mean(x[:, 0], dtype=np.float64)) - 0.4
    assert 0.04 < z < 0.06
    for width, want in ((0.0, 20 * z), (0.5, 20 * z * z)):
        prog = run_mod._compile(st, task.keyframes[0], task.keyframes[1],
                                SolveConfig(hinge_width=width))
        loss, _ = prog.stages[0].objective(traj)
        assert float(loss) == pytest.approx(want, rel=1e-4), width
    assert "hinge_width" not in run_mod.solve_record(SolveConfig())
    assert run_mod.solve_record(SolveConfig(hinge_width=0.02))["hinge_width"] == 0.02
    with pytest.raises(ValueError, match="hinge_width"):
        SolveConfig(hinge_width=-1.0)
    assert "--hinge-width must be a length >= 0" in cli_refuses(  # the option, not the field
        capsys, ["solve", str(tiny_push), "--hinge-width", "-0.1"])


def test_the_lr_schedule_reaches_each_stage_optimiser_and_keys_only_where_set(
        tiny_push, tmp_path, monkeypatch, capsys):
    """`jaxvl solve --lr-schedule cosine` is the schedule each stage's Adam runs with
    (its steps fall from lr to min_lr over the stage's iterations), it is recorded with its
    last step, and the constant step's record has neither, so stored results keep their
    keys."""
    from jaxvl.solve import stage as stage_mod

    seen = []
    real = stage_mod.optimize_actions

    def spy(loss_fn, horizon, action_dim, cfg, **kw):
        r = real(loss_fn, horizon, action_dim, cfg, **kw)
        seen.append((cfg.schedule, r.lrs))
        return r

    monkeypatch.setattr(stage_mod, "optimize_actions", spy)
    rc = cli_main(["solve", str(tiny_push), "--iters", "3", "--samples", "64",
                   "--lr-schedule", "cosine", "--out", str(tmp_path / "o"), "--quiet",
                   "--no-picture"])
    assert rc == 0
    (schedule, lrs), = seen
    assert schedule == "cosine"
    np.testing.assert_allclose(lrs, [0.02, (0.02 + 1e-3) / 2, 1e-3], rtol=1e-12)
    rec = json.loads((tmp_path / "o" / "summary.json").read_text())["config"]["solve"]
    assert rec["lr_schedule"] == "cosine" and rec["schedule_min_lr"] == 1e-3
    # and `bench_solve.py --verify`'s check rebuilds the config from that record
    assert run_mod.check_stored(load_task(tiny_push), tmp_path / "o") is None
    plain = run_mod.solve_record(SolveConfig(iters=3))
    assert "lr_schedule" not in plain and "schedule_min_lr" not in plain
    assert run_mod.solve_record(SolveConfig(iters=3, lr_schedule="cosine")) != plain
    with pytest.raises(ValueError, match="lr_schedule 'linear' is unknown"):
        SolveConfig(lr_schedule="linear")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # argparse's refusal names the choices
        cli_main(["solve", str(tiny_push), "--lr-schedule", "linear"])
    assert e.value.code == 2
    assert "invalid choice: 'linear' (choose from 'constant', 'cosine')" in capsys.readouterr().err


def test_max_iters_below_iters_is_a_clear_error(tiny_push, capsys):
    with pytest.raises(ValueError, match="max_iters"):
        SolveConfig(iters=10, max_iters=5)
    assert "--max-iters (5) must be >= --iters (10)" in cli_refuses(
        capsys, ["solve", str(tiny_push), "--iters", "10", "--max-iters", "5"])


def test_reuse_only_names_a_stage_its_edited_program_would_solve_again(solved, tiny_push):
    """reuse_only solves nothing: a stored result of the same task and config is read back
    whole; after an edit of the program the stage is named, and nothing is written."""
    import dataclasses

    from jaxvl.eval.run import StaleResultError

    out, s = solved
    scfg = SolveConfig(iters=3, n_samples=64, progress=False)
    again = run_task(load_task(tiny_push), "ours", out, scfg, reuse_only=True)
    assert again["final"]["iou"] == s["final"]["iou"]
    task = load_task(tiny_push)
    edited = dataclasses.replace(task, stages=[dataclasses.replace(
        task.stages[0], program=task.stages[0].program.replace("end=0.5", "end=0.6"))])
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()}
    with pytest.raises(StaleResultError, match="stage 0 would be solved again: its program"):
        run_task(edited, "ours", out, scfg, reuse_only=True)
    with pytest.raises(StaleResultError, match="another config"):
        run_task(task, "ours", out, SolveConfig(iters=4, n_samples=64, progress=False),
                 reuse_only=True)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*") if p.is_file()} == before


def test_a_last_stage_without_its_solution_file_is_still_reused(solved, tiny_push, tmp_path,
                                                                monkeypatch):
    """The last stage's final state has no later stage to start: a result stored without
    solution.npz (as before 2026-12-17) is read back from result.json, by --verify and by a
    run, which solves nothing and writes no final state it does not have."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(solved[0], out)
    (out / "stage_00" / "solution.npz").unlink()
    (out / "final_state.npz").unlink()
    scfg = SolveConfig(iters=3, n_samples=64, progress=False)
    again = run_task(load_task(tiny_push), "ours", out, scfg, reuse_only=True)
    assert again["final"]["iou"] == solved[1]["final"]["iou"]

    def boom(*a, **k):
        raise AssertionError("a stored last stage was solved again")

    monkeypatch.setattr(run_mod, "solve_stage", boom)
    run_task(load_task(tiny_push), "ours", out, scfg)
    assert not (out / "final_state.npz").exists()


def test_reading_a_result_back_keeps_its_machine_and_time(solved, tiny_push, tmp_path):
    """A call that solves nothing reports the stored machine and time and leaves
    summary.json as it is (it once wrote its own machine and its own 0 s over them, and
    later the stages' summed time and a "code": null over an older result's record);
    without a summary.json it writes one with the stages' own time."""
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(solved[0], out)
    s = json.loads((out / "summary.json").read_text())
    st = s["stages"][0]
    assert s["final"]["seconds"] == pytest.approx(st["wall_s"]) and st["wall_s"] >= st["seconds"]
    s["machine"]["cpu"] = "the processor that solved it"
    s["code"]["commit"] = "the commit that solved it"
    s["final"]["seconds"] = 1234.5  # as an older version measured it
    text = json.dumps(s)
    (out / "summary.json").write_text(text)
    scfg = SolveConfig(iters=3, n_samples=64, progress=False)
    again = run_task(load_task(tiny_push), "ours", out, scfg)
    assert (out / "summary.json").read_text() == text
    assert again["machine"]["cpu"] == "the processor that solved it"
    assert again["code"]["commit"] == "the commit that solved it"
    assert again["final"]["seconds"] == 1234.5
    (out / "summary.json").unlink()
    again = run_task(load_task(tiny_push), "ours", out, scfg)
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["final"]["seconds"] == again["final"]["seconds"] == pytest.approx(st["wall_s"])
    assert on_disk["final"]["iou"] == s["final"]["iou"]


def test_code_info_names_this_checkout_and_its_edits(tmp_path, monkeypatch):
    """In a git checkout the record is HEAD and whether the package's tracked sources
    differ from it; without git (a wheel, or git missing) both are None, not an error."""
    import subprocess
    from pathlib import Path

    import jaxvl

    src = Path(jaxvl.__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(src), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        head = None
    info = run_mod.code_info()
    assert info["commit"] == head
    if head is not None:
        dirty = subprocess.run(["git", "-C", str(src), "diff", "--quiet", "HEAD", "--", "."],
                               check=False)
        assert info["dirty"] is (dirty.returncode != 0)

    def no_git(*a, **k):
        raise FileNotFoundError("git")

    monkeypatch.setattr(run_mod.subprocess, "run", no_git)
    assert run_mod.code_info() == {"version": jaxvl.__version__, "commit": None, "dirty": None}


@pytest.mark.slow
def test_no_break_results_record_their_ranking_and_loss_ranked_ones_are_named(tiny_push,
                                                                              tmp_path):
    """A program with a no_break is solved with the feasible-first ranking, and its result
    says so; a stored result ranked by loss alone (no "select") whose object broke is one
    that ranking may change, so reuse_only names it; one that stayed whole is read back."""
    import dataclasses

    from jaxvl.eval.run import StaleResultError, stale_selection

    task = load_task(tiny_push)
    whole = dataclasses.replace(task, stages=[dataclasses.replace(
        task.stages[0], program=NO_BREAK_PROGRAM)])
    scfg = SolveConfig(iters=3, n_samples=64, progress=False)
    st = run_task(whole, "ours", tmp_path, scfg)["stages"][0]
    assert st["select"] == "feasible" and st["feasible"] == [True]  # a pushed cube stays whole
    # every iterate (3 iterations) kept it whole, and the curve is in solution.npz
    assert st["feasible_iters"] == [3]
    np.testing.assert_array_equal(read_npz(tmp_path / "stage_00" / "solution.npz")["feasible_0"],
                                  np.ones(3))
    res = tmp_path / "stage_00" / "result.json"
    old = json.loads(res.read_text())
    del old["select"]
    for broken, stale in ((True, True), (False, False)):
        old["metrics"]["broken"] = broken
        res.write_text(json.dumps(old))
        if stale:
            with pytest.raises(StaleResultError, match="ranked by loss alone and its object broke"):
                run_task(whole, "ours", tmp_path, scfg, reuse_only=True)
        else:
            assert run_task(whole, "ours", tmp_path, scfg, reuse_only=True)["final"]["iou"] \
                == st["metrics"]["iou"]
    # Restarts or early stopping follow the best so far, which the ranking can change.
    assert "another path" in stale_selection(old, whole.stages[0], "ours",
                                             SolveConfig(patience=5))
    # Nothing to keep whole, the EMD-only methods, or the original's ranking: no change.
    assert stale_selection(old, task.stages[0], "ours", scfg) is None
    assert stale_selection(old, whole.stages[0], "no-optimize", scfg) is None
    assert stale_selection(old, whole.stages[0], "ours", SolveConfig(select="loss")) is None
    with pytest.raises(ValueError, match="select 'best' is unknown"):
        SolveConfig(select="best")


OWN_PROGRAM = NO_BREAK_PROGRAM  # the no-break test's: one compiled update for both


@pytest.mark.slow
def test_cli_solve_with_a_program_of_ones_own(tiny_push, tmp_path, monkeypatch, capsys):
    """`jaxvl solve TASK --program TEXT` solves the stage with that program, not the
    reference: the result records the program it was solved with, in its own directory
    (named by the program's hash), so the reference solve's results are left alone."""
    import hashlib

    monkeypatch.chdir(tmp_path)
    rc = cli_main(["solve", str(tiny_push), "--program", OWN_PROGRAM, "--iters", "2",
                   "--samples", "64", "--quiet", "--no-picture"])
    assert rc == 0
    digest = hashlib.sha256(OWN_PROGRAM.encode()).hexdigest()[:8]
    out = tmp_path / "runs" / "tiny_push" / f"ours_program-{digest}"
    assert f"results in {out.relative_to(tmp_path)}" in capsys.readouterr().out
    result = json.loads((out / "stage_00" / "result.json").read_text())
    assert result["program"] == OWN_PROGRAM
    # it was solved with that program: its loss has a no_break term, which the reference's
    # two terms (touch, similar) lack
    terms = [k for k in read_npz(out / "stage_00" / "solution.npz") if k.startswith("term_0_")]
    assert len(terms) == 3 and any("no_break" in t for t in terms), terms
    assert sorted(p.name for p in (tmp_path / "runs" / "tiny_push").iterdir()) == [out.name]
    # from a file, the same program: the same directory, resumed (nothing solved again)
    (tmp_path / "p.dsl").write_text(OWN_PROGRAM)
    monkeypatch.setattr(run_mod, "solve_stage", lambda *a, **k: 1 / 0)
    assert cli_main(["solve", str(tiny_push), "--program", "p.dsl", "--iters", "2",
                     "--samples", "64", "--quiet", "--no-picture"]) == 0


def test_cli_solve_refuses_a_program_that_does_not_check(tiny_push, tmp_path, monkeypatch,
                                                          capsys):
    """A program with an unknown object is refused before anything is solved or written,
    with the checker's position; a multi-stage task needs --stage with --program."""
    from jaxvl.cli.solve import with_program

    monkeypatch.chdir(tmp_path)
    bad = OWN_PROGRAM.replace("goal('red cube')", "goal('teapot')")
    msg = cli_refuses(capsys, ["solve", str(tiny_push), "--program", bad, "--quiet"])
    assert "does not check" in msg and "<argument>:4:" in msg and "teapot" in msg  # its line
    assert not (tmp_path / "runs").exists()
    assert "cannot read missing.dsl" in cli_refuses(
        capsys, ["solve", str(tiny_push), "--program", "missing.dsl"])
    t = load_task(tiny_push)
    two = Task(name="two", category="move", keyframes=t.keyframes + [t.keyframes[-1]],
               stages=t.stages * 2, sim=t.sim)
    with pytest.raises(SystemExit, match="has 2 stages: say which with --stage K"):
        with_program(two, OWN_PROGRAM, None)
    with pytest.raises(SystemExit, match="--stage 2: task 'two' has stages 0..1"):
        with_program(two, OWN_PROGRAM, 2)
    # without --program too, a stage out of range ends before anything is solved or written
    assert "--stage 1: task 'tiny_push' has one stage, 0" in cli_refuses(
        capsys, ["solve", str(tiny_push), "--stage", "1", "--quiet", "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()
    task, k, _ = with_program(two, OWN_PROGRAM, 1)
    assert k == 1 and task.stages[1].program == OWN_PROGRAM
    assert task.stages[0].program == t.stages[0].program
    # a warm start the method does not take would store the zeros solve under another key
    msg = cli_refuses(capsys, ["solve", str(tiny_push), "--method", "cpdeform", "--init",
                               "grasp", "--quiet", "--out", str(tmp_path / "r")])
    assert msg.startswith("jaxvl solve: --init grasp does not apply to --method cpdeform: "
                          "cpdeform does not start at the program's sampled pose")
    assert "--method final-only: only ours and no-optimize solve a missed stage again" in \
        cli_refuses(capsys, ["solve", str(tiny_push), "--method", "final-only", "--init",
                             "grasp-on-miss", "--quiet", "--out", str(tmp_path / "r")])
    assert not (tmp_path / "r").exists()


def test_cli_says_which_path_it_cannot_use(tiny_push, tmp_path, capsys, monkeypatch):
    """An output folder that cannot be made (here: under a file) ends with the path and the
    system's reason, exit 2; JAXVL_TRACEBACK=1 keeps the whole error."""
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    args = ["solve", str(tiny_push), "--iters", "1", "--samples", "8", "--quiet",
            "--out", str(blocker / "results")]
    assert cli_main(args) == 2
    err = capsys.readouterr().err
    assert f"jaxvl solve: cannot use '{blocker / 'results'}" in err and "Not a directory" in err
    monkeypatch.setenv("JAXVL_TRACEBACK", "1")
    with pytest.raises(NotADirectoryError):
        cli_main(args)


def test_cli_checks_every_program_before_it_solves_anything(tiny_push, tmp_path, capsys):
    """A program that does not check against its key frames ends `jaxvl solve` at once,
    naming the stage and the task file, with nothing written: on a multi-stage task a bad
    late program would otherwise surface only after the earlier stages were solved."""
    import dataclasses

    t = load_task(tiny_push)
    bad = t.stages[0].program.replace("get('red cube')", "get('green cube')")
    two = Task(name="two", category="move", keyframes=t.keyframes + [t.keyframes[-1]],
               stages=[t.stages[0], dataclasses.replace(t.stages[0], program=bad)], sim=t.sim)
    path = save_task(two, tmp_path / "two")
    out = tmp_path / "r"
    msg = cli_refuses(capsys, ["solve", str(path), "--iters", "1", "--quiet", "--out", str(out)])
    assert msg.startswith("jaxvl solve: the program of stage 1 does not check:\nline 2:9: "
                          "unknown_object")
    assert "green cube" in msg and str(path / "task.json") in msg
    assert not out.exists()


def test_cli_video_draws_each_stage_with_its_tool(solved, tmp_path, tiny_push, capsys):
    """`--video` writes every stage's trajectory.gif, one frame per simulated step, with the
    tool in it (read back from the stored trajectory here: the stage is not solved again)."""
    import shutil

    import imageio.v3 as iio

    out = shutil.copytree(solved[0], tmp_path / "r")
    assert cli_main(["solve", str(tiny_push), "--iters", "3", "--samples", "64", "--quiet",
                     "--no-picture", "--video", "--out", str(out)]) == 0
    gif = out / "stage_00" / "trajectory.gif"
    assert f"video: {gif}" in capsys.readouterr().out
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == read_npz(out / "stage_00" / "trajectory.npz")["x"].shape[0] == 5
    from jaxvl.viz.results import _trajectory_title

    assert _trajectory_title(out / "stage_00" / "trajectory.npz") == "tiny_push stage 0 (ours)"
    assert _trajectory_title(tmp_path / "loose.npz") == "loose"


def test_a_resumed_stage_counts_the_time_its_earlier_calls_spent(solved, tiny_push, tmp_path):
    """A stage resumed from its checkpoint reports in `wall_s` (and so in the summary's
    seconds, which the bench's time-left estimate reads) the optimisation time of the
    calls before, as `seconds` does; it used to count only the last call."""
    import shutil

    from jaxvl.solve.io import atomic_write_npz

    out = tmp_path / "resumed"
    shutil.copytree(solved[0], out)
    for f in ("stage_00/result.json", "stage_00/solution.npz", "summary.json"):
        (out / f).unlink()  # killed after its last checkpoint, before its result
    ck = read_npz(out / "stage_00" / "checkpoint_0.npz")
    assert int(ck["iteration"]) == 3 and bool(ck["final_checked"])  # the whole run is in it
    ck["seconds"] = np.float64(500.0)  # as if the first call had optimised for 500 s
    atomic_write_npz(out / "stage_00" / "checkpoint_0.npz", **ck)
    s = run_task(load_task(tiny_push), "ours", out, SolveConfig(iters=3, n_samples=64,
                                                                  progress=False))
    st = s["stages"][0]
    assert st["seconds"] == pytest.approx(500.0, abs=1.0)  # no iteration ran again
    # this call's own time (sampling, the final rollout, metrics) on top of the 500 s
    assert 500.0 < st["wall_s"] < 500.0 + 120.0
    assert s["final"]["seconds"] == pytest.approx(st["wall_s"])


def test_the_checkpoint_interval_is_the_users_and_no_part_of_the_key(tiny_push, tmp_path,
                                                                      monkeypatch, capsys):
    """`--checkpoint-every N` (SolveConfig.checkpoint_every) sets how often a stage writes
    its checkpoint; it changes nothing solved, so results keyed without it are reused."""
    from jaxvl.eval.run import solve_record
    from jaxvl.solve import optimize as opt_mod

    assert solve_record(SolveConfig(checkpoint_every=1)) == solve_record(SolveConfig())
    written = []
    real = opt_mod.atomic_write_npz

    def spy(path, **arrays):
        written.append(int(arrays["iteration"]))
        return real(path, **arrays)

    monkeypatch.setattr(opt_mod, "atomic_write_npz", spy)
    task = load_task(tiny_push)
    # 25: only the run's end, of 3; the end is written twice, the second time once its
    # best actions have been evaluated (final_checked)
    for every, want in ((1, [1, 2, 3, 3]), (25, [3, 3])):
        written.clear()
        run_task(task, "ours", tmp_path / f"every{every}",
                 SolveConfig(iters=3, n_samples=64, progress=False, checkpoint_every=every))
        assert written == want, every
    # a stored result solved with another interval is the same result: read back, not solved
    written.clear()
    run_task(task, "ours", tmp_path / "every1", SolveConfig(iters=3, n_samples=64,
                                                            progress=False), reuse_only=True)
    assert written == []
    err = cli_refuses(capsys, ["solve", str(tiny_push), "--checkpoint-every", "0",
                               "--out", str(tmp_path / "x")])
    assert "--checkpoint-every must be >= 1, got 0" in err


@pytest.mark.slow
def test_a_solve_sent_sigterm_stops_after_its_iteration_with_a_checkpoint(tiny_push, tmp_path):
    """`kill`, a scheduler's time limit or `docker stop` (SIGTERM): `jaxvl solve` lets the
    iteration in progress end, saves that iteration's checkpoint and exits 143 (128 +
    SIGTERM), so the run that resumes from it loses none of the iterations since the
    last periodic checkpoint. Before, SIGTERM's default ended it at once."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    out = tmp_path / "r"
    cmd = [sys.executable, "-m", "jaxvl", "solve", str(tiny_push), "--iters", "20000",
           "--samples", "64", "--no-picture", "--quiet", "--out", str(out)]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "JAX_PLATFORMS": "cpu"})
    try:
        deadline = time.monotonic() + 300
        while not list(out.glob("stage_00/checkpoint*.npz")):  # the first periodic one
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        err = proc.communicate(timeout=120)[1]
    finally:
        proc.kill()
    assert proc.returncode == 143, err[-3000:]
    m = re.search(r"interrupted after iteration (\d+); its checkpoint (\S+) is saved", err)
    assert m, err[-3000:]
    assert Path(m[2]).parent == out / "stage_00"
    assert int(read_npz(m[2])["iteration"]) == int(m[1]) >= 25
    assert "SIGTERM: stopping after this iteration with a checkpoint" in err
