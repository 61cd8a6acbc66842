"""benchmarks/readme_tables.py: the README's copies of the stored solve tables stay current."""

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

REPO = Path(__file__).resolve().parents[1]


def _load(name):
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def rt():
    return _load("readme_tables")


@pytest.fixture(scope="module")
def bench():
    return _load("bench_solve")


@pytest.mark.parametrize("doc", ["README.md", "benchmarks/RESULTS.md"])
def test_the_committed_docs_match_the_stored_results(rt, doc):
    """The guard itself: a result committed without `python benchmarks/readme_tables.py`
    (or a figure edited by hand between the markers) fails here, in the README's headline
    tables and in RESULTS.md's full account alike."""
    assert REPO / doc in rt.DOCS  # the script syncs what this test checks
    text = (REPO / doc).read_text()
    assert rt.BLOCK.search(text), f"{doc} has no readme_tables blocks"
    out, changed = rt.sync(text)
    assert changed == [], f"stale blocks in {doc}: {changed}"
    assert out == text


def _row(task, method, success, iou):
    return {"task": task, "category": "cut", "method": method, "stages": 1,
            "success": success, "iou": iou, "iters": 500, "seconds": 1.0, "seed": 0}


def _write_results(bench, d: Path, rows):
    """solve_table_t.{md,json} as bench_solve writes them, from the real table builders."""
    tasks = [SimpleNamespace(name=n, category="cut", stages=[SimpleNamespace(threshold=0.8)])
             for n in sorted({r["task"] for r in rows})]
    paired, pmd = bench.build_paired_table(rows)
    _, tmd = bench.build_task_table(rows, tasks)
    d.mkdir(exist_ok=True)
    (d / "solve_table_t.md").write_text("header\n\n| method | Cut |\n|---|---|\n\n" + pmd
                                        + "\n\n" + tmd + "\n")
    (d / "solve_table_t.json").write_text(json.dumps({"paired": paired}))


README = """intro

<!-- readme_tables: t tasks -->
old
<!-- /readme_tables -->

prose the writer keeps

<!-- readme_tables: t paired-summary -->
**old sentence**
<!-- /readme_tables -->
"""


def test_blocks_are_regenerated_and_rows_without_a_baseline_left_out(rt, bench, tmp_path):
    rows = [_row("a", "ours", True, 0.9), _row("a", "cpdeform", False, 0.5),
            _row("a", "no-sample", True, 0.95), _row("b", "ours", False, 0.7)]
    _write_results(bench, tmp_path, rows)
    out, changed = rt.sync(README, tmp_path)
    assert changed == ["line 3: t tasks", "line 9: t paired-summary"]
    assert "prose the writer keeps" in out and "old sentence" not in out and "\nold\n" not in out
    table = out.split("<!-- readme_tables: t tasks -->\n")[1].split("<!--")[0]
    # task b has ours only: no comparison to show, so not in the README's copy
    assert table.splitlines()[2:] == ["| `a` (0.80) | 0.900 | **0.950** | 0.500 (miss) |"]
    assert ("ours has the higher IoU on 1 of 2 pairs and\nsucceeds on 2 of 2; the baselines "
            "succeed on 1.**") in out
    # "- Sample" first (the table's order), its name never split across lines
    by = out.split("By baseline: ")[1]
    assert by.index('"- Sample"') < by.index("CPDeform") and '"-\n' not in out
    # run again: nothing left to change
    assert rt.sync(out, tmp_path) == (out, [])
    # a new result makes the README stale again
    _write_results(bench, tmp_path, rows + [_row("b", "cpdeform", True, 0.85)])
    # (lines as they stand in the file given: its tasks table is now three lines long)
    assert rt.sync(out, tmp_path)[1] == ["line 3: t tasks", "line 11: t paired-summary"]


def test_check_mode_exits_1_and_names_the_block(rt, bench, tmp_path, capsys):
    _write_results(bench, tmp_path, [_row("a", "ours", True, 0.9),
                                     _row("a", "cpdeform", False, 0.5)])
    readme = tmp_path / "README.md"
    readme.write_text(README)
    args = ["--readme", str(readme), "--results", str(tmp_path)]
    assert rt.main(["--check", *args]) == 1
    assert "line 3: t tasks differs from the stored results" in capsys.readouterr().err
    assert readme.read_text() == README  # --check writes nothing
    assert rt.main(args) == 0
    assert rt.main(["--check", *args]) == 0

    # several documents: each is synced on its own, and --check names the stale one
    results = tmp_path / "RESULTS.md"
    results.write_text(README)
    args = ["--readme", str(readme), str(results), "--results", str(tmp_path)]
    assert rt.main(["--check", *args]) == 1
    err = capsys.readouterr().err
    assert f"{results} line 3: t tasks differs" in err and str(readme) not in err
    assert rt.main(args) == 0
    assert results.read_text() == readme.read_text() != README
    assert rt.main(["--check", *args]) == 0


def test_a_missing_table_or_unknown_block_says_where(rt, tmp_path):
    with pytest.raises(rt.StaleError, match=r"line 3, block t tasks: .*solve_table_t.md"
                                            r" does not exist"):
        rt.sync(README, tmp_path)
    bad = "x\n<!-- readme_tables: t totals -->\n<!-- /readme_tables -->\n"
    with pytest.raises(rt.StaleError, match="line 2, block t totals: unknown block kind"):
        rt.sync(bad, tmp_path)


