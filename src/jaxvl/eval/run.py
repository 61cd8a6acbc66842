"""Running a method on a task: stage after stage, metrics, results on disk, resume.

Results layout (every file written atomically):

    OUT/summary.json           task, method, config, machine, code (version, git commit),
                               per-stage + final metrics
    OUT/stage_K/result.json    the stage's metrics, losses, timing, tool poses, machine
    OUT/stage_K/solution.npz   best actions, per-term loss curves, final positions
    OUT/stage_K/checkpoint_R.npz  the optimiser's checkpoint while it runs

A finished stage (its result.json present, made with the same config, and with the
same `stage_key`: the stage's program (its canonical form) and settings, its start
state and its goal) is
not solved again; an unfinished one resumes from its checkpoint, unless the checkpoint
was left by another stage key. So a run killed at any point continues where it stopped
when the same command is run again, and an edited program or a re-solved earlier stage
is never answered with a stale result.

Task-level methods beside the stage-level ones of `jaxvl.solve`: "single" (one
optimisation with the final key frame as the only goal, no intermediate key frames,
over the summed horizon with the first stage's tool), "final-only" (every stage
is sampled as the program says but optimised towards the final key frame) and
"no-actuator-sample" (the paper's "no actuator sample": the run's first stage is
solved as "ours"; every later stage, and every later sub-stage of a program with
several, keeps that stage's tool where the previous one left it, with no new sample
and no approach, and optimises the EMD to its own key frame: it is told the key
frames but not which actuator to switch to nor which object to handle). And
"no-sample-tool", the paper's "- Sample" as written: every (sub-)stage draws a random
tool (`jaxvl.solve.random_tool`) and a random pose for it, and optimises the stage's
program compiled for that tool ("no-sample" keeps the stage's tool).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np

from jaxvl import atomic
from jaxvl.compile_cache import cpu_model, in_use
from jaxvl.dsl import DSLError
from jaxvl.dsl import parse as dsl_parse
from jaxvl.eval.metrics import stage_metrics
from jaxvl.sim import TOOLS, SimConfig, get_tool
from jaxvl.sim.config import ADDED_FIELDS
from jaxvl.solve.io import (
    UnreadableFileError,
    atomic_write_json,
    atomic_write_npz,
    exclusive,
    read_json,
    read_npz,
    set_aside,
)
from jaxvl.solve.optimize import STOP_VERSION, OptimConfig
from jaxvl.solve.stage import (
    GRASP_ON_MISS,
    METHODS,
    RANDOM_POSE_VERSION,
    SAMPLED_POSE_METHODS,
    InitNotUsed,
    SolveConfig,
    emd_objective,
    random_tool,
    solve_stage,
)
from jaxvl.solve.warmstart import GRASP_VERSION

TASK_METHODS = METHODS + ("single", "final-only", "no-actuator-sample", "no-sample-tool")
# the methods whose missed stages SolveConfig(init="grasp-on-miss") solves again with the
# grasp script; the multi-stage baselines keep the paper's single attempt from zeros
RETRY_METHODS = SAMPLED_POSE_METHODS


def machine_info() -> dict:
    dev = jax.devices()[0]
    return {
        "platform": dev.platform,
        "device": getattr(dev, "device_kind", str(dev)),
        "cpu": cpu_model(),
        # a warm compile cache shortens `seconds` (the compile is loaded, not run)
        "compile_cache": in_use() is not None,
        "cpu_count": __import__("os").cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "machine": platform.machine(),
    }


def code_info() -> dict:
    """Which jaxvl made a result: its version and, in a git checkout, the commit and
    whether the package's sources differed from it (`dirty`). Outside a checkout (an
    installed wheel) `commit` and `dirty` are None. The stage key does not see the
    simulator's or the losses' code, so this is how a stored result's code is told.

    Results record `CODE`, this taken when the module was imported: a long run keeps
    the code it loaded, whatever is committed while it runs."""
    import jaxvl

    src = Path(jaxvl.__file__).resolve().parent
    info = {"version": jaxvl.__version__, "commit": None, "dirty": None}

    def git(*args):
        return subprocess.run(["git", "-C", str(src), *args], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()

    try:
        info["commit"] = git("rev-parse", "HEAD")
        info["dirty"] = bool(git("status", "--porcelain", "--untracked-files=no", "--", "."))
    except (OSError, subprocess.SubprocessError):
        pass
    return info


CODE = code_info()


# Backward memory of one env step with its substeps stored rather than recomputed:
# ~1.8 KB per particle and ~270 B per grid node per substep (PERF_NOTES.md).
_SUBSTEP_MEMORY_BUDGET = 2e9


def sim_config_of(task, override: dict | None = None) -> SimConfig:
    """The task's SimConfig, with the substep rematerialisation chosen by memory.

    Checkpointing every substep inside a checkpointed env step recomputes each substep
    twice in the backward pass. Where one env step's substep residuals fit in
    `_SUBSTEP_MEMORY_BUDGET` (every CPU-scale task) they are stored instead, which makes
    a gradient about 1.9x faster; large scenes keep the nested checkpointing. An explicit
    `checkpoint_substeps` in `override` wins.
    """
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in (task.sim or {}).items()
          if k in fields}
    kw.update(override or {})
    cfg = SimConfig(**kw)
    if "checkpoint_substeps" not in (override or {}):
        n = task.keyframes[0].n if task.keyframes else 0
        per_step = cfg.substeps * (1800.0 * n + 270.0 * cfg.n_grid**3)
        cfg = dataclasses.replace(cfg, checkpoint_substeps=per_step > _SUBSTEP_MEMORY_BUDGET)
    return cfg


# SolveConfig fields added after results were first stored: recorded (and hashed) only
# when they differ from their default, so stored results of the default stay valid.
# `select`'s default "feasible" came after results selected by loss alone; it gives the
# same result wherever the lowest-loss iterate keeps the program's no_break conditions
# and the run neither stops early nor restarts on a plateau (`stale_selection` finds the
# stored results where it may not).
# SolveConfig fields that change nothing solved and are never recorded (nor keyed).
NEVER_RECORDED = ("checkpoint_every",)
# What a record holds besides SolveConfig's fields: the versions and fixed settings that
# `solve_record` adds so that a change to them is seen (left out to rebuild the config).
DERIVED_RECORD = ("init_version", "sample_version", "plateau", "schedule_min_lr",
                  "stop_version")
_RECORD_IF_SET = {"init": "zero", "max_iters": None, "check_every": 20, "patience": None,
                  "select": "feasible", "hinge_width": 0.0, "lr_schedule": "constant"}


def task_solve_config(method: str, scfg: SolveConfig | None = None,
                      iters: int | None = None) -> SolveConfig:
    """The settings each stage of `run_task(task, method, ..., scfg, iters=iters)` is solved
    with: the multi-stage baselines "single", "final-only" and "no-actuator-sample" solve
    their stages as "ours" (they differ in the stages, goals and tools they are given; the
    kept-tool stages of "no-actuator-sample" optimise the EMD), "no-sample-tool" as
    "no-sample" (with a drawn tool), the others as themselves."""
    if method not in TASK_METHODS:
        raise ValueError(f"method {method!r} is unknown; expected one of {list(TASK_METHODS)}")
    scfg = scfg or SolveConfig()
    stage_method = {"single": "ours", "final-only": "ours", "no-actuator-sample": "ours",
                    "no-sample-tool": "no-sample"}.get(method, method)
    return dataclasses.replace(scfg, method=stage_method, **({"iters": iters} if iters else {}))


def init_unused(method: str, init: str) -> str | None:
    """Why `run_task(task, method, ..., SolveConfig(init=init))` would solve just what it
    solves from zeros, or None where the warm start `init` can change something. The
    grasp script begins at the program's sampled pose, so only the methods that solve
    their stages from it take it; grasp-on-miss retries only `RETRY_METHODS`' stages."""
    if method not in TASK_METHODS:
        raise ValueError(f"method {method!r} is unknown; expected one of {list(TASK_METHODS)}")
    if init == GRASP_ON_MISS and method not in RETRY_METHODS:
        return (f"only {' and '.join(RETRY_METHODS)} solve a missed stage again; {method} "
                "keeps its one attempt from zeros")
    if init != "zero" and task_solve_config(method).method not in SAMPLED_POSE_METHODS:
        return (f"{method} does not start at the program's sampled pose, where the grasp "
                "script begins, so it starts from zeros")
    return None


