"""Replaying a stored result: its best actions simulated again and its figures checked.

A results directory keeps, per stage, the tool's start pose (`result.json`) and the best
actions (`solution.npz`). Rolling those actions out from the stage's start state gives
the final state the solve reported, without optimising anything: a forward pass per
stage, seconds at CPU scale where the solve took minutes or hours. `replay_result`
chains the stages as the solve did (each from the previous stage's replayed final
state), recomputes each stage's metrics and compares them with the stored ones.

On the processor that solved it, a replay is the solve's own last rollout, bit for bit.
Elsewhere XLA's CPU code rounds differently, and a contact-rich rollout drifts from the
stored one; the report says by how much (final IoU and positions), so a figure in a
table can be checked on any machine in seconds.

CPDeform's later rounds start with the tool at a new contact point, which is not
stored: the replay finds it again from its own state, as the solve did.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl.eval.metrics import stage_metrics
from jaxvl.sim import (
    ERROR_CFL,
    ERROR_OUT_OF_DOMAIN,
    SimConfig,
    SimulationError,
    check_state,
    describe_error,
    get_tool,
    init_state,
    rollout,
)
from jaxvl.solve.io import UnreadableFileError, atomic_write_npz, read_json, read_npz

_rollout = jax.jit(rollout, static_argnums=(0, 1))


class ReplayError(Exception):
    """A result that cannot be replayed: says which file and what it lacks."""


@dataclasses.dataclass
class StageReplay:
    stage: int
    tools: list[str]
    iou_stored: float
    iou: float
    success_stored: bool
    success: bool
    # max |x| difference of the replayed final positions from the stored ones
    max_dx: float
    # CPDeform rounds (and sub-stages) replayed
    rollouts: int
    # the simulator's soft flags (CFL, out of domain) raised in the replay, as words
    warnings: list[str] = dataclasses.field(default_factory=list)

    @property
    def d_iou(self) -> float:
        return self.iou - self.iou_stored


@dataclasses.dataclass
class ReplayReport:
    task: str
    method: str
    results_dir: Path
    stages: list[StageReplay]
    # one (tool name, positions (T+1, n, 3), tool poses (T+1, pose)) per rollout, in order
    rollouts: list[tuple[str, np.ndarray, np.ndarray]]

    @property
    def final_iou(self) -> float:
        return self.stages[-1].iou

    def reproduces(self, iou_tol: float = 0.01) -> bool:
        """Every stage's success as stored and its IoU within `iou_tol` of the stored one."""
        return all(s.success == s.success_stored and abs(s.d_iou) <= iou_tol
                   for s in self.stages)

    def table(self) -> str:
        lines = [f"{self.task} ({self.method}), replayed from {self.results_dir}",
                 ("| stage | tool | IoU stored | IoU replayed | difference | success stored "
                  "/ replayed | max position difference |"), "|---" * 7 + "|"]
        for s in self.stages:
            lines.append(f"| {s.stage} | {'+'.join(s.tools)} | {s.iou_stored:.4f} | "
                         f"{s.iou:.4f} | {s.d_iou:+.4f} | {s.success_stored} / {s.success} "
                         f"| {s.max_dx:.2e} |")
        return "\n".join(lines)

    def save_trajectory(self, path, colors=None, object_ids=None) -> Path:
        """Every replayed frame as a trajectory archive (`x`, and `tool_<j>` /
        `tool_q_<j>` per rollout), which `jaxvl render FILE.npz` animates with the tool."""
        arrays = {"x": np.concatenate([x for _, x, _ in self.rollouts], 0).astype(np.float32)}
        for j, (name, _, q) in enumerate(self.rollouts):
            arrays[f"tool_{j}"] = np.array(name)
            arrays[f"tool_q_{j}"] = np.asarray(q, np.float32)
        if colors is not None:
            arrays["colors"] = np.asarray(colors, np.float32)
        if object_ids is not None:
            arrays["object_ids"] = np.asarray(object_ids)
        atomic_write_npz(Path(path), **arrays)
        return Path(path)


def _sim_config(rec: dict) -> SimConfig:
    fields = {f.name for f in dataclasses.fields(SimConfig)}
    unknown = sorted(set(rec) - fields)
    if unknown:
        raise ReplayError(f"summary.json's sim config has fields this version does not know: "
                          f"{unknown}")
    return SimConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in rec.items()})


def _stage_files(sdir: Path) -> tuple[dict, dict]:
    try:
        res = read_json(sdir / "result.json")
    except FileNotFoundError:
        raise ReplayError(f"{sdir}: no result.json (the stage was not finished)") from None
    try:
        sol = read_npz(sdir / "solution.npz")
    except FileNotFoundError:
        raise ReplayError(
            f"{sdir}: no solution.npz, so no actions to replay (results stored before "
            f"2026-12-17 kept only result.json; only solving again reproduces them)") from None
    return res, sol


