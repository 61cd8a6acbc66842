"""`jaxvl solve TASK`: solve a task with a method, print a summary table, write results."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

REPO_DATASET = Path(__file__).resolve().parents[3] / "dataset" / "tasks"


def resolve_task_path(name: str) -> Path:
    """A task directory from a path or a task name in the repository's dataset."""
    p = Path(name)
    if (p / "task.json").exists():
        return p
    q = REPO_DATASET / name
    if (q / "task.json").exists():
        return q
    known = sorted(d.name for d in REPO_DATASET.glob("*") if (d / "task.json").exists()) \
        if REPO_DATASET.exists() else []
    hint = f"; tasks in {REPO_DATASET}: {', '.join(known[:40])}" if known else ""
    raise SystemExit(f"jaxvl: no task at {name!r} (a directory with task.json){hint}")


def format_summary(summary: dict) -> str:
    rows = [("stage", "tool", "IoU start", "IoU end", "success", "broken", "pieces", "loss",
             "iters", "s")]
    for s in summary["stages"]:
        m = s["metrics"]
        rows.append((
            str(s["stage"]), "+".join(s["tool"]), f"{m['initial_iou']:.3f}", f"{m['iou']:.3f}",
            "yes" if m["success"] else "no",
            "-" if m["broken"] is None else ("yes" if m["broken"] else "no"),
            "-" if m["pieces"] is None else str(m["pieces"]),
            " ".join(f"{v:.4g}" for v in s["best_loss"]),
            "+".join(str(n) for n in s.get("iters_run", [])) or "-", f"{s['seconds']:.0f}",
        ))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    for s in summary["stages"]:  # grasp-on-miss: what each attempt at a retried stage got
        tries = s.get("attempts") or []
        if len(tries) > 1:
            said = [f"{a['init']} " + (f"not used ({a['skipped']})" if "skipped" in a else
                                       f"{a['iou']:.3f} ({'pass' if a['success'] else 'miss'})")
                    for a in tries]
            lines.append(f"stage {s['stage']} attempts: {', '.join(said)}; kept "
                         f"{tries[s.get('attempt', 0)]['init']}")
    f = summary["final"]
    init = summary.get("config", {}).get("solve", {}).get("init", "zero")
    how = summary["method"] + ("" if init == "zero" else f", init {init}")
    lines.append(f"task {summary['task']} ({how}): final IoU {f['iou']:.3f}, "
                 f"success {'yes' if f['success'] else 'no'}, {f['seconds']:.0f} s")
    return "\n".join(lines)


def check_stage(task, k: int) -> None:
    """SystemExit unless `k` indexes one of the task's stages."""
    n = len(task.stages)
    if not 0 <= k < n:
        raise SystemExit(f"jaxvl solve: --stage {k}: task {task.name!r} has "
                         + ("one stage, 0" if n == 1 else f"stages 0..{n - 1}"))


def with_program(task, arg: str, stage: int | None):
    """The task with one stage's reference program replaced by the program given as `arg`
    (a file, `-`, or the program's text; see `jaxvl check`), and that stage's index. The
    program is checked against the stage's key frames first: a `DSLError` says where it
    fails (`<file>:line:col`), and nothing is solved."""
    import dataclasses
    import hashlib

    from jaxvl.cli.check import read_program_arg
    from jaxvl.dsl import DSLError, compile_program

    n = len(task.stages)
    if stage is None:
        if n != 1:
            raise SystemExit(f"jaxvl solve: --program replaces one stage's program; task "
                             f"{task.name!r} has {n} stages: say which with --stage K")
        stage = 0
    check_stage(task, stage)
    try:
        text, name = read_program_arg(arg)
    except OSError as e:
        raise SystemExit(f"jaxvl solve: cannot read {arg}: {e.strerror}") from None
    try:
        compile_program(text, task.keyframes[stage], task.keyframes[stage + 1])
    except DSLError as e:
        raise SystemExit(f"jaxvl solve: the program does not check:\n{e.format(name)}") \
            from None
    stages = list(task.stages)
    stages[stage] = dataclasses.replace(stages[stage], program=text)
    digest = hashlib.sha256(text.encode()).hexdigest()[:8]
    return dataclasses.replace(task, stages=stages), stage, digest


