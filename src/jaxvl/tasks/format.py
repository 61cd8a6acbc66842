"""The open task format: a directory with `task.json` and one `.npz` per key frame.

Layout of a task directory:

```
<task>/task.json
<task>/keyframe_000.npz    # the initial scene
<task>/keyframe_001.npz    # the goal of stage 0 (and start of stage 1), ...
```

`task.json` (UTF-8, an object):

| field | type | meaning |
|---|---|---|
| format_version | int | `FORMAT_VERSION` (1); other versions are refused |
| name | str | the task's name (the directory name by convention) |
| category | str | one of `CATEGORIES` |
| description | str | optional free text |
| sim | object | the `SimConfig` fields the key frames were made with |
| objects | list | per object: name, color, shape, material, optional E / nu / yield_stress |
| keyframes | list of str | the key-frame file names, in order (len = len(stages) + 1) |
| stages | list | per stage: instruction, program, tool, horizon, threshold, check_no_break, check_split |

Each key frame is an uncompressed-array zip (`numpy.savez` layout, deflated) with:
`positions` float32 (n, 3), `object_ids` int32 (n,) (index into `objects`, sorted so each
object's particles are contiguous), `E`, `nu`, `yield_stress` float32 (n,) (constant over
each object, equal to the preset with the object's overrides), `colors` uint8 (n, 3) (the
palette colour of each particle's object; float arrays in [0, 1] are accepted on load),
and optionally `tool` (a 0-d unicode string) with `tool_q` float32 (pose_dim,). Every key
frame holds the same particles of the same objects (identities persist), so `object_ids`
are equal across key frames. No pickles: files load with `allow_pickle=False`.

`load_task` validates all of it and raises `TaskFormatError(file, field, message)` for any
fault: a missing or extra field, a wrong type, shape or dtype, NaN or inf, a particle
outside the simulator's particle box, an unknown version, tool or material, key frames
that disagree, a corrupt zip or JSON. `save_task` writes to a temporary directory beside
the target, fsyncs, validates the result by loading it, and renames it into place; the
files are byte-for-byte deterministic (fixed zip timestamps, sorted members), so a task
written twice gives identical files.
"""

from __future__ import annotations

import dataclasses
import errno
import io
import json
import math
import operator
import os
import re
import shutil
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from jaxvl import atomic
from jaxvl.scene.core import PALETTE, Scene, SceneError, SceneObject

FORMAT_VERSION = 1
CATEGORIES = ("deform", "move", "wind", "fold", "cut", "multistage")
TASK_FILE = "task.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_FRAME_ARRAYS = ("positions", "object_ids", "E", "nu", "yield_stress", "colors")
_OPTIONAL_ARRAYS = ("tool", "tool_q")
_DOMAIN_TOL = 1e-6  # the simulator clamps in float32; allow float rounding of the bounds


def _n(k: int, noun: str) -> str:
    """'1 stage', '2 stages'."""
    return f"{k} {noun}" + ("" if k == 1 else "s")


# The most env steps a stage may have: the original's horizons are 20-80 (ANCHORS.md), the
# task set's at most 140; a larger number is a typo, not a task.
MAX_HORIZON = 10_000


class TaskFormatError(ValueError):
    """A task file is invalid. Attributes: file, field, message."""

    def __init__(self, file, field: str, message: str):
        self.file = str(file)
        self.field = field
        self.message = message
        super().__init__(f"{self.file}: {field}: {message}")


