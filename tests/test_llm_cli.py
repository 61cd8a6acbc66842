"""`jaxvl compile` and the translation evaluation, offline, on tiny task dirs made here.

Answers come from recorded responses through the mock transport of test_llm.py, or from
the response cache those runs fill: the command line itself never gets a client, so a
cached replay with no API key is exactly what a user without a key sees.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_llm import FakeAPI, _offline, answer_text  # noqa: F401 (_offline: autouse fixture)

from jaxvl import scene as S
from jaxvl.cli.main import main as jaxvl_main
from jaxvl.llm import extract_program, translate
from jaxvl.llm.evaluate import evaluate, format_table
from jaxvl.llm.evaluate import main as eval_main
from jaxvl.llm.normalize import canonical
from jaxvl.sim.config import SimConfig
from jaxvl.tasks import Stage, Task, load_task, save_task, sim_dict

REPO = Path(__file__).resolve().parents[1]
LOW = 5e4  # ~100 particles per object: enough for names and descriptions
ROPE_INSTRUCTION = "Grasp the front end of the rope and deform it into its goal shape."
BALL_INSTRUCTION = "Pick up the ball and put it at its goal position."
# The reference says what good_rope.json says, written differently (variables, order,
# quotes, defaults): it must match after normalisation but not token by token.
ROPE_REFERENCE = """stage(
    sample('gripper', grasp(frontend(get('rope')))),
    optimize(keep(touch(frontend(get('rope'))), start=0, end=1), require(similar('rope', goal('rope'))))
)"""
BALL_REFERENCE = """ball = get("ball")
stage(
    sample("gripper", grasp(ball)),
    optimize(
        require(l2(com(ball), com(goal("ball")))),
        keep(touch(ball))
    )
)"""


def make_task(root: Path, name: str, obj, instruction: str, program: str) -> Path:
    k0 = S.Scene([obj])
    k1 = S.move(k0, (0.05, 0.0, 0.0), name=obj.name)
    stage = Stage(instruction, program, "gripper", 10, 0.5)
    task = Task(name, "deform", [k0, k1], [stage], sim_dict(SimConfig.reduced()))
    return save_task(task, root / name)


@pytest.fixture
def tasks(tmp_path):
    root = tmp_path / "tasks"
    rope = S.box("rope", (0.5, 0.15, 0.5), (0.4, 0.04, 0.04), color="white", density=LOW)
    rope = rope.replace(shape="rope")
    ball = S.sphere("ball", (0.3, 0.2, 0.4), 0.06, color="blue", density=LOW)
    make_task(root, "rope_task", rope, ROPE_INSTRUCTION, ROPE_REFERENCE)
    make_task(root, "ball_task", ball, BALL_INSTRUCTION, BALL_REFERENCE)
    return root


def fill_cache(task_dir: Path, cache: Path, *script, instruction=None, **kw):
    """Run translate through the mock API for stage 0 of a task; the cache keeps answers."""
    task = load_task(task_dir)
    api = FakeAPI(*script, **kw)
    try:
        return translate(
            instruction or task.stages[0].instruction,
            task.keyframes[0],
            goal_scene=task.keyframes[1],
            client=api.client(),
            cache_dir=cache,
            max_attempts=2,
        )
    except Exception as e:  # noqa: BLE001 - the failing case wants the cache filled only
        return e


# --- jaxvl compile ------------------------------------------------------------------------


def test_compile_prints_program_from_cache_without_key(tasks, tmp_path, capsys):
    cache = tmp_path / "cache"
    fill_cache(tasks / "rope_task", cache, "bad_syntax_rope", "good_rope")
    code = jaxvl_main(
        [
            "compile",
            ROPE_INSTRUCTION,
            "--task",
            str(tasks / "rope_task"),
            "--stage",
            "0",
            "--cache-dir",
            str(cache),
            "--max-attempts",
            "2",
        ]
    )
    out, err = capsys.readouterr()
    assert code == 0
    assert out.strip() == extract_program(answer_text("good_rope"))
    assert "2 attempt(s), 2 from the cache" in err
    # -o writes the checked program (atomically); stdout stays empty
    dest = tmp_path / "p.dsl"
    code = jaxvl_main(["compile", ROPE_INSTRUCTION, "--task", str(tasks / "rope_task"),
                       "--cache-dir", str(cache), "--max-attempts", "2", "-o", str(dest)])
    out, err = capsys.readouterr()
    assert code == 0 and out == "" and f"# wrote {dest}" in err
    assert dest.read_text() == extract_program(answer_text("good_rope")) + "\n"


def test_compile_uses_the_stage_instruction_when_none_given(tasks, tmp_path, capsys):
    cache = tmp_path / "cache"
    fill_cache(tasks / "rope_task", cache, "good_rope")
    code = jaxvl_main(
        ["compile", "--task", str(tasks / "rope_task"), "--cache-dir", str(cache), "--json"]
    )
    out, _ = capsys.readouterr()
    assert code == 0
    report = json.loads(out)
    assert report["instruction"] == ROPE_INSTRUCTION and len(report["attempts"]) == 1


def test_compile_failure_prints_attempts_and_errors(tasks, tmp_path, capsys):
    cache = tmp_path / "cache"
    fill_cache(tasks / "rope_task", cache, "bad_syntax_rope", "bad_object_rope")
    code = jaxvl_main(
        [
            "compile",
            ROPE_INSTRUCTION,
            "--task",
            str(tasks / "rope_task"),
            "--cache-dir",
            str(cache),
            "--max-attempts",
            "2",
        ]
    )
    out, err = capsys.readouterr()
    assert code == 1 and out == ""
    assert "no valid program after 2 attempt(s)" in err
    # with -o, a failed translation writes nothing (where `> p.dsl` leaves an empty file)
    dest = tmp_path / "p.dsl"
    assert jaxvl_main(["compile", ROPE_INSTRUCTION, "--task", str(tasks / "rope_task"),
                       "--cache-dir", str(cache), "--max-attempts", "2", "-o", str(dest)]) == 1
    assert not dest.exists()
    assert "--- attempt 1 (cache" in err and "--- attempt 2 (cache" in err
    assert "syntax error" in err and "blue rope" in err


def test_compile_without_key_or_cache_explains(tasks, tmp_path, capsys):
    code = jaxvl_main(["compile", "push the ball", "--cache-dir", str(tmp_path / "empty")])
    _, err = capsys.readouterr()
    assert code == 2 and "ANTHROPIC_API_KEY" in err and "reference programs" in err


def test_compile_rejects_bad_stage_and_task(tasks, tmp_path, capsys):
    assert jaxvl_main(["compile", "x", "--task", str(tasks / "rope_task"), "--stage", "3"]) == 4
    assert "--stage 3 is out of range" in capsys.readouterr().err
    assert jaxvl_main(["compile", "x", "--task", str(tmp_path / "nope")]) == 4
    assert "no task at" in capsys.readouterr().err


# --- evaluation ---------------------------------------------------------------------------


def test_evaluation_report_and_offline_repeat(tasks, tmp_path):
    cache = tmp_path / "cache"
    # Tasks run in name order: ball_task (one valid but different program), then
    # rope_task (a syntax error repaired into the reference's meaning).
    api = FakeAPI("other_ball", "bad_syntax_rope", "good_rope")
    report = evaluate(tasks, client=api.client(), cache_dir=cache)
    assert len(api.requests) == 3
    by_task = {t["task"]: t for t in report["tasks"]}
    ball, rope = by_task["ball_task"]["stages"][0], by_task["rope_task"]["stages"][0]
    assert ball["valid"] and not ball["match"] and ball["attempts"] == 1
    assert rope["valid"] and rope["match"] and not rope["token_match"] and rope["attempts"] == 2
    assert ball["reference_valid"] and rope["reference_valid"]
    m = report["summary"]
    assert (m["n_tasks"], m["n_stages"], m["n_valid"], m["n_match"]) == (2, 2, 2, 1)
    assert m["match_rate"] == 0.5 and m["task_match_rate"] == 0.5 and m["mean_attempts"] == 1.5
    table = format_table(report)
    assert "1/2 stages match (50.0%)" in table and "rope_task" in table

    out = tmp_path / "report.json"
    offline = FakeAPI()
    assert (
        eval_main(
            ["--tasks-root", str(tasks), "--cache-dir", str(cache), "--out", str(out)],
            client=offline.client(),
        )
        == 0
    )
    assert offline.requests == []
    again = json.loads(out.read_text())
    strip = [
        [{k: v for k, v in s.items() if k != "cached_attempts"} for s in t["stages"]]
        for t in report["tasks"]
    ]
    assert [
        [{k: v for k, v in s.items() if k != "cached_attempts"} for s in t["stages"]]
        for t in again["tasks"]
    ] == strip
    assert again["summary"]["n_match"] == 1 and again["model"] == report["model"]


def test_evaluation_records_failures_and_names_missing_tasks(tasks, tmp_path):
    api = FakeAPI("bad_syntax_rope", repeat_last=True)
    report = evaluate(
        tasks, names=["rope_task"], client=api.client(), cache_dir=tmp_path, max_attempts=2
    )
    s = report["tasks"][0]["stages"][0]
    assert not s["valid"] and not s["match"] and s["attempts"] == 2 and "syntax" in s["error"]
    assert report["summary"]["valid_rate"] == 0.0
    with pytest.raises(FileNotFoundError, match="nope"):
        evaluate(tasks, names=["nope"], cache_dir=tmp_path)


def test_evaluation_leaves_out_what_the_api_never_answered(tasks, tmp_path, capsys):
    """A rate limit on one task is no verdict on the model: that task is counted as
    unanswered and left out of the rates (it read as a wrong translation), and the
    command exits 3, not 0."""
    # ball_task first (name order): two 429s spend its request's one retry; rope_task then
    # gets the good answer
    api = FakeAPI((429, "error_429"), (429, "error_429"), "good_rope")
    code = eval_main(["--tasks-root", str(tasks), "--cache-dir", str(tmp_path)],
                     client=api.client(max_retries=1))
    out, err = capsys.readouterr()
    assert code == 3 and "1 stage(s) got no answer from the API" in err
    assert "1/1 stages match (100.0%)" in out and "1 stage(s) unanswered" in out
    report = evaluate(tasks, client=FakeAPI((429, "error_429"), (429, "error_429")).client(
        max_retries=1), cache_dir=tmp_path)  # rope_task now from the cache
    m = report["summary"]
    assert (m["n_unanswered"], m["n_stages"], m["n_valid"], m["valid_rate"]) == (1, 1, 1, 1.0)
    ball = next(t for t in report["tasks"] if t["task"] == "ball_task")["stages"][0]
    assert ball["unanswered"] and "429" in ball["error"]


def test_eval_script_replays_cache_in_a_fresh_process(tasks, tmp_path):
    cache = tmp_path / "cache"
    api = FakeAPI("other_ball", "good_rope")
    evaluate(tasks, client=api.client(), cache_dir=cache)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ANTHROPIC_")}
    env.update(JAX_PLATFORMS="cpu", ANTHROPIC_CONFIG_DIR=str(tmp_path / "cfg"))
    proc = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "eval_translation.py"),
            "--tasks-root",
            str(tasks),
            "--cache-dir",
            str(cache),
            "--json",
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["summary"]["n_match"] == 1 and report["summary"]["n_stages"] == 2
    assert all(s["cached_attempts"] == s["attempts"] for t in report["tasks"] for s in t["stages"])


def test_dataset_reference_programs_normalise():
    """Every reference program of the task set has a canonical form (the evaluator's input)."""
    files = sorted((REPO / "dataset" / "tasks").glob("*/task.json"))
    if not files:
        pytest.skip("no dataset/tasks in this checkout")
    for f in files:
        for k, stage in enumerate(json.loads(f.read_text())["stages"]):
            assert canonical(stage["program"]), f"{f.parent.name} stage {k}"
            assert canonical(stage["program"]) == canonical(stage["program"] + "\n# note\n")
