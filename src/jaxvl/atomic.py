"""Atomic file writes that leave the permissions a plain write would.

`write_bytes(path, data)` writes to a temporary file beside `path`, fsyncs it, renames it
over `path` and fsyncs the directory, so that a process killed at any moment (or a machine
that loses power after the call returns) leaves the old file or the new one, never a torn
or an empty one. Every file jaxvl writes for a user (results, checkpoints, the LLM cache,
reports, task files) goes through here.

`tempfile.mkstemp` creates its file with mode 0600 whatever the umask is; renamed into
place as it is, every result would be unreadable to the rest of a group sharing a results
directory. So the new file gets the mode `open(path, "w")` would give it: the mode of the
file it replaces, or 0666 less the process's umask for a new one. `make_dir` does the same
for a directory made with `tempfile.mkdtemp` (0700) and then published by a rename.

Imports none of jaxvl's subpackages, so that every layer can use it.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import tempfile
import time
from pathlib import Path


def umask() -> int:
    """The process's umask, read without changing it where the system says it (Linux
    4.7+ reports it in /proc/self/status); elsewhere set and restored at once."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def plain_mode(directory: bool = False) -> int:
    """The mode a new file (or directory) made with `open` (or `os.mkdir`) gets now."""
    return (0o777 if directory else 0o666) & ~umask()


def fsync_dir(path: Path) -> None:
    """Make a rename into `path` durable (a no-op where directories cannot be fsynced)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes(path: Path, data: bytes) -> Path:
    """Replace `path` by `data` atomically and durably (see the module docstring); the
    parent directory is made when missing. Returns `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_dir():  # os.replace would name the scratch file, not this path
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
    except FileNotFoundError:
        mode = plain_mode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.filename is None:
            # A full disk or a file size limit: name the file being written, not nothing.
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise
    fsync_dir(path.parent)
    return path


# `write_bytes`'s scratch files: "." + the file's name + "." + mkstemp's 8 characters + ".tmp".
_SCRATCH = re.compile(r"\..+\.[a-z0-9_]{8}\.tmp")


def remove_stale_scratch(root: Path, older_than: float = 300.0) -> list[Path]:
    """Remove the scratch files of `write_bytes` calls that died mid-write (a SIGKILL, a
    power cut) under `root`, and return their paths. Only the ones untouched for
    `older_than` seconds go: a live write's scratch file looks the same, and the largest
    file jaxvl writes takes seconds. For a directory whose writers hold its lock (a results
    directory under `jaxvl.solve.io.exclusive`), where no one else's file has that name."""
    removed = []
    now = time.time()
    for p in Path(root).rglob(".*.tmp"):
        if not _SCRATCH.fullmatch(p.name):
            continue
        try:
            st = p.lstat()
            if stat.S_ISREG(st.st_mode) and now - st.st_mtime > older_than:
                p.unlink()
                removed.append(p)
        except FileNotFoundError:  # removed meanwhile
            continue
    return removed


def write_text(path: Path, text: str) -> Path:
    """`write_bytes` of `text` in UTF-8."""
    return write_bytes(path, text.encode("utf-8"))


def make_dir(prefix: str, parent: Path) -> Path:
    """A new, uniquely named directory in `parent` (as `tempfile.mkdtemp`) with the mode
    `os.mkdir` would give it, for a directory that is filled and then renamed into place."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(d, plain_mode(directory=True))
    return d


def set_aside(path: Path) -> Path:
    """Rename `path` to `<name>.unreadable` (or `.unreadable-2`, `-3`, ... when taken), so
    that nothing is lost when a file that cannot be read is replaced. Returns the new path."""
    path = Path(path)
    dest = path.with_name(path.name + ".unreadable")
    k = 2
    while dest.exists():
        dest = path.with_name(f"{path.name}.unreadable-{k}")
        k += 1
    os.replace(path, dest)
    return dest


def not_a_zip(path: Path) -> str | None:
    """Why the file at `path` cannot be an .npz (a zip archive), from its first bytes, or
    None when it starts as one. np.load reads anything else as a pickle and would say it
    "contains pickled (object) data" of a JSON file or of plain garbage."""
    with open(path, "rb") as f:
        head = f.read(6)
    if head.startswith(b"PK"):
        return None
    if not head:
        return "an empty file"
    if head.startswith(b"\x93NUMPY"):
        return "an .npy array, not an .npz archive"
    return f"it starts with {head!r}, where a zip archive starts with b'PK'"
