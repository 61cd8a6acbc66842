"""`jaxvl.eval.replay` / `jaxvl replay`: a stored result's actions simulated again."""

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from jaxvl.cli.main import main as cli_main
from jaxvl.eval.replay import ReplayError, replay_result
from jaxvl.eval.run import run_task
from jaxvl.solve.io import atomic_write_npz, read_npz
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import load_task, save_task

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def two_stage(push_press):
    """conftest's two-stage task: a push, then a board press from where the push ended."""
    return load_task(push_press)


@pytest.fixture(scope="module")
def solved(push_press_ours):
    """conftest's solve of the two-stage task (the multi-stage tests read it too):
    (results directory, summary)."""
    out, summary, _ = push_press_ours
    return out, summary


@pytest.mark.slow
def test_a_replay_on_the_solving_processor_is_the_solve_bit_for_bit(two_stage, solved):
    """Same process, same compiled rollout, same inputs: no tolerance is needed, so none is
    given. Both stages, the second started from the first's replayed state."""
    out, summary = solved
    rep = replay_result(two_stage, out)
    assert [s.stage for s in rep.stages] == [0, 1]
    for s, st in zip(rep.stages, summary["stages"]):
        assert s.iou == st["metrics"]["iou"] and s.success == st["metrics"]["success"]
        assert s.max_dx == 0.0 and s.rollouts == 1
    assert [s.tools for s in rep.stages] == [["pusher"], ["board"]]
    assert rep.reproduces(iou_tol=0.0)
    # one rollout per stage, each with its start frame, the tool's pose in every frame
    assert [len(x) for _, x, _ in rep.rollouts] == [5, 3]
    assert all(len(q) == len(x) for _, x, q in rep.rollouts)
    np.testing.assert_array_equal(rep.rollouts[1][1][0], rep.rollouts[0][1][-1])


@pytest.mark.slow
def test_cpdeform_rounds_find_their_contact_points_again(two_stage, tmp_path):
    """A later CPDeform round's tool pose is not stored; the replay finds it from its own
    state as the solve did, and still matches it bit for bit."""
    out = tmp_path / "cp"
    summary = run_task(two_stage, "cpdeform", out,
                       SolveConfig(method="cpdeform", cpdeform_rounds=2, iters=4, n_samples=64,
                                   progress=False), stages=[0])
    # the first round always hands on to a second (its EMD is below the start's +inf)
    n_rounds = len(read_npz(out / "stage_00" / "solution.npz")["actions_0"]) // 4
    assert n_rounds == 2
    rep = replay_result(two_stage, out)
    assert rep.stages[0].rollouts == n_rounds
    assert rep.stages[0].iou == summary["final"]["iou"] and rep.stages[0].max_dx == 0.0


def test_changed_actions_are_caught_and_the_cli_exits_1(two_stage, solved, tmp_path, capsys):
    out, _ = solved
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in out.rglob("*"):
        if f.is_file() and "checkpoint" not in f.name:
            dst = bad / f.relative_to(out)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(f.read_bytes())
    sol = read_npz(bad / "stage_00" / "solution.npz")
    sol["actions_0"] = np.full_like(sol["actions_0"], 1.0)  # the pusher full speed
    atomic_write_npz(bad / "stage_00" / "solution.npz", **sol)
    rep = replay_result(two_stage, bad)
    # the pusher at full speed for all four steps moves the cube ~0.01 further (0.0095 on
    # the EPYC that wrote this), and a cube 0.1 wide on a 16^3 grid gains or loses voxels
    # by it: its IoU moved by 0.074 there; 1e-3 is a tenth of that move
    assert rep.stages[0].max_dx > 1e-3 and rep.stages[0].d_iou != 0.0
    task_dir = tmp_path / "task"
    save_task(two_stage, task_dir)
    assert cli_main(["replay", str(bad), "--task", str(task_dir), "--tol", "0"]) == 1
    text = capsys.readouterr().out
    assert "| 0 | pusher |" in text and "| 1 | board |" in text
    assert "does not reproduce the stored result" in text