def solve_record(scfg: SolveConfig) -> dict:
    """The solver settings as stored in a result's config (and hashed into its key)."""
    d = dataclasses.asdict(scfg)
    # The progress bar changes nothing that is solved. It was once hashed as it was set, so
    # `jaxvl solve T --quiet` did not reuse `jaxvl solve T` (and deleted its checkpoints as
    # another problem's); it is recorded as False for every run, the value of every stored
    # benchmark result, whose keys are thus unchanged.
    d["progress"] = False
    # Nor do the settings never recorded (added later: absent from every stored result).
    for k in NEVER_RECORDED:
        d.pop(k, None)
    # Likewise the settings that the run does not use: the probes' length with one start,
    # CPDeform's rounds for another method, the check interval without early stopping.
    plain = SolveConfig()
    if d["starts"] == 1:
        d["probe_iters"] = plain.probe_iters
    if d["method"] != "cpdeform":
        d["cpdeform_rounds"] = plain.cpdeform_rounds
    if d.get("max_iters") is None:
        d["check_every"] = plain.check_every
    for k, default in _RECORD_IF_SET.items():
        if d.get(k) == default:
            d.pop(k)
    if d.get("init") in ("grasp", GRASP_ON_MISS):  # a changed script must not reuse the
        # old one's results
        d["init_version"] = GRASP_VERSION
    if d["method"] == "no-sample":  # nor a changed draw (results of version 1 lack it)
        d["sample_version"] = RANDOM_POSE_VERSION
    if "max_iters" in d:  # nor what the stop test sees (results of version 1 lack it)
        d["stop_version"] = STOP_VERSION
    if "patience" in d:  # the restarts' fixed settings, so that a change to them is seen
        o = OptimConfig()
        d["plateau"] = {"decay": o.decay, "min_lr": o.min_lr}
    if "lr_schedule" in d:  # likewise the schedule's last step
        d["schedule_min_lr"] = OptimConfig().min_lr
    return d


def sim_record(cfg: SimConfig) -> dict:
    """The simulator settings as stored in a result's config (and hashed into its key):
    every field but those added later (`jaxvl.sim.config.ADDED_FIELDS`) at the value the
    stored results were solved with, so their keys stay what they were."""
    d = dataclasses.asdict(cfg)
    for k, default in ADDED_FIELDS.items():
        if d.get(k) == default:
            d.pop(k)
    return d


def _config_hash(d: dict) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _array_digest(x) -> str:
    a = np.ascontiguousarray(np.asarray(x, np.float32))
    return hashlib.sha256(a.tobytes() + str(a.shape).encode()).hexdigest()[:16]