@dataclasses.dataclass
class Stage:
    """One stage of a task: go from key frame k to key frame k + 1.

    Attributes:
        instruction: the natural-language instruction of the stage.
        program: the reference program in the DSL (one stage).
        tool: the tool the stage uses (a `jaxvl.sim.TOOLS` name).
        horizon: env steps of the stage.
        threshold: IoU with the goal key frame at or above which the stage succeeds.
        check_no_break: success also requires that no object breaks.
        check_split: success also requires this many pieces (connected components).
    """

    instruction: str
    program: str
    tool: str
    horizon: int
    threshold: float
    check_no_break: bool = False
    check_split: int | None = None

    def __post_init__(self):
        # One spelling in memory and on disk: "rolling pin" and "Rolling-Pin" name the
        # preset `rolling_pin` (get_tool), so comparisons with a program's tool hold.
        from jaxvl.sim.tools import get_tool

        if not isinstance(self.tool, str):
            raise TypeError(f"Stage.tool must be a tool name (str), got {self.tool!r}")
        self.tool = get_tool(self.tool).name
        # NumPy's scalars (a threshold computed as np.float32, a horizon as np.int64) are
        # the numbers they hold; JSON cannot write them. Anything else is refused here,
        # not when the task is saved: 5.7 env steps, a check_no_break of "no".
        try:
            self.horizon = operator.index(self.horizon)
        except TypeError:
            raise TypeError(f"Stage.horizon must be an integer number of env steps, got "
                            f"{self.horizon!r}") from None
        if isinstance(self.threshold, (bool, np.bool_)) or not isinstance(
                self.threshold, (int, float, np.integer, np.floating)):
            raise TypeError(f"Stage.threshold must be a number, got {self.threshold!r}")
        self.threshold = float(self.threshold)
        if not isinstance(self.check_no_break, (bool, np.bool_)):
            raise TypeError(f"Stage.check_no_break must be True or False, got "
                            f"{self.check_no_break!r}")
        self.check_no_break = bool(self.check_no_break)
        if self.check_split is not None:
            if isinstance(self.check_split, (bool, np.bool_)):
                raise TypeError(f"Stage.check_split must be a number of pieces or None, got "
                                f"{self.check_split!r}")
            try:
                self.check_split = operator.index(self.check_split)
            except TypeError:
                raise TypeError(f"Stage.check_split must be a number of pieces or None, got "
                                f"{self.check_split!r}") from None


def bad_task_name(name: str) -> str | None:
    """Why `name` cannot name a task, or None. A name is one path component: results go
    to `runs/<name>/<method>`, so "../x", "a/b" or an absolute path would write elsewhere."""
    if not name or not name.strip():
        return "empty name"
    if name in (".", "..") or any(c in name for c in "/\\\0"):
        return (f"{name!r} is not one folder name (no '/', '\\', '.' or '..'): results are "
                f"written under runs/<name>/")
    return None


@dataclasses.dataclass
class Task:
    """A task: key frames (scenes), the stages between them, and the physics they need.

    `len(keyframes) == len(stages) + 1`; `sim` holds `SimConfig` fields (n_grid, dt,
    substeps, ...) used to make the key frames, so a solver can simulate with the same
    physics (`sim_config()`).
    """

    name: str
    category: str
    keyframes: list[Scene]
    stages: list[Stage]
    sim: dict
    description: str = ""

    def __post_init__(self):
        why = bad_task_name(self.name) if isinstance(self.name, str) else "not a string"
        if why:
            raise ValueError(f"Task name: {why}")
        self.sim = _normalise_sim(self.sim)

    def sim_config(self):
        """The `jaxvl.sim.SimConfig` of this task."""
        from jaxvl.sim.config import SimConfig

        return SimConfig(**self.sim)

    @property
    def n_particles(self) -> int:
        return self.keyframes[0].n if self.keyframes else 0

    @property
    def tools(self) -> list[str]:
        return [s.tool for s in self.stages]


def _normalise_sim(sim) -> dict:
    from jaxvl.sim.config import SimConfig

    if isinstance(sim, SimConfig):  # Task(..., sim=cfg) means the config's fields
        return sim_dict(sim)
    if sim is None:
        return {}
    if not isinstance(sim, dict):
        raise TypeError(f"Task.sim must be a dict of SimConfig fields or a SimConfig, got "
                        f"{type(sim).__name__}")
    return {k: tuple(v) if isinstance(v, list) else v for k, v in sim.items()}


def sim_dict(cfg) -> dict:
    """The fields of a `SimConfig` as a plain dict (tuples kept), for `Task.sim`; a field
    added after the task files were written (`jaxvl.sim.config.ADDED_FIELDS`) only where it
    is not at the value they were made with, so that a task made again is the same file."""
    from jaxvl.sim.config import ADDED_FIELDS

    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)
            if f.name not in ADDED_FIELDS or getattr(cfg, f.name) != ADDED_FIELDS[f.name]}