def replay_result(task, results_dir) -> ReplayReport:
    """Roll a results directory's stored actions out again and recompute its metrics.

    Args:
        task: the `Task` the results are of (its key frames give the start and the goals).
        results_dir: a directory `run_task` wrote (summary.json, stage_KK/...).

    Raises:
        ReplayError: a file is missing or does not fit the task (which file, what).
        UnreadableFileError: a file cannot be read.
        SimulationError: the replayed rollout is not finite.
    """
    from jaxvl.solve.stage import cpdeform_pose

    results_dir = Path(results_dir)
    try:
        summary = read_json(results_dir / "summary.json")
    except FileNotFoundError:
        raise ReplayError(f"{results_dir}: no summary.json (not a results directory, or "
                          "its solve has not finished)") from None
    try:
        if summary["task"] != task.name:
            raise ReplayError(f"{results_dir} is a result of task {summary['task']!r}, not "
                              f"{task.name!r}")
        method = summary["method"]
        cfg = _sim_config(summary["config"]["sim"])
        todo = list(summary["config"].get("stages") or range(len(task.stages)))
        stored = {int(s["stage"]): s for s in summary["stages"]}
    except (KeyError, TypeError) as e:
        raise UnreadableFileError(results_dir / "summary.json",
                                  f"it lacks or mistypes {e}") from None
    frames = task.keyframes
    if max(todo) >= len(task.stages):
        raise ReplayError(f"{results_dir}: stage {max(todo)} stored, the task has "
                          f"{len(task.stages)}")
    mat, object_ids = frames[0].materials(), frames[0].object_ids()
    stages_run = [todo[0]] if method == "single" else todo
    x = np.asarray(frames[todo[0]].positions(), np.float32)
    out, rollouts_all = [], []
    for k in stages_run:
        sdir = results_dir / f"stage_{k:02d}"
        res, sol = _stage_files(sdir)
        last_k = todo[-1] if method == "single" else k
        horizon = (sum(task.stages[j].horizon for j in todo) if method == "single"
                   else task.stages[k].horizon)
        goal = np.asarray(frames[last_k + 1].positions(), np.float32)
        # CPDeform re-places its tool on the EMD's goal, which is the final key frame for
        # final-only and the stage's own otherwise
        target = np.asarray(frames[-1].positions(), np.float32) if method == "final-only" else goal
        x_stage0, rollouts, flags = x, 0, 0
        tools = list(res.get("tool") or [])
        q0s = list(res.get("tool_q0") or [])
        if not tools or len(tools) != len(q0s):
            raise ReplayError(f"{sdir}/result.json: 'tool' and 'tool_q0' must list the same "
                              f"sub-stages, got {tools!r} and {len(q0s)} poses")
        for j, (name, q0) in enumerate(zip(tools, q0s)):
            spec = get_tool(name)
            key = f"actions_{j}"
            if key not in sol:
                raise ReplayError(f"{sdir}/solution.npz has no {key}")
            actions = np.asarray(sol[key], np.float32)
            if actions.ndim != 2 or actions.shape[0] % horizon or actions.shape[1] != spec.action_dim:
                raise ReplayError(f"{sdir}/solution.npz: {key} has shape {actions.shape}; "
                                  f"expected whole rounds of ({horizon}, {spec.action_dim})")
            q = np.asarray(q0, np.float32)
            n_rounds = actions.shape[0] // horizon
            for r in range(n_rounds):
                if r > 0:
                    q, _ = cpdeform_pose(spec, x, target)
                state0 = init_state(jnp.asarray(x), spec, jnp.asarray(q, jnp.float32))
                final, tr = _rollout(cfg, spec, mat, state0,
                                     jnp.asarray(actions[r * horizon:(r + 1) * horizon]))
                soft = ERROR_CFL | ERROR_OUT_OF_DOMAIN
                try:  # NaN is an error; the soft flags are reported
                    check_state(final, allow=soft)
                except SimulationError as e:
                    raise SimulationError(f"{sdir}: replaying {key} (round {r}): {e}") from None
                flags |= int(np.asarray(final.error)) & soft
                x = np.asarray(final.x)
                rollouts_all.append((name, np.asarray(tr.x), np.asarray(tr.tool_q)))
                rollouts += 1
        m = stage_metrics(x_stage0, x, goal, object_ids, task.stages[last_k], n_grid=cfg.n_grid)
        st = stored.get(k) or res
        try:
            iou_s, ok_s = float(st["metrics"]["iou"]), bool(st["metrics"]["success"])
        except (KeyError, TypeError):
            raise UnreadableFileError(sdir / "result.json", "it has no metrics") from None
        x_ref = np.asarray(sol["x_final"]) if "x_final" in sol else None
        max_dx = (float(np.max(np.abs(x - x_ref))) if x_ref is not None and
                  x_ref.shape == x.shape else float("nan"))
        out.append(StageReplay(stage=k, tools=tools, iou_stored=iou_s, iou=float(m.iou),
                               success_stored=ok_s, success=bool(m.success), max_dx=max_dx,
                               rollouts=rollouts,
                               warnings=describe_error(flags) if flags else []))
    return ReplayReport(task=task.name, method=method, results_dir=results_dir, stages=out,
                        rollouts=rollouts_all)


__all__ = ["ReplayError", "ReplayReport", "StageReplay", "replay_result"]
