"""`jaxvl tasks`: list the task set, or validate task directories.

    jaxvl tasks list [--root DIR]         # name, category, stages, tools, particles
    jaxvl tasks validate PATH [PATH ...]  # load each task (and check its programs)
    jaxvl tasks validate --rest PATH      # ... and simulate: is every goal at rest?
    jaxvl tasks show TASK                 # objects, stages, programs, stored results

`validate` accepts task directories or a directory of tasks; it loads every task with
`jaxvl.tasks.load_task` (which checks the whole format) and, unless `--no-programs`,
checks each stage's reference program with the DSL against the stage's key frames.
`--rest` also loads every goal key frame as the solver does and simulates it briefly
(`jaxvl.tasks.rest`): a frame saved while an object was still moving (mid-bounce, mid-fall)
fails. It warns (without failing) where a stage's program keeps an object in place
(`fix_place`) that the stage's own goal has moved (with how far a solution that keeps it
there can get: the goal with that object put back, scored against the goal; below the
stage's threshold no such solution can pass), where a stage's goal moves an object that
its program gives no goal (no `goal`, `others_goals` or `fix_place` names it: the loss
cannot see where it ends, while the stage's IoU scores it), where a `require` wants the
tool somewhere by a time it can hardly get there in from the poses the sampler draws (at
its top speed, `check_tool_deadlines`), and where two objects of a key frame
overlap (in the last key frame, which is only ever a goal, objects pressed together in the
demonstration may come that close). Exit status 1 if any task fails, 2 if a path given holds no task.

`show` prints one task (a directory or a name in dataset/tasks): its objects, and per
stage the tool, horizon, threshold, checks, instruction, reference program and the IoU of
doing nothing (the stage's start key frame against its goal, on the task's grid); then
the results stored for it under `benchmarks/results/solve/<task>/` and, where `jaxvl
solve` wrote there, `runs/<task>/` (or `--results DIR` alone), one line per results
directory.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

_REPO_TASKS = Path(__file__).resolve().parents[3] / "dataset" / "tasks"


def _default_root() -> Path:
    return _REPO_TASKS if _REPO_TASKS.is_dir() else Path("dataset/tasks")


def _task_dirs(paths: list[str]) -> list[Path]:
    out = []
    from jaxvl.cli.solve import REPO_DATASET

    for p in map(Path, paths):
        if not p.exists() and (REPO_DATASET / p / "task.json").is_file():
            p = REPO_DATASET / p  # a task name, as `jaxvl solve` takes it
        if (p / "task.json").is_file() or not p.is_dir():
            out.append(p)
        else:
            found = sorted(q.parent for q in p.glob("*/task.json"))
            out.extend(found if found else [p])
    return out


def check_programs(task) -> list[str]:
    """DSL problems of a task's reference programs (empty when all parse and check)."""
    from jaxvl import dsl
    from jaxvl.sim import get_tool

    problems = []
    for k, stage in enumerate(task.stages):
        try:
            checked = dsl.check(dsl.parse(stage.program), task.keyframes[k],
                                task.keyframes[k + 1])
        except dsl.DSLError as e:
            problems.append(f"stage {k}: {e}")
            continue
        # The solver samples the program's tool; the stage's `tool` is what the task says
        # (its table, `tasks show`, the rest check): the two must be one tool.
        said = get_tool(stage.tool).name
        for st in checked.stages:
            if get_tool(st.tool).name != said:
                problems.append(f"stage {k}: the stage's tool is {said!r} but its program "
                                f"samples {get_tool(st.tool).name!r} (line {st.line})")
    return problems


# An object the program keeps in place (fix_place) whose centre moves more than this
# between the stage's key frames (two thirds of a cell at the task set's 32^3 grid) is a
# program that contradicts its goal.
FIXED_TOL = 0.02


def _calls(node):
    from jaxvl.dsl import nodes as N

    if isinstance(node, N.Call):
        yield node
        for a in node.args:
            yield from _calls(a)
        for k in node.keywords:
            yield from _calls(k.value)
    elif isinstance(node, N.BinOp):
        yield from _calls(node.left)
        yield from _calls(node.right)
    elif isinstance(node, N.Neg):
        yield from _calls(node.operand)


