"""Multi-stage solving: stages chain through their final states; the 'single' baseline."""

import json
import shutil

import numpy as np
import pytest
from conftest import NO_BREAK_PROGRAM
from conftest import PRESS_PROGRAM as PRESS

from jaxvl.eval.run import run_task
from jaxvl.solve.io import result_processor, stage_processors
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import load_task


@pytest.fixture(scope="module")
def task(push_press):
    """conftest's two-stage task: tiny_push, then a board press. Its first stage is the one
    other files solve too, so the compile cache serves its program."""
    return load_task(push_press)


SCFG = SolveConfig(iters=2, n_samples=64, progress=False)  # tiny_push's samples


@pytest.fixture(scope="module")
def solved(push_press_ours):
    """The two-stage task solved once (conftest, shared with the replay tests): (results
    directory, summary, the start state each stage's solve was given). Tests copy the
    directory before changing it."""
    return push_press_ours


@pytest.mark.slow
def test_stages_chain_through_final_states(task, solved, tmp_path):
    from jaxvl.eval.run import StaleResultError

    solved_dir, s, starts = solved
    shutil.copytree(solved_dir, tmp_path, dirs_exist_ok=True)
    assert len(starts) == 2
    assert [st["tool"] for st in s["stages"]] == [["pusher"], ["board"]]
    # the board's approach comes down from above its own sampled pose, not from where the
    # pusher was: a pose of another tool is not this one's (checked there, the board met
    # the particles the pusher had touched, and the approach was reported as colliding)
    board = s["stages"][1]
    assert len(board["approach"][0]) == 2
    np.testing.assert_array_equal(board["approach"][0][-1], board["tool_q0"][0])
    assert board["approach"][0][0][1] > board["tool_q0"][0][1]  # from above it
    np.testing.assert_array_equal(starts[0], task.keyframes[0].positions())
    final0 = np.load(tmp_path / "stage_00" / "solution.npz")["x_final"]
    np.testing.assert_array_equal(starts[1], final0)  # stage 1 starts where stage 0 ended
    assert not np.array_equal(final0, starts[0])  # ... which is not where it began
    assert s["final"]["success"] == all(st["metrics"]["success"] for st in s["stages"])
    # Stage k is judged against key frame k + 1, from its own start: recomputed here from
    # the stored final states and the task's frames.
    from jaxvl.eval.metrics import scene_iou

    n_grid = task.sim_config().n_grid
    for k, st in enumerate(s["stages"]):
        x_k = np.load(tmp_path / f"stage_{k:02d}" / "solution.npz")["x_final"]
        goal = task.keyframes[k + 1].positions()
        assert st["metrics"]["iou"] == scene_iou(x_k, goal, n_grid)
        assert st["metrics"]["initial_iou"] == scene_iou(starts[k], goal, n_grid)
        assert st["metrics"]["success"] == (st["metrics"]["iou"] >= task.stages[k].threshold)
    # the two goals differ, so a stage judged against the other frame would show
    assert scene_iou(final0, task.keyframes[1].positions(), n_grid) != scene_iou(
        final0, task.keyframes[2].positions(), n_grid)

    # Without stage 0's solution.npz, stage 1 has no start state: the stored result is
    # named, not read back; without only the last stage's, it is read back.
    no_first, no_last = tmp_path.parent / "no_first", tmp_path.parent / "no_last"
    shutil.copytree(tmp_path, no_first)
    shutil.copytree(tmp_path, no_last)
    (no_first / "stage_00" / "solution.npz").unlink()
    (no_last / "stage_01" / "solution.npz").unlink()
    with pytest.raises(StaleResultError, match="stage 0 would be solved again: its result.json "
                                               "is there but not its solution.npz"):
        run_task(task, "ours", no_first, SCFG, reuse_only=True)
    assert run_task(task, "ours", no_last, SCFG, reuse_only=True)["final"] == s["final"]


