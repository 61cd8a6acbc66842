"""The solve-quality table of benchmarks/bench_solve.py: aggregation and row labels."""

import importlib.util
import json
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_solve", REPO / "benchmarks" / "bench_solve.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _row(task, cat, method, success, iou, stages=1):
    return {"task": task, "category": cat, "method": method, "stages": stages,
            "success": success, "iou": iou, "iters": 100, "seconds": 1.0}


def _summary(root, task, sub, method, solve, success=True, iou=0.5, **extra):
    """A results directory's summary.json as run_task writes it (the fields read here)."""
    d = root / "solve" / task / sub
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps({
        "task": task, "method": method, "config": {"solve": solve}, **extra,
        "final": {"success": success, "iou": iou, "seconds": 2.0}}))


def test_cells_are_success_rate_and_mean_iou(bench):
    rows = [_row("a", "cut", "ours", True, 0.9), _row("b", "cut", "ours", False, 0.5),
            _row("c", "move", "ours", True, 0.8), _row("a", "cut", "ours+grasp", True, 0.7),
            _row("m", "multi", "ours", False, 0.6, stages=3)]
    table, md = bench.build_table(rows)
    assert table["ours"]["Cut"] == {"success": 0.5, "iou": pytest.approx(0.7), "n": 2}
    assert table["ours"]["Move"]["n"] == 1 and table["ours"]["Multi-stage"]["iou"] == 0.6
    # with both kinds stored, "overall" is the single-stage tasks' (the paper's Table 1),
    # and the multi-stage column stands after it
    assert table["ours"]["overall"] == {"success": pytest.approx(2 / 3),
                                        "iou": pytest.approx(2.2 / 3), "n": 3}
    assert table["ours+grasp"]["overall"]["n"] == 1 and "Move" not in table["ours+grasp"]
    lines = md.splitlines()
    assert lines[0] == "| method | Move | Cut | overall (single-stage) | Multi-stage |"
    assert lines[2].endswith("| 0.67 / 0.733 (3) | 0.00 / 0.600 (1) |")
    assert lines[3] == "| ours+grasp | - | 1.00 / 0.700 (1) | 1.00 / 0.700 (1) | - |"
    # a table of multi-stage tasks alone has their overall
    table, md = bench.build_table(rows[-1:])
    assert md.splitlines()[0] == "| method | Multi-stage | overall |"
    assert table["ours"]["overall"]["n"] == 1
    # a warm-started variant is listed right after its method
    assert [ln.split(" | ")[0] for ln in lines[2:]] == ["| ours", "| ours+grasp"]


def test_collect_labels_warm_started_runs(bench, tmp_path, monkeypatch):
    class T:
        def __init__(self, name):
            self.name, self.category, self.stages = name, "move", [0]

    for method, sub, solve in [("ours", "ours_100it", {"iters": 100}),
                               ("ours", "ours-grasp_100it", {"iters": 100, "init": "grasp",
                                                             "init_version": 2}),
                               ("cpdeform", "cpdeform_100it", {"iters": 100})]:
        _summary(tmp_path, "t1", sub, method, solve)
    _summary(tmp_path, "t1", "ours_100it", "ours", {"iters": 100},
             machine={"cpu": "AMD EPYC (avx2)"}, code={"commit": "abc123", "dirty": False})
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    rows = bench.collect([T("t1"), T("other")], {"ours"})
    assert sorted(r["method"] for r in rows) == ["ours", "ours+grasp"]  # cpdeform not asked
    # the table says which processors its rows were solved on, older rows included
    assert bench.solved_on(rows) == "AMD EPYC (avx2) (1); a processor not recorded (1)"
    # and each row the commit that solved it (None where it was not recorded)
    assert sorted(str(r["commit"]) for r in rows) == ["None", "abc123"]
    # A chain whose first stages a later run read back from another processor's solve
    # counts as of both (its summary names the later one), and a stage that says it was
    # solved before processors were recorded is not one of the summary's.
    def stage(cpu):
        return {"machine": {"cpu": cpu}, "metrics": {"success": True}}

    _summary(tmp_path, "t1", "ours_100it", "ours", {"iters": 100},
             machine={"cpu": "B"}, stages=[stage("A"), stage("A"), stage("B")])
    _summary(tmp_path, "t1", "ours-grasp_100it", "ours", {"iters": 100, "init": "grasp",
                                                           "init_version": 2},
             machine={"cpu": "B"}, stages=[stage(None)])
    rows = bench.collect([T("t1")], {"ours"})
    assert bench.solved_on(rows) == ("A for stages 1-2; B for stage 3 (1); "
                                     "a processor not recorded (1)")


def test_budgets_and_warm_starts_never_share_a_directory(bench):
    dirs = {bench.result_dir("t", m, it, init)
            for m in ("ours", "cpdeform") for it in (60, 100, 500) for init in ("zero", "grasp")}
    assert len(dirs) == 12
    assert bench.result_dir("t", "ours", 60).name == "ours"  # the stored quick results' place
    assert bench.result_dir("t", "ours", 500).name == "ours_500it"
    assert bench.result_dir("t", "ours", 100, "grasp").name == "ours-grasp_100it"
    # A budget that stops at the key frame is its own, even at the quick table's 60.
    assert bench.result_dir("t", "ours", 60, max_iters=300).name == "ours_60to300it"
    assert bench.result_dir("t", "ours", 60, max_iters=300) != bench.result_dir("t", "ours", 60)
    # Restarts on a plateau keep their own results, at the quick budget too.
    assert bench.result_dir("t", "ours", 60, patience=20).name == "ours_60it_p20"
    assert bench.result_dir("t", "ours", 500, patience=20, seed=1).name == "ours_500it_p20_s1"
    # So do probed starts; one start is the plain directory.
    assert bench.result_dir("t", "ours", 500, starts=4).name == "ours_500it_k4"
    assert bench.result_dir("t", "ours", 60, starts=4).name == "ours_60it_k4"
    assert bench.result_dir("t", "ours", 500, starts=1) == bench.result_dir("t", "ours", 500)
    assert (bench.result_dir("t", "ours", 500, patience=20, seed=1, starts=4).name
            == "ours_500it_p20_k4_s1")
    # And rounded hinges; width 0 (the relu) is the plain directory.
    assert bench.result_dir("t", "ours", 100, hinge_width=0.02).name == "ours_100it_h0.02"
    assert bench.result_dir("t", "ours", 500, hinge_width=0.0) == bench.result_dir("t", "ours", 500)
    # And a step schedule; the constant one is the plain directory.
    assert bench.result_dir("t", "ours", 100, lr_schedule="cosine").name == "ours_100it_cosine"
    assert bench.result_dir("t", "ours", 60, lr_schedule="cosine").name == "ours_60it_cosine"
    assert (bench.result_dir("t", "ours", 500, lr_schedule="constant")
            == bench.result_dir("t", "ours", 500))


def test_solve_time_rows_merge_by_scale_and_device():
    """A quick CPU run keeps the last paper-scale row; a GPU run adds its rows beside the CPU
    ones instead of replacing them; a row of the same scale and device is replaced."""
    spec = importlib.util.spec_from_file_location(
        "bench_solve_time", REPO / "benchmarks" / "bench_solve_time.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    cpu = {"platform": "cpu", "device": "cpu"}
    gpu = {"platform": "gpu", "device": "NVIDIA H100"}
    # the stored file's layout before rows carried their machine
    old = {"machine": cpu, "rows": [{"scale": "cpu", "iteration_s": 1.2},
                                    {"scale": "paper", "iteration_s": 52.0}]}
    quick = mod.merge_rows(old, [{"scale": "cpu", "iteration_s": 1.1, "machine": cpu}])
    assert [(r["scale"], r["iteration_s"]) for r in quick] == [("paper", 52.0), ("cpu", 1.1)]
    assert quick[0]["machine"] == cpu  # the legacy row takes the file's machine
    on_gpu = mod.merge_rows({"machine": cpu, "rows": quick},
                            [{"scale": s, "iteration_s": 0.1, "machine": gpu}
                             for s in ("cpu", "paper")])
    assert len(on_gpu) == 4
    assert {(r["machine"]["device"], r["scale"]) for r in on_gpu} == {
        ("cpu", "cpu"), ("cpu", "paper"), ("NVIDIA H100", "cpu"), ("NVIDIA H100", "paper")}
    assert mod.merge_rows(None, quick) == quick


def _two_summaries(bench, root, monkeypatch):
    """Stored move_push results of ours (a success) and CPDeform at 100 iterations under
    `root`, which becomes bench_solve's results directory."""
    for method in ("ours", "cpdeform"):
        d = root / "solve" / "move_push" / f"{method}_100it"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": "move_push", "method": method, "config": {"solve": {"iters": 100}},
            "final": {"success": method == "ours", "iou": 0.9, "seconds": 12.5}}))
    monkeypatch.setattr(bench, "RESULTS", root)