# The fields that decide what the key frames look like under the simulator; a task that
# leaves one out is simulated with SimConfig's default, which it may not have been made with.
_SIM_KEYS = ("n_grid", "dt", "substeps")


def check_sim_recorded(task) -> list[str]:
    """The `_SIM_KEYS` a task's `sim` leaves to SimConfig's defaults: one line naming them."""
    import dataclasses

    from jaxvl.sim import SimConfig

    default = {f.name: f.default for f in dataclasses.fields(SimConfig)}
    missing = [k for k in _SIM_KEYS if k not in task.sim]
    if not missing:
        return []
    said = ", ".join(f"{k} = {default[k]}" for k in missing)
    line = (f"sim does not record {', '.join(missing)}: simulated with the defaults ({said}), "
            "which the key frames may not have been made with")
    return [line]


def lint_programs(task) -> list[str]:
    """`jaxvl.dsl.lint`'s warnings on the stages' programs that check (a term that is 0
    whatever the tool does), each with its stage."""
    from jaxvl import dsl

    out = []
    for k, stage in enumerate(task.stages):
        try:
            checked = dsl.check(dsl.parse(stage.program), task.keyframes[k],
                                task.keyframes[k + 1])
        except dsl.DSLError:
            continue  # check_programs says why
        out += [f"stage {k}: line {w}" for w in dsl.lint(checked)]
    return out


def check_overlaps(task) -> list[str]:
    """Key frames in which two objects' particles overlap (`scene.validate.check_overlap`:
    closer than half their spacing): in the simulator they would share the space at twice
    the density and push apart at the first step. A warning: a goal frame may show
    objects pressed together on purpose."""
    from jaxvl.scene.validate import check_overlap

    out = []
    last = len(task.keyframes) - 1
    for k, frame in enumerate(task.keyframes):
        note = ("" if k < last else
                " (the last key frame is only a goal, never simulated from: objects pressed "
                "together in the demonstration may come this close)")
        out += [f"key frame {k}: {p}{note}" for p in check_overlap(frame)]
    return out


def check_idle_success(task) -> list[str]:
    """Stages that succeed with the tool never moving: key frame k already has an IoU with
    key frame k + 1 at or above the stage's threshold (on the solver's metric grid), so the
    stage's success says nothing. One line per such stage. Split and no-break checks are
    left out of it: a scene that does nothing does not split."""
    from jaxvl.eval.metrics import scene_iou

    n_grid = task.sim_config().n_grid
    out = []
    for k, stage in enumerate(task.stages):
        if stage.check_split:
            continue  # doing nothing leaves the pieces as they were; the count decides
        iou0 = scene_iou(task.keyframes[k].positions(), task.keyframes[k + 1].positions(),
                         n_grid)
        if iou0 >= stage.threshold:
            out.append(f"stage {k} succeeds without doing anything: its start has IoU "
                       f"{iou0:.3f} with its goal, threshold {stage.threshold}")
    return out


def _program_calls(program: str):
    """A program's variables bound to `get("...")` (name -> description) and every call in
    it, nested ones included, in order. Raises DSLError where it does not parse."""
    from jaxvl import dsl
    from jaxvl.dsl import nodes as N

    env, calls = {}, []
    for st in dsl.parse(program).statements:
        e = st.value if isinstance(st, N.Assign) else st.expr
        if isinstance(st, N.Assign) and isinstance(e, N.Call) and e.func == "get" and \
                e.args and isinstance(e.args[0], N.String):
            env[st.name] = e.args[0].value
        calls += list(_calls(e))
    return env, calls


def _stage_calls(task):
    """(k, stage, variables, calls) of each stage whose program parses (`_program_calls`);
    the others are left to `check_programs`."""
    from jaxvl import dsl

    for k, stage in enumerate(task.stages):
        try:
            env, calls = _program_calls(stage.program)
        except dsl.DSLError:
            continue
        yield k, stage, env, calls


