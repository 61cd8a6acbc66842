"""Atomic, resumable result files.

Everything a solve writes goes through `atomic_write_*`: the data is written to a
temporary file in the same directory, flushed and fsync'ed, then renamed over the
target, so a run killed at any moment leaves either the old file or the new one,
never a torn one. Checkpoints of a long optimisation use the same path, so a
killed run resumes from its last checkpoint.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _atomic_bytes(path: Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if hasattr(obj, "shape") and hasattr(obj, "dtype"):  # jax array
        return _jsonable(np.asarray(obj))
    return obj


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write obj as indented JSON (non-finite floats become null) atomically."""
    text = json.dumps(_jsonable(obj), indent=2, sort_keys=True)
    _atomic_bytes(Path(path), (text + "\n").encode())


def atomic_write_npz(path: Path, **arrays: Any) -> None:
    """Write arrays to a compressed .npz atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    _atomic_bytes(Path(path), buf.getvalue())


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}