def _tool_record(name: str) -> dict:
    """A tool's physical description: its static spec and the gripper's stop."""
    spec = TOOLS[name]
    return {"spec": repr(spec), "min_gap": spec.min_gap}


STAGE_KEY_VERSION = 2  # 1: the program's raw text and the instruction (until 2026-12-21)


def _program_record(text: str) -> str:
    """A program as its stage key sees it: its canonical form (`Program.canonical`), so
    that a comment, a line break or `.5` for `0.5` does not make a stored result stale.
    A program that does not parse keys by its text (the compiler refuses it by name)."""
    try:
        return dsl_parse(text).canonical()
    except DSLError:
        return text


def stage_key(chash: str, stage, x_start, goal_x, tools=None) -> str:
    """What a stage's stored result depends on: the run's config, the stage's own record
    (its program's canonical form, tool, horizon, threshold, checks; not the instruction,
    which the solve never reads), its start state, its goal, and the physical description
    of the tools it may use (`tools`, default the stage's tool).

    The start state comes from the previous stage's result, so a re-solved stage 0 makes
    every later stage's key change too; an edited program does the same for its stage
    (an edit of its layout or comments, or of the instruction, does not), and a changed
    tool (a new size, friction or stop) for every stage that uses it.
    """
    tools = [get_tool(stage.tool).name] if tools is None else sorted(tools)
    record = dataclasses.asdict(stage)
    del record["instruction"]
    record["program"] = _program_record(stage.program)
    return _config_hash({"key_version": STAGE_KEY_VERSION, "config": chash, "stage": record,
                         "x_start": _array_digest(x_start), "goal": _array_digest(goal_x),
                         "tools": [_tool_record(t) for t in tools]})


def stage_key_v1(chash: str, stage, x_start, goal_x, tools=None) -> str:
    """The stage key of results stored before 2026-12-21 (version 1: the program's raw
    text and the instruction in it), which a result so keyed still answers to: a stored
    result stays current until its stage changes, and is never solved again for the new
    key alone. (Until it is, it stays sensitive to layout and instruction edits.)"""
    tools = [get_tool(stage.tool).name] if tools is None else sorted(tools)
    return _config_hash({"config": chash, "stage": dataclasses.asdict(stage),
                         "x_start": _array_digest(x_start), "goal": _array_digest(goal_x),
                         "tools": [_tool_record(t) for t in tools]})


def _stage_keys(chash: str, stage, x_start, goal_x, tools=None) -> tuple[str, str]:
    """(today's key, the version 1 key): a stored result or checkpoint under either is
    this stage's; what is written now carries today's."""
    return (stage_key(chash, stage, x_start, goal_x, tools),
            stage_key_v1(chash, stage, x_start, goal_x, tools))


def _stale_checkpoints(sdir: Path, key: str, also: tuple[str, ...] = ()) -> None:
    """Delete checkpoints left in sdir by a run of another problem (a stage key other than
    `key` or those in `also`, the same stage's older keys); sdir's key is `key` after."""
    kfile = sdir / "stage_key.json"
    # the stage's own, its sub-stages' (sub*/) and a retried attempt's (retry*/, sub*/ in it)
    cks = sorted(sdir.rglob("checkpoint_*.npz"))
    try:
        old = read_json(kfile) if kfile.exists() else {}
    except UnreadableFileError as e:
        # Whose checkpoints these are cannot be told: set them aside with it, not deleted.
        moved = [set_aside(f) for f in [kfile] + cks]
        warnings.warn(f"{e}; set aside with the checkpoints beside it "
                      f"({', '.join(m.name for m in moved)})", stacklevel=3)
        old, cks = {}, []
    if not isinstance(old, dict) or old.get("stage_key") not in (key, *also):
        for f in cks:
            f.unlink()
    if not isinstance(old, dict) or old.get("stage_key") != key:
        atomic_write_json(kfile, {"stage_key": key})


def _stored_tool(prev: dict, sdir: Path) -> str:
    """The first tool a stored stage result used (what "no-actuator-sample" keeps);
    `UnreadableFileError` if it names none."""
    tools = prev.get("tool")
    if not isinstance(tools, list) or not tools or tools[0] not in TOOLS:
        raise UnreadableFileError(sdir / "result.json", f"its 'tool' is {tools!r}, not a "
                                                        f"list of tool names")
    return tools[0]


def _read_stored_stage(sdir: Path, has_sol: bool) -> tuple[dict, dict | None]:
    """A stored stage's result.json and (when `has_sol`) its solution.npz, checked to hold
    what reusing them needs; `UnreadableFileError` names the file that does not."""
    prev = read_json(sdir / "result.json")
    if not isinstance(prev, dict) or not isinstance(prev.get("metrics"), dict) \
            or not {"iou", "success"} <= prev["metrics"].keys() or "seconds" not in prev:
        raise UnreadableFileError(sdir / "result.json", "not a stage result (no metrics with "
                                                         "iou and success, or no seconds)")
    sol = None
    if has_sol:
        sol = read_npz(sdir / "solution.npz")
        lacking = [f for f in ("x_final", "tool_q_final") if f not in sol]
        if lacking:
            raise UnreadableFileError(sdir / "solution.npz",
                                      f"not a stage solution (no {', '.join(lacking)})")
    return prev, sol


