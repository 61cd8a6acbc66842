"""The solve-quality table of benchmarks/bench_solve.py: aggregation and row labels."""

import importlib.util
import json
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


def test_cells_are_success_rate_and_mean_iou(bench):
    rows = [_row("a", "cut", "ours", True, 0.9), _row("b", "cut", "ours", False, 0.5),
            _row("c", "move", "ours", True, 0.8), _row("a", "cut", "ours+grasp", True, 0.7),
            _row("m", "multi", "ours", False, 0.6, stages=3)]
    table, md = bench.build_table(rows)
    assert table["ours"]["Cut"] == {"success": 0.5, "iou": pytest.approx(0.7), "n": 2}
    assert table["ours"]["Move"]["n"] == 1 and table["ours"]["Multi-stage"]["iou"] == 0.6
    assert table["ours"]["overall"] == {"success": 0.5, "iou": pytest.approx(0.7), "n": 4}
    assert table["ours+grasp"]["overall"]["n"] == 1 and "Move" not in table["ours+grasp"]
    lines = md.splitlines()
    assert lines[0] == "| method | Move | Cut | Multi-stage | overall |"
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
        d = tmp_path / "solve" / "t1" / sub
        d.mkdir(parents=True)
        (d / "summary.json").write_text(json.dumps({
            "task": "t1", "method": method, "config": {"solve": solve},
            "final": {"success": True, "iou": 0.5, "seconds": 2.0}}))
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    rows = bench.collect([T("t1"), T("other")], {"ours"})
    assert sorted(r["method"] for r in rows) == ["ours", "ours+grasp"]  # cpdeform not asked
