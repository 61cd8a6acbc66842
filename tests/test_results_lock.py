"""One solve at a time per results directory: a second one is refused at once with who
holds it, and a killed holder leaves no stale lock (the system drops a flock with its
process)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from jaxvl.cli.main import main as cli_main
from jaxvl.eval.run import run_task
from jaxvl.solve.io import LOCK_NAME, ResultsInUseError, exclusive, held_by
from jaxvl.solve.stage import SolveConfig
from jaxvl.tasks import load_task


@pytest.mark.slow
def test_a_second_solve_of_a_held_directory_is_refused_at_once(tiny_push, tmp_path, capsys):
    out = tmp_path / "r"
    task = load_task(tiny_push)
    cfg = SolveConfig(iters=3, n_samples=64, progress=False)  # as the other tiny_push solves
    with exclusive(out):
        assert held_by(out).startswith(f"process {os.getpid()} on ")
        t0 = time.perf_counter()
        with pytest.raises(ResultsInUseError, match=rf"{out} is being written by process "
                                                    rf"{os.getpid()} on .*another results "
                                                    r"directory \(--out\)"):
            run_task(task, "ours", out, cfg)
        assert time.perf_counter() - t0 < 5.0  # refused, not waited for
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing written
        assert cli_main(["solve", str(tiny_push), "--iters", "3", "--samples", "64",
                         "--quiet", "--no-picture", "--out", str(out)]) == 2
        assert "jaxvl solve: ResultsInUseError: " in capsys.readouterr().err
        # reading a result back (--verify) writes nothing and needs no lock
        with pytest.raises(Exception, match="no stored result"):
            run_task(task, "ours", out, cfg, reuse_only=True)
    assert held_by(out) is None
    s = run_task(task, "ours", out, cfg)  # released: the solve goes ahead
    assert (out / "summary.json").is_file() and s["stages"][0]["metrics"]["iou"] >= 0.0
    assert held_by(out) is None  # and lets go when it ends


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    out = tmp_path / "r"
    code = ("import sys, time; from jaxvl.solve.io import exclusive\n"
            "with exclusive(sys.argv[1]):\n    print('held', flush=True); time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        assert held_by(out).startswith(f"process {proc.pid} on ")
        with pytest.raises(ResultsInUseError, match=f"process {proc.pid}"), exclusive(out):
            pass
    finally:
        proc.send_signal(signal.SIGKILL)  # no cleanup code of its runs
        proc.wait(timeout=30)
    assert held_by(out) is None
    with exclusive(out):
        assert held_by(out).startswith(f"process {os.getpid()} ")


def test_a_file_system_without_locks_only_warns(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    ran = []
    with pytest.warns(UserWarning, match="cannot lock it .No locks available.; solving "
                                         "without the guard"), exclusive(tmp_path / "r"):
        ran.append(True)
    assert ran == [True]


def test_a_solve_clears_what_killed_writes_left_in_its_directory(tiny_push, tmp_path):
    """A solve holds its results directory, so a stale scratch file there (a write that was
    killed before its rename) is no one's: the solve removes it, and only it."""
    out = tmp_path / "r"
    (out / "stage_00").mkdir(parents=True)
    stale = out / "stage_00" / ".result.json.abcd_123.tmp"
    mine = out / "notes.txt"
    for f in (stale, mine):
        f.write_text("x")
        os.utime(f, (0, 0))
    run_task(load_task(tiny_push), "ours", out, SolveConfig(iters=3, n_samples=64,
                                                             progress=False))
    assert not stale.exists() and mine.read_text() == "x"
    assert (out / "stage_00" / "result.json").exists()
