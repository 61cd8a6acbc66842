"""The task file format: exact round trip, atomic writes, and corrupted files."""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxvl import scene as S
from jaxvl.scene import Scene
from jaxvl.sim.config import SimConfig
from jaxvl.tasks import (
    FORMAT_VERSION,
    Stage,
    Task,
    TaskFormatError,
    list_tasks,
    load_task,
    save_task,
    sim_dict,
    tasks_equal,
)

LOW = 5e4  # tiny objects: ~100 particles each


def _task() -> Task:
    a = S.box("dough", (0.5, 0.15, 0.5), (0.16, 0.08, 0.16), density=LOW)
    b = S.sphere("ball", (0.25, 0.15, 0.3), 0.05, color="blue", density=LOW)
    b = S.set_material(b, "dough", yield_stress=2.0)
    k0 = Scene([a, b])
    k1 = S.move(k0, (0.0, 0.0, 0.05), name="ball").replace(
        tool="gripper", tool_q=np.array([0.25, 0.2, 0.3, 0, 0, 0, 0.1], np.float32)
    )
    k2 = S.move(k1, (0.05, 0.0, 0.0), name="dough").replace(
        tool="knife", tool_q=np.array([0.5, 0.4, 0.5, 0, 0, 0.3], np.float32)
    )
    stages = [
        Stage(
            "Grasp the ball and move it back.",
            "stage(sample('gripper'), optimize())",
            "gripper",
            20,
            0.6,
            check_no_break=True,
        ),
        Stage(
            "Push the dough right.",
            "stage(sample('knife'), optimize())",
            "knife",
            30,
            0.5,
            check_split=2,
        ),
    ]
    return Task("toy", "move", [k0, k1, k2], stages, sim_dict(SimConfig.reduced()), "a toy")


def test_round_trip_is_exact(tmp_path):
    task = _task()
    path = save_task(task, tmp_path / "toy")
    back = load_task(path)
    assert tasks_equal(task, back) == []
    for ka, kb in zip(task.keyframes, back.keyframes):
        np.testing.assert_array_equal(ka.positions(), kb.positions())  # bit exact
        assert [o.yield_stress for o in ka.objects] == [o.yield_stress for o in kb.objects]
    assert back.stages == task.stages and back.sim == task.sim
    assert back.sim_config() == SimConfig.reduced()
    # deterministic bytes: saving again gives identical files
    path2 = save_task(back, tmp_path / "again")
    for f in sorted(p.name for p in path.iterdir()):
        assert (path / f).read_bytes() == (path2 / f).read_bytes(), f
    assert list_tasks(tmp_path) == [path2, path]


def test_a_stage_names_its_tool_one_way(tmp_path):
    """"rolling pin" and "Rolling-Pin" are the preset `rolling_pin` (get_tool's spelling
    rule): a Stage stores the canonical name, so it is written to disk that way and equals
    the stage written with it; an unknown tool is refused when the stage is made."""
    st = Stage("Roll it flat.", "stage(sample('rolling pin'), optimize())", "Rolling-Pin",
               10, 0.5)
    assert st.tool == "rolling_pin"
    assert st == Stage(st.instruction, st.program, "rolling_pin", 10, 0.5)
    task = _task()
    task.stages[1] = Stage("Roll it.", "stage(sample('rolling pin'), optimize())",
                           "rolling pin", 30, 0.5)
    path = save_task(task, tmp_path / "toy")
    assert json.loads((path / "task.json").read_text())["stages"][1]["tool"] == "rolling_pin"
    assert load_task(path).tools == ["gripper", "rolling_pin"]
    with pytest.raises(ValueError, match="tool 'spatula' is unknown"):
        Stage("Flip it.", "stage(sample('pusher'))", "spatula", 10, 0.5)
    with pytest.raises(TypeError, match="tool name"):
        Stage("Flip it.", "stage(sample('pusher'))", None, 10, 0.5)