def _names_call(node, func: str) -> bool:
    """Whether a parsed program (`jaxvl.dsl.nodes`) calls `func` anywhere."""
    if isinstance(node, (tuple, list)):
        return any(_names_call(n, func) for n in node)
    if not dataclasses.is_dataclass(node):
        return False
    if getattr(node, "func", None) == func:
        return True
    return any(_names_call(getattr(node, f.name), func) for f in dataclasses.fields(node))


def stale_selection(prev: dict, stage, method: str, scfg: SolveConfig) -> str | None:
    """Why a stored stage result may not be what today's iterate ranking would give, or None.

    Results stored before `SolveConfig.select` were ranked by loss alone. The ranking
    "feasible" gives the same result when the lowest-loss iterate keeps the program's
    no_break conditions and the run's path did not depend on which iterate was best so
    far (no early stop, no plateau restarts). A stored result whose object broke, or whose
    breakage is unknown, or that used either of those, is reported.
    """
    from jaxvl.dsl.parser import parse

    if "select" in prev or scfg.select != "feasible" or method not in ("ours", "no-sample"):
        return None
    if not _names_call(parse(stage.program), "no_break"):
        return None
    broken = prev.get("metrics", {}).get("broken")
    if broken is None or broken:
        return ("it was ranked by loss alone and its object " +
                ("broke" if broken else "was not checked for breaks") +
                "; the feasible-first ranking may pick another iterate")
    if scfg.max_iters is not None or scfg.patience is not None:
        return ("it was ranked by loss alone, and with early stopping or plateau restarts "
                "the feasible-first ranking may take another path")
    return None


def _compile_config(scfg: SolveConfig | None):
    from jaxvl.dsl.compiler import CompileConfig

    return CompileConfig(hinge_width=float(scfg.hinge_width) if scfg else 0.0)


def _compile(stage, scene, goal_scene, scfg: SolveConfig | None = None):
    from jaxvl.dsl import compile_program

    return compile_program(stage.program, scene, goal_scene, config=_compile_config(scfg))


def _recompile(program, j, scene, goal_scene, scfg: SolveConfig | None = None,
               tool: str | None = None):
    """Sub-stage j of a program, compiled from where the previous sub-stage ended; with
    `tool`, for that tool in place of the one its sample(...) names."""
    from jaxvl.dsl.compiler import compile_stage

    checked = program.checked
    if tool is not None:
        checked = dataclasses.replace(checked, stages=tuple(
            dataclasses.replace(s, tool=tool) if i == j else s
            for i, s in enumerate(checked.stages)))
    return compile_stage(checked, j, scene, goal_scene, config=_compile_config(scfg))


def read_summary(path: Path) -> dict:
    """A results directory's summary.json (its path), checked to be one: an object naming
    its task and method, with `final` metrics (iou, success, seconds) and `config.solve`.
    `UnreadableFileError` (naming the file and what is wrong) for anything else: not
    JSON, JSON of another shape, a field missing; a missing file stays FileNotFoundError.
    """
    s = read_json(path)
    if not isinstance(s, dict):
        raise UnreadableFileError(path, f"not a solve summary (a JSON {type(s).__name__}, "
                                        "not an object)")
    for key, kind in (("task", str), ("method", str), ("final", dict), ("config", dict)):
        if not isinstance(s.get(key), kind):
            raise UnreadableFileError(path, f"not a solve summary (no {kind.__name__} "
                                            f"{key!r})")
    missing = [k for k in ("iou", "success", "seconds") if k not in s["final"]]
    if missing:
        raise UnreadableFileError(path, f"not a solve summary (its 'final' lacks "
                                        f"{', '.join(missing)})")
    if not isinstance(s["config"].get("solve"), dict):
        raise UnreadableFileError(path, "not a solve summary (no 'config.solve')")
    return s


class StaleResultError(RuntimeError):
    """A stored result that today's task, code and settings would solve again; `stage`:
    the first stage that would be solved (the ones before it are read back), or None."""

    def __init__(self, message: str, stage: int | None = None):
        super().__init__(message)
        self.stage = stage


class OtherResultsError(RuntimeError):
    """The results directory holds another task's or another method's results."""


def _check_owner(out: Path, task_name: str, method: str) -> None:
    """Refuse a results directory whose summary.json names another task or method: the
    solve would replace those results stage by stage. An unreadable summary is left to the
    run (it sets the file aside); a directory without one is taken as this solve's."""
    if (out / "task.json").exists():  # `--out tasks/X`: results would make it invalid
        raise OtherResultsError(
            f"{out} is a task directory (it holds task.json): results written there would "
            "sit among its key frames and make it fail validation; give another results "
            "directory")
    try:
        stored = read_json(out / "summary.json")
    except (FileNotFoundError, UnreadableFileError):
        return
    if not isinstance(stored, dict):
        return
    theirs = (stored.get("task"), stored.get("method"))
    if theirs != (task_name, method):
        raise OtherResultsError(
            f"{out} holds the results of task {theirs[0]!r} solved with {theirs[1]!r} "
            f"(its summary.json); solving {task_name!r} with {method!r} there would replace "
            "them: give another results directory, or remove that one first")