# ----------------------------------------------------------------------------- writing


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.asarray(arrays[key]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue(), compresslevel=9)
    return buf.getvalue()


def _frame_arrays(scene: Scene, task_objects: list[SceneObject]) -> dict[str, np.ndarray]:
    if [o.name for o in scene.objects] != [o.name for o in task_objects]:
        raise TaskFormatError(
            "<memory>", "keyframes", f"key frames disagree on objects: {scene.names}"
        )
    E, nu, ys = scene.material_arrays()
    colors = (
        np.concatenate(
            [
                np.tile(np.round(np.asarray(o.rgb) * 255).astype(np.uint8), (o.n, 1))
                for o in scene.objects
            ]
        )
        if scene.objects
        else np.zeros((0, 3), np.uint8)
    )
    arrays = {
        "positions": scene.positions().astype(np.float32),
        "object_ids": scene.object_ids().astype(np.int32),
        "E": E,
        "nu": nu,
        "yield_stress": ys,
        "colors": colors,
    }
    if scene.tool is not None:
        arrays["tool"] = np.array(scene.tool)
        if scene.tool_q is not None:
            arrays["tool_q"] = np.asarray(scene.tool_q, np.float32)
    elif scene.tool_q is not None:
        raise TaskFormatError("<memory>", "tool_q", "a tool pose without a tool name")
    return arrays


def _object_meta(o: SceneObject) -> dict:
    meta = {"name": o.name, "color": o.color, "shape": o.shape, "material": o.material}
    for field in ("E", "nu", "yield_stress"):
        v = getattr(o, field)
        if v is not None:
            meta[field] = float(v)
    return meta


def _json_sim(sim: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in sim.items()}


_OBJECT_FIELDS = ("name", "color", "shape", "material", "E", "nu", "yield_stress")


def _objects_differ(first: Scene, kf: Scene) -> str | None:
    """What differs between key frame 0's objects and another key frame's, or None."""
    a, b = first.objects, kf.objects
    if [o.name for o in a] != [o.name for o in b]:
        return (f"key frame 0 has {[o.name for o in a]}, this one {[o.name for o in b]}")
    for oa, ob in zip(a, b):
        for f in _OBJECT_FIELDS[1:]:
            va, vb = getattr(oa, f), getattr(ob, f)
            if va != vb:
                return f"object {oa.name!r}: {f} is {va!r} in key frame 0, {vb!r} here"
    return None


def task_json(task: Task) -> dict:
    """The `task.json` content of a task (a plain JSON-able dict)."""
    if not task.keyframes:
        raise TaskFormatError("<memory>", "keyframes", "a task needs at least one key frame")
    first = task.keyframes[0]
    for k, kf in enumerate(task.keyframes):
        why = _objects_differ(first, kf)
        if why:
            raise TaskFormatError(
                "<memory>", f"keyframes[{k}]", f"key frames disagree on the objects: {why} "
                "(every key frame holds the same objects, in the same order, with the same "
                "name, colour, shape, material and material overrides; only positions change)")
    return {
        "format_version": FORMAT_VERSION,
        "name": task.name,
        "category": task.category,
        "description": task.description,
        "sim": _json_sim(task.sim),
        "objects": [_object_meta(o) for o in first.objects],
        "keyframes": [f"keyframe_{k:03d}.npz" for k in range(len(task.keyframes))],
        "stages": [dataclasses.asdict(s) for s in task.stages],
    }