def test_a_run_of_one_method_keeps_the_others_in_the_table(bench, tmp_path, monkeypatch):
    """--methods picks what to solve, not what the table shows (it once dropped every row
    but the re-solved method's from the stored table)."""
    _two_summaries(bench, tmp_path, monkeypatch)
    assert bench.main(["--full", "--iters", "100", "--stages", "single", "--methods", "ours",
                       "--table-only"]) == 0
    table = json.loads((tmp_path / "solve_table_full_100it.json").read_text())["table"]
    assert table["ours"]["Move"]["success"] == 1.0 and table["cpdeform"]["Move"]["success"] == 0.0


def test_a_run_of_one_kind_of_task_keeps_the_other_kind_in_the_table(bench, tmp_path,
                                                                     monkeypatch):
    """--stages picks what to solve, not what the table shows: a multi-stage run at 500
    iterations once rewrote solve_table_full.* with no single-stage task in it."""
    _two_summaries(bench, tmp_path, monkeypatch)
    for stages in ("multi", "single", "all"):
        assert bench.main(["--full", "--iters", "100", "--stages", stages,
                           "--table-only"]) == 0
        info = json.loads((tmp_path / "solve_table_full_100it.json").read_text())
        assert info["table"]["ours"]["Move"]["n"] == 1, stages
        assert "move_push" in info["tasks"] and "multi_sort" in info["tasks"]


def test_a_table_is_rebuilt_byte_for_byte(bench, tmp_path, monkeypatch):
    """A table is a function of the stored results: --table-only writes the same bytes
    again (the JSON once carried the run's own wall time, so no rebuild matched)."""
    _two_summaries(bench, tmp_path, monkeypatch)
    args = ["--full", "--iters", "100", "--stages", "single", "--table-only"]
    files = [tmp_path / f"solve_table_full_100it.{ext}" for ext in ("json", "md")]
    assert bench.main(args) == 0
    first = [f.read_bytes() for f in files]
    assert "seconds" not in json.loads(first[0])  # only the rows' own
    assert bench.main(args) == 0
    assert [f.read_bytes() for f in files] == first



def test_stored_tables_are_current_with_the_stored_results(bench, capsys):
    """Every committed solve table holds what the committed results give at its own
    settings: a result re-solved by a run at other settings (a seed-0 cell at 60
    iterations is in the three-seed table at 60 too) must rebuild it, or the README's
    blocks, which readme_tables checks against these tables, quote stale figures."""
    code = bench.main(["--all-tables", "--check"])
    out = capsys.readouterr().out
    assert code == 0, f"run benchmarks/bench_solve.py --all-tables:\n{out}"
    assert "all current" in out


def test_all_tables_finds_and_rebuilds_the_tables_a_re_solve_left_stale(
        bench, tmp_path, monkeypatch, capsys):
    """--all-tables --check names the tables whose stored results changed since they were
    built, as the machine each records would build it (a table built elsewhere is not
    stale for that), and writes nothing; --all-tables rebuilds them."""
    _two_summaries(bench, tmp_path, monkeypatch)
    other = {**bench.machine_info(), "device": "NVIDIA H100", "cpu_count": 16}
    with monkeypatch.context() as m:  # both tables built on another machine
        m.setattr(bench, "machine_info", lambda: other)
        for seeds in ("0", "0,1"):
            assert bench.main(["--full", "--iters", "100", "--stages", "single",
                               "--seeds", seeds, "--table-only"]) == 0
    pooled = tmp_path / "solve_table_full_100it_seeds0-1.json"
    assert "NVIDIA H100 (16 cores)" in pooled.with_suffix(".md").read_text()
    assert bench.main(["--all-tables", "--check"]) == 0
    assert "2 stored tables: 0 file(s) stale, all current" in capsys.readouterr().out
    # ours re-solved at seed 0, and only the seed-0 table built again
    summary = tmp_path / "solve" / "move_push" / "ours_100it" / "summary.json"
    s = json.loads(summary.read_text())
    s["final"]["iou"] = 0.7
    summary.write_text(json.dumps(s))
    assert bench.main(["--full", "--iters", "100", "--stages", "single",
                       "--table-only"]) == 0
    capsys.readouterr()
    before = {f: f.read_bytes() for f in tmp_path.glob("solve_table_*")}
    assert bench.main(["--all-tables", "--check"]) == 1
    out = capsys.readouterr().out
    assert "stale: solve_table_full_100it_seeds0-1.json" in out
    assert "stale: solve_table_full_100it_seeds0-1.md" in out
    assert "stale: solve_table_full_100it.json" not in out
    assert {f: f.read_bytes() for f in tmp_path.glob("solve_table_*")} == before
    assert bench.main(["--all-tables"]) == 0
    assert "rebuilt: solve_table_full_100it_seeds0-1.json" in capsys.readouterr().out
    assert json.loads(pooled.read_text())["table"]["ours"]["Move"]["iou"] == 0.7
    assert "NVIDIA H100" not in pooled.with_suffix(".md").read_text()  # built here now
    assert bench.main(["--all-tables", "--check"]) == 0
    with pytest.raises(SystemExit):
        bench.main(["--full", "--check"])
    assert "--check goes with --all-tables" in capsys.readouterr().err

def test_multi_stage_table_counts_stages_and_bolds_the_best(bench, tmp_path, monkeypatch):
    """The multi-stage table comes from stored summaries: final IoU per method (best in
    bold), the stages each passed (single left out: it has one), and the no-action IoU. A
    result whose first stage has no solution.npz (stored before the states were kept,
    as 26 committed ones were) is marked, with the note, and one with it is not."""
    import numpy as np

    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.tasks import Stage, Task, save_task

    obj = cube("block", (0.4, 0.2, 0.5), 0.1)
    frames = [Scene([obj.replace(x=obj.x + np.array([0.03 * k, 0, 0], np.float32))])
              for k in range(3)]
    task = Task(name="multi_t", category="multistage", keyframes=frames,
                stages=[Stage("Push it.", "stage(sample('pusher'))", "pusher", 10, 0.5)] * 2,
                sim={"n_grid": 32})
    tasks_dir = tmp_path / "tasks"
    save_task(task, tasks_dir / "multi_t")
    for method, passed, iou in (("ours", [True, False], 0.7), ("final-only", [False, False], 0.8),
                                ("single", [False], 0.4)):
        d = tmp_path / "res" / "solve" / "multi_t" / method
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": "multi_t", "method": method, "config": {"solve": {"iters": 60}},
            "stages": [{"stage": k, "metrics": {"success": p}} for k, p in enumerate(passed)],
            "final": {"success": all(passed), "iou": iou, "seconds": 1.0}}))
        if method == "ours":  # the final state the last stage started from
            (d / "stage_00").mkdir()
            np.savez(d / "stage_00" / "solution.npz", x_final=np.zeros((1, 3)))
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "res")
    monkeypatch.setattr(bench, "TASKS", tasks_dir)
    assert bench.main(["--full", "--iters", "60", "--stages", "multi", "--table-only"]) == 0
    out = json.loads((tmp_path / "res" / "solve_multi_full_60it.json").read_text())["table"]
    assert out["stages_passed"] == {"ours": {"passed": 1, "run": 2},
                                    "final-only": {"passed": 0, "run": 2}}
    row = out["tasks"]["multi_t"]
    # 0.06 apart on a 32^3 grid: the first and last frames overlap in part only.
    assert 0.0 < row["no_action"] < 1.0 and row["single"]["iou"] == 0.4
    md = (tmp_path / "res" / "solve_multi_full_60it.md").read_text()
    assert "| `multi_t` |" in md and "**0.800**" in md and "| 1 / 0 of 2 |" in md
    # final-only's stage 0 kept no state; ours' did, and single has no later stage
    assert "| 0.700 | **0.800**\u2021 | 0.400 |" in md
    assert "\n\n\u2021 a multi-stage result stored before each stage's final state" in md