def test_category_and_seed_blocks_carry_the_note_on_their_marks(rt, bench, tmp_path):
    """`categories` and `seeds` copy the .md's first table and its seed table; a block
    whose table marks a "- Sample" result of the old draw (†) ends with the .md's note,
    wrapped at the README's width with '"- Sample"' never split; a block without a mark
    gets no note."""
    old = {**_row("a", "no-sample", False, 0.6), "draw": 1}
    rows = [_row("a", "ours", True, 0.9), {**_row("a", "ours", True, 0.8), "seed": 1}, old,
            {**old, "seed": 1, "iou": 0.5}]
    _, md = bench.build_table(rows)
    md = "header\n\n" + md + "\n\nEvery seed's final IoU:\n\n" + bench.build_seed_table(rows)
    md += "\n\n" + bench.OLD_DRAW_NOTE + "\n"
    (tmp_path / "solve_table_q.md").write_text(md)
    readme = ("a\n<!-- readme_tables: q categories -->\n<!-- /readme_tables -->\n"
              "b\n<!-- readme_tables: q seeds -->\n<!-- /readme_tables -->\n")
    out, changed = rt.sync(readme, tmp_path)
    assert changed == ["line 2: q categories", "line 5: q seeds"]
    cats = out.split("q categories -->\n")[1].split("<!-- /readme_tables")[0]
    # (two seeds per task: the cells give the spread of the mean across them)
    assert cats.startswith("| method | Cut | overall |\n|---|---|---|\n"
                           "| ours | 1.00 / 0.850 ±0.071 (2) |")
    assert "| no-sample | 0.00 / 0.550 ±0.071 (2)\u2020 |" in cats
    seeds = out.split("q seeds -->\n")[1].split("<!-- /readme_tables")[0]
    assert "| `a` | no-sample\u2020 | 0.600 | 0.500 | 0.550 | 0/2 |" in seeds
    for block in (cats, seeds):
        note = block.split("\n\n")[1]
        assert note.startswith("\u2020 a \"- Sample\" result drawn before version")
        assert max(len(ln) for ln in note.splitlines()) <= rt.WIDTH
        assert not any(ln.startswith(("- ", "Sample")) for ln in note.splitlines())
        assert " ".join(note.split()) == " ".join(bench.OLD_DRAW_NOTE.split())
    # today's draws only: the tables have no mark, and the blocks no note
    (tmp_path / "solve_table_q.md").write_text(
        "header\n\n" + bench.build_table(rows[:2])[1] + "\n\n" + bench.OLD_DRAW_NOTE + "\n")
    cats = rt.render("q", "categories", tmp_path)
    assert "\u2020" not in cats and cats.count("\n") == 3


def test_the_multi_stage_block_copies_its_table_and_its_marks_note(rt, tmp_path):
    """`multi` quotes the table of solve_multi_<tag>.md (the README typed it by hand, and
    its copy had lost the table's † marks), with the note on a mark it shows."""
    md = ("Multi-stage tasks (header)\n\n"
          "| task | no action | ours | no-sample | stages passed: ours / no-sample |\n"
          "|---|---|---|---|---|\n"
          "| `m_a` | 0.300 | **0.800** | 0.400\u2020 | 2 / 0 of 3 |\n\n"
          "\u2020 a \"- Sample\" result of the first draw.\n")
    (tmp_path / "solve_multi_x.md").write_text(md)
    out, changed = rt.sync("<!-- readme_tables: x multi -->\nold\n<!-- /readme_tables -->\n",
                           tmp_path)
    assert changed == ["line 1: x multi"]
    body = out.split("x multi -->\n")[1].split("<!-- /readme_tables")[0]
    assert body.startswith("| task | no action | ours | no-sample |")
    assert "| `m_a` | 0.300 | **0.800** | 0.400\u2020 | 2 / 0 of 3 |" in body
    assert body.rstrip().endswith("\u2020 a \"- Sample\" result of the first draw.")
    with pytest.raises(rt.StaleError, match="solve_multi_y.md does not exist"):
        rt.render("y", "multi", tmp_path)
    # `multi-paired` quotes the same file's ours-against-each-method table, and only it
    md += ("\nOurs against each other method on the draws:\n\n"
           "| ours against | draws | ours: solved whole / mean final IoU / stages passed "
           "| other: solved whole / mean final IoU / stages passed "
           "| ours higher / lower final IoU | other ahead on |\n|---|---|---|---|---|---|\n"
           "| no-sample | 1 | 0/1 / 0.800 / 2 of 3 | 0/1 / 0.400 / 0 of 3 | 1 / 0 | none |\n")
    (tmp_path / "solve_multi_x.md").write_text(md)
    paired = rt.render("x", "multi-paired", tmp_path)
    assert paired.startswith("| ours against | draws |") and "`m_a`" not in paired
    assert paired.rstrip().endswith("| 1 / 0 | none |")
    assert rt.render("x", "multi", tmp_path) == body