def _solve_attempt(ctx: dict, acfg: SolveConfig, base: Path | None, required: bool,
                   x_in, q_in, kept,
                   t_in: str | None = None) -> tuple[list, np.ndarray, np.ndarray, str | None]:
    """A stage's (sub-)stages solved once with settings `acfg` from state `x_in` (the last
    tool `t_in` and its last pose `q_in`; `kept`: "no-actuator-sample"'s kept tool or None),
    checkpoints under
    `base`: (their solutions, the final state, the tool's last pose, the kept tool).
    `required`: `InitNotUsed` where acfg's warm start would not apply. `ctx`: what every
    attempt at the stage shares (`_run_stages`)."""
    task, k, method, program = ctx["task"], ctx["k"], ctx["method"], ctx["program"]
    compiled, goal_frame, goal_x = ctx["compiled"], ctx["goal_frame"], ctx["goal_x"]
    scfg, frame = ctx["scfg"], task.keyframes[ctx["k"]]
    xa, qa, ta, sols = x_in, q_in, t_in, []
    for j, cs in enumerate(compiled):
        stream = f"{task.name}/stage {k}" + (f".{j}" if len(compiled) > 1 else "")
        if method == "no-sample-tool":
            cs = _recompile(program, j, frame.with_positions(xa), goal_frame, scfg,
                            tool=random_tool(scfg.seed, stream))
        elif j > 0:
            cs = _recompile(program, j, frame.with_positions(xa), goal_frame, scfg)
        if method in ("single", "final-only"):
            cs = dataclasses.replace(cs, objective=emd_objective(goal_x), feasible=None)
        keep_q = None
        if kept is not None:  # "no-actuator-sample" after its first (sub-)stage
            cs = dataclasses.replace(cs, tool=kept, objective=emd_objective(goal_x),
                                     feasible=None)
            keep_q = qa
        # Only the last sub-stage ends where the key frame is judged; earlier ones run
        # their `iters` as before.
        sol = solve_stage(
            ctx["cfg"], ctx["mat"], xa, cs, goal_x, ctx["horizon"], acfg,
            # the approach starts from the previous pose of the same tool only: another
            # tool's pose (the board's, pressing the roll) is not where this one is, and a
            # knife or pusher checked there met the particles the board touched, so the
            # approach of a stage that changes tools was reported as colliding (86 of the
            # stored stages say approach_ok false, most of them after a change of tool)
            prev_tool_q=qa if ta == cs.tool else None,
            checkpoint_dir=base if j == 0 or base is None else base / f"sub{j}",
            label=f"{task.name} stage {k}" + (f".{j}" if len(compiled) > 1 else "")
            + (f" (again, init {acfg.init})" if acfg.init != scfg.init else ""),
            reached=ctx["reached"] if j == len(compiled) - 1 else None,
            stream=stream,
            start_q=keep_q,
            init_required=required,
        )
        xa, qa, ta = sol.x_final, sol.tool_q_final, sol.tool
        if method == "no-actuator-sample" and kept is None:
            kept = sol.tool
        sols.append(sol)
    return sols, xa, qa, kept


def run_task(task, method: str = "ours", out: Path | None = None, scfg: SolveConfig | None = None,
             stages: list[int] | None = None, sim_override: dict | None = None,
             iters: int | None = None, reuse_only: bool = False) -> dict:
    """Solve a task with a method, evaluate every stage, write results under `out`.

    Args:
        task: a `jaxvl.tasks.Task`.
        method: one of TASK_METHODS.
        out: results directory (None: keep in memory only).
        scfg: solver settings; `method`/`iters` override its fields.
        stages: which stages to run (default all, in order; a later stage starts from the
            earlier one's result, so asking for stage K alone starts it from key frame K).
        sim_override: SimConfig fields to change (e.g. a smaller grid).
        reuse_only: solve nothing; raise `StaleResultError` at the first stage whose stored
            result under `out` is missing or would be solved again (another config, an
            edited program, a changed start or goal), and write nothing. It checks that a
            stored result still answers today's task. A stage is read back from its
            result.json and its solution.npz (the final state the next stage starts from);
            the run's last stage needs only the result.json; one that cannot be read is
            a reason like any other.
    Returns:
        The summary dict (also written to out/summary.json).

    A stored file that cannot be read (`jaxvl.solve.io.UnreadableFileError`: a torn
    result.json, a solution.npz cut short, a hand-edited stage_key.json or summary.json) is
    renamed to `<name>.unreadable` with a warning, never deleted, and what it held is
    made again: its stage is solved (from the checkpoint when that holds the whole run).
    """
    scfg = task_solve_config(method, scfg, iters)
    cfg = sim_config_of(task, sim_override)
    n_stages = len(task.stages)
    todo = list(range(n_stages)) if stages is None else list(stages)
    for k in todo:
        if not 0 <= k < n_stages:
            raise ValueError(f"task {task.name!r} has stages 0..{n_stages - 1}; asked for {k}")
    out = None if out is None else Path(out)
    if out is not None:
        _check_owner(out, task.name, method)
    if out is None or reuse_only:  # reuse_only writes nothing, so it needs no lock
        return _run_stages(task, method, out, scfg, cfg, todo, reuse_only)
    # One solve at a time per results directory: a second one (another terminal, a bench
    # shard given the same task) would interleave its checkpoints and results with ours.
    with exclusive(out):
        # what killed writes left here (no live writer's: we hold the directory)
        atomic.remove_stale_scratch(out)
        return _run_stages(task, method, out, scfg, cfg, todo, reuse_only)