def _objects_of(arg, env: dict, scene) -> tuple[int, ...]:
    """The objects of `scene` an Obj argument names: a description string, a variable
    bound to `get("...")`, `get("...")` or `others("...")`; () for any other form (a part,
    an expression) or a description that names nothing (the checker reports that)."""
    from jaxvl import dsl
    from jaxvl.dsl import nodes as N
    from jaxvl.dsl.resolve import resolve

    try:
        if isinstance(arg, N.String):
            return resolve(arg.value, scene)
        if isinstance(arg, N.Name) and arg.id in env:
            return resolve(env[arg.id], scene)
        if isinstance(arg, N.Call) and arg.func in ("get", "others") and arg.args and \
                isinstance(arg.args[0], N.String):
            idx = resolve(arg.args[0].value, scene)
            if arg.func == "others":
                idx = tuple(i for i in range(len(scene.objects)) if i not in idx)
            return idx
    except dsl.DSLError:
        pass
    return ()


def check_goalless_objects(task, tol: float = FIXED_TOL) -> list[str]:
    """Stages whose goal key frame moves an object (its centre by more than `tol`) that the
    program gives no goal: no `goal("...")` or `others_goals("...")` names it, and no
    `fix_place` keeps it. The stage's IoU scores the whole scene, and its loss cannot see
    where that object ends, so more iterations can carry it away: `multi_snowman`'s push
    named the base alone and, at 500 iterations, put the base on its key frame and the
    ball 0.11 off (0.596 for 0.61). One line per such object, with the IoU the scene
    scores with that object left where the stage starts it. Programs that do not parse are
    left to `check_programs`, descriptions that name nothing to the checker."""
    out = []
    for k, stage, env, calls in _stage_calls(task):
        start, goal = task.keyframes[k], task.keyframes[k + 1]
        every = set(range(len(start.objects)))
        named: set[int] = set()
        for c in calls:
            if c.args and c.func in ("goal", "fix_place"):
                named |= set(_objects_of(c.args[0], env, start))
            elif c.args and c.func == "others_goals":
                # others_goals("x") aims at every object but x (x itself is left open)
                x = set(_objects_of(c.args[0], env, start))
                named |= every - x if x else set()
        oid = start.object_ids()
        for i, obj in enumerate(start.objects):
            if i in named:
                continue
            m = oid == i
            d = float(np.linalg.norm(goal.positions()[m].mean(0) - start.positions()[m].mean(0)))
            if d > tol:
                left = kept_in_place_ceiling(task, k, m)
                out.append(f"stage {k}: its goal moves {obj.name!r} by {d:.3f} (tolerance "
                           f"{tol}), but the program gives it no goal (no goal(...), "
                           f"others_goals(...) or fix_place(...) names it): the loss does not "
                           f"see where it ends, while the stage's IoU scores the whole "
                           f"scene; left where the stage starts it, the scene scores "
                           f"{left:.3f} for a threshold of {stage.threshold}")
    return out


def check_fixed_objects(task, tol: float = FIXED_TOL) -> list[str]:
    """Stages whose program keeps an object in place (`fix_place`) while the stage's own
    goal key frame has it moved: one line per such object. Objects are named in the
    program as `get("...")`, a variable bound to one, or `others("...")`; other forms are
    skipped. Programs that do not parse are left to `check_programs`."""
    out = []
    for k, stage, env, calls in _stage_calls(task):
        start, goal = task.keyframes[k], task.keyframes[k + 1]
        oid = start.object_ids()
        for c in calls:
            if c.func != "fix_place" or not c.args:
                continue
            for i in _objects_of(c.args[0], env, start):
                m = oid == i
                d = float(np.linalg.norm(goal.positions()[m].mean(0)
                                         - start.positions()[m].mean(0)))
                if d > tol:
                    line = (f"stage {k}: the program keeps {start.objects[i].name!r} "
                            f"in place (fix_place), but its goal has it moved {d:.3f} "
                            f"(tolerance {tol})")
                    ceiling = kept_in_place_ceiling(task, k, m)
                    if ceiling < stage.threshold:
                        line += (f"; no solution that keeps it there can pass: with "
                                 f"every other particle where the goal has it, the scene "
                                 f"scores {ceiling:.3f} for a threshold of "
                                 f"{stage.threshold}")
                    else:
                        line += (f"; a solution that keeps it there can still pass: "
                                 f"with every other particle where the goal has it, "
                                 f"the scene scores {ceiling:.3f} for a threshold of "
                                 f"{stage.threshold}")
                    out.append(line)
    return out