@pytest.mark.slow
def test_single_baseline_uses_only_the_final_goal(task, tmp_path):
    s = run_task(task, "single", None, SolveConfig(iters=2, n_samples=32, progress=False))
    assert len(s["stages"]) == 1  # one optimisation over the summed horizon
    assert s["config"]["method"] == "single"
    # The metrics of 'single' are against the last key frame, from the first.
    from jaxvl.eval.metrics import scene_iou

    n_grid = task.sim_config().n_grid
    last, first = task.keyframes[-1].positions(), task.keyframes[0].positions()
    assert s["stages"][0]["metrics"]["initial_iou"] == scene_iou(first, last, n_grid)
    assert s["stages"][0]["metrics"]["initial_iou"] != scene_iou(
        first, task.keyframes[1].positions(), n_grid)  # the middle frame would show


@pytest.mark.slow
def test_an_edited_program_re_solves_its_stage_and_every_later_one(task, solved, tmp_path,
                                                                    monkeypatch):
    # A finished stage is reused only for the same config, program, start state and goal.
    # Editing stage 0's program must re-solve stage 0, and stage 1 too (its start state
    # is stage 0's new result); editing only stage 1 must re-solve only stage 1; an
    # unchanged task re-solves nothing. Checkpoints of the old problem are dropped.
    import dataclasses

    from jaxvl.eval import run as run_mod

    shutil.copytree(solved[0], tmp_path, dirs_exist_ok=True)
    solved = []
    real = run_mod.solve_stage

    def spy(*a, label="", **k):
        solved.append(label)
        sol = real(*a, label=label, **k)
        if label.endswith("stage 0"):  # a re-solved stage 0 that came out differently
            sol = dataclasses.replace(sol, x_final=sol.x_final + np.float32(1e-3))
        return sol

    monkeypatch.setattr(run_mod, "solve_stage", spy)
    run_task(task, "ours", tmp_path, SCFG)
    assert solved == []

    def edit(t, k, prog):
        stages = list(t.stages)
        stages[k] = dataclasses.replace(stages[k], program=prog)
        return dataclasses.replace(t, stages=stages)

    # the push with a no_break kept (conftest's program of it, which test_solve_task solves
    # too; a bit-identical final state of stage 0 would rightly leave stage 1's key as it
    # was, so the spy shifts it: stage 1 must see the change)
    push2 = NO_BREAK_PROGRAM
    assert push2 != task.stages[0].program
    old_ck = tmp_path / "stage_00" / "checkpoint_0.npz"
    mtime = old_ck.stat().st_mtime_ns
    s = run_task(edit(task, 0, push2), "ours", tmp_path, SCFG)
    assert solved == ["push_press stage 0", "push_press stage 1"]
    assert old_ck.stat().st_mtime_ns != mtime  # rewritten by the new solve, not resumed
    keys = [st["stage_key"] for st in s["stages"]]

    solved.clear()
    press2 = PRESS.replace("keep(touch(c)), ", "")
    assert press2 != PRESS
    # stage 0 as if solved on another processor: the chain is then of two, and says so
    r0 = tmp_path / "stage_00" / "result.json"
    rec = json.loads(r0.read_text())
    here = rec["machine"]["cpu"]
    r0.write_text(json.dumps({**rec, "machine": {**rec["machine"], "cpu": "another cpu"}}))
    s2 = run_task(edit(edit(task, 0, push2), 1, press2), "ours", tmp_path, SCFG)
    assert solved == ["push_press stage 1"]
    assert s2["stages"][0]["stage_key"] == keys[0] and s2["stages"][1]["stage_key"] != keys[1]
    # stage 0 read back still tells the stage after it which tool it left (the pusher),
    # so the board's approach starts above its own pose here too
    board = s2["stages"][1]
    assert len(board["approach"][0]) == 2
    assert stage_processors(s2) == ["another cpu", here] and s2["machine"]["cpu"] == here
    assert result_processor(s2) == f"another cpu for stage 1; {here} for stage 2"