# SolveConfig field -> the option that sets it (longest first, so max_iters is not iters)
_FLAGS = {"max_iters": "--max-iters", "probe_iters": "--probe-iters",
          "check_every": "--check-every", "hinge_width": "--hinge-width",
          "n_samples": "--samples", "patience": "--patience", "starts": "--starts",
          "checkpoint_every": "--checkpoint-every", "iters": "--iters"}
_FLAG_RE = re.compile(r"(?<![\w-])(" + "|".join(_FLAGS) + r")\b")


def run(args) -> int:
    from jaxvl.eval.run import init_unused, run_task
    from jaxvl.solve.stage import SolveConfig
    from jaxvl.tasks import load_task

    why = init_unused(args.method, args.init)
    if why:  # its solve would be the zeros one, stored under another key
        raise SystemExit(f"jaxvl solve: --init {args.init} does not apply to --method "
                         f"{args.method}: {why}")
    task = load_task(resolve_task_path(args.task))
    if args.stage is not None:
        check_stage(task, args.stage)
    default_out = Path("runs") / task.name / args.method
    if args.program is not None:
        task, args.stage, digest = with_program(task, args.program, args.stage)
        # its own directory, so a solve of another program never resumes or replaces it
        default_out = default_out.with_name(f"{args.method}_program-{digest}")
    # Every program to be solved is checked against its key frames first, so a bad one in
    # a late stage ends the command now, not after the earlier stages have been solved.
    from jaxvl import dsl

    for k in range(len(task.stages)) if args.stage is None else [args.stage]:
        try:
            dsl.check(dsl.parse(task.stages[k].program), task.keyframes[k],
                      task.keyframes[k + 1])
        except dsl.DSLError as e:
            raise SystemExit(f"jaxvl solve: the program of stage {k} does not check:\n{e}\n"
                             f"(in {resolve_task_path(args.task) / 'task.json'}; `jaxvl "
                             f"tasks validate` checks a whole task)") from None
    out = Path(args.out) if args.out else default_out
    try:
        scfg = SolveConfig(iters=args.iters, n_samples=args.samples, seed=args.seed,
                           teleport=args.teleport, progress=not args.quiet,
                           starts=args.starts, probe_iters=args.probe_iters, init=args.init,
                           max_iters=args.max_iters, check_every=args.check_every,
                           patience=args.patience, select=args.select,
                           hinge_width=args.hinge_width, lr_schedule=args.lr_schedule,
                           checkpoint_every=args.checkpoint_every)
    except ValueError as e:  # SolveConfig's field names, said as this command's options
        raise SystemExit(f"jaxvl solve: {_FLAG_RE.sub(lambda m: _FLAGS[m[0]], str(e))}") \
            from None
    stages = None if args.stage is None else [args.stage]
    sim_override = {"contact": args.contact} if args.contact != "window" else None
    summary = run_task(task, args.method, out, scfg, stages=stages, sim_override=sim_override)
    print(format_summary(summary))
    print(f"results in {out}")
    if not args.no_picture:
        try:
            from jaxvl.viz import render_result

            pic = render_result(out, out / "final_vs_goal.png")
            print(f"picture: {pic}")
        except ImportError as e:  # viz is optional for solving
            print(f"(no picture: {e})", file=sys.stderr)
    if args.video:
        from jaxvl.viz import render_result

        for st in summary["stages"]:
            traj = out / f"stage_{st['stage']:02d}" / "trajectory.npz"
            if traj.is_file():  # each stage's frames, with its tools
                print(f"video: {render_result(traj, traj.with_name('trajectory.gif'))}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from jaxvl.eval.run import TASK_METHODS

    p = sub.add_parser("solve", help="solve a task (key frames + programs) and report metrics")
    p.add_argument("task", help="task directory, or a task name in dataset/tasks")
    p.add_argument("--stage", type=int, default=None, help="solve only this stage (0-based)")
    p.add_argument("--program", default=None,
                   help="solve with this program in place of the stage's reference program: "
                        "a file, '-' for standard input, or the program's text (checked "
                        "first; default results directory runs/TASK/METHOD_program-HASH)")
    p.add_argument("--method", default="ours", choices=TASK_METHODS,
                   help="ours; the paper's baselines: no-sample ('- Sample': a random pose of "
                        "the stage's tool), no-sample-tool ('- Sample' as the paper words it: "
                        "a random tool too), no-optimize ('- Optimize': the EMD alone), "
                        "cpdeform; multi-stage: single (the last key frame only), final-only, "
                        "no-actuator-sample (the first stage's tool kept throughout, the EMD "
                        "to each key frame)")
    p.add_argument("--iters", type=int, default=300, help="Adam iterations per stage")
    p.add_argument("--max-iters", type=int, default=None,
                   help="keep optimising a stage that has not reached its key frame after "
                        "--iters, up to this many iterations; a stage stops as soon as it "
                        "has (checked every --check-every iterations)")
    p.add_argument("--check-every", type=int, default=20,
                   help="iterations between two checks of the key frame (with --max-iters)")
    p.add_argument("--patience", type=int, default=None,
                   help="after this many iterations without a new best loss, go back to "
                        "the best actions with half the step (down to 1e-3); default: the "
                        "original's constant step")
    p.add_argument("--select", default="feasible", choices=("feasible", "loss"),
                   help="which iterate is the result: 'feasible' ranks those that keep the "
                        "program's no_break conditions (no tear) first, then by loss; "
                        "'loss' is the original's lowest loss")
    p.add_argument("--hinge-width", type=float, default=0.0,
                   help="round the kink of the program's comparisons (lt/gt ...) over this "
                        "width (a Huber hinge, still 0 where they hold); default 0: the "
                        "original's relu")
    p.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant",
                   help="the step over each stage's iterations: 'constant' (the original's "
                        "0.02 throughout) or 'cosine' (from 0.02 down to 1e-3 at the last "
                        "iteration)")
    p.add_argument("--samples", type=int, default=1000, help="tool-pose candidates")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the pose sampler's candidates and of the '- Sample' "
                   "baselines' random pose and tool (stored results: seed 0)")
    p.add_argument("--starts", type=int, default=1,
                   help="probe this many distinct sampled poses, continue from the best")
    p.add_argument("--probe-iters", type=int, default=10,
                   help="Adam iterations of each probe (with --starts > 1)")
    p.add_argument("--init", choices=("zero", "grasp", "grasp-on-miss"), default="zero",
                   help="the optimiser's first actions: zeros (the original's) or, for "
                        "gripper stages that sample a grasp, a scripted pick-and-place; "
                        "grasp-on-miss: zeros, and a stage that misses its key frame is "
                        "solved again with the script, the better attempt kept")
    p.add_argument("--teleport", action="store_true", help="skip the approach path")
    p.add_argument("--contact", choices=("window", "band"), default="window",
                   help="where the tool contact runs: every node of a cube around each "
                        "body (the stored results'), or only the nodes in its contact band "
                        "(the same physics up to float rounding; a solver iteration "
                        "1.35-1.9x faster with the board, the knife or the double pushers "
                        "on a 2-core CPU: benchmarks/results/contact.json)")
    p.add_argument("--out", default=None, help="results directory (default runs/TASK/METHOD)")
    p.add_argument("--checkpoint-every", type=int, default=25, metavar="N",
                   help="write each stage's checkpoint every N iterations (a killed run "
                        "resumes from the last one; Ctrl-C or SIGTERM first saves the "
                        "iteration in progress; no part of the result's key)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-picture", action="store_true", help="do not render final vs goal")
    p.add_argument("--video", action="store_true",
                   help="also draw each stage's trajectory, tool included, to "
                        "stage_KK/trajectory.gif")
    p.set_defaults(func=run)