# A require on where the tool is by a time is warned of when, from the middle of the
# sampler's box, it needs more than this share of the most the tool can move by then: at
# full speed straight there the tool does nothing else, while a cut must also go through
# the material.
DEADLINE_SHARE = 0.8


def check_tool_deadlines(task) -> list[str]:
    """Stages with a `require` on where the tool's centre is by a time (`require(y("knife")
    < y(max(pcd(mat))), end=0.2)`: `jaxvl.dsl.compiler.tool_deadlines`) that the tool can
    hardly meet from the poses the sampler draws. An action moves the tool at most its
    `action_scale` per env step along an axis, so by the require's frame it can have moved
    that many steps' worth; the distance left is measured from the sampler's box (the
    program's sample(...) constraints on the stage's start key frame), with the bound on
    that key frame (the objects the tool works may move a little meanwhile). One line where
    it cannot be met from any pose in the box, or needs more than DEADLINE_SHARE of the
    tool's reach from the box's middle. `multi_wrap_press_cut`'s cut wanted the knife into
    the roll by a fifth of its 40 steps, 8 steps of 0.015, and the sampler puts it 0.105 to
    0.140 above: at 500 iterations the knife was still above the roll at that frame."""
    import jax.numpy as jnp

    from jaxvl import dsl, sim
    from jaxvl.dsl.compiler import Frame, compile_stage, require_frame, tool_deadlines
    from jaxvl.solve.sampling import params_to_pose, pose_box

    out = []
    for k, stage in enumerate(task.stages):
        start, goal = task.keyframes[k], task.keyframes[k + 1]
        try:
            checked = dsl.check(dsl.parse(stage.program), start, goal)
            deadlines = tool_deadlines(checked, 0, start, goal)
            if not deadlines:
                continue
            cs = compile_stage(checked, 0, start, goal)
        except dsl.DSLError:
            continue  # check_programs says why
        # the first stage(...) of the program starts at the key frame; later ones do not
        spec = sim.get_tool(cs.tool)
        x0 = jnp.asarray(start.positions(), jnp.float32)
        box = pose_box(spec, cs.sample.constraints, np.asarray(x0))
        mid = 0.5 * (box.lo + box.hi)
        for d in deadlines:
            steps = require_frame(stage.horizon + 1, d.end)
            reach = steps * float(spec.action_scale[d.axis])

            def left(params, d=d, spec=spec, x0=x0):
                q = params_to_pose(spec, jnp.asarray(params, jnp.float32))
                centre = float(jnp.mean(sim.tool_body_poses(spec, q)[0], axis=0)[d.axis])
                bound = float(d.bound(Frame(x0, q, x0, q)))
                return max(0.0, centre - bound) if d.op == "lt" else max(0.0, bound - centre)

            near = mid.copy()
            near[d.axis] = box.lo[d.axis] if d.op == "lt" else box.hi[d.axis]
            from_near, from_mid = left(near), left(mid)
            ax = "xyz"[d.axis]
            head = (f"stage {k}: {d.term} (line {d.line}) wants the tool's centre at {ax} "
                    f"{'<' if d.op == 'lt' else '>'} its bound by {d.end:g} of the stage (env "
                    f"step {steps} of {stage.horizon}), when the tool can have moved at most "
                    f"{reach:.3f} along {ax}")
            if from_near > reach:
                out.append(f"{head}; from every pose the sampler draws it is farther: "
                           f"{from_near:.3f} to {max(from_near, from_mid):.3f} (from the "
                           f"box's middle {from_mid:.3f}): it cannot be met")
            elif from_mid > DEADLINE_SHARE * reach:
                out.append(f"{head}; from the middle of the sampler's box it is "
                           f"{from_mid:.3f} away, {from_mid / reach:.0%} of that (from the "
                           f"box's nearest edge {from_near:.3f}): met, if at all, only at "
                           f"about full speed straight there; a later end gives it time")
    return out