def _run_stages(task, method: str, out: Path | None, scfg: SolveConfig, cfg: SimConfig,
                todo: list[int], reuse_only: bool) -> dict:
    """`run_task` after its arguments are checked (and `out` is held)."""
    config = {"method": method, "solve": solve_record(scfg), "sim": sim_record(cfg),
              "stages": todo}
    chash = _config_hash(config)
    summary = {"task": task.name, "category": task.category, "method": method, "config": config,
               "config_hash": chash, "machine": machine_info(), "code": dict(CODE), "stages": []}

    frames = task.keyframes
    object_ids = frames[0].object_ids()
    mat = frames[0].materials()
    x_cur = frames[todo[0]].positions()
    prev_q, prev_tool = None, None  # the last tool's last pose, and which tool it was
    solved_now = False  # whether this call solved any stage (or only read stored ones back)
    # "no-actuator-sample": the tool of the run's first (sub-)stage, which every later one
    # keeps (None until that stage is solved or read back)
    kept_tool = None

    if method == "single":
        todo_eff = [todo[0]]
    else:
        todo_eff = todo
    for k in todo_eff:
        st = task.stages[k]
        final_k = todo[-1] + 1 if method == "single" else k + 1
        goal_frame = frames[final_k]
        skey, skey_v1 = _stage_keys(
            chash, st, x_cur,
            frames[-1].positions() if method == "final-only" else goal_frame.positions(),
            tools=(sorted(TOOLS) if method == "no-sample-tool" else
                   None if kept_tool is None else [kept_tool]))
        sdir = None if out is None else out / f"stage_{k:02d}"
        why = "no stored result"
        has_json = sdir is not None and (sdir / "result.json").exists()
        has_sol = has_json and (sdir / "solution.npz").exists()
        # A stage's final state (solution.npz) is what the next stage starts from; the last
        # stage of the run has no next one, so its result.json alone can be reused (results
        # committed before 2026-12-17 kept only that).
        is_last = k == todo_eff[-1]
        if has_json and not has_sol and not is_last:
            why = ("its result.json is there but not its solution.npz (the final state the "
                   "next stage starts from)")
        unreadable, prev, sol = None, None, None
        if has_json and (has_sol or is_last):
            try:
                prev, sol = _read_stored_stage(sdir, has_sol)
                stored_tool = (_stored_tool(prev, sdir) if method == "no-actuator-sample"
                               else None)
            except UnreadableFileError as e:
                unreadable, prev = e, None
                why = f"its {e.path.name} cannot be read: {e.reason}"
        if prev is not None:
            ranking = stale_selection(prev, st, method, scfg)
            same_key = prev.get("stage_key") in (skey, skey_v1)
            if prev.get("config_hash") == chash and same_key and not ranking:
                if sol is not None:
                    x_cur, prev_q = sol["x_final"], sol["tool_q_final"]
                    prev_tool = (prev.get("tool") or [None])[-1]
                else:
                    x_cur = None  # not kept; no later stage needs it
                if method == "no-actuator-sample" and kept_tool is None:
                    kept_tool = stored_tool
                summary["stages"].append(prev)
                if scfg.progress and not reuse_only:
                    print(f"{task.name} stage {k}: solved before, read back from {sdir}",
                          file=sys.stderr, flush=True)
                continue
            why = ("stored with another config" if prev.get("config_hash") != chash else
                   ranking if ranking and same_key else
                   "its program, tools, start or goal changed since it was stored")
        if reuse_only:
            raise StaleResultError(f"{task.name} ({method}): stage {k} would be solved again: "
                                   f"{why} ({sdir})", stage=k)
        if unreadable is not None:
            moved = set_aside(unreadable.path)
            warnings.warn(f"{unreadable}; set aside as {moved.name}, and stage {k} is solved "
                          "again", stacklevel=2)
        elif prev is not None and scfg.progress:
            # said before solving, so a results directory given by mistake (another task
            # of the same name, a copied folder) can still be kept with Ctrl-C
            print(f"{task.name} stage {k}: the result stored in {sdir} is solved again and "
                  f"will be replaced: {why}", file=sys.stderr, flush=True)
        solved_now = True
        t_stage = time.perf_counter()
        if sdir is not None:
            sdir.mkdir(parents=True, exist_ok=True)
            _stale_checkpoints(sdir, skey, also=(skey_v1,))
        scene = frames[k].with_positions(x_cur)
        program = _compile(st, scene, goal_frame, scfg)
        compiled = list(program.stages)
        horizon = sum(task.stages[j].horizon for j in todo) if method == "single" else st.horizon
        goal_x = goal_frame.positions()
        if method == "final-only":
            goal_x = frames[-1].positions()
        x_stage0 = x_cur
        metric_stage = st if method != "single" else task.stages[todo[-1]]
        stage_goal = goal_frame.positions()

        def reached(x, x_stage0=x_stage0, metric_stage=metric_stage, stage_goal=stage_goal):
            """The stage's own success test (what its result will be judged by)."""
            return stage_metrics(x_stage0, x, stage_goal, object_ids, metric_stage,
                                 n_grid=cfg.n_grid).success

        # what every attempt at the stage shares (`_solve_attempt`)
        ctx = {"task": task, "k": k, "method": method, "program": program,
               "compiled": compiled, "goal_frame": goal_frame, "goal_x": goal_x,
               "horizon": horizon, "cfg": cfg, "mat": mat, "scfg": scfg, "reached": reached}

        def attempt(acfg, base, required=False, ctx=ctx, x_in=x_cur, q_in=prev_q,
                    tool_in=kept_tool, t_in=prev_tool):
            return _solve_attempt(ctx, acfg, base, required, x_in, q_in, tool_in, t_in)

        def judged(x, x_stage0=x_stage0, goal=stage_goal, st=metric_stage):
            return stage_metrics(x_stage0, x, goal, object_ids, st, n_grid=cfg.n_grid)

        sols, x_end, q_end, kept_end = attempt(scfg, sdir)
        m = judged(x_end)
        attempts, chosen, other_seconds = None, 0, 0.0
        if scfg.init == GRASP_ON_MISS and method in RETRY_METHODS:
            # zeros first; a miss is solved again with the grasp script where it applies
            # (a gripper (sub-)stage that samples a grasp): the attempt that reaches the key
            # frame, else the one of lower loss, is the stage's result
            attempts = [{"init": "zero", "iou": m.iou, "success": m.success,
                         "best_loss": float(sum(s.best_loss for s in sols))}]
            if not m.success and any(get_tool(cs.tool).layout == "gripper" for cs in compiled):
                try:
                    sols1, x1, q1, kept1 = attempt(
                        dataclasses.replace(scfg, init="grasp"),
                        None if sdir is None else sdir / "retry1",
                        required=len(compiled) == 1)
                except InitNotUsed as e:
                    attempts.append({"init": "grasp", "skipped": str(e)})
                else:
                    m1 = judged(x1)
                    loss1 = float(sum(s.best_loss for s in sols1))
                    attempts.append({"init": "grasp", "iou": m1.iou, "success": m1.success,
                                     "best_loss": loss1})
                    if (m1.success, -loss1) > (m.success, -attempts[0]["best_loss"]):
                        other_seconds = sum(s.seconds for s in sols)
                        sols, x_end, q_end, kept_end, m, chosen = sols1, x1, q1, kept1, m1, 1
                    else:
                        other_seconds = sum(s.seconds for s in sols1)
        x_cur, prev_q, kept_tool, prev_tool = x_end, q_end, kept_end, sols[-1].tool
        result = {
            "stage": k, "config_hash": chash, "stage_key": skey, "metrics": m.as_dict(),
            "tool": [s.tool for s in sols], "tool_q0": [s.tool_q0 for s in sols],
            "best_loss": [s.best_loss for s in sols], "skipped": sum(s.skipped for s in sols),
            # the optimisation's time (both attempts' for a retried stage)
            "seconds": sum(s.seconds for s in sols) + other_seconds,
            # the stage's whole time: sampling, optimisation (compile included), metrics;
            # a resumed stage adds what its earlier calls spent optimising
            "wall_s": time.perf_counter() - t_stage + sum(s.seconds_earlier for s in sols),
            "iters_run": [s.iters_run for s in sols],
            "stopped": [s.stopped for s in sols],
            "restarts": [s.restarts for s in sols],
            # the iterate ranking (`SolveConfig.select`) and whether each result keeps the
            # program's no_break conditions (None: none, or not checked)
            "select": scfg.select,
            "feasible": [s.feasible for s in sols],
            # how many iterates kept them (None: not checked)
            "feasible_iters": [None if getattr(s, "feasible_curve", None) is None else
                               int(np.nansum(s.feasible_curve)) for s in sols],
            "approach_ok": all(s.approach_ok for s in sols),
            "approach": [[w for w in s.approach] for s in sols],
            "sample": [s.sample_info for s in sols],
            "instruction": st.instruction,
            "program": st.program,
            "code": summary["code"],
            # the machine this stage was solved on: a later run that reads it back and
            # solves the stages after it may run elsewhere (the summary names that one)
            "machine": summary["machine"],
        }
        if attempts is not None:  # SolveConfig(init="grasp-on-miss"): what each attempt got
            result.update(attempts=attempts, attempt=chosen)
        if sdir is not None:
            atomic_write_npz(
                sdir / "solution.npz",
                x_final=x_cur, tool_q_final=prev_q,
                **{f"actions_{j}": s.actions for j, s in enumerate(sols)},
                **{f"losses_{j}": s.losses for j, s in enumerate(sols)},
                **{f"term_{j}_{n}": v for j, s in enumerate(sols) for n, v in s.terms.items()},
                **{f"feasible_{j}": s.feasible_curve for j, s in enumerate(sols)
                   if getattr(s, "feasible_curve", None) is not None},
                colors=frames[0].colors(), object_ids=object_ids, x_goal=goal_frame.positions(),
            )
            # the tool's pose in every frame too (tool_<j>, tool_q_<j> per sub-stage, frame
            # for frame with its part of x), so a video can draw the tool
            tools = {f"tool_{j}": np.array(s.tool) for j, s in enumerate(sols)
                     if len(s.traj_q) == len(s.traj_x)}
            atomic_write_npz(sdir / "trajectory.npz",
                             x=np.concatenate([s.traj_x for s in sols], 0).astype(np.float32),
                             colors=frames[0].colors(), object_ids=object_ids, **tools,
                             **{f"tool_q_{j}": np.asarray(s.traj_q, np.float32)
                                for j, s in enumerate(sols) if f"tool_{j}" in tools})
            atomic_write_json(sdir / "result.json", result)
        summary["stages"].append(json.loads(json.dumps(result, default=_np_default)))

    last = summary["stages"][-1]["metrics"] if summary["stages"] else {}
    summary["final"] = {
        "iou": last.get("iou"),
        "success": bool(all(s["metrics"]["success"] for s in summary["stages"])),
        # The solve's time, summed from its stages (each records its own), so a call that
        # only reads stored stages back reports the time they took, not its own.
        "seconds": float(sum(s.get("wall_s", s["seconds"]) for s in summary["stages"])),
    }
    keep_summary = False
    if not solved_now and out is not None and (out / "summary.json").exists():
        # Nothing solved here: the stored summary's machine solved it, not this one.
        try:
            stored = read_summary(out / "summary.json")
        except UnreadableFileError:
            stored = None  # its stages are all read back; the summary is written anew
        if stored is not None:
            summary["machine"] = stored.get("machine", summary["machine"])
            summary["code"] = stored.get("code")
            final = stored.get("final")
            if (isinstance(final, dict) and stored.get("config_hash") == chash
                    and final.get("iou") == summary["final"]["iou"]
                    and final.get("success") == summary["final"]["success"]):
                # The stored summary says what this call found: leave the file as it is
                # (a result stored under older conventions once had its time and its
                # fields rewritten by a run that only read it back), and report its time.
                summary["final"]["seconds"] = final.get("seconds", summary["final"]["seconds"])
                keep_summary = True
    if out is not None and not reuse_only:
        if x_cur is not None:
            atomic_write_npz(out / "final_state.npz", x=x_cur, colors=frames[0].colors(),
                             object_ids=object_ids, x_goal=frames[(todo[-1] + 1)].positions())
        if not keep_summary:
            try:  # one that is not a summary is set aside, never written over
                read_summary(out / "summary.json")
            except FileNotFoundError:
                pass
            except UnreadableFileError as e:
                moved = set_aside(out / "summary.json")
                warnings.warn(f"{e}; set aside as {moved.name} and written anew", stacklevel=2)
            atomic_write_json(out / "summary.json", summary)
    return summary