def test_verify_lists_results_that_would_be_solved_again(bench, tmp_path, monkeypatch, capsys):
    """--verify solves nothing: a summary whose stage results are gone, and one of a task
    that is no longer in the set, are both listed, and the exit status says so."""
    import numpy as np

    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.tasks import Stage, Task, save_task

    obj = cube("block", (0.4, 0.2, 0.5), 0.1)
    frames = [Scene([obj]), Scene([obj.replace(x=obj.x + np.array([0.03, 0, 0], np.float32))])]
    save_task(Task(name="t_one", category="move", keyframes=frames,
                   stages=[Stage("Push it.", "stage(sample('pusher'))", "pusher", 10, 0.5)],
                   sim={"n_grid": 32}), tmp_path / "tasks" / "t_one")
    for task in ("t_one", "gone"):
        d = tmp_path / "res" / "solve" / task / "ours"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": task, "method": "ours", "config": {"solve": {"iters": 60}, "stages": [0]},
            "stages": [], "final": {"success": False, "iou": 0.5, "seconds": 1.0}}))
    torn = tmp_path / "res" / "solve" / "t_one" / "cpdeform" / "summary.json"
    torn.parent.mkdir(parents=True)
    torn.write_text('{"task": "t_one", "meth')
    # JSON, but not a summary: a list, and an object without its final metrics
    not_one = tmp_path / "res" / "solve" / "t_one" / "ours_x" / "summary.json"
    not_one.parent.mkdir(parents=True)
    not_one.write_text("[1, 2]")
    bare = tmp_path / "res" / "solve" / "t_one" / "ours_y" / "summary.json"
    bare.parent.mkdir(parents=True)
    bare.write_text('{"task": "t_one", "method": "ours"}')
    monkeypatch.setattr(bench, "RESULTS", tmp_path / "res")
    monkeypatch.setattr(bench, "TASKS", tmp_path / "tasks")
    assert bench.main(["--full", "--verify"]) == 1
    out = capsys.readouterr().out
    assert "task 'gone' is not in the task set" in out
    assert "t_one (ours): stage 0 would be solved again: no stored result" in out
    assert "cpdeform: summary.json cannot be read: not valid JSON" in out
    assert "ours_x: summary.json cannot be read: not a solve summary (a JSON list" in out
    assert "ours_y: summary.json cannot be read: not a solve summary (no dict 'final')" in out
    assert "0 of 5 stored results are current" in out
    # and the tables leave them out with a line that names each, instead of failing
    rows = bench.collect(bench.all_tasks(), {"cpdeform", "ours"})
    err = capsys.readouterr().err
    assert [r["task"] for r in rows] == ["t_one"]  # the readable one (ours)
    assert f"left out of the tables: {torn}: not valid JSON" in err
    assert f"left out of the tables: {not_one}: not a solve summary" in err
    assert f"left out of the tables: {bare}: not a solve summary" in err
    assert not (tmp_path / "res" / "solve" / "t_one" / "ours" / "stage_00").exists()


def test_seeds_have_their_own_directories(bench):
    assert bench.result_dir("t", "ours", 60, seed=0).name == "ours"  # the stored draw
    assert bench.result_dir("t", "ours", 60, seed=2).name == "ours_s2"
    assert bench.result_dir("t", "cpdeform", 500, "grasp", seed=1).name == "cpdeform-grasp_500it_s1"
    dirs = {bench.result_dir("t", "ours", it, seed=k) for it in (60, 100) for k in (0, 1, 2)}
    assert len(dirs) == 6


def test_seeds_pool_in_a_cell_with_their_spread(bench, tmp_path, monkeypatch):
    """Cells pool every seed's runs and give the standard deviation across seeds of the
    cell's mean IoU; every seed's IoU is listed per task; the one-draw table (seed 0) keeps
    its own files and ignores the other seeds."""
    runs = {("cut_a", 0): 0.9, ("cut_a", 1): 0.7, ("cut_b", 0): 0.5, ("cut_b", 1): 0.5}
    for (task, seed), iou in runs.items():
        d = bench.result_dir(task, "ours", 100, seed=seed).relative_to(bench.RESULTS)
        d = tmp_path / d
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": task, "method": "ours", "config": {"solve": {"iters": 100, "seed": seed}},
            "final": {"success": iou > 0.8, "iou": iou, "seconds": 1.0}}))

    class T:
        def __init__(self, name):
            self.name, self.category, self.stages = name, "cut", [0]

    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    rows = bench.collect([T("cut_a"), T("cut_b")], {"ours"})
    assert sorted((r["task"], r["seed"]) for r in rows) == sorted(runs)
    table, md = bench.build_table(rows)
    cut = table["ours"]["Cut"]
    # per-seed means: seed 0 (0.9 + 0.5) / 2 = 0.7, seed 1 0.6; their sample sd 0.0707
    assert cut["n"] == 4 and cut["iou"] == pytest.approx(0.65) and cut["success"] == 0.25
    assert cut["seeds"] == 2 and cut["iou_sd_across_seeds"] == pytest.approx(0.1 / 2 ** 0.5)
    assert "0.25 / 0.650 ±0.071 (4)" in md
    seeds_md = bench.build_seed_table(rows)
    assert "| `cut_a` | ours | 0.900 | 0.700 | 0.800 | 1/2 |" in seeds_md
    # a task solved with seed 0 only beside them: no spread (the seeds' means would be
    # over different tasks), but its run is pooled
    lone = dict(rows[0], task="cut_c", seed=0, iou=0.3)
    mixed, _ = bench.build_table(rows + [lone])
    assert mixed["ours"]["Cut"]["n"] == 5 and "iou_sd_across_seeds" not in mixed["ours"]["Cut"]
    one, _ = bench.build_table([r for r in rows if r["seed"] == 0])
    assert "iou_sd_across_seeds" not in one["ours"]["Cut"] and one["ours"]["Cut"]["n"] == 2


def test_bad_seeds_are_a_clear_error(bench, capsys):
    for bad in ("a,b", "-1"):
        with pytest.raises(SystemExit):
            bench.main(["--quick", "--seeds", bad, "--table-only"])
        assert "--seeds must be" in capsys.readouterr().err


def test_a_seeded_table_has_its_own_files(bench, tmp_path, monkeypatch):
    for seed, iou in ((0, 0.8), (1, 0.6)):
        d = tmp_path / "solve" / "cut_half" / ("ours_100it" + ("" if seed == 0 else f"_s{seed}"))
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": "cut_half", "method": "ours", "config": {"solve": {"iters": 100, "seed": seed}},
            "final": {"success": seed == 0, "iou": iou, "seconds": 1.0}}))
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    args = ["--full", "--iters", "100", "--stages", "single", "--table-only"]
    assert bench.main(args + ["--seeds", "0,1"]) == 0 and bench.main(args) == 0
    pooled = json.loads((tmp_path / "solve_table_full_100it_seeds0-1.json").read_text())
    assert pooled["seeds"] == [0, 1] and pooled["table"]["ours"]["Cut"]["n"] == 2
    md = (tmp_path / "solve_table_full_100it_seeds0-1.md").read_text()
    assert "pooled over seeds 0, 1" in md and "| `cut_half` | ours | 0.800 | 0.600 |" in md
    one = json.loads((tmp_path / "solve_table_full_100it.json").read_text())
    assert one["table"]["ours"]["Cut"] == {"success": 1.0, "iou": 0.8, "n": 1}


# A solver setting other than the plain one: (its option, the field it records, the
# budget, its own table's tag, words of that table's header, a refused value, the refusal)
VARIANTS = {
    "plateau restarts": (["--patience", "20"], {"patience": 20}, 200, "full_200it_p20",
                         "half the step after 20", "0", "--patience must be >= 1"),
    "cosine step": (["--lr-schedule", "cosine"], {"lr_schedule": "cosine"}, 100,
                    "full_100it_cosine", "a cosine step from 0.02 down to 0.001", "linear",
                    "invalid choice: 'linear'"),
    "probed starts": (["--starts", "4"], {"starts": 4}, 500, "full_500it_k4",
                      "best of 4 sampled poses", "0", "--starts must be >= 1"),
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_solver_variants_have_their_own_table(bench, tmp_path, monkeypatch, capsys, variant):
    """Results solved with another solver setting (restarts on a plateau, the cosine step,
    the best of K probed starts) make their own table, and the plain setting's table at the
    same budget keeps only its own results (older summaries, which did not record the
    setting, are of the plain one)."""
    option, field, iters, tag, words, bad, refusal = VARIANTS[variant]
    for rec, iou in (({}, 0.64), (field, 0.80)):
        d = tmp_path / bench.result_dir("cut_left", "ours", iters, **rec).relative_to(
            bench.RESULTS)
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": "cut_left", "method": "ours", "config": {"solve": {"iters": iters, **rec}},
            "final": {"success": iou > 0.72, "iou": iou, "seconds": 1.0}}))
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    args = ["--full", "--stages", "single", "--table-only"] + (
        [] if iters == 500 else ["--iters", str(iters)])
    assert bench.main(args + option) == 0 and bench.main(args) == 0
    own = json.loads((tmp_path / f"solve_table_{tag}.json").read_text())
    ((key, value),) = field.items()
    assert own[key] == value and own["table"]["ours"]["Cut"]["iou"] == 0.8
    assert words in (tmp_path / f"solve_table_{tag}.md").read_text()
    plain = json.loads((tmp_path / ("solve_table_full.json" if iters == 500 else
                                    f"solve_table_full_{iters}it.json")).read_text())
    assert plain["table"]["ours"]["Cut"]["iou"] == 0.64
    with pytest.raises(SystemExit):
        bench.main(args + [option[0], bad])
    assert refusal in capsys.readouterr().err