def kept_in_place_ceiling(task, k: int, mask) -> float:
    """The best IoU stage `k` can reach with the particles of `mask` kept where its start
    key frame has them: the goal with those particles put back, against the goal, on the
    task's grid. Below the stage's threshold, the program's fix_place and the key frame
    cannot both be met, whatever the solver does."""
    from jaxvl.eval.metrics import scene_iou

    start, goal = task.keyframes[k], task.keyframes[k + 1]
    x = np.array(goal.positions(), copy=True)
    x[mask] = start.positions()[mask]
    return float(scene_iou(x, goal.positions(), task.sim_config().n_grid))


def _cmd_list(args) -> int:
    from jaxvl.tasks import TaskFormatError, list_tasks, load_task

    root = Path(args.root) if args.root else _default_root()
    try:
        paths = list_tasks(root)
    except FileNotFoundError as e:
        print(str(e), file=sys.stderr)
        return 1
    print(f"{'name':26s} {'category':10s} {'stages':>6s} {'particles':>9s}  tools")
    bad = 0
    for p in paths:
        try:
            t = load_task(p)
        except TaskFormatError as e:
            print(f"{p.name:26s} INVALID: {e}")
            bad += 1
            continue
        tools = ", ".join(dict.fromkeys(t.tools))
        print(f"{t.name:26s} {t.category:10s} {len(t.stages):6d} {t.n_particles:9d}  {tools}")
    print(f"{len(paths)} tasks in {root}")
    return 1 if bad else 0


def _cmd_validate(args) -> int:
    from jaxvl.tasks import TaskFormatError, load_task

    failed = missing = 0
    for p in _task_dirs(args.paths):
        if not p.exists():  # could not look (exit 2), unlike a task that fails (exit 1)
            print(f"jaxvl tasks validate: no task at {str(p)!r} (a task directory, a "
                  f"directory of tasks, or a task name in {_REPO_TASKS})", file=sys.stderr)
            missing += 1
            continue
        try:
            t = load_task(p)
        except TaskFormatError as e:
            print(f"FAIL {p}: {e}")
            failed += 1
            continue
        problems = [] if args.no_programs else check_programs(t)
        if args.rest:
            from jaxvl.tasks.rest import check_rest

            problems += check_rest(t)
        if problems:
            print(f"FAIL {p}: " + "; ".join(problems))
            failed += 1
        else:
            n = len(t.stages)
            print(f"ok   {p} ({t.category}, {n} stage{'' if n == 1 else 's'}, "
                  f"{t.n_particles} particles)")
        for w in (check_sim_recorded(t) + check_fixed_objects(t) + check_goalless_objects(t)
                  + ([] if args.no_programs else check_tool_deadlines(t))
                  + check_idle_success(t)
                  + check_overlaps(t) + ([] if args.no_programs else lint_programs(t))):
            print(f"warn {p}: {w}")
    return 2 if missing else 1 if failed else 0


_REPO_RESULTS = Path(__file__).resolve().parents[3] / "benchmarks" / "results" / "solve"