def check_stored(task, results_dir: Path) -> str | None:
    """Whether a stored result still answers `task` with today's code: None when every
    stage is read back whole (`run_task(reuse_only=True)`, which solves and writes
    nothing) and gives the stored final IoU, else why not (a stage would be solved again,
    a file cannot be read, the summary is not for this task)."""
    return check_stored_stage(task, results_dir)[0]


def check_stored_stage(task, results_dir: Path) -> tuple[str | None, int]:
    """`check_stored`'s answer and the number of leading stages that a run would read
    back rather than solve again: all of them for a current result, k when stage k is
    the first one stale (an edited program in the last stage of three: 2), 0 when the
    summary itself cannot be used."""
    results_dir = Path(results_dir)
    try:
        s = read_summary(results_dir / "summary.json")
    except FileNotFoundError:
        return "no summary.json", 0
    except UnreadableFileError as e:
        return f"{e.path.name} cannot be read: {e.reason}", 0
    try:
        if s["task"] != task.name:
            return f"it is a result of task {s['task']!r}, not {task.name!r}", 0
        rec = {k: v for k, v in s["config"]["solve"].items()
               if k not in DERIVED_RECORD + ("method",)}
        again = run_task(task, s["method"], results_dir, SolveConfig(**rec),
                         stages=s["config"].get("stages"), reuse_only=True)
    except StaleResultError as e:
        return str(e), e.stage or 0
    except (TypeError, ValueError) as e:
        return str(e), 0
    except KeyError as e:
        return f"summary.json lacks {e}", 0
    if again["final"]["iou"] != s["final"]["iou"]:
        return (f"final IoU {s['final']['iou']} stored, {again['final']['iou']} from its "
                f"stages"), 0
    return None, len(again["stages"])