def test_paired_rows_compare_on_the_tasks_both_were_solved_on(bench):
    """The category cells average over whatever tasks a method has; the paired row of a
    baseline takes only the tasks ours has too, so a baseline run on its best tasks alone
    cannot look ahead. Seed 0 is the draw compared; multi-stage tasks are left out."""
    rows = [_row("a", "cut", "ours", True, 0.9), _row("b", "cut", "ours", False, 0.5),
            _row("c", "move", "ours", True, 0.8),
            _row("a", "cut", "cpdeform", True, 0.95), _row("b", "cut", "cpdeform", False, 0.4),
            _row("z", "cut", "cpdeform", True, 0.99),  # ours has no result on z
            _row("c", "move", "no-optimize", False, 0.8),  # equal IoU: neither side
            _row("m", "multi", "ours", False, 0.6, stages=3),
            _row("m", "multi", "no-sample", True, 0.9, stages=3)]
    rows.append({**_row("b", "cut", "cpdeform", True, 0.99), "seed": 1})  # not the draw
    table, md = bench.build_paired_table(rows)
    assert set(table) == {"cpdeform", "no-optimize"}  # no-sample only on a multi-stage task
    cp = table["cpdeform"]
    assert cp["tasks"] == ["a", "b"]
    assert cp["ours"] == {"success": 1, "iou": pytest.approx(0.7)}
    assert cp["baseline"] == {"success": 1, "iou": pytest.approx(0.675)}
    assert (cp["ours_higher"], cp["ours_lower"], cp["baseline_ahead_on"]) == (1, 1, ["a"])
    no = table["no-optimize"]
    assert (no["ours_higher"], no["ours_lower"]) == (0, 0)
    lines = md.splitlines()
    # rows in the order of the category table's
    assert lines[2] == "| no-optimize | 1 | 1/1 / 0.800 | 0/1 / 0.800 | 0 / 0 | none |"
    assert lines[3] == "| cpdeform | 2 | 1/2 / 0.700 | 1/2 / 0.675 | 1 / 1 | `a` |"
    assert bench.build_paired_table([_row("a", "cut", "ours", True, 0.9)]) == ({}, "")


def test_multi_stage_draws_pair_by_task_and_seed(bench):
    """Ours against another method on the multi-stage tasks pairs each (task, seed) draw
    that both have: a draw only one of them has is left out, every seed counts (one draw
    of a chain is not the method), equal IoUs count on neither side, and "single" (one
    stage for the whole task) gets no stage count."""
    def m(task, method, iou, passed, seed=0, run=3, last=None):  # a task of three stages
        return {**_row(task, "multi", method, passed == run, iou, stages=3),
                "seed": seed, "stages_passed": passed, "stages_run": run,
                "last_passed": passed == run if last is None else last}

    rows = [m("a", "ours", 0.9, 3), m("a", "ours", 0.6, 2, seed=1), m("b", "ours", 0.5, 1),
            m("a", "final-only", 0.8, 0), m("a", "final-only", 0.7, 1, seed=1, last=True),
            m("b", "final-only", 0.5, 0),  # equal IoU
            m("c", "final-only", 0.99, 3),  # ours has no draw of c
            m("a", "single", 0.4, 0, run=1),
            _row("s", "cut", "final-only", True, 1.0)]  # a single-stage task: left out
    table, md = bench.build_multi_paired(rows)
    assert list(table) == ["final-only", "single"]  # in the multi-stage table's order
    fo = table["final-only"]
    assert fo["draws"] == [["a", 0], ["a", 1], ["b", 0]]
    assert fo["ours"] == {"solved_whole": 1, "last_reached": 1, "iou": pytest.approx(2.0 / 3),
                          "stages_passed": 6, "stages_run": 9}
    # the last key frame reached without the ones before it: not solved whole
    assert fo["other"] == {"solved_whole": 0, "last_reached": 1, "iou": pytest.approx(2.0 / 3),
                           "stages_passed": 1, "stages_run": 9}
    assert (fo["ours_higher"], fo["ours_lower"], fo["other_ahead_on"]) == (1, 1, [["a", 1]])
    lines = md.splitlines()
    assert lines[2] == ("| final-only | 3 | 1/3 / 1/3 / 0.667 / 6 of 9 | 0/3 / 1/3 / 0.667 / "
                        "1 of 9 | 1 / 1 | `a` (seed 1) |")
    assert lines[3] == ("| single | 1 | 1/1 / 1/1 / 0.900 / - | 0/1 / 0/1 / 0.400 / - | 1 / 0 "
                        "| none |")
    # one seed: the seed is not named
    _, one = bench.build_multi_paired([r for r in rows if r.get("seed", 0) == 0]
                                      + [m("b", "final-only", 0.7, 0)])
    assert one.splitlines()[2].endswith("| 1 / 1 | `b` |")
    assert bench.build_multi_paired([m("a", "ours", 0.9, 3)]) == ({}, "")


def test_every_task_row_shows_each_method_its_misses_and_its_best(bench):
    """The per-task table: one row per single-stage task with a result, in the category
    order, the lowest seed's IoU per method, "(miss)" on a failed stage, the best in bold,
    "-" for a method not run there; multi-stage tasks are left to their own table."""
    class T:
        def __init__(self, name, cat, threshold):
            self.name, self.category = name, cat
            self.stages = [type("S", (), {"threshold": threshold})()]

    tasks = [T("c", "cut", 0.8), T("a", "deform", 0.75), T("b", "deform", 0.5),
             T("m", "multi", 0.6)]
    rows = [_row("c", "cut", "ours", True, 0.9), _row("c", "cut", "cpdeform", False, 0.6),
            _row("a", "deform", "ours", False, 0.7), _row("a", "deform", "no-sample", True, 0.8),
            _row("m", "multi", "ours", True, 0.9, stages=3)]
    rows.append({**_row("c", "cut", "cpdeform", True, 0.95), "seed": 1})  # not the draw
    table, md = bench.build_task_table(rows, tasks)
    assert list(table) == ["a", "c"]  # Deform before Cut; b has no result, m is multi-stage
    assert table["c"] == {"threshold": 0.8, "ours": {"iou": 0.9, "success": True},
                          "cpdeform": {"iou": 0.6, "success": False}}
    lines = md.splitlines()
    assert lines[0] == "| task (threshold) | ours | no-sample | cpdeform |"
    assert lines[2] == "| `a` (0.75) | 0.700 (miss) | **0.800** | - |"
    assert lines[3] == "| `c` (0.80) | **0.900** | - | 0.600 (miss) |"
    assert bench.build_task_table([_row("m", "multi", "ours", True, 0.9, stages=3)],
                                  tasks) == ({}, "")