def stored_results(task_name: str, root: Path | None = None, task=None) -> list[dict]:
    """One row per results directory under `root/<task_name>/` that has a readable
    `summary.json`: dir, method, iters, final IoU, success, stages passed, processor.
    Directories without one, or with one that does not parse, get a row with `error`
    (one that a solve holds now says so, and by whom; so does `again` in the row of a
    stored one that a solve holds, being solved again). Given the `task` itself, each row
    also says whether today's code reads the result back whole (`stale`: None, or why not;
    `jaxvl.eval.run.check_stored`)."""
    from jaxvl.eval.run import progress
    from jaxvl.solve.io import LOCK_NAME, held_by, result_processor

    def how_far(p: dict) -> str:
        n = p["stages_done"]
        at = (f"{n} stage{'s' if n != 1 else ''} done, the next one's checkpoint at "
              f"iteration {p['iterations']}" if n or p["iterations"] else "")
        if "retry" in p:  # grasp-on-miss's second attempt at that stage
            at += f", its retry's at iteration {p['retry']}"
        return at

    base = (root if root is not None else _REPO_RESULTS) / task_name
    rows = []
    for d in sorted(p for p in base.glob("*") if p.is_dir()) if base.is_dir() else []:
        f = d / "summary.json"
        if not f.is_file():
            p = progress(d)
            at = how_far(p)
            if p["held_by"]:
                why = f"being solved now, by {p['held_by']}" + (f"; {at}" if at else "")
            elif at:
                why = f"no summary.json: stopped part-way, {at}; solving it again resumes there"
            else:
                why = "no summary.json (unfinished?)"
            rows.append({"dir": d.name, "error": why})
            continue
        try:
            s = json.loads(f.read_text())
            stages = s["stages"]
            solve = s.get("config", {}).get("solve", {})
            iters = str(solve.get("iters", "-"))
            if solve.get("max_iters"):
                iters += f" to {solve['max_iters']}"
            rows.append({
                "dir": d.name, "method": s["method"], "iters": iters,
                "iou": float(s["final"]["iou"]), "success": bool(s["final"]["success"]),
                "passed": sum(bool(st["metrics"]["success"]) for st in stages),
                "stages": len(stages), "seconds": float(s["final"].get("seconds", 0.0)),
                "cpu": result_processor(s) or "-",
            })
            if task is not None:
                from jaxvl.eval.run import check_stored

                rows[-1]["stale"] = check_stored(task, d)
            if holder := held_by(d):  # a stored result being solved again: how far, from
                try:  # the files written since the solve took the directory
                    since = (d / LOCK_NAME).stat().st_mtime
                except OSError:
                    since = float("inf")
                at = how_far(progress(d, since))
                rows[-1]["again"] = (f"being solved again now, by {holder}"
                                     + (f"; {at}" if at else ""))
        except (OSError, ValueError, KeyError, TypeError) as e:
            rows.append({"dir": d.name, "error": f"summary.json unreadable: {e}"})
    return rows


def _table(rows: list[tuple]) -> list[str]:
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    out = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows]
    out.insert(1, "  ".join("-" * x for x in w))
    return out


def format_task(task, results: list[dict] | None = None, results_root: Path | None = None) -> str:
    """A readable account of a task (what `jaxvl tasks show` prints)."""
    import textwrap

    from jaxvl.eval.metrics import scene_iou

    n_grid = int(task.sim.get("n_grid", 64))
    plural = "s" if len(task.stages) != 1 else ""
    head = (f"{task.name} ({task.category}, {len(task.stages)} stage{plural}, "
            f"{task.n_particles} particles, {n_grid}^3 grid)")
    lines = [head]
    if task.description:
        lines.append(f"  {task.description}")
    lines += ["", "objects:"]
    k0 = task.keyframes[0]
    rows = [("name", "shape", "material", "colour", "particles", "centre")]
    for o in k0.objects:
        c = o.x.mean(0)
        rows.append((o.name, o.shape, o.material, o.color, str(o.n),
                     f"({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f})"))
    lines += ["  " + r for r in _table(rows)]
    for k, st in enumerate(task.stages):
        checks = []
        if st.check_no_break:
            checks.append("no break")
        if st.check_split:
            checks.append(f"split into {st.check_split}")
        iou0 = scene_iou(task.keyframes[k].positions(), task.keyframes[k + 1].positions(),
                         n_grid)
        lines += ["", f"stage {k}: {st.tool}, {st.horizon} steps, success at IoU >= "
                      f"{st.threshold:g}" + (f" and {', '.join(checks)}" if checks else "")
                      + f"; doing nothing: {iou0:.3f}"]
        lines += textwrap.wrap(st.instruction, 88, initial_indent="  instruction: ",
                               subsequent_indent="    ")
        lines.append("  program:")
        lines += ["    " + ln for ln in st.program.strip().splitlines()]
    if len(task.stages) > 1:
        iou0 = scene_iou(k0.positions(), task.keyframes[-1].positions(), n_grid)
        lines += ["", f"doing nothing, against the last key frame: {iou0:.3f}"]
    if results is not None:
        where = (results_root if results_root is not None else _REPO_RESULTS) / task.name
        lines += results_lines(results, where)
    return "\n".join(lines)