def progress(results_dir: Path, since: float | None = None, reused: int = 0) -> dict:
    """How far an unfinished solve of `results_dir` has come, from its files alone (it reads
    and writes nothing else, and takes no lock, so it can watch a running solve).

    Returns {"stages_done": the leading stages with a result.json, "iterations": the
    iterations the next stage's checkpoints have reached (CPDeform's rounds and --max-iters'
    extensions summed; 0 when none has been written), "held_by": the process that holds
    the directory now, or None, "seconds": the optimisation seconds those checkpoints
    record, None without any}, and "retry" and "retry_seconds": the same of the retry of
    that stage (grasp-on-miss's second attempt, in `stage_K/retry1/`) once it has begun. A
    checkpoint that cannot be read counts nothing; one left
    by an edited program counts although the solve will drop it. With `since` (a time
    stamp: when a solve of a stored result's directory began) only the result.json files
    written since count, so that a result being solved again is not taken for done, but
    for the first `reused` stages, which that solve reads back rather than writes again
    (`check_stored_stage`).
    """
    from jaxvl.solve.io import held_by

    results_dir = Path(results_dir)
    done = 0
    while (f := results_dir / f"stage_{done:02d}" / "result.json").is_file() and (
            since is None or done < reused or f.stat().st_mtime >= since):
        done += 1
    sdir = results_dir / f"stage_{done:02d}"

    def reached(d: Path) -> tuple[int, float | None]:
        n, secs = 0, 0.0
        for ck in sorted(d.glob("checkpoint_*.npz")) + sorted(d.glob("sub*/checkpoint_*.npz")):
            try:
                with np.load(ck) as z:
                    n += int(z["iteration"])
                    # the optimisation's seconds up to it (None: a checkpoint without them)
                    secs = None if secs is None or "seconds" not in z.files else (
                        secs + float(z["seconds"]))
            except (OSError, KeyError, ValueError, EOFError):  # torn or foreign
                pass
        return n, (secs if n and secs and np.isfinite(secs) else None)

    n, secs = reached(sdir)
    got = {"stages_done": done, "iterations": n, "seconds": secs,
           "held_by": held_by(results_dir) if results_dir.is_dir() else None}
    if (sdir / "retry1").is_dir():
        got["retry"], got["retry_seconds"] = reached(sdir / "retry1")
    return got


def _np_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o))