def test_cli_replays_writes_the_frames_and_animates_them(two_stage, solved, tmp_path, capsys):
    out, _ = solved
    task_dir = tmp_path / "task"
    save_task(two_stage, task_dir)
    npz, gif = tmp_path / "replay.npz", tmp_path / "replay.gif"
    assert cli_main(["replay", str(out), "--task", str(task_dir), "--out", str(npz),
                     "--video", str(gif)]) == 0
    text = capsys.readouterr().out
    assert "reproduces the stored result" in text and gif.stat().st_size > 0
    arr = read_npz(npz)
    assert arr["x"].shape == (8, two_stage.keyframes[0].n, 3)  # 4 + 1 and 2 + 1 frames
    assert str(arr["tool_0"]) == "pusher" and str(arr["tool_1"]) == "board"
    assert arr["tool_q_0"].shape == (5, 6) and arr["tool_q_1"].shape[0] == 3


def test_what_cannot_be_replayed_says_which_file(two_stage, solved, tmp_path, capsys):
    out, _ = solved
    with pytest.raises(ReplayError, match="no summary.json"):
        replay_result(two_stage, tmp_path)
    old = tmp_path / "old"
    (old / "stage_00").mkdir(parents=True)
    (old / "summary.json").write_text((out / "summary.json").read_text())
    (old / "stage_00" / "result.json").write_text((out / "stage_00" / "result.json").read_text())
    with pytest.raises(ReplayError, match=r"stage_00: no solution.npz, so no actions"):
        replay_result(two_stage, old)
    other = json.loads((out / "summary.json").read_text())
    other["task"] = "somewhere_else"
    (old / "summary.json").write_text(json.dumps(other))
    with pytest.raises(ReplayError, match="result of task 'somewhere_else'"):
        replay_result(two_stage, old)
    assert cli_main(["replay", str(tmp_path / "nothing")]) == 2
    assert "is not a directory" in capsys.readouterr().err