def results_lines(results: list[dict], where: Path) -> list[str]:
    """The lines of `jaxvl tasks show` for the results stored under `where`."""
    lines = [""]
    if not results:
        lines.append(f"no stored results in {where}")
    else:
        lines.append(f"stored results ({where}):")
        checked = any("stale" in r for r in results)
        rows = [("dir", "method", "iters", "final IoU", "success", "stages passed",
                 "s", "processor") + (("current",) if checked else ())]
        for r in (r for r in results if "error" not in r):
            rows.append((r["dir"], r["method"], r["iters"], f"{r['iou']:.3f}",
                         "yes" if r["success"] else "no",
                         f"{r['passed']} of {r['stages']}", f"{r['seconds']:.0f}",
                         r["cpu"])
                        + ((("yes" if r.get("stale") is None else "no"),) if checked
                           else ()))
        lines += ["  " + r for r in _table(rows)] if len(rows) > 1 else []
        lines += [f"  {r['dir']}: {r['error']}" for r in results if "error" in r]
        lines += [f"  {r['dir']}: {r['again']}" for r in results if "again" in r]
        lines += [f"  {r['dir']}: not current: {r['stale']}" for r in results
                  if r.get("stale") is not None]
    return lines


def _cmd_show(args) -> int:
    from jaxvl.cli.solve import resolve_task_path
    from jaxvl.tasks import load_task

    task = load_task(resolve_task_path(args.task))
    root = Path(args.results) if args.results else None
    results = None if args.no_results else stored_results(task.name, root, task=task)
    print(format_task(task, results, root))
    runs = Path("runs")  # where `jaxvl solve` writes by default, from this directory
    if (not args.no_results and root is None and (runs / task.name).is_dir()
            and (runs / task.name).resolve() != (_REPO_RESULTS / task.name).resolve()):
        print("\n".join(results_lines(stored_results(task.name, runs, task=task),
                                       runs / task.name)))
    return 0


def register(subparsers) -> None:
    """Add the `tasks` subcommand (with `list` and `validate`) to the jaxvl parser."""
    p = subparsers.add_parser("tasks", help="list, validate or show task files")
    sub = p.add_subparsers(dest="tasks_command", metavar="ACTION")
    pl = sub.add_parser("list", help="list the tasks of a task directory")
    pl.add_argument("--root", default=None, help="directory of tasks (default dataset/tasks)")
    pl.set_defaults(func=_cmd_list)
    pv = sub.add_parser("validate", help="load and check task directories")
    pv.add_argument("paths", nargs="+",
                    help="task directories, directories of tasks, or dataset task names")
    pv.add_argument(
        "--no-programs", action="store_true", help="skip checking the reference programs"
    )
    pv.add_argument(
        "--rest", action="store_true",
        help="also simulate each goal key frame briefly: fail where an object still moves",
    )
    pv.set_defaults(func=_cmd_validate)
    ps = sub.add_parser("show", help="describe one task: objects, stages, programs, results")
    ps.add_argument("task", help="task directory, or a task name in dataset/tasks")
    ps.add_argument("--results", default=None,
                    help="directory of results by task (default benchmarks/results/solve, "
                         "and runs/ where jaxvl solve wrote there)")
    ps.add_argument("--no-results", action="store_true", help="leave out stored results")
    ps.set_defaults(func=_cmd_show)
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])