@pytest.mark.slow
def test_a_reworded_stage_is_read_back_and_a_version_1_key_still_answers(task, solved,
                                                                         tmp_path):
    """The stage key holds the program's canonical form and not the instruction: a program
    laid out anew, with a comment and other quotes, and an instruction in other words read
    the stored result back (version 1 keyed the raw text, so such edits solved it again).
    A result stored with a version 1 key (every one before 2026-12-21) still answers its
    unchanged stage, and a checkpoint under it is kept for the resumed solve."""
    import dataclasses
    import json

    from jaxvl.eval.run import StaleResultError, _stale_checkpoints, stage_key, stage_key_v1

    solved_dir, s, _ = solved
    shutil.copytree(solved_dir, tmp_path, dirs_exist_ok=True)

    def reword(st):
        prog = "# the same program, laid out anew\n" + st.program.replace(
            ", ", ",\n        ").replace("'", '"')
        return dataclasses.replace(st, instruction=st.instruction.upper(), program=prog)

    reworded = dataclasses.replace(task, stages=[reword(st) for st in task.stages])
    assert all(a.program != b.program and a.instruction != b.instruction
               for a, b in zip(task.stages, reworded.stages))
    assert run_task(reworded, "ours", tmp_path, SCFG, reuse_only=True)["final"] == s["final"]

    starts = [task.keyframes[0].positions(),
              np.load(tmp_path / "stage_00" / "solution.npz")["x_final"]]
    for k, st in enumerate(task.stages):
        f = tmp_path / f"stage_{k:02d}" / "result.json"
        r = json.loads(f.read_text())
        goal = task.keyframes[k + 1].positions()
        assert r["stage_key"] == stage_key(r["config_hash"], st, starts[k], goal)
        v1 = stage_key_v1(r["config_hash"], st, starts[k], goal)
        assert v1 != r["stage_key"]
        f.write_text(json.dumps({**r, "stage_key": v1}))
    assert run_task(task, "ours", tmp_path, SCFG, reuse_only=True)["final"] == s["final"]
    # a version 1 key is the raw text's: the reworded task would solve stage 0 again
    with pytest.raises(StaleResultError, match="stage 0 would be solved again: its program"):
        run_task(reworded, "ours", tmp_path, SCFG, reuse_only=True)

    sdir = tmp_path / "resumed"
    sdir.mkdir()
    (sdir / "stage_key.json").write_text(json.dumps({"stage_key": "1" * 16}))
    (sdir / "checkpoint_0.npz").write_bytes(b"")
    _stale_checkpoints(sdir, "2" * 16, also=("1" * 16,))
    assert (sdir / "checkpoint_0.npz").exists()
    assert json.loads((sdir / "stage_key.json").read_text()) == {"stage_key": "2" * 16}
    _stale_checkpoints(sdir, "3" * 16, also=("1" * 16,))  # another problem's: dropped
    assert not (sdir / "checkpoint_0.npz").exists()


def test_stage_key_follows_the_tool(task, monkeypatch):
    """A changed tool (here the pusher's friction) changes the key of the stages using it."""
    from jaxvl import sim
    from jaxvl.eval.run import stage_key

    x0, goal = task.keyframes[0].positions(), task.keyframes[1].positions()
    push, press = task.stages
    k_push, k_press = stage_key("c", push, x0, goal), stage_key("c", press, x0, goal)
    assert k_push == stage_key("c", push, x0, goal)  # deterministic
    monkeypatch.setitem(sim.TOOLS, "pusher", sim.TOOLS["pusher"].replace(friction=0.5))
    assert stage_key("c", push, x0, goal) != k_push
    assert stage_key("c", press, x0, goal) == k_press  # the board is unchanged
    assert stage_key("c", push, x0 + 1e-3, goal) != stage_key("c", push, x0, goal)