def _write_file(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


_KEYFRAME_FILE = re.compile(r"keyframe_\d{3,}\.npz")


def _check_target(path: Path) -> None:
    """FileExistsError unless saving a task at `path` can replace what is there whole."""
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise FileExistsError(errno.EEXIST, "is not a directory: a task is saved as one, "
                              "and this would replace it (nothing was written)", str(path))
    if not path.is_dir():
        return
    names = sorted(p.name for p in path.iterdir())
    others = [n for n in names if n != TASK_FILE and not _KEYFRAME_FILE.fullmatch(n)]
    if not others:
        return
    what = ("holds files of its own and no task.json" if TASK_FILE not in names
            else "is a task directory that also holds files of no task")
    shown = ", ".join(others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
    raise FileExistsError(errno.EEXIST, f"{what} ({shown}): saving replaces the directory "
                          "whole and would delete them; save to a new path, or move them "
                          "(nothing was written)", str(path))


def save_task(task: Task, path) -> Path:
    """Write `task` to the directory `path` atomically; returns the path.

    The files are written to a temporary directory beside `path`, fsynced, checked by
    `load_task`, and renamed into place: an existing task directory is replaced whole.
    So `path` must be new, an empty directory, or a task directory holding only a task's
    files (task.json and key frames); anything else there (a folder of tasks, a project,
    notes beside a task, a file) raises FileExistsError before anything is written, since
    replacing it would delete it. A task that does not validate raises TaskFormatError
    and leaves `path` untouched.
    """
    path = Path(path)
    _check_target(path)
    meta = task_json(task)
    frames = [_frame_arrays(kf, task.keyframes[0].objects) for kf in task.keyframes]
    path.parent.mkdir(parents=True, exist_ok=True)
    # The mode os.mkdir would give, or that of the directory it replaces.
    try:
        tmp = atomic.make_dir(f".{path.name}.tmp-", path.parent)
    except OSError as e:  # named by the task's path, not by the scratch folder's random name
        raise type(e)(e.errno, e.strerror, str(path)) from None
    if path.is_dir():
        os.chmod(tmp, path.stat().st_mode & 0o7777)
    try:
        text = json.dumps(meta, indent=2, sort_keys=False, allow_nan=False,
                          ensure_ascii=False) + "\n"  # UTF-8, as the format says
        _write_file(tmp / TASK_FILE, text.encode("utf-8"))
        for fname, arrays in zip(meta["keyframes"], frames):
            _write_file(tmp / fname, _npz_bytes(arrays))
        atomic.fsync_dir(tmp)
        try:
            load_task(tmp)  # refuse to publish a task that does not load
        except TaskFormatError as e:  # named by where it was to go, not by the scratch copy
            file = e.file.replace(str(tmp), str(path), 1)
            raise TaskFormatError(file, e.field, e.message.replace(str(tmp), str(path))) \
                from None
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            os.rename(path, old / "task")
        os.rename(tmp, path)
        atomic.fsync_dir(path.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


# ----------------------------------------------------------------------------- reading


def _need(d: dict, key: str, types, file, where: str):
    if key not in d:
        raise TaskFormatError(file, f"{where}{key}", "missing field")
    v = d[key]
    if isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise TaskFormatError(file, f"{where}{key}", f"expected {_tname(types)}, got bool")
    if not isinstance(v, types):
        raise TaskFormatError(
            file, f"{where}{key}", f"expected {_tname(types)}, got {type(v).__name__}"
        )
    return v


def _tname(types) -> str:
    if isinstance(types, tuple):
        return " or ".join(t.__name__ for t in types)
    return types.__name__


def _no_extra(d: dict, allowed: set, file, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise TaskFormatError(
            file, f"{where}{extra[0]}", f"unknown field (allowed: {sorted(allowed)})"
        )


def _check_sim(sim: dict, file) -> tuple:
    from jaxvl.sim.config import SimConfig

    fields = {f.name: f for f in dataclasses.fields(SimConfig)}
    out = {}
    for key, value in sim.items():
        if key not in fields:
            raise TaskFormatError(
                file, f"sim.{key}", f"unknown SimConfig field; known: {sorted(fields)}"
            )
        default = fields[key].default
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            if ok and not math.isfinite(value):
                raise TaskFormatError(file, f"sim.{key}", f"must be finite, got {value!r}")
        elif isinstance(default, str):
            ok = isinstance(value, str)
        elif isinstance(default, tuple):
            ok = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value
            )
            value = tuple(value) if ok else value
        else:
            ok = True
        if not ok:
            raise TaskFormatError(
                file, f"sim.{key}", f"expected {type(default).__name__}, got {value!r}"
            )
        out[key] = value
    try:
        cfg = SimConfig(**out)
    except (TypeError, ValueError) as e:
        raise TaskFormatError(file, "sim", str(e)) from None
    return out, cfg


def _check_objects(objs: list, file) -> list[dict]:
    from jaxvl.sim.materials import MATERIALS

    allowed = {"name", "color", "shape", "material", "E", "nu", "yield_stress"}
    seen = set()
    out = []
    if not objs:
        raise TaskFormatError(file, "objects", "a task needs at least one object")
    for i, o in enumerate(objs):
        where = f"objects[{i}]."
        if not isinstance(o, dict):
            raise TaskFormatError(
                file, f"objects[{i}]", f"expected an object, got {type(o).__name__}"
            )
        _no_extra(o, allowed, file, where)
        name = _need(o, "name", str, file, where)
        if not name or name in seen:
            raise TaskFormatError(
                file, f"{where}name", f"names must be unique and non-empty: {name!r}"
            )
        seen.add(name)
        color = _need(o, "color", str, file, where)
        if color not in PALETTE:
            raise TaskFormatError(
                file,
                f"{where}color",
                f"unknown colour {color!r}; expected one of {sorted(PALETTE)}",
            )
        if not _need(o, "shape", str, file, where).strip():
            raise TaskFormatError(file, f"{where}shape", "empty shape (a word such as 'rope', "
                                  "'box', 'sphere': prompts and descriptions use it)")
        material = _need(o, "material", str, file, where)
        if material not in MATERIALS:
            raise TaskFormatError(
                file,
                f"{where}material",
                f"unknown material {material!r}; expected one of {sorted(MATERIALS)}",
            )
        for field in ("E", "nu", "yield_stress"):
            if field in o:
                v = _need(o, field, (int, float), file, where)
                if not math.isfinite(v) or v < 0 or (field == "nu" and v >= 0.5):
                    raise TaskFormatError(file, f"{where}{field}", f"out of range: {v!r}")
        out.append(o)
    return out


def _check_stages(stages: list, file) -> list[Stage]:
    from jaxvl.sim.tools import get_tool

    allowed = {f.name for f in dataclasses.fields(Stage)}
    out = []
    for i, s in enumerate(stages):
        where = f"stages[{i}]."
        if not isinstance(s, dict):
            raise TaskFormatError(
                file, f"stages[{i}]", f"expected an object, got {type(s).__name__}"
            )
        _no_extra(s, allowed, file, where)
        instruction = _need(s, "instruction", str, file, where)
        if not instruction.strip():
            raise TaskFormatError(file, f"{where}instruction", "empty instruction")
        program = _need(s, "program", str, file, where)
        if not program.strip():
            raise TaskFormatError(file, f"{where}program", "empty program")
        tool = _need(s, "tool", str, file, where)
        try:
            get_tool(tool)
        except ValueError as e:
            raise TaskFormatError(file, f"{where}tool", str(e)) from None
        horizon = _need(s, "horizon", int, file, where)
        if not 1 <= horizon <= MAX_HORIZON:
            raise TaskFormatError(file, f"{where}horizon", f"must be in 1..{MAX_HORIZON} env "
                                  f"steps, got {horizon}")
        threshold = _need(s, "threshold", (int, float), file, where)
        if not (math.isfinite(threshold) and 0.0 <= threshold <= 1.0):
            raise TaskFormatError(file, f"{where}threshold", f"must lie in [0, 1], got {threshold}")
        nb = s.get("check_no_break", False)
        if not isinstance(nb, bool):
            raise TaskFormatError(file, f"{where}check_no_break", f"expected bool, got {nb!r}")
        sp = s.get("check_split", None)
        if sp is not None and (isinstance(sp, bool) or not isinstance(sp, int) or sp < 2):
            raise TaskFormatError(
                file, f"{where}check_split", f"expected null or an int >= 2, got {sp!r}"
            )
        out.append(Stage(instruction, program, tool, horizon, float(threshold), nb, sp))
    return out


def _load_npz(path: Path, field_file: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise TaskFormatError(field_file, "file", "key frame file is not a file" if path.exists()
                              else "key frame file is missing")
    try:
        what = atomic.not_a_zip(path)
        if what is not None:
            raise TaskFormatError(field_file, "file", f"corrupt npz: {what}")
        with np.load(path, allow_pickle=False) as z:
            keys = list(z.files)
            arrays = {}
            for k in keys:
                arrays[k] = z[k]
    except TaskFormatError:
        raise
    except (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError) as e:
        raise TaskFormatError(field_file, "file", f"corrupt npz: {type(e).__name__}: {e}") from None
    except Exception as e:  # noqa: BLE001 - numpy raises assorted types for bad headers
        raise TaskFormatError(
            field_file, "file", f"unreadable npz: {type(e).__name__}: {e}"
        ) from None
    return arrays


def _check_frame(arrays: dict, fname: str, objs: list[dict], cfg, frame_index: int):
    missing = [k for k in _FRAME_ARRAYS if k not in arrays]
    if missing:
        raise TaskFormatError(fname, missing[0], "missing array")
    extra = sorted(set(arrays) - set(_FRAME_ARRAYS) - set(_OPTIONAL_ARRAYS))
    if extra:
        raise TaskFormatError(
            fname, extra[0], f"unknown array (allowed: {_FRAME_ARRAYS + _OPTIONAL_ARRAYS})"
        )
    x = arrays["positions"]
    if x.dtype != np.float32:
        raise TaskFormatError(fname, "positions", f"dtype must be float32, got {x.dtype}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise TaskFormatError(fname, "positions", f"shape must be (n, 3), got {x.shape}")
    n = x.shape[0]
    if not np.all(np.isfinite(x)):
        raise TaskFormatError(fname, "positions", "contains NaN or inf")
    lo, hi = cfg.lower, cfg.upper
    out = np.any((x < lo - _DOMAIN_TOL) | (x > hi + _DOMAIN_TOL), axis=1)
    if out.any():
        i = int(np.argmax(out))
        raise TaskFormatError(
            fname,
            "positions",
            f"{int(out.sum())} particles outside the domain [{lo:.4f}, {hi:.4f}]^3 "
            f"(first: index {i} at {x[i].tolist()})",
        )
    ids = arrays["object_ids"]
    if ids.dtype != np.int32:
        raise TaskFormatError(fname, "object_ids", f"dtype must be int32, got {ids.dtype}")
    if ids.shape != (n,):
        raise TaskFormatError(fname, "object_ids", f"shape must be ({n},), got {ids.shape}")
    if n and (ids.min() < 0 or ids.max() >= len(objs)):
        raise TaskFormatError(
            fname, "object_ids", f"ids must lie in [0, {len(objs)}), got {ids.min()}..{ids.max()}"
        )
    if n and np.any(np.diff(ids) < 0):
        raise TaskFormatError(fname, "object_ids", "ids must be sorted (each object contiguous)")
    counts = np.bincount(ids, minlength=len(objs))
    if np.any(counts == 0):
        raise TaskFormatError(
            fname, "object_ids", f"object {objs[int(np.argmin(counts))]['name']!r} has no particles"
        )
    from jaxvl.sim.materials import MATERIALS

    for field in ("E", "nu", "yield_stress"):
        a = arrays[field]
        if a.dtype != np.float32:
            raise TaskFormatError(fname, field, f"dtype must be float32, got {a.dtype}")
        if a.shape != (n,):
            raise TaskFormatError(fname, field, f"shape must be ({n},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise TaskFormatError(fname, field, "contains NaN or inf")
        for i, o in enumerate(objs):
            preset = getattr(MATERIALS[o["material"]], field)
            want = np.float32(o.get(field, preset))
            vals = a[ids == i]
            if np.any(vals != want):
                raise TaskFormatError(
                    fname,
                    field,
                    f"object {o['name']!r} must have {field} = {float(want)} "
                    f"(material {o['material']!r} and overrides), found {np.unique(vals)[:4].tolist()}",
                )
    c = arrays["colors"]
    if c.shape != (n, 3):
        raise TaskFormatError(fname, "colors", f"shape must be ({n}, 3), got {c.shape}")
    if c.dtype == np.uint8:
        rgb = c.astype(np.float64) / 255.0
    elif c.dtype in (np.float32, np.float64):
        if not np.all(np.isfinite(c)):
            raise TaskFormatError(fname, "colors", "contains NaN or inf")
        rgb = c.astype(np.float64)
    else:
        raise TaskFormatError(fname, "colors", f"dtype must be uint8 or float, got {c.dtype}")
    for i, o in enumerate(objs):
        want = np.asarray(PALETTE[o["color"]])
        # uint8 quantisation is 1/255; allow a full step so float or rounded data both pass
        if np.any(np.abs(rgb[ids == i] - want) > 1.0 / 255.0 + 1e-9):
            raise TaskFormatError(
                fname, "colors", f"object {o['name']!r} particles are not {o['color']!r}"
            )
    tool, tool_q = None, None
    if "tool" in arrays:
        t = arrays["tool"]
        if t.dtype.kind != "U" or t.shape != ():
            raise TaskFormatError(
                fname, "tool", f"must be a 0-d unicode string, got {t.dtype} {t.shape}"
            )
        tool = str(t)
        from jaxvl.sim.tools import get_tool

        try:
            spec = get_tool(tool)
        except ValueError as e:
            raise TaskFormatError(fname, "tool", str(e)) from None
        if "tool_q" in arrays:
            q = arrays["tool_q"]
            if q.dtype != np.float32 or q.shape != (spec.pose_dim,):
                raise TaskFormatError(
                    fname,
                    "tool_q",
                    f"must be float32 ({spec.pose_dim},) for {tool!r}, got {q.dtype} {q.shape}",
                )
            if not np.all(np.isfinite(q)):
                raise TaskFormatError(fname, "tool_q", "contains NaN or inf")
            tool_q = q
    elif "tool_q" in arrays:
        raise TaskFormatError(fname, "tool_q", "a tool pose without a tool name")
    scene_objs = []
    for i, o in enumerate(objs):
        scene_objs.append(
            SceneObject(
                name=o["name"],
                color=o["color"],
                shape=o["shape"],
                material=o["material"],
                x=x[ids == i],
                E=o.get("E"),
                nu=o.get("nu"),
                yield_stress=o.get("yield_stress"),
            )
        )
    return Scene(scene_objs, tool, tool_q), ids


def load_task(path) -> Task:
    """Load and validate a task directory (see the module docstring).

    Raises:
        TaskFormatError: naming the file and the field at fault.
    """
    path = Path(path)
    jfile = path / TASK_FILE
    if not path.is_dir():
        raise TaskFormatError(path, "path", "not a task directory")
    try:
        text = jfile.read_bytes().decode("utf-8")
        meta = json.loads(text, parse_constant=_refuse_constant,
                          object_pairs_hook=_no_repeated_keys)
    except FileNotFoundError:
        raise TaskFormatError(jfile, "file", "missing") from None
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise TaskFormatError(jfile, "file", f"invalid JSON: {e}") from None
    except OSError as e:
        raise TaskFormatError(jfile, "file", f"unreadable: {e}") from None
    if not isinstance(meta, dict):
        raise TaskFormatError(jfile, "file", f"expected a JSON object, got {type(meta).__name__}")
    allowed = {
        "format_version",
        "name",
        "category",
        "description",
        "sim",
        "objects",
        "keyframes",
        "stages",
    }
    version = _need(meta, "format_version", int, jfile, "")
    if version != FORMAT_VERSION:
        raise TaskFormatError(
            jfile, "format_version", f"unknown version {version}; this jaxvl reads {FORMAT_VERSION}"
        )
    _no_extra(meta, allowed, jfile, "")
    name = _need(meta, "name", str, jfile, "")
    why = bad_task_name(name)
    if why:
        raise TaskFormatError(jfile, "name", why)
    category = _need(meta, "category", str, jfile, "")
    if category not in CATEGORIES:
        raise TaskFormatError(
            jfile, "category", f"unknown category {category!r}; expected one of {CATEGORIES}"
        )
    description = meta.get("description", "")
    if not isinstance(description, str):
        raise TaskFormatError(
            jfile, "description", f"expected str, got {type(description).__name__}"
        )
    sim, cfg = _check_sim(_need(meta, "sim", dict, jfile, ""), jfile)
    objs = _check_objects(_need(meta, "objects", list, jfile, ""), jfile)
    stages = _check_stages(_need(meta, "stages", list, jfile, ""), jfile)
    if not stages:
        raise TaskFormatError(jfile, "stages", "a task needs at least one stage")
    frames = _need(meta, "keyframes", list, jfile, "")
    if len(frames) != len(stages) + 1:
        raise TaskFormatError(
            jfile,
            "keyframes",
            f"{_n(len(frames), 'key frame')} for {_n(len(stages), 'stage')}; need "
            f"{len(stages) + 1}",
        )
    for k, f in enumerate(frames):
        if not isinstance(f, str) or f != Path(f).name or not f.endswith(".npz"):
            raise TaskFormatError(
                jfile, f"keyframes[{k}]", f"must be a plain .npz file name, got {f!r}"
            )
    if len(set(frames)) != len(frames):
        raise TaskFormatError(jfile, "keyframes", "repeated key frame file names")
    listed = set(frames)
    unlisted = sorted(p.name for p in path.glob("*.npz") if p.name not in listed)
    for k, f in enumerate(frames):  # a typo in a listed name: the name is at fault, not the file
        if unlisted and not (path / f).is_file():
            raise TaskFormatError(jfile, f"keyframes[{k}]", f"{f!r} is not in {path}; the key "
                                  f"frame files there not listed: {', '.join(unlisted)}")
    for p in sorted(path.glob("*.npz")):
        if p.name not in listed:
            raise TaskFormatError(p, "file", "key frame file not listed in task.json keyframes "
                                  "(a task directory holds its key frames only: move other "
                                  ".npz files elsewhere)")
    scenes, first_ids = [], None
    for k, f in enumerate(frames):
        fpath = path / f
        arrays = _load_npz(fpath, fpath)
        scene, ids = _check_frame(arrays, fpath, objs, cfg, k)
        if first_ids is not None and (ids.shape != first_ids.shape or np.any(ids != first_ids)):
            raise TaskFormatError(
                fpath,
                "object_ids",
                f"key frames disagree on the particles: {np.bincount(ids).tolist()} per object here, "
                f"{np.bincount(first_ids).tolist()} in {frames[0]}",
            )
        first_ids = ids if first_ids is None else first_ids
        scenes.append(scene)
    try:
        return Task(name, category, scenes, stages, sim, description)
    except SceneError as e:
        raise TaskFormatError(jfile, "objects", str(e)) from None


def _no_repeated_keys(pairs: list[tuple]) -> dict:
    """A JSON object whose keys are all different (json keeps the last of two silently,
    so a hand edit that adds "threshold" a second time would win unseen)."""
    out = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"the key {k!r} appears twice in one object")
        out[k] = v
    return out


def _refuse_constant(token: str):
    raise ValueError(f"non-finite number {token} is not JSON")


def list_tasks(root="dataset/tasks") -> list[Path]:
    """The task directories under `root` (those holding a task.json), sorted by name."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"no task directory at {root}")
    return sorted(p.parent for p in root.glob(f"*/{TASK_FILE}"))


def tasks_equal(a: Task, b: Task, atol: float = 0.0) -> list[str]:
    """Differences between two tasks (empty if equal); positions compared within atol."""
    diffs = []
    ja, jb = task_json(a), task_json(b)
    for key in sorted(set(ja) | set(jb)):
        if ja.get(key) != jb.get(key):
            diffs.append(f"task.json field {key!r} differs")
    for k, (fa, fb) in enumerate(zip(a.keyframes, b.keyframes)):
        xa, xb = fa.positions(), fb.positions()
        if xa.shape != xb.shape:
            diffs.append(f"keyframe {k}: {xa.shape} vs {xb.shape} particles")
            continue
        err = float(np.max(np.abs(xa - xb))) if xa.size else 0.0
        if err > atol:
            diffs.append(f"keyframe {k}: positions differ by up to {err:.3g} (atol {atol:g})")
        if fa.tool != fb.tool:
            diffs.append(f"keyframe {k}: tool {fa.tool!r} vs {fb.tool!r}")
        qa, qb = fa.tool_q, fb.tool_q
        if (qa is None) != (qb is None) or (
            qa is not None and (qa.shape != qb.shape or np.max(np.abs(qa - qb)) > atol)
        ):
            diffs.append(f"keyframe {k}: tool pose differs")
    return diffs