def test_save_never_replaces_what_is_not_a_task(tmp_path):
    """save_task replaces a task directory whole. Given a folder of tasks, a project
    folder, a task folder with the author's notes in it, or a file, it deleted them; it
    now refuses, before writing anything, and leaves every byte where it was."""
    task = _task()
    project = tmp_path / "project"
    (project / "sub").mkdir(parents=True)
    (project / "notes.txt").write_text("mine")
    (project / "sub" / "data.csv").write_text("1,2")
    a_file = tmp_path / "afile"
    a_file.write_text("not a task")
    noted = save_task(task, tmp_path / "noted")
    (noted / "README.md").write_text("how I made it")
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    for target, says in ((project, "holds files of its own and no task.json (notes.txt, sub)"),
                         (a_file, "is not a directory"),
                         (noted, "also holds files of no task (README.md)")):
        with pytest.raises(FileExistsError) as info:
            save_task(task, target)
        assert info.value.filename == str(target) and says in str(info.value)
        assert "nothing was written" in str(info.value)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "noted", "project"]
    # a new path, an empty directory and a task directory of task files only: saved
    (tmp_path / "empty").mkdir()
    for target in (tmp_path / "new", tmp_path / "empty", tmp_path / "new"):
        assert tasks_equal(load_task(save_task(task, target)), task) == []


def test_numpy_numbers_and_a_simconfig_are_taken(tmp_path):
    """A threshold computed as np.float32, a horizon as np.int64 and sim=SimConfig(...)
    were a TypeError from json (or an AttributeError) at save; they are the numbers and
    fields they hold. What is no number of env steps or no flag is refused when made."""
    st = Stage("Push it.", "stage(sample('knife'), optimize())", "knife", np.int64(30),
               np.float32(0.75), np.bool_(True), np.int64(2))
    assert (type(st.horizon), type(st.threshold), type(st.check_no_break),
            type(st.check_split)) == (int, float, bool, int)
    task = dataclasses.replace(_task(), stages=[_task().stages[0], st],
                               sim=SimConfig.reduced())
    assert task.sim == sim_dict(SimConfig.reduced())
    back = load_task(save_task(task, tmp_path / "np"))
    assert back.stages[1] == st and back.sim_config() == SimConfig.reduced()
    for field, bad in (("horizon", 5.7), ("threshold", "0.7"), ("check_no_break", "no"),
                       ("check_split", 2.5), ("check_split", True)):
        with pytest.raises(TypeError, match=f"Stage.{field}"):
            dataclasses.replace(st, **{field: bad})
    with pytest.raises(TypeError, match="Task.sim must be"):
        dataclasses.replace(_task(), sim=[("n_grid", 16)])


def test_key_frames_that_disagree_say_how(tmp_path):
    """"key frames disagree on the objects" named nothing; it now names the object and
    the field, or the two name lists. A material override set in a goal frame only was
    dropped from task.json and then failed as "must have E = ..."; it is named too."""
    t = _task()
    k1 = t.keyframes[1]
    cases = [
        (S.Scene([k1.objects[0].replace(color="red"), k1.objects[1]]),
         "object 'dough': color is 'white' in key frame 0, 'red' here"),
        (S.Scene([k1.objects[1], k1.objects[0]]),
         "key frame 0 has ['dough', 'ball'], this one ['ball', 'dough']"),
        (S.Scene([k1.objects[0], S.set_material(k1.objects[1], "dough", E=1234.0)]),
         "object 'ball': E is None in key frame 0, 1234.0 here"),
    ]
    for frame, says in cases:
        bad = dataclasses.replace(t, keyframes=[t.keyframes[0], frame, t.keyframes[2]])
        with pytest.raises(TaskFormatError) as info:
            save_task(bad, tmp_path / "bad")
        assert info.value.field == "keyframes[1]" and says in info.value.message
    assert not (tmp_path / "bad").exists()