def test_the_random_tool_sample_is_solved_when_asked_and_shown_beside_sample(
        bench, tmp_path, monkeypatch, capsys):
    """"no-sample-tool" is out of the default methods (make bench's quick table keeps to
    its 30 minutes), is solved on single- and multi-stage tasks where --methods names it,
    and sits beside "- Sample" in the tables."""
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--iters", "100", "--tasks", "move_push,multi_rope_u", "--status"]
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith("9 solves (100it each)") and "no-sample-tool" not in out
    assert bench.main(argv + ["--methods", "no-sample-tool,ours"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("4 solves (100it each): 4 missing")
    assert "not started, no-sample-tool (2): move_push, multi_rope_u" in out

    class T:
        name, category, stages = "a", "deform", [type("S", (), {"threshold": 0.5})()]

    rows = [_row("a", "deform", m, True, iou) for m, iou in
            (("cpdeform", 0.6), ("no-sample-tool", 0.7), ("ours", 0.9), ("no-sample", 0.8))]
    assert bench.build_task_table(rows, [T()])[1].splitlines()[0] == (
        "| task (threshold) | ours | no-sample | no-sample-tool | cpdeform |")
    assert list(bench.build_paired_table(rows)[0]) == ["no-sample", "no-sample-tool", "cpdeform"]


def test_status_says_what_is_done_running_stopped_and_left(bench, tmp_path, monkeypatch, capsys):
    """--status solves nothing and reads each selected solve's state from its files: a
    summary (done), a summary stored with other solver settings than today's or one whose
    stage the run would solve again (outdated: the next run solves it again; `make bench`
    once said "done" of results it then spent hours solving again), a held directory
    (running, how far its checkpoint is),
    checkpoints nobody holds (stopped), a torn summary (unreadable), nothing (not
    started), and the time left at the stored solves' pace per stage."""
    import numpy as np

    from jaxvl.solve.io import exclusive

    res = tmp_path / "solve"

    def summary(task, method, body):
        d = res / task / f"{method}_100it"
        d.mkdir(parents=True)
        (d / "summary.json").write_text(body)

    def record(method):  # the solver settings a run of today's code stores
        return json.loads(json.dumps(bench.solve_record(bench.task_solve_config(
            method, bench.SolveConfig(iters=100, progress=False)))))

    import shutil

    committed = bench.RESULTS / "solve"

    def stored(task, method, src=None):  # a committed result (current by --verify), 100 s
        d = res / task / f"{method}_100it"
        shutil.copytree(committed / task / (src or f"{method}_100it"), d)
        s = json.loads((d / "summary.json").read_text())
        s["final"]["seconds"] = 100.0  # (the pace below; the stage keys ignore it)
        for st in s["stages"]:  # (a result solved again from a stage counts its own)
            st["seconds"] = 100.0 / len(s["stages"])
        (d / "summary.json").write_text(json.dumps(s))
        return d

    stored("move_push", "ours")
    # today's settings, but its stage 0 was stored for another start, goal or program
    edited = stored("wind_arc", "ours") / "stage_00" / "result.json"
    edited.write_text(json.dumps({**json.loads(edited.read_text()), "stage_key": "0" * 16}))
    # a summary alone: the run would solve its stage 0 (a "done" that nothing backs)
    summary("wind_arc", "cpdeform", json.dumps({
        "task": "wind_arc", "method": "cpdeform", "config": {"solve": record("cpdeform")},
        "final": {"success": True, "iou": 0.9, "seconds": 100.0}}))
    # drawn before "- Sample"'s random pose had a version (as the 56 stored in 2026)
    old = {k: v for k, v in record("no-sample").items() if k != "sample_version"}
    summary("wind_arc", "no-sample", json.dumps({
        "task": "wind_arc", "method": "no-sample", "config": {"solve": old},
        "final": {"success": False, "iou": 0.3, "seconds": 100.0}}))
    summary("move_push", "no-sample", '{"task": "move_push", "meth')

    def checkpoint(task, method, stage, r, it):
        d = res / task / f"{method}_100it" / f"stage_{stage:02d}"
        d.mkdir(parents=True, exist_ok=True)
        np.savez(d / f"checkpoint_{r}.npz", iteration=np.int64(it))
        return d.parent

    # CPDeform's three rounds of 33 iterations: 66 of 99 reached
    checkpoint("move_push", "cpdeform", 0, 0, 33)
    checkpoint("move_push", "cpdeform", 0, 1, 33)
    held = checkpoint("move_push", "no-optimize", 0, 0, 25)
    multi = checkpoint("multi_rope_u", "ours", 1, 0, 50)
    (multi / "stage_00" / "result.json").parent.mkdir(parents=True)
    (multi / "stage_00" / "result.json").write_text("{}")
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--iters", "100", "--tasks", "move_push,wind_arc,multi_rope_u",
            "--status"]
    with exclusive(held):
        assert bench.main(argv) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0] == ("13 solves (100it each): 1 done, 3 outdated, 1 running, 2 stopped, "
                        "5 missing, 1 unreadable")
    assert any(ln.split()[:3] == ["outdated", "wind_arc", "no-sample"]
               and "stored with other settings (sample_version: stored none, now 2)" in ln
               and ln.endswith("the next run solves it again") for ln in lines)
    assert (f"  outdated {'wind_arc':24s} {'ours':12s} stage 0: its program, tools, start or "
            "goal changed since it was stored; the next run solves it again") in lines
    assert (f"  outdated {'wind_arc':24s} {'cpdeform':12s} stage 0: no stored result; the "
            "next run solves it again") in lines
    assert any(ln.split()[:4] == ["running", "move_push", "no-optimize", "25"]
               and f"by process {os.getpid()} on " in ln for ln in lines)
    assert any(ln.split()[:4] == ["stopped", "move_push", "cpdeform", "67"] for ln in lines)
    assert any(ln.split()[:7] == ["stopped", "multi_rope_u", "ours", "stage", "2", "of", "3,"]
               and "50 % of its iterations" in ln for ln in lines)
    assert "not started, ours" not in out and "not started, no-optimize (1): wind_arc" in out
    assert "not started, final-only (1): multi_rope_u" in out
    assert "unreadable move_push no-sample" in out and "not valid JSON" in out
    # 100 s a stage (every stored solve, the outdated ones too): wind_arc 4 x 100 (its
    # three outdated ones whole), move_push's cpdeform 100/3, no-optimize 75 and no-sample
    # 100, multi_rope_u's ours 150 and its four other methods 300 each: 1958 s
    assert "about 33 min of solve time left" in out
    assert sorted(p.name for p in (res / "wind_arc").iterdir()) == [
        "cpdeform_100it", "no-sample_100it", "ours_100it"]
    # an outdated result being solved again shows as running, not as outdated
    with exclusive(res / "wind_arc" / "no-sample_100it"):
        assert bench.main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == ("13 solves (100it each): 1 done, 2 outdated, 1 running, 3 stopped, "
                        "5 missing, 1 unreadable")  # no-optimize is no longer held
    assert any(ln.split()[:3] == ["running", "wind_arc", "no-sample"]
               and "being solved again (stored with other settings (sample_version" in ln
               and "): 0 % of its iterations" in ln for ln in lines)
    # how far a solve of a stored multi-stage result has come: from the files it wrote
    # since it took the directory, not the old stages' (or it would read as nearly done)
    again = stored("multi_rope_u", "final-only", src="final-only")  # 60 iterations
    with exclusive(again):
        (again / "stage_00" / "result.json").touch()
        np.savez(again / "stage_01" / "checkpoint_0.npz", iteration=np.int64(30))
        assert bench.main(argv) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines()
                if ln.split()[:3] == ["running", "multi_rope_u", "final-only"])
    assert "being solved again (stored with other settings (iters: stored 60, now 100" in line
    assert line.split(")): ")[-1].startswith("stage 2 of 3, 30 % of its iterations")