def test_bench_replay_goes_through_the_stored_results_and_resumes(two_stage, solved, tmp_path,
                                                                   monkeypatch):
    """`bench_solve.py --replay` over a results tree: the replayable result is bit for bit,
    an old one without actions is named, and a second run replays only what changed."""
    import importlib.util
    import shutil

    spec = importlib.util.spec_from_file_location(
        "bench_solve", REPO / "benchmarks" / "bench_solve.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out, _ = solved
    tree = tmp_path / "results"
    shutil.copytree(out, tree / "solve" / two_stage.name / "ours")
    old = tree / "solve" / two_stage.name / "old"
    shutil.copytree(out, old)
    for f in old.glob("stage_*/solution.npz"):
        f.unlink()
    monkeypatch.setattr(bench, "RESULTS", tree)
    log = tree / "replay.json"
    done = bench.replay_results([two_stage], out=log)
    assert done[f"{two_stage.name}/ours"]["bit_for_bit"] is True
    assert done[f"{two_stage.name}/old"]["state"] == "not replayable"
    assert "1 replayed, 1 of them bit for bit" in bench.replay_summary(done)
    # solved here, so bit for bit is what a replay here must give, and the summary says so
    assert ("  1 of the replayed were solved on this processor at every stage: 1 of them "
            "bit for bit") in bench.replay_summary(done).splitlines()
    stale = {k: {**e, "bit_for_bit": False} if e["state"] == "replayed" else e
             for k, e in done.items()}
    assert (f"solved on this processor at every stage: 0 of them bit for bit; not: "
            f"{two_stage.name}/ours") in bench.replay_summary(stale)
    cpu = bench.machine_info()["cpu"]

    def section(name=cpu):
        return json.loads(log.read_text())["processors"][name]["results"]

    assert section() == json.loads(json.dumps(done))
    # a second run reads the log back and replays nothing ...
    monkeypatch.setattr("jaxvl.eval.replay.replay_result",
                        lambda *a, **k: pytest.fail("replayed again"))
    fresh = set()
    assert bench.replay_results([two_stage], out=log, fresh=fresh) == done
    assert fresh == set()
    assert ("0 of the 2 simulated in this run; the other 2 as the log records them"
            in bench.replay_summary(done, fresh))
    monkeypatch.undo()
    monkeypatch.setattr(bench, "RESULTS", tree)
    # ... but everything with again=True
    fresh = set()
    redone = bench.replay_results([two_stage], out=log, fresh=fresh, again=True)
    assert fresh == set(done) and redone[f"{two_stage.name}/ours"]["bit_for_bit"]
    assert "2 of the 2 simulated in this run" in bench.replay_summary(redone, fresh)
    # A log written on another processor (a fresh clone elsewhere: the committed log is
    # not this machine's evidence), here in the first format (one "results" object): every
    # result is replayed into this processor's section, and the other's is kept beside it,
    # not overwritten, and summed up apart.
    first = {"machine": {"cpu": "another cpu"}, "results": {
        k: {**e, "replayed_on": "another cpu", "bit_for_bit": False, "max_abs_d_iou": 0.002,
            **({"stages": [{**st, "max_dx": 3e-6} for st in e["stages"]]}
               if "stages" in e else {})}
        for k, e in json.loads(json.dumps(done)).items()}}
    log.write_text(json.dumps(first))
    fresh = set()
    redone = bench.replay_results([two_stage], out=log, fresh=fresh)
    assert fresh == set(done) and redone[f"{two_stage.name}/ours"]["bit_for_bit"]
    assert section("another cpu") == first["results"] and section() == redone
    others = {k: v for k, v in bench.read_replay_log(log).items() if k != cpu}
    text = bench.replay_summary(redone, fresh, others)
    assert "2 of the 2 simulated in this run" in text
    assert ("replayed on another cpu, as the log records it: 2 stored results: 1 replayed, "
            "0 of them bit for bit, 1 more within 0.01 IoU with the same success (at most "
            "0.0020 IoU and 3.0e-06 in a particle's position apart)") in text
    # a result removed since leaves the log (it was counted as stored forever)
    import shutil as _sh

    _sh.move(str(old), str(tmp_path / "old_aside"))
    assert set(bench.replay_results([two_stage], out=log)) == {f"{two_stage.name}/ours"}
    assert list(section()) == list(section("another cpu")) == [f"{two_stage.name}/ours"]
    _sh.move(str(tmp_path / "old_aside"), str(old))
    # ... and a result whose summary changed since
    s = tree / "solve" / two_stage.name / "ours" / "summary.json"
    s.write_text(s.read_text() + "\n")
    again = bench.replay_results([two_stage], out=log)
    assert again[f"{two_stage.name}/ours"]["summary_sha"] != done[
        f"{two_stage.name}/ours"]["summary_sha"]
    # A damaged log is set aside, said so, and every result is replayed into a new one;
    # one that is JSON of another shape too.
    for damage in (log.read_text()[:40], "[1, 2]", '{"processors": {"a cpu": 3}}'):
        log.write_text(damage)
        for f in tree.glob("replay.json.unreadable*"):
            f.unlink()
        fresh = set()
        with contextlib.redirect_stderr(io.StringIO()) as err:
            redone = bench.replay_results([two_stage], out=log, fresh=fresh)
        assert "the replay log" in err.getvalue() and "set aside as replay.json.unreadable" \
            in err.getvalue()
        assert (tree / "replay.json.unreadable").read_text() == damage
        assert fresh == set(done) and set(section()) == set(done)


@pytest.mark.slow
def test_a_band_contact_solve_is_keyed_apart_and_replays_bit_for_bit(two_stage, solved,
                                                                     tmp_path):
    """`sim_override={"contact": "band"}` (`jaxvl solve --contact band`): its config
    records the setting, and only it apart from the window solve's, so it never answers
    for a window solve nor reuses one; the replay reads it back and simulates with it, bit
    for bit. The first stage alone (the pusher), from the same key frame and draws as the
    window solve's first stage, whose physics it shares up to rounding: its IoU is that
    one's to well under the 0.01 a replay on another processor may move."""
    out = tmp_path / "band"
    s = run_task(two_stage, "ours", out, SolveConfig(iters=2, n_samples=64, progress=False),
                 stages=[0], sim_override={"contact": "band"})
    window = solved[1]
    assert "contact" not in window["config"]["sim"]
    assert s["config"]["sim"] == {**window["config"]["sim"], "contact": "band"}
    assert s["stages"][0]["metrics"]["iou"] == pytest.approx(
        window["stages"][0]["metrics"]["iou"], abs=1e-3)
    rep = replay_result(two_stage, out)
    assert rep.reproduces(iou_tol=0.0) and all(st.max_dx == 0.0 for st in rep.stages)