def test_a_task_name_is_one_folder_name(tmp_path):
    """Results go to runs/<name>/<method>: a name "../../x" or "/abs" wrote outside runs/.
    Such names are refused when a Task is made and when a task.json is read."""
    for bad in ("../../evil", "/abs/path", "a/b", "..", "  "):
        with pytest.raises(ValueError, match="Task name"):
            dataclasses.replace(_task(), name=bad)
    path = save_task(_task(), tmp_path / "toy")
    meta = json.loads((path / "task.json").read_text())
    meta["name"] = "../../evil"
    (path / "task.json").write_text(json.dumps(meta))
    with pytest.raises(TaskFormatError, match=r"task.json: name: '../../evil' is not one "
                                              r"folder name"):
        load_task(path)
    assert dataclasses.replace(_task(), name="Seil-ü").name == "Seil-ü"  # unicode is fine
    # ... and written as UTF-8, as the format says (json's default wrote "Seil-\\u00fc")
    uni = save_task(dataclasses.replace(_task(), name="Seil-ü", description="Teig 🍩"),
                    tmp_path / "uni")
    raw = (uni / "task.json").read_bytes()
    assert "Seil-ü".encode() in raw and "🍩".encode() in raw and b"\\u" not in raw
    assert load_task(uni).description == "Teig 🍩"


def test_save_is_atomic_and_validates(tmp_path):
    task = _task()
    path = save_task(task, tmp_path / "toy")
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    bad = _task()
    bad.stages[0].horizon = 0
    with pytest.raises(TaskFormatError, match="horizon") as e:
        save_task(bad, path)
    # the error names the task file it was to be, not the scratch copy it was checked in
    assert e.value.file == str(path / "task.json") and ".tmp-" not in str(e.value)
    # sizes that are typos fail here, before a solve would try to allocate them
    for field, value, want in (("horizon", 10**30, "horizon: must be in 1..10000"),
                               ("n_grid", 100_000, "n_grid=100000 is over 512"),
                               ("substeps", 10**20, "substeps must be in 1..10000")):
        huge = _task()
        if field == "horizon":
            huge.stages[0].horizon = value
        else:
            huge.sim = {**huge.sim, field: value}
        with pytest.raises((TaskFormatError, ValueError), match=want):
            save_task(huge, tmp_path / "huge")
        assert not (tmp_path / "huge").exists()
    if Path("/proc/self").is_dir():  # a folder nobody can make files in, even root
        with pytest.raises(OSError) as e:
            save_task(_task(), "/proc/jaxvl-task")
        assert e.value.filename == "/proc/jaxvl-task"  # not its scratch copy's random name
    short = _task()
    short.keyframes = short.keyframes[:1]
    with pytest.raises(TaskFormatError, match="1 key frame for 2 stages") as e:
        save_task(short, tmp_path / "short")
    assert e.value.file == str(tmp_path / "short" / "task.json") and ".tmp-" not in str(e.value)
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy"]  # no temp dirs left
    # replacing an existing task works
    task.stages[0].threshold = 0.7
    save_task(task, path)
    assert load_task(path).stages[0].threshold == 0.7
    assert sorted(p.name for p in tmp_path.iterdir()) == ["toy"]


# ---------------------------------------------------------------- corruptions


def _edit_json(fn, as_text=False):
    def apply(path):
        meta = json.loads((path / "task.json").read_text())
        out = fn(meta)
        text = out if as_text else json.dumps(meta)
        (path / "task.json").write_text(text)

    return apply


def _edit_npz(name, fn):
    def apply(path):
        with np.load(path / name) as z:
            arrays = {k: z[k] for k in z.files}
        fn(arrays)
        with open(path / name, "wb") as f:
            np.savez_compressed(f, **arrays)

    return apply


def _write(name, data):
    def apply(path):
        (path / name).write_bytes(data)

    return apply


