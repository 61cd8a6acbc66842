"""`jaxvl check`: a good program passes; a bad one prints file:line:col and exits 1."""

import numpy as np
import pytest

from jaxvl.cli.main import main
from jaxvl.scene import Scene
from jaxvl.scene.builders import cube
from jaxvl.tasks import Stage, Task, save_task

GOOD = "stage(sample('knife', above('cube')), optimize(require(similar('cube', goal('cube')))))"


@pytest.fixture(scope="module")
def task_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("t")
    c = cube("cube", (0.5, 0.3, 0.5), 0.1, color="blue", density=2e4)
    t = Task("t", "cut", [Scene([c]), Scene([c.replace(x=c.x + np.float32(0.01))])],
             [Stage("cut it", GOOD, "knife", 10, 0.5)], {"n_grid": 16})
    return save_task(t, root / "t")


def test_good_program(task_dir, tmp_path, capsys):
    f = tmp_path / "p.dsl"
    f.write_text(GOOD)
    assert main(["check", str(f), "--task", str(task_dir)]) == 0
    out = capsys.readouterr().out
    assert "tool knife" in out and "above" in out and "ok (1 stage(s))" in out


def test_bad_program_points_at_the_error(task_dir, tmp_path, capsys):
    f = tmp_path / "bad.dsl"
    f.write_text("x = 1\nstage(sample('knife'), optimize(requre(similar('cube', goal('cube')))))")
    assert main(["check", str(f), "--task", str(task_dir), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{f}:2:") and "unknown_function" in err and "require" in err


def test_missing_file_and_bad_stage(task_dir, tmp_path, capsys):
    assert main(["check", str(tmp_path / "none.dsl"), "--task", str(task_dir)]) == 2
    latin1 = tmp_path / "latin1.dsl"  # an editor's Latin-1 save: a message, not a traceback
    latin1.write_bytes(GOOD.replace("'cube', goal", "'cub\xe9', goal").encode("latin-1"))
    assert main(["check", str(latin1), "--task", str(task_dir)]) == 2
    err = capsys.readouterr().err
    assert f"cannot read {latin1}: not UTF-8 text (byte " in err and "xe9" in err
    f = tmp_path / "p.dsl"
    f.write_text(GOOD)
    assert main(["check", str(f), "--task", str(task_dir), "--stage", "4"]) == 2
    assert "stages 0..0" in capsys.readouterr().err


def test_program_text_as_the_argument(task_dir, capsys):
    """What users type first: the program itself, not a file; errors name `<argument>`."""
    assert main(["check", GOOD, "--task", str(task_dir)]) == 0
    assert "<argument>: ok (1 stage(s))" in capsys.readouterr().out
    bad = GOOD.replace("'cube', goal", "'cub', goal")
    assert main(["check", bad, "--task", str(task_dir), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("<argument>:1:") and "cub" in err
    # A program cut short before its first parenthesis is still the program's text: it
    # gets the checker's syntax message, not "no such file".
    assert main(["check", "c = ", "--task", str(task_dir), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("<argument>:1:") and "syntax error" in err


def test_an_error_is_said_once_with_its_source_line(task_dir, capsys):
    """Without --quiet the message comes once, then the line it points into and a caret
    under the spot; a blank argument is an empty program, not the current directory."""
    bad = GOOD.replace("'cube', goal", "'cub', goal")
    assert main(["check", bad, "--task", str(task_dir)]) == 1
    lines = capsys.readouterr().err.rstrip("\n").split("\n")
    assert len(lines) == 3 and lines[0].startswith("<argument>:1:") and "'cub'" in lines[0]
    col = int(lines[0].split(":")[2])
    assert lines[1].strip() == bad.split("\n")[0].strip()
    assert lines[2] == " " * (4 + col - 1) + "^"
    for blank in ("", "  "):
        assert main(["check", blank, "--task", str(task_dir), "--quiet"]) == 1
        assert "<argument>:1:1: structure error: found no stage" in capsys.readouterr().err


def test_conditions_inside_sample_are_listed(task_dir, capsys):
    """A comparison written inside sample(...) scores the drawn poses (it is no box
    constraint): the summary names it, so "pose constraints: none" does not read as if
    the sample had nothing on it."""
    prog = GOOD.replace("sample('knife'", "sample('knife', lt(y('knife'), 0.3)")
    assert prog != GOOD
    assert main(["check", prog, "--task", str(task_dir)]) == 0
    out = capsys.readouterr().out
    assert "pose conditions (scored): lt;" in out
    assert main(["check", GOOD, "--task", str(task_dir)]) == 0
    assert "pose conditions" not in capsys.readouterr().out


def test_a_program_file_with_a_byte_order_mark_checks(task_dir, tmp_path, capsys):
    """Windows editors start a UTF-8 file with a BOM; it was a syntax error at 1:1."""
    f = tmp_path / "bom.dsl"
    f.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert main(["check", str(f), "--task", str(task_dir)]) == 0
    assert "ok (1 stage(s))" in capsys.readouterr().out


def test_a_term_that_compares_a_value_with_itself_is_warned(task_dir, tmp_path, capsys):
    """`similar('cube', 'cube')` (goal(...) forgotten) checks, and is 0 for every
    trajectory; check still passes (exit 0) but warns with the term's position, and a
    term with a goal gets no warning."""
    from jaxvl import dsl
    from jaxvl.tasks import load_task

    f = tmp_path / "same.dsl"
    f.write_text("stage(sample('knife'),\n  optimize(require(similar('cube', 'cube')),\n"
                 "           keep(y(com('cube')) < y(com('cube')))))")
    assert main(["check", str(f), "--task", str(task_dir)]) == 0
    cap = capsys.readouterr()
    lines = [ln for ln in cap.err.splitlines() if "compares a value with itself" in ln]
    assert len(lines) == 2 and lines[0].startswith(f"{f}:2:20: similar(...)")
    assert lines[1].startswith(f"{f}:3:") and "lt(...)" in lines[1]
    assert "ok (1 stage(s))" in cap.out
    task = load_task(task_dir)
    good = dsl.check(dsl.parse(GOOD), task.keyframes[0], task.keyframes[1])
    assert dsl.lint(good) == []