@pytest.mark.slow
def test_no_actuator_sample_keeps_the_first_tool_where_it_was(task, solved, tmp_path,
                                                             monkeypatch):
    """The paper's "no actuator sample": stage 0 is ours' stage 0 (same program, same
    sample, so the same result bit for bit in one process); stage 1 keeps stage 0's pusher
    where stage 0 left it (no board, no sample, no approach) and optimises the EMD to its
    own key frame. The result reads back without a solve and replays bit for bit."""
    from jaxvl.eval import run as run_mod
    from jaxvl.eval.replay import replay_result
    from jaxvl.solve.io import read_npz

    ours = solved[1]
    out = tmp_path / "nas"
    s = run_task(task, "no-actuator-sample", out, SCFG)
    assert s["config"]["method"] == "no-actuator-sample"
    st0, st1 = s["stages"]
    for field in ("tool", "tool_q0", "best_loss", "metrics"):
        assert st0[field] == ours["stages"][0][field], field
    assert st1["tool"] == ["pusher"]  # the program of stage 1 samples the board
    sol0 = read_npz(out / "stage_00" / "solution.npz")
    np.testing.assert_array_equal(np.float32(st1["tool_q0"][0]), sol0["tool_q_final"])
    assert st1["approach"] == [[st1["tool_q0"][0]]] and st1["sample"][0]["kept"]
    terms = [k for k in read_npz(out / "stage_01" / "solution.npz") if k.startswith("term_")]
    assert terms == ["term_0_emd"]  # the EMD alone, not the press program's touch term
    # its key names the pusher, so it is not ours' stage 1 key with another config alone
    assert st1["stage_key"] != run_mod.stage_key(s["config_hash"], task.stages[1],
                                                 sol0["x_final"], task.keyframes[2].positions())

    calls = []
    monkeypatch.setattr(run_mod, "solve_stage", lambda *a, **k: calls.append(k) or 1 / 0)
    again = run_task(task, "no-actuator-sample", out, SCFG)  # both stages read back
    assert calls == [] and again["final"] == s["final"]
    rep = replay_result(task, out)
    assert [r.tools for r in rep.stages] == [["pusher"], ["pusher"]]
    assert rep.reproduces(iou_tol=0.0) and all(r.max_dx == 0.0 for r in rep.stages)


@pytest.mark.slow
def test_the_approach_backfill_recomputes_a_stored_stage_s_path_from_its_start(
        push_press, solved, tmp_path):
    """benchmarks/backfill_approach.py gives a stored stage the approach that today's
    path gives from what the stage started from (the key frame, or the stage before's
    solution.npz and tool): a board's approach written the old way, from the pusher's
    pose, comes back as the solve writes it now; the replay log follows the summary's new
    digest, and a second run changes nothing."""
    import hashlib
    import importlib.util
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "backfill_approach", repo / "benchmarks" / "backfill_approach.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    d = tmp_path / "benchmarks" / "results" / "solve" / "push_press" / "ours"
    shutil.copytree(solved[0], d)
    shutil.copytree(push_press, tmp_path / "dataset" / "tasks" / "push_press")
    fresh = {p: json.loads(p.read_text()) for p in (d / "summary.json",
                                                    d / "stage_01" / "result.json")}
    pusher_end = np.load(d / "stage_00" / "solution.npz")["tool_q_final"].tolist()
    for p, rec in fresh.items():  # the board's approach as the old path wrote it
        st = rec["stages"][1] if p.name == "summary.json" else rec
        st = json.loads(json.dumps(st))
        st["approach"] = [[pusher_end, pusher_end, st["tool_q0"][0], st["tool_q0"][0]]]
        st["approach_ok"] = False
        if p.name == "summary.json":
            p.write_text(json.dumps({**rec, "stages": [rec["stages"][0], st]}))
        else:
            p.write_text(json.dumps(st))
    sha = hashlib.sha256((d / "summary.json").read_bytes()).hexdigest()[:16]
    log = tmp_path / "benchmarks" / "results" / "replay.json"
    log.write_text(json.dumps({"format": 2, "processors": {"A": {"results": {
        "push_press/ours": {"summary_sha": sha, "solved_on": "A", "bit_for_bit": True}}}}}))
    assert mod.main([], root=tmp_path) == 0
    for p, rec in fresh.items():
        now = json.loads(p.read_text())
        want, got = ((rec["stages"][1], now["stages"][1]) if p.name == "summary.json"
                     else (rec, now))
        assert got["approach_ok"] == want["approach_ok"]
        np.testing.assert_allclose(np.array(got["approach"][0]), np.array(want["approach"][0]),
                                   rtol=0, atol=1e-7)  # float32 waypoints through JSON
    e = json.loads(log.read_text())["processors"]["A"]["results"]["push_press/ours"]
    assert e == {"summary_sha": hashlib.sha256((d / "summary.json").read_bytes()).hexdigest()[:16],
                 "solved_on": "A", "bit_for_bit": True}
    before = {p: p.read_bytes() for p in tmp_path.rglob("*.json")}
    assert mod.main([], root=tmp_path) == 0
    assert {p: p.read_bytes() for p in tmp_path.rglob("*.json")} == before