def _truncate(name, keep):
    def apply(path):
        data = (path / name).read_bytes()
        (path / name).write_bytes(data[:keep] if keep >= 0 else data[: len(data) // 2])

    return apply


def _delete(name):
    return lambda path: (path / name).unlink()


def _set(key, value):
    return _edit_json(lambda m: m.__setitem__(key, value))


def _drop(key):
    return _edit_json(lambda m: m.pop(key))


def _stage(key, value):
    return _edit_json(lambda m: m["stages"][0].__setitem__(key, value))


def _obj(key, value):
    return _edit_json(lambda m: m["objects"][1].__setitem__(key, value))


def _arr(name, key, fn):
    return _edit_npz(name, lambda a: a.__setitem__(key, fn(a[key])))


def _nan(x):
    x = x.copy()
    x[3, 1] = np.nan
    return x


def _inf(x):
    x = x.copy()
    x[0, 0] = np.inf
    return x


def _outside(x):
    x = x.copy()
    x[5, 1] = 0.01
    return x


F0, F1, F2 = "keyframe_000.npz", "keyframe_001.npz", "keyframe_002.npz"
J = "task.json"

CORRUPTIONS = {
    # name: (corruption, file named in the error, field named in the error)
    "json garbage": (_write(J, b"\x00\xff{not json"), J, "file"),
    "json truncated": (_truncate(J, 40), J, "file"),
    "json list": (_write(J, b"[1, 2]"), J, "file"),
    "json missing": (_delete(J), J, "file"),
    "json NaN literal": (
        _edit_json(
            lambda m: json.dumps(m).replace('"threshold": 0.6', '"threshold": NaN'),
            as_text=True,
        ),
        J,
        "file",
    ),
    "unknown version": (_set("format_version", 99), J, "format_version"),
    "version as string": (_set("format_version", "1"), J, "format_version"),
    "missing version": (_drop("format_version"), J, "format_version"),
    "missing name": (_drop("name"), J, "name"),
    "missing stages": (_drop("stages"), J, "stages"),
    "missing objects": (_drop("objects"), J, "objects"),
    "missing sim": (_drop("sim"), J, "sim"),
    "extra field": (_set("colour_scheme", 1), J, "colour_scheme"),
    "bad category": (_set("category", "juggle"), J, "category"),
    "sim unknown field": (_edit_json(lambda m: m["sim"].__setitem__("warp", 2)), J, "sim.warp"),
    "sim wrong type": (_edit_json(lambda m: m["sim"].__setitem__("n_grid", "32")), J, "sim.n_grid"),
    "sim invalid": (_edit_json(lambda m: m["sim"].__setitem__("dt", -1.0)), J, "sim"),
    "stage missing program": (
        _edit_json(lambda m: m["stages"][0].pop("program")),
        J,
        "stages[0].program",
    ),
    "stage horizon float": (_stage("horizon", 20.5), J, "stages[0].horizon"),
    "stage horizon bool": (_stage("horizon", True), J, "stages[0].horizon"),
    "stage threshold range": (_stage("threshold", 1.5), J, "stages[0].threshold"),
    "stage unknown tool": (_stage("tool", "spatula"), J, "stages[0].tool"),
    "stage split 1": (_stage("check_split", 1), J, "stages[0].check_split"),
    "stage extra": (_stage("reward", 1), J, "stages[0].reward"),
    "object bad colour": (_obj("color", "mauve"), J, "objects[1].color"),
    "object empty shape": (_obj("shape", ""), J, "objects[1].shape"),  # was a SceneError
    "object bad material": (_obj("material", "jelly"), J, "objects[1].material"),
    "object nu range": (_obj("nu", 0.7), J, "objects[1].nu"),
    "duplicate names": (_obj("name", "dough"), J, "objects[1].name"),
    "too few keyframes": (_edit_json(lambda m: m["keyframes"].pop()), J, "keyframes"),
    "keyframe path": (
        _edit_json(lambda m: m["keyframes"].__setitem__(0, "../x.npz")),
        J,
        "keyframes[0]",
    ),
    "extra frame file": (_write("keyframe_003.npz", b"PK"), "keyframe_003.npz", "file"),
    "missing frame": (_delete(F1), F1, "file"),
    # a typo in task.json's list: the list is named, not the real file it missed
    "frame name typo": (_edit_json(lambda m: m["keyframes"].__setitem__(1, "keyframe_0001.npz")),
                        J, "keyframes[1]"),
    "repeated key": (_edit_json(lambda m: json.dumps(m)[:-1] + ', "name": "again"}',
                                as_text=True), J, "file"),
    "npz truncated": (_truncate(F1, -1), F1, "file"),
    "npz garbage": (_write(F2, b"\x89garbage" * 50), F2, "file"),
    "npz empty": (_write(F0, b""), F0, "file"),
    "npz missing key": (_edit_npz(F1, lambda a: a.pop("E")), F1, "E"),
    "npz extra key": (
        _edit_npz(F1, lambda a: a.__setitem__("velocity", a["positions"])),
        F1,
        "velocity",
    ),
    "positions NaN": (_arr(F1, "positions", _nan), F1, "positions"),
    "positions inf": (_arr(F0, "positions", _inf), F0, "positions"),
    "positions float64": (_arr(F1, "positions", lambda x: x.astype(np.float64)), F1, "positions"),
    "positions 2d": (_arr(F1, "positions", lambda x: x[:, :2].copy()), F1, "positions"),
    "outside domain": (_arr(F2, "positions", _outside), F2, "positions"),
    "ids int64": (_arr(F1, "object_ids", lambda x: x.astype(np.int64)), F1, "object_ids"),
    "ids out of range": (_arr(F1, "object_ids", lambda x: x + 1), F1, "object_ids"),
    "ids unsorted": (_arr(F1, "object_ids", lambda x: x[::-1].copy()), F1, "object_ids"),
    "yield wrong value": (_arr(F1, "yield_stress", lambda x: x * 0 + 7), F1, "yield_stress"),
    "E NaN": (_arr(F1, "E", lambda x: x * np.nan), F1, "E"),
    "nu shape": (_arr(F1, "nu", lambda x: x[:-1].copy()), F1, "nu"),
    "colors wrong": (_arr(F1, "colors", lambda x: 255 - x), F1, "colors"),
    "colors int64": (_arr(F1, "colors", lambda x: x.astype(np.int64)), F1, "colors"),
    "tool unknown": (_arr(F1, "tool", lambda t: np.array("spatula")), F1, "tool"),
    "tool bytes": (_arr(F1, "tool", lambda t: np.array(b"gripper")), F1, "tool"),
    "tool_q shape": (_arr(F1, "tool_q", lambda q: q[:3].copy()), F1, "tool_q"),
    "tool_q NaN": (_arr(F2, "tool_q", lambda q: q * np.nan), F2, "tool_q"),
    "frames disagree": (
        _edit_npz(
            F2,
            lambda a: a.update(
                {k: (v[1:] if k != "tool" and k != "tool_q" else v) for k, v in a.items()}
            ),
        ),
        F2,
        "object_ids",
    ),
}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    return save_task(_task(), tmp_path_factory.mktemp("tasks") / "toy")


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_corruption_raises_task_format_error(case, saved, tmp_path):
    corrupt, file, field = CORRUPTIONS[case]
    path = tmp_path / "toy"
    shutil.copytree(saved, path)
    corrupt(path)
    with pytest.raises(TaskFormatError) as info:  # and no other exception type
        load_task(path)
    err = info.value
    assert err.file.endswith(file), (case, str(err))
    assert err.field == field, (case, str(err))
    assert file in str(err) and field in str(err)


def test_a_damaged_frame_is_said_to_be_what_it_is(saved, tmp_path):
    """Garbage in a key frame is called corrupt, not "pickled data" to be loaded unsafely
    (np.load's words for anything that is not a zip); a folder in a file's place is not
    "missing"."""
    path = tmp_path / "toy"
    shutil.copytree(saved, path)
    (path / F2).write_bytes(b"\x89garbage" * 50)
    with pytest.raises(TaskFormatError, match=r"corrupt npz: it starts with b'.{4}garba', where") as e:
        load_task(path)
    assert "pickle" not in str(e.value)
    (path / F2).unlink()
    (path / F2).mkdir()
    with pytest.raises(TaskFormatError, match="key frame file is not a file"):
        load_task(path)


def test_intact_copy_loads(saved, tmp_path):
    shutil.copytree(saved, tmp_path / "toy")
    assert load_task(tmp_path / "toy").name == "toy"
    assert FORMAT_VERSION == 1


def test_not_a_directory(tmp_path):
    with pytest.raises(TaskFormatError, match="not a task directory"):
        load_task(tmp_path / "nope")
