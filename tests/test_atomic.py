"""Atomic writes leave the permissions of a plain write, and nothing else behind.

The reference each time is what `open(path, "w")` or `os.mkdir` gives under the same
umask, made beside the file under test: `tempfile` alone would give 0600 (0700), which a
group sharing a results directory cannot read.
"""

import contextlib
import os
import stat

import numpy as np
import pytest

from jaxvl import atomic


@contextlib.contextmanager
def umask(mask):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def mode(p):
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_a_new_file_gets_the_mode_of_a_plain_write(tmp_path, mask):
    with umask(mask):
        assert atomic.umask() == mask  # read without being changed
        (tmp_path / "plain").write_text("x")
        atomic.write_text(tmp_path / "sub" / "atomic", "x")
        os.mkdir(tmp_path / "plain_dir")
        made = atomic.make_dir(".t-", tmp_path)
    assert mode(tmp_path / "sub" / "atomic") == mode(tmp_path / "plain") == 0o666 & ~mask
    assert mode(made) == mode(tmp_path / "plain_dir") == 0o777 & ~mask
    assert (tmp_path / "sub" / "atomic").read_text() == "x"


def test_a_replaced_file_keeps_its_mode_and_nothing_is_left_behind(tmp_path):
    p = tmp_path / "r.json"
    p.write_text("old")
    os.chmod(p, 0o640)
    with umask(0o022):
        atomic.write_text(p, "new")
    assert p.read_text() == "new" and mode(p) == 0o640
    assert [q.name for q in tmp_path.iterdir()] == ["r.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    p = tmp_path / "r.json"
    p.write_text("old")

    def no_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_disk)
    with pytest.raises(OSError, match="No space left"):
        atomic.write_text(p, "new")
    assert p.read_text() == "old"
    assert [q.name for q in tmp_path.iterdir()] == ["r.json"]


def test_a_directory_in_the_way_is_named_and_kept(tmp_path):
    """`-o DIR` by mistake: the error names the path given (os.replace's named the
    scratch file beside it), and the directory and its files stay as they were."""
    d = tmp_path / "out"
    d.mkdir()
    (d / "keep.txt").write_text("mine")
    with pytest.raises(IsADirectoryError) as info:
        atomic.write_text(d, "program")
    assert info.value.filename == str(d)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["out"]
    assert [q.name for q in d.iterdir()] == ["keep.txt"]


def test_every_writer_of_user_files_goes_through_it(tmp_path):
    """Results, checkpoints, the LLM cache, translation reports and task directories all
    come out with a plain write's mode (each was 0600 or 0700 before)."""
    from jaxvl.llm.cache import ResponseCache
    from jaxvl.llm.evaluate import write_report
    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.solve.io import atomic_write_json, atomic_write_npz
    from jaxvl.tasks import Stage, Task, save_task

    with umask(0o022):
        atomic_write_json(tmp_path / "res" / "result.json", {"iou": 0.5})
        atomic_write_npz(tmp_path / "res" / "checkpoint_0.npz", a=np.zeros(3))
        cached = ResponseCache(tmp_path / "llm").put("ab" * 32, {"k": 1}, {"text": "t"})
        write_report({"metrics": {}}, tmp_path / "report.json")
        c = cube("cube", (0.5, 0.2, 0.5), 0.1)
        task = Task("t", "deform", [Scene([c]), Scene([c])],
                    [Stage("press", "stage(sample('board'), optimize())", "board", 10, 0.5)],
                    {})
        saved = save_task(task, tmp_path / "tasks" / "t")
        os.chmod(saved, 0o750)
        again = save_task(task, tmp_path / "tasks" / "t")  # replacing keeps the mode
    for f in (tmp_path / "res" / "result.json", tmp_path / "res" / "checkpoint_0.npz", cached,
              tmp_path / "report.json", *(p for p in saved.iterdir())):
        assert mode(f) == 0o644, f
    assert mode(again) == 0o750


FSIZE_SCRIPT = """
import resource, signal, sys
from jaxvl import atomic
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel ends the process
resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))
try:
    atomic.write_bytes(sys.argv[1], b"x" * 5000)
except OSError as e:
    print(e.errno, e.filename, e.strerror, sep="|")
"""


def test_a_write_past_a_file_size_limit_names_the_file_and_leaves_nothing(tmp_path):
    """A full disk or a file size limit fails in write(), whose OSError names no file, so
    the command line (which prints `cannot use <path>: <reason>` for an OSError with a
    filename) printed a traceback. A real limit, in a process of its own (RLIMIT_FSIZE)."""
    import errno
    import subprocess
    import sys

    p = tmp_path / "result.json"
    p.write_text("old")
    run = subprocess.run([sys.executable, "-c", FSIZE_SCRIPT, str(p)], capture_output=True,
                         text=True, timeout=60, check=True)
    code, name, reason = run.stdout.strip().split("|")
    assert int(code) == errno.EFBIG and name == str(p) and reason == os.strerror(errno.EFBIG)
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == ["result.json"]


KILLED_SCRIPT = """
import os, signal, sys
from jaxvl import atomic
os.fsync = lambda fd: os.kill(os.getpid(), signal.SIGKILL)  # killed between write and rename
atomic.write_bytes(sys.argv[1], b"new")
"""


def test_the_scratch_file_of_a_killed_write_is_removed_once_stale_and_nothing_else(tmp_path):
    """A write killed before its rename leaves `.<name>.XXXXXXXX.tmp` (a SIGKILL runs no
    cleanup). `remove_stale_scratch` removes it once it is older than a live write could
    be, and leaves a fresh one (a write in flight) and every other file alone."""
    import subprocess
    import sys

    d = tmp_path / "stage_00"
    d.mkdir()
    p = d / "result.json"
    p.write_text("old")
    for _ in range(2):  # two killed writes: one long ago, one just now
        run = subprocess.run([sys.executable, "-c", KILLED_SCRIPT, str(p)], check=False,
                             timeout=60)
        assert run.returncode == -9
    scratch = sorted((q for q in d.iterdir() if q.name != "result.json"),
                     key=lambda q: q.stat().st_mtime_ns)  # the first killed write first
    assert len(scratch) == 2 and all(q.name.startswith(".result.json.") for q in scratch)
    assert p.read_text() == "old"
    old, fresh = scratch
    os.utime(old, (os.path.getatime(old) - 3600, os.path.getmtime(old) - 3600))
    others = [tmp_path / ".notes.tmp", tmp_path / "keep.tmp", tmp_path / ".a.b.tmp"]
    for q in others:
        q.write_text("mine")
        os.utime(q, (0, 0))
    assert atomic.remove_stale_scratch(tmp_path) == [old]
    assert not old.exists() and fresh.exists() and p.read_text() == "old"
    assert all(q.read_text() == "mine" for q in others)
    assert atomic.remove_stale_scratch(tmp_path, older_than=-1) == [fresh]