def test_a_stage_under_way_is_timed_at_its_own_pace(bench, tmp_path, monkeypatch, capsys):
    """A stage with checkpoints that record their seconds is timed at its own pace, and
    the stages after it at that pace weighed by the task's stored stage times (any budget:
    the ratios between stages carry over where the seconds do not). multi_tower's first
    stage at 500 once took 13 s an iteration (its first 50), where the median stored stage
    gave the chain 77 min. A stopped solve whose checkpoints lack seconds, with nothing stored at its
    budget, is said to have no estimate."""
    import numpy as np

    res = tmp_path / "solve" / "multi_rope_u"
    old = res / "ours"  # 60 iterations: the last stage half as slow an iteration
    old.mkdir(parents=True)
    (old / "summary.json").write_text(json.dumps({
        "task": "multi_rope_u", "method": "ours", "config": {"solve": {"iters": 60}},
        "final": {"success": True, "iou": 0.9, "seconds": 150.0},
        "stages": [{"seconds": s, "iters_run": [60]} for s in (60.0, 60.0, 30.0)]}))
    assert bench.stage_weights(res, 3) == pytest.approx([0.4, 0.4, 0.2])
    assert bench.stage_weights(res, 2) is None  # no chain of two stored
    d = res / "ours_500it"
    (d / "stage_01").mkdir(parents=True)
    (d / "stage_00").mkdir()
    (d / "stage_00" / "result.json").write_text("{}")
    # 100 of 500 iterations of stage 2 in 200 s: 400 more at 2 s, and stage 3's 500 at 1 s
    np.savez(d / "stage_01" / "checkpoint_0.npz", iteration=np.int64(100),
             seconds=np.float64(200.0))
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--stages", "multi", "--iters", "500", "--tasks", "multi_rope_u",
            "--status"]
    assert bench.main([*argv, "--methods", "ours"]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert last == ("about 22 min of solve time left (one solve after another) at 1 under "
                    "way at its own pace so far (seconds per iteration from its checkpoints, "
                    "the stages after weighed by the task's stored stage times)")
    # without seconds in its checkpoint, and no solve stored at 500, nothing to go by
    e = res / "final-only_500it" / "stage_00"
    e.mkdir(parents=True)
    np.savez(e / "checkpoint_0.npz", iteration=np.int64(25))
    assert bench.main([*argv, "--methods", "ours,final-only"]) == 0
    last = capsys.readouterr().out.splitlines()[-1]
    assert last.startswith("about 22 min of solve time left (one solve after another) at 1 ")
    assert last.endswith("; 1 more with no stored solve at this budget to estimate from")
    assert bench.main([*argv, "--methods", "final-only"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == (
        "no stored solve at this budget to estimate the time left from")
    # "single" runs one optimisation over the whole chain: no stage of three, none after
    g = res / "single_500it" / "stage_00"
    g.mkdir(parents=True)
    np.savez(g / "checkpoint_0.npz", iteration=np.int64(50), seconds=np.float64(300.0))
    assert bench.main([*argv, "--methods", "single"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1] == (f"  stopped  {'multi_rope_u':24s} {'single':12s} 10 % of its "
                      "iterations at 6.0 s an iteration; the next run resumes it")
    assert out[-1].startswith("about 45 min of solve time left")  # 450 more at 6 s
    # one iteration's seconds are mostly its compile: no pace from them
    np.savez(g / "checkpoint_0.npz", iteration=np.int64(1), seconds=np.float64(17.0))
    assert bench.main([*argv, "--methods", "single"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "s an iteration" not in out[1] and out[-1] == (
        "no stored solve at this budget to estimate the time left from")


def test_a_result_stale_from_a_later_stage_counts_only_the_stages_left(
        bench, tmp_path, monkeypatch, capsys):
    """A stored 3-stage result whose last stage's program was edited is solved again from
    that stage: the run reads the first two back. --status says so, counts the two as done
    (multi_snowman's push, edited, was estimated at 108 min, a whole chain at the median
    stage, where it took 17) and, on the processor that stored it, takes the time left
    from that stage's own stored time; while it is being solved, the running line names
    the stage it is at, not the first (the reused stages' files are older than the lock)."""
    import shutil

    import numpy as np

    from jaxvl.solve.io import exclusive

    d = tmp_path / "solve" / "multi_rope_u" / "final-only"
    shutil.copytree(bench.RESULTS / "solve" / "multi_rope_u" / "final-only", d)
    s = json.loads((d / "summary.json").read_text())
    for st, sec in zip(s["stages"], (400.0, 500.0, 120.0)):
        st["seconds"] = sec
    s["final"]["seconds"] = 1020.0
    (d / "summary.json").write_text(json.dumps(s))
    last = d / "stage_02" / "result.json"
    last.write_text(json.dumps({**json.loads(last.read_text()), "stage_key": "0" * 16}))
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--stages", "multi", "--iters", "60", "--tasks", "multi_rope_u",
            "--methods", "final-only", "--status"]

    def status(cpu):
        monkeypatch.setattr(bench, "cpu_model", lambda: cpu)
        assert bench.main(argv) == 0
        return capsys.readouterr().out.splitlines()

    lines = status(s["machine"]["cpu"])
    assert lines[1] == (f"  outdated {'multi_rope_u':24s} {'final-only':12s} stage 2: its "
                        "program, tools, start or goal changed since it was stored; the next "
                        "run solves it again from stage 3 of 3 (it reads back the first 2)")
    assert lines[-1].startswith("about 2 min of solve time left")  # its own 120 s
    # on another processor its stored times say less than the pace per stage (here its
    # own, 1020 s over three stages), counted once, for the one stage left: 340 s
    lines = status("another processor")
    assert lines[-1].startswith("about 6 min of solve time left")
    # on the processor of its first two stages, which did not solve the third (this
    # chain's record: the third was solved on the AVX-512 EPYC), its time does not count
    # either: the third's own 120 s are another processor's pace
    cpus = [st["machine"]["cpu"] for st in s["stages"]]
    assert cpus[0] == cpus[1] != cpus[2] == s["machine"]["cpu"]
    lines = status(cpus[0])
    assert lines[-1].startswith("about 6 min of solve time left")
    with exclusive(d):
        np.savez(d / "stage_02" / "checkpoint_0.npz", iteration=np.int64(30))
        lines = status(s["machine"]["cpu"])
    assert lines[1].split()[:3] == ["running", "multi_rope_u", "final-only"]
    assert "): stage 3 of 3, 50 % of its iterations" in lines[1]
    assert lines[-1].startswith("about 1 min of solve time left")  # half of its 120 s


def test_workers_share_a_gpu_s_memory_unless_the_user_chose(bench, monkeypatch):
    """Two workers on one GPU would each reserve JAX's default 75 % of its memory; they get
    0.45 each (0.225 for four), and nothing is set for one worker or where the user has
    set an allocator variable."""
    assert bench.worker_env(2, {}) == {"XLA_CLIENT_MEM_FRACTION": "0.450"}
    assert bench.worker_env(4, {"PATH": "/bin"}) == {"XLA_CLIENT_MEM_FRACTION": "0.225"}
    assert bench.worker_env(1, {}) == {}
    for var in bench.ALLOCATOR_VARS:
        assert bench.worker_env(2, {var: "false"}) == {}
    # this jaxlib's GPU client options take it (a name it ignored would leave the 75 %);
    # they are read from the environment, so no GPU is needed to see that
    import jaxlib.xla_client as xc

    for var in bench.ALLOCATOR_VARS:
        monkeypatch.delenv(var, raising=False)
    for var, value in bench.worker_env(2, {}).items():
        monkeypatch.setenv(var, value)
    assert xc.generate_pjrt_gpu_plugin_options()["memory_fraction"] == pytest.approx(0.45)


def test_no_sample_results_of_an_old_draw_are_marked(bench, tmp_path, monkeypatch):
    """A "- Sample" result whose summary lacks the random pose's version (drawn with one
    key on every task) is read as version 1 and marked with a dagger wherever it shows,
    with the note saying why; one of today's version, and other methods', are not."""
    class T:
        def __init__(self, name):
            self.name, self.category = name, "cut"
            self.stages = [type("S", (), {"threshold": 0.5})()]

    for method in ("no-sample", "ours"):
        _summary(tmp_path, "old", method, method, {"iters": 60}, iou=0.6)
    _summary(tmp_path, "new", "no-sample", "no-sample",
             {"iters": 60, "sample_version": bench.RANDOM_POSE_VERSION}, success=False, iou=0.4)
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    tasks = [T("old"), T("new")]
    rows = bench.collect(tasks, {"ours", "no-sample"})
    marked = {(r["task"], r["method"]) for r in rows if bench.old_draw(r)}
    assert marked == {("old", "no-sample")}
    _, md = bench.build_task_table(rows, tasks)
    assert "| `old` (0.50) | **0.600** | **0.600**\u2020 |" in md.splitlines()
    assert "| `new` (0.50) | - | **0.400** (miss) |" in md.splitlines()
    table, md = bench.build_table(rows)
    assert table["no-sample"]["Cut"]["old_draw"] == 1 and "old_draw" not in table["ours"]["Cut"]
    assert "| no-sample | 0.50 / 0.500 (2)\u2020 |" in md
    paired, pmd = bench.build_paired_table(rows)
    assert paired["no-sample"]["old_draw"] == 1 and "| no-sample\u2020 | 1 |" in pmd
    # today's draw alone: no mark anywhere
    new = [r for r in rows if r["task"] == "new"]
    assert "\u2020" not in bench.build_table(new)[1] + bench.build_task_table(new, tasks)[1]


ORPHAN_SCRIPT = """
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
sys.path.insert(0, sys.argv[1])
import bench_solve
ex = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                         initializer=bench_solve._exit_with_parent, initargs=(os.getpid(), 0.2))
print(ex.submit(os.getpid).result(), flush=True)
ex.submit(time.sleep, 120)  # a long solve
time.sleep(1.0)
os._exit(0)  # the bench is killed: nothing of the executor's shutdown runs
"""


def test_a_killed_bench_takes_its_workers_with_it(tmp_path):
    """A worker outliving its bench kept solving and holding its cell's lock; it now ends
    within a few of its watcher's periods (0.2 s here) once its parent is gone."""
    import subprocess
    import sys
    import time

    run = subprocess.run([sys.executable, "-c", ORPHAN_SCRIPT, str(REPO / "benchmarks")],
                         capture_output=True, text=True, timeout=300, check=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    worker = int(run.stdout.split()[0])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{worker}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            break
        if state in ("Z", "X"):  # ended, not yet reaped by whoever adopted it
            break
        time.sleep(0.1)
    else:
        os.kill(worker, 9)
        pytest.fail(f"worker {worker} still runs 30 s after its bench ended")


SOLVING_JOB = """
import time
from pathlib import Path

import jax.numpy as jnp

from jaxvl.solve.optimize import OptimConfig, optimize_actions


def solve(ck, started):
    def quad(a):
        d = jnp.sum((a - 0.5) ** 2)
        return d, {"d": d}

    def slow(best):  # a long solve: an iteration every 20 ms or so, no checkpoint due
        Path(started).touch()
        time.sleep(0.02)
        return False

    optimize_actions(quad, 4, 3, OptimConfig(iters=100_000, checkpoint_every=10**6,
                                             progress=False),
                     checkpoint=ck, stop=slow, min_iters=1, check_every=1)
"""

ORPHAN_SOLVING_SCRIPT = """
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
sys.path[:0] = [sys.argv[1], sys.argv[2]]
import bench_solve, solving_job
ex = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                         initializer=bench_solve._exit_with_parent, initargs=(os.getpid(), 0.2))
print(ex.submit(os.getpid).result(), flush=True)
ex.submit(bench_solve._in_worker, solving_job.solve, sys.argv[3], sys.argv[4])
while not os.path.exists(sys.argv[4]):
    time.sleep(0.05)
time.sleep(0.5)
os._exit(0)  # the bench is killed in the middle of the solve's optimisation
"""


def test_a_killed_bench_s_solving_worker_stops_after_its_iteration_with_a_checkpoint(tmp_path):
    """Its watcher sends the orphaned worker SIGTERM, which the optimiser takes as a stop
    at the iteration's end with that iteration's checkpoint, so none of the iterations
    since the last periodic checkpoint (none here: it is due every 10^6) is lost. The
    worker then ends at once: were it left to its watcher's 600 s grace, the run would
    time out."""
    import subprocess
    import sys

    from jaxvl.solve.io import read_npz

    (tmp_path / "solving_job.py").write_text(SOLVING_JOB)
    ck, started = tmp_path / "ck.npz", tmp_path / "started"
    # run() returns once the worker, which holds the captured stderr, has ended too
    run = subprocess.run([sys.executable, "-c", ORPHAN_SOLVING_SCRIPT, str(REPO / "benchmarks"),
                          str(tmp_path), str(ck), str(started)],
                         capture_output=True, text=True, timeout=300, check=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert "has ended; stopping too, after the current iteration" in run.stderr, run.stderr
    assert "SIGTERM: stopping after this iteration with a checkpoint" in run.stderr, run.stderr
    assert ck.exists(), run.stderr[-3000:]
    assert int(read_npz(ck)["iteration"]) >= 1


def test_the_time_left_is_at_this_processor_s_pace_where_it_has_solved(bench, tmp_path):
    """The estimate takes the stored solves' time per stage on this processor where any of
    the selection's were solved here: another processor's can be half or twice as fast."""
    from jaxvl.compile_cache import cpu_model

    def cell(name, method, seconds=None, cpu=None, n=1, sub=""):
        d = tmp_path / name / (method + sub)
        if seconds is not None:
            d.mkdir(parents=True)
            (d / "summary.json").write_text(json.dumps({
                "task": name, "method": method, "config": {"solve": {}},
                "final": {"iou": 0.5, "success": True, "seconds": seconds},
                "machine": {"cpu": cpu}}))
        return (name, method, 0, d, n)

    here, there = cpu_model(), "another processor"
    assert here != there
    cells = [cell("a", "ours", 100.0, here), cell("b", "ours", 900.0, there),
             cell("c", "ours"), cell("c", "cpdeform")]
    out = bench.status_report(cells, 60)
    # ours: this processor's 100 s; cpdeform, never solved: every method's here, 100 s
    assert "about 3 min of solve time left" in out
    assert "the pace of the 1 of the 2 stored ones solved on this processor" in out
    # nothing solved here: every stored solve's pace, ours' median (100 + 900) / 2
    cells = [cell("d", "ours", 100.0, there), cell("e", "ours", 900.0, there), cell("f", "ours")]
    out = bench.status_report(cells, 60)
    assert ("about 8 min of solve time left at the pace of the 2 stored ones, none solved on "
            "this processor:") in out.replace(" (one solve after another)", "")
    out = bench.status_report([cell("g", "ours", 300.0, there), cell("h", "ours")], 60)
    assert "at the pace of the 1 stored one, none solved on this processor:" in out
    # none of the selection stored: other tasks' solves at the same settings give the
    # pace (it said there was nothing to estimate from); the selection's own come first
    sel = [cell("i", "ours"), cell("i", "cpdeform")]
    assert "no stored solve at this budget" in bench.status_report(sel, 60)
    others = [cell("j", "ours", 240.0, here), cell("k", "cpdeform", 600.0, here),
              cell("k", "no-sample", 6000.0, there), *sel]
    out = bench.status_report(sel, 60, others=others)
    assert ("about 14 min of solve time left (one solve after another) at the pace of the 2 "
            "of the 3 stored ones solved on this processor (none of the selection is stored: "
            "other tasks', methods' or seeds' solves at these settings)") in out
    out = bench.status_report([cell("l", "ours", 300.0, there), cell("m", "ours")], 60,
                              others=others)
    assert "the pace of the 1 stored one, none solved on this processor:" in out
    # an opt-in run (--starts 4) none of whose cells is stored: the same tasks' solves
    # without the opt-in come before other tasks' with it (a 4-start solve of another,
    # single-stage task can take three times as long per stage)
    plain = [cell("i", "ours", 60.0, here, sub="_plain"), cell("i", "cpdeform", sub="_plain")]
    out = bench.status_report(sel, 60, others=others, plain=plain,
                              plain_what="this budget without --starts 4")
    assert ("about 2 min of solve time left (one solve after another) at the pace of the 1 "
            "of the 1 stored one solved on this processor (none of the selection is stored: "
            "the same tasks' and methods' solves at this budget without --starts 4)") in out
    # none of those stored either: other tasks' at these settings, as before
    out = bench.status_report(sel, 60, others=others, plain=plain[1:])
    assert "about 14 min" in out and "other tasks', methods' or seeds' solves" in out
    # a stored one being solved again (outdated, now held) still gives its pace
    from jaxvl.solve.io import exclusive

    redo = cell("n", "ours", 480.0, here)
    with exclusive(redo[3]):
        out = bench.status_report([redo], 60, records={redo[3]: {"iters": 60}},
                                  others=others)
    assert "being solved again" in out
    assert ("about 8 min of solve time left (one solve after another) at the pace of the 1 of "
            "the 1 stored one solved on this processor:") in out


def test_a_warm_start_selects_only_the_methods_it_changes(bench, tmp_path, monkeypatch,
                                                          capsys):
    """--init grasp or grasp-on-miss would solve a method it does not apply to just as from
    zeros, under another key: 13 h of duplicate solves for the multi-stage set's
    grasp-on-miss run. By default those methods are left out; naming one is an error."""
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--iters", "100", "--tasks", "move_push,multi_rope_u", "--status"]
    assert bench.main(argv + ["--init", "grasp-on-miss"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("3 solves (100it each): 3 missing")
    assert "not started, ours (2): move_push, multi_rope_u" in out
    assert "not started, no-optimize (1): move_push" in out
    # grasp takes every method that solves its stages from the sampled pose: the
    # multi-stage baselines solve theirs as ours; "- Sample" and CPDeform do not
    assert bench.main(argv + ["--init", "grasp"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("6 solves (100it each)")
    assert "no-sample" not in out and "cpdeform" not in out and "final-only (1)" in out
    with pytest.raises(SystemExit):
        bench.main(argv + ["--init", "grasp-on-miss", "--methods", "ours,final-only"])
    err = capsys.readouterr().err
    assert "--init grasp-on-miss does not apply to final-only" in err and "ours:" not in err
    assert bench.main(argv + ["--methods", "cpdeform"]) == 0  # zeros apply to all


def test_a_stage_s_retry_shows_as_its_own_progress(bench, tmp_path):
    """grasp-on-miss's second attempt at a stage writes its checkpoints to
    `stage_K/retry1/`; while it runs, the stage's first attempt is at 100 %, so --status
    says how far the retry is instead (it said "100 %" for the whole retry)."""
    import numpy as np

    d = tmp_path / "multi_tower" / "ours-grasp-on-miss"
    (d / "stage_00").mkdir(parents=True)
    (d / "stage_00" / "result.json").write_text("{}")
    (d / "stage_01" / "retry1").mkdir(parents=True)
    np.savez(d / "stage_01" / "checkpoint_0.npz", iteration=np.int64(60))
    p = bench.cell_progress(d, 3, "ours", 60)
    assert (p["state"], p["stages_done"], p["stage_frac"], p["retry"]) == ("stopped", 1, 0.0,
                                                                           True)
    np.savez(d / "stage_01" / "retry1" / "checkpoint_0.npz", iteration=np.int64(15))
    assert bench.cell_progress(d, 3, "ours", 60)["stage_frac"] == 0.25
    out = bench.status_report([("multi_tower", "ours", 0, d, 3)], 60)
    assert "stopped  multi_tower              ours         stage 2 of 3, its retry with the " \
           "grasp script, 25 % of its iterations; the next run resumes it" in out


def test_a_stage_running_on_past_its_iterations_says_how_far(bench, tmp_path):
    """With --max-iters a stage that misses its key frame runs on past --iters; --status
    said "100 % of its iterations" for all of that. It now counts the iterations against
    the most the stage may take, and the time left says it counts such a stage as done."""
    import numpy as np

    d = tmp_path / "move_push" / "ours_60to300it"
    (d / "stage_00").mkdir(parents=True)
    np.savez(d / "stage_00" / "checkpoint_0.npz", iteration=np.int64(120))
    done = tmp_path / "wind_arc" / "ours_60to300it"
    done.mkdir(parents=True)
    (done / "summary.json").write_text(json.dumps({
        "task": "wind_arc", "method": "ours", "config": {"solve": {}},
        "final": {"iou": 0.9, "success": True, "seconds": 600.0}}))
    cells = [("move_push", "ours", 0, d, 1), ("wind_arc", "ours", 0, done, 1)]
    out = bench.status_report(cells, 60, max_iters=300)
    assert ("stopped  move_push                ours         120 of up to 300 iterations (not "
            "at its key frame after 60); the next run resumes it") in out
    assert out.endswith("; a stage running on past its 60 iterations (up to 300) counts as "
                        "done")
    np.savez(d / "stage_00" / "checkpoint_0.npz", iteration=np.int64(30))
    out = bench.status_report(cells, 60, max_iters=300)
    assert "stopped  move_push                ours         50 % of its iterations" in out
    assert "counts as done" not in out and "about 5 min of solve time left" in out


def test_a_new_seed_s_time_left_is_at_the_pace_of_seed_0(bench, tmp_path, monkeypatch,
                                                          capsys):
    """`--seeds 1` on cells none of which is stored had no estimate; seed 0's solves at
    the same settings (another task's here) give the pace."""
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    argv = ["--full", "--iters", "100", "--methods", "ours", "--tasks", "move_push",
            "--status", "--seeds", "1"]
    assert bench.main(argv) == 0
    assert "no stored solve at this budget" in capsys.readouterr().out
    d = bench.result_dir("wind_arc", "ours", 100)  # seed 0, another task
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({
        "task": "wind_arc", "method": "ours", "config": {"solve": {}},
        "final": {"iou": 0.9, "success": True, "seconds": 300.0}}))
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert "not started, ours (1): move_push (seed 1)" in out
    assert ("about 5 min of solve time left (one solve after another) at the pace of the 1 "
            "stored one, none solved on this processor (none of the selection is stored: "
            "other tasks', methods' or seeds' solves at these settings)") in out


def test_an_opt_in_run_s_time_left_is_at_the_pace_of_the_same_task_without_it(
        bench, tmp_path, monkeypatch, capsys):
    """`--starts 4` on a task none of whose 4-start solves is stored took its pace from
    other tasks' 4-start solves (a single-stage task's, three times as long per stage as a
    multi-stage task's stage); the same task's 1-start solve at this budget comes first."""
    monkeypatch.setattr(bench, "RESULTS", tmp_path)

    def store(task, seconds, starts=1):
        d = bench.result_dir(task, "ours", 100, starts=starts)
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": task, "method": "ours", "config": {"solve": {}},
            "final": {"iou": 0.9, "success": True, "seconds": seconds}}))

    store("wind_arc", 3000.0, starts=4)  # another task, at these settings
    argv = ["--full", "--iters", "100", "--methods", "ours", "--tasks", "move_push",
            "--status", "--starts", "4"]
    assert bench.main(argv) == 0
    assert "about 50 min" in capsys.readouterr().out
    store("move_push", 600.0)  # the same task, one start
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert ("about 10 min of solve time left (one solve after another) at the pace of the 1 "
            "stored one, none solved on this processor (none of the selection is stored: the "
            "same tasks' and methods' solves at this budget without --starts 4)") in out


def test_the_backfill_gives_each_stored_stage_the_machine_that_solved_it(tmp_path):
    """benchmarks/backfill_stage_machine.py reads the results' git history: a stage takes
    the machine of the first commit whose summary holds it as stored now, so a chain whose
    first stage a later run read back is of two processors; a stage first stored without a
    processor says so, where the summary names a later run's, unless the replay log has it
    bit for bit on that processor (a replay elsewhere never is). The replay log follows the
    summaries' new digests, and a second run changes nothing."""
    import hashlib
    import subprocess

    spec = importlib.util.spec_from_file_location(
        "backfill", REPO / "benchmarks" / "backfill_stage_machine.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)

    def git(*a):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *a], cwd=tmp_path,
                       check=True, capture_output=True)

    def st(k, iou, sec):
        return {"stage": k, "metrics": {"iou": iou, "success": True}, "seconds": sec}

    def write(sub, machine, stages):
        d = tmp_path / "benchmarks" / "results" / "solve" / "t" / sub
        for s in stages:
            (d / f"stage_{s['stage']:02d}").mkdir(parents=True, exist_ok=True)
            (d / f"stage_{s['stage']:02d}" / "result.json").write_text(json.dumps(s))
        (d / "summary.json").write_text(json.dumps({"machine": machine, "stages": stages}))
        return d

    git("init", "-q")
    write("chain", {"cpu": "A"}, [st(0, 0.5, 10.0), st(1, 0.6, 11.0)])
    write("old", {}, [st(0, 0.7, 12.0)])
    write("hand", {}, [st(0, 0.75, 14.0)])
    git("add", "-A"), git("commit", "-qm", "1")
    # a later run reads stage 0 back and solves stage 1 again, elsewhere; another run
    # reads the old result back and writes its processor over the summary's
    write("chain", {"cpu": "B"}, [st(0, 0.5, 10.0), st(1, 0.8, 13.0)])
    d_old = write("old", {"cpu": "B"}, [st(0, 0.7, 12.0)])
    # given its processor by hand, which the replay log bears out (bit for bit there)
    d_hand = write("hand", {"cpu": "B"}, [st(0, 0.75, 14.0)])
    git("add", "-A"), git("commit", "-qm", "2")
    d = d_old.parent / "chain"
    sha = hashlib.sha256((d / "summary.json").read_bytes()).hexdigest()[:16]
    log = tmp_path / "benchmarks" / "results" / "replay.json"
    log.write_text(json.dumps({"format": 2, "processors": {"B": {"results": {
        "t/chain": {"summary_sha": sha, "solved_on": "B"},
        "t/old": {"bit_for_bit": False}, "t/hand": {"bit_for_bit": True}}}}}))
    assert mod.main([], root=tmp_path) == 0
    s = json.loads((d / "summary.json").read_text())
    assert [x["machine"]["cpu"] for x in s["stages"]] == ["A", "B"]
    assert json.loads((d / "stage_00" / "result.json").read_text())["machine"] == {"cpu": "A"}
    assert json.loads((d_old / "stage_00" / "result.json").read_text())["machine"] == {
        "cpu": None}
    assert json.loads((d_hand / "stage_00" / "result.json").read_text())["machine"] == {
        "cpu": "B"}
    e = json.loads(log.read_text())["processors"]["B"]["results"]["t/chain"]
    assert e == {"summary_sha": hashlib.sha256((d / "summary.json").read_bytes()).hexdigest()[:16],
                 "solved_on": "A for stage 1; B for stage 2"}
    before = {p: p.read_bytes() for p in tmp_path.rglob("*.json")}
    assert mod.main([], root=tmp_path) == 0
    assert {p: p.read_bytes() for p in tmp_path.rglob("*.json")} == before
