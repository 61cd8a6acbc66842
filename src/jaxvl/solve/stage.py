"""Solving one stage and a whole task, with the baselines and ablations.

A stage runs from a start state (the previous stage's best final state, velocities
zeroed, or the first key frame) towards the next key frame:

1. compile the stage's program against the start positions (object masks and parts
   are chosen on those positions) and the goal key frame;
2. pick the tool's initial pose (`method` decides how: the spec's constrained sampler,
   a random pose, or CPDeform's transport-potential contact point);
3. optimise the actions with Adam through the differentiable rollout;
4. roll the best actions out once more to get the final state.

Methods (`METHODS`): "ours" (sampled pose + the program's objective); "no-sample"
(the paper's "- Sample": a uniformly random collision-free pose of the stage's tool,
the program's full objective); "no-optimize" (the paper's "- Optimize": the sampled
pose, but an EMD-only objective against the goal); "cpdeform" (OT-potential contact
point + Adam on the EMD, re-placing the tool while the OT loss improves).
The "- Sample" ablation keeps the stage's tool rather than drawing a random one: a
program's `touch` and tool-angle terms are written for its tool, and a random tool
makes the comparison one of tool choice rather than of pose sampling. The paper's
variant as written, a random tool too, is `jaxvl.eval.run_task`'s "no-sample-tool"
(`random_tool`; the stage's objective is compiled for the drawn tool).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
import zlib
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvl import geom
from jaxvl.sim import (
    ERROR_CFL,
    ERROR_OUT_OF_DOMAIN,
    Materials,
    SimConfig,
    SimState,
    SimulationError,
    ToolSpec,
    check_state,
    describe_error,
    get_tool,
    init_state,
    rollout,
    tool_sdf,
)
from jaxvl.solve.optimize import (
    FEASIBLE_KEY,
    SCHEDULES,
    OptimConfig,
    make_update_fn,
    optimize_actions,
)
from jaxvl.solve.sampling import (
    approach_path,
    default_params,
    param_dim,
    params_to_pose,
    pose_box,
    sample_pose,
)
from jaxvl.solve.warmstart import INITS, initial_actions

# SolveConfig.init: the warm starts, and zeros with the grasp script for a stage's retry
GRASP_ON_MISS = "grasp-on-miss"
INIT_CHOICES = INITS + (GRASP_ON_MISS,)
# the methods whose tool starts at the program's sampled pose, so the warm starts, which
# begin where sample(...) put the tool, apply to them (and only to them)
SAMPLED_POSE_METHODS = ("ours", "no-optimize")


class InitNotUsed(RuntimeError):
    """`solve_stage(init_required=True)`: the warm start `SolveConfig.init` asks for does
    not apply to this stage (`info` says why), so the solve would be the zeros one."""

    def __init__(self, label: str, info: dict):
        super().__init__(f"{label}: the {info.get('asked', 'warm')} start does not apply: "
                         f"{info.get('why', info)}")
        self.info = info

METHODS = ("ours", "no-sample", "no-optimize", "cpdeform")
SELECTS = ("feasible", "loss")
EMD_WEIGHT = 10.0  # the original's weight of `similar`


@dataclasses.dataclass(frozen=True)
class SolveConfig:
    """How to solve a stage (defaults follow the original where it has one)."""

    method: str = "ours"
    iters: int = 300
    lr: float = 0.02
    n_samples: int = 1000
    refine_steps: int = 0
    teleport: bool = False
    cpdeform_rounds: int = 3
    seed: int = 0
    progress: bool = True
    # Multi-start (not in the original, which optimised from one sampled pose): the
    # sampler's best `starts` distinct poses are each optimised for `probe_iters`
    # iterations in one vmapped run, and the full optimisation starts from the pose whose
    # probe reached the lowest loss. starts = 1 is the original's single start.
    starts: int = 1
    probe_iters: int = 10
    # The optimiser's first actions: "zero" (the original's) or "grasp" (a scripted
    # pick-and-place for gripper stages that sample a grasp; see `jaxvl.solve.warmstart`),
    # or "grasp-on-miss" (not in the original): zeros, and a stage that misses its key
    # frame from them is solved again with the grasp script where that applies; the
    # attempt that reaches the key frame, else the one of lower loss, is the result. The
    # retry is `jaxvl.eval.run_task`'s (it knows the stage's success test); `solve_stage`
    # itself starts such a stage from zeros.
    init: str = "zero"
    # Early stopping on the goal (not in the original, which ran a fixed budget): with
    # `max_iters` set, a stage is optimised for at least `iters` and at most `max_iters`
    # iterations, and from `iters` on the best actions are rolled out every `check_every`
    # iterations; the stage ends as soon as they reach its key frame (the stage's own
    # success test, passed in by the caller as `reached`). None: exactly `iters`.
    max_iters: int | None = None
    check_every: int = 20
    # Back to the best actions with half the step after `patience` iterations without a new
    # best (not in the original, whose step is constant; see `jaxvl.solve.optimize`).
    # None: the original's constant step.
    patience: int | None = None
    # Which iterate is the result: "feasible" (not in the original) ranks the iterates that
    # keep the program's no_break conditions (no tear; `CompiledStage.feasible`) above
    # those that do not, then by loss; "loss" is the original's lowest loss. They differ
    # only where the lowest-loss iterate tears an object that the program says to keep
    # whole. See `jaxvl.solve.optimize`.
    select: str = "feasible"
    # The comparisons' hinges (lt/le/gt/ge of the program): 0 is the original's relu; a
    # width w > 0 rounds each one's kink over w (`jaxvl.dsl.CompileConfig.hinge_width`).
    hinge_width: float = 0.0
    # The step over each stage's iterations: "constant" (the original's lr throughout) or
    # "cosine" (not in the original: from lr down to 1e-3 at the last iteration; see
    # `jaxvl.solve.optimize`). The probes of `starts` > 1 keep the constant step.
    lr_schedule: str = "constant"
    # How often (in iterations) a stage's optimisation writes its checkpoint. It changes
    # nothing that is solved (a resumed run is the uninterrupted one, bit for bit), so it is
    # not part of a result's key.
    checkpoint_every: int = 25

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r} is unknown; expected one of {list(METHODS)}")
        if self.iters < 1:
            raise ValueError(f"iters must be >= 1, got {self.iters}")
        if self.n_samples < 1:
            raise ValueError(f"n_samples (candidate poses per sample) must be >= 1, got "
                             f"{self.n_samples}")
        if self.starts > self.n_samples:
            raise ValueError(f"starts ({self.starts}) cannot exceed n_samples "
                             f"({self.n_samples}): each start is a distinct sampled pose")
        if self.starts < 1 or self.probe_iters < 1:
            raise ValueError(f"starts and probe_iters must be >= 1, got {self.starts} and "
                             f"{self.probe_iters}")
        if self.max_iters is not None and self.max_iters < self.iters:
            raise ValueError(f"max_iters ({self.max_iters}) must be >= iters ({self.iters})")
        if self.check_every < 1:
            raise ValueError(f"check_every must be >= 1, got {self.check_every}")
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")
        if self.select not in SELECTS:
            raise ValueError(f"select {self.select!r} is unknown; expected one of {list(SELECTS)}")
        if self.init not in INIT_CHOICES:
            raise ValueError(f"init {self.init!r} is unknown; expected one of "
                             f"{list(INIT_CHOICES)}")
        if self.lr_schedule not in SCHEDULES:
            raise ValueError(f"lr_schedule {self.lr_schedule!r} is unknown; expected one of "
                             f"{list(SCHEDULES)}")
        if not (math.isfinite(self.hinge_width) and self.hinge_width >= 0):
            raise ValueError(f"hinge_width must be a length >= 0 (0: relu), got "
                             f"{self.hinge_width}")


@dataclasses.dataclass
class StageSolution:
    """What one stage's solve produced (host arrays)."""

    tool: str
    tool_q0: np.ndarray
    actions: np.ndarray
    best_loss: float
    losses: np.ndarray
    terms: dict[str, np.ndarray]
    skipped: int
    x_final: np.ndarray
    tool_q_final: np.ndarray
    approach: list[np.ndarray]
    approach_ok: bool
    seconds: float
    traj_x: np.ndarray
    traj_q: np.ndarray
    sample_info: dict
    iters_run: int = 0
    stopped: bool = False
    restarts: list[int] = dataclasses.field(default_factory=list)
    # whether the result keeps the program's no_break conditions (None: none to keep, or
    # not checked under select="loss")
    feasible: bool | None = None
    # (iters_run,) per iteration 1 (kept them) / 0 / NaN (skipped); None as above
    feasible_curve: np.ndarray | None = None
    # the part of `seconds` that earlier calls of a resumed solve spent optimising
    seconds_earlier: float = 0.0


def emd_objective(goal_x: np.ndarray, blur: float = 0.01) -> Callable:
    """The EMD-only objective: similar(all, goal(all)) at the final frame."""
    g = jnp.asarray(goal_x, jnp.float32)

    def objective(traj):
        d = geom.sinkhorn_divergence(traj.x[-1], g, blur=blur)
        loss = EMD_WEIGHT * d
        return loss, {"emd": loss}

    return objective


# What "- Sample" draws from. Version 1 drew from PRNGKey(seed) on every task and stage,
# so with seed 0 every task began from the same random rotation (roll -0.098, pitch 0.22,
# yaw -1.051) and the ablation tried one rotation on many scenes. Version 2 folds the
# stage's stream (its task and stage) into the key. Each "- Sample" result records the
# version it was drawn with, so a result of version 1 is found stale and solved again.
RANDOM_POSE_VERSION = 2


def stream_key(seed: int, stream: str) -> jax.Array:
    """PRNGKey(seed) with `stream` (e.g. 'cut_left stage 0') folded in: an independent,
    reproducible draw per stream (CRC-32 of its name, kept to 31 bits for fold_in)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed),
                              zlib.crc32(stream.encode()) & 0x7FFFFFFF)


def random_pose(spec: ToolSpec, x0: np.ndarray, key, n: int = 1000, clearance: float = 0.005):
    """A uniformly random collision-free pose in the tool's default box (the '- Sample'
    ablation): the first of `n` uniform draws from `key` whose clearance from the objects
    is at least `clearance` (the clearest one when none is). `solve_stage` passes a key of
    the stage's own stream (`stream_key`), so different tasks draw different poses."""
    box = pose_box(spec, (), x0)
    lo, hi = jnp.asarray(box.lo, jnp.float32), jnp.asarray(box.hi, jnp.float32)
    # Rotation uniform too: the ablation removes the constraints, angles included.
    lo = lo.at[3:6].set(-np.pi / 2)
    hi = hi.at[3:6].set(np.pi / 2)
    cand = lo[None, :] + (hi - lo)[None, :] * jax.random.uniform(key, (n, param_dim(spec)), jnp.float32)
    cand = jax.vmap(lambda p: params_to_pose(spec, p))(cand)
    xj = jnp.asarray(x0)
    d = jax.jit(jax.vmap(lambda q: jnp.min(tool_sdf(spec, q, xj))))(cand)
    d = np.asarray(d)
    ok = np.flatnonzero(d >= clearance)
    i = int(ok[0]) if len(ok) else int(np.argmax(d))
    return np.asarray(cand[i]), {"n_feasible": len(ok), "min_sdf": float(d[i])}


def random_tool(seed: int, stream: str) -> str:
    """The tool of the paper's "- Sample" as written ("sample random tools without using
    hints from the language instructions"): one preset drawn uniformly (`jaxvl.sim.TOOLS`
    by name) from `stream`'s own key, so it is reproducible and independent of the pose
    that `random_pose` then draws for it. `run_task`'s "no-sample-tool" compiles the
    stage's objective for it."""
    from jaxvl.sim import TOOLS

    names = sorted(TOOLS)
    key = stream_key(seed, f"{stream} tool")
    return names[int(jax.random.randint(key, (), 0, len(names)))]


def cpdeform_pose(spec: ToolSpec, x0: np.ndarray, goal_x: np.ndarray, grid: int = 20,
                  clearance: float = 0.015, blur: float = 0.001):
    """CPDeform's contact point: the highest-potential region of the transport to the goal.

    The dual potential F of the current particles against the goal; the highest-F
    particle, its 500 nearest neighbours, the top 200 of those by F: their mean is the
    point of interest. Tool positions on a grid^3 lattice within +-0.1 of it that are
    collision-free (min SDF > clearance) are scored by mean(F / sdf); the best is kept.
    The particle counts 500 / 200 shrink to the cloud's size on small scenes.
    """
    f, _ = geom.sinkhorn_potentials(jnp.asarray(x0), jnp.asarray(goal_x), blur=blur)
    f = np.asarray(f)
    top = int(np.argmax(f))
    dist = np.linalg.norm(x0 - x0[top], axis=1)
    nn = np.argsort(dist)[: min(500, len(x0))]
    keep = nn[np.argsort(-f[nn])[: min(200, len(nn))]]
    poi = x0[keep].mean(0)
    p0 = default_params(spec).astype(np.float32)
    xj, fj = jnp.asarray(x0), jnp.asarray(f)

    def score(q):
        d = jnp.min(tool_sdf(spec, q, xj), axis=0)  # (n,) nearest body per particle
        return jnp.min(d), jnp.mean(fj / jnp.maximum(d, 1e-3))

    score_all = jax.jit(jax.vmap(score))
    # CPDeform searches +-0.1 around the point; where no pose there is collision-free
    # (an object larger than the window), the window is widened instead of giving up.
    for radius in (0.1, 0.2, 0.3):
        g = np.linspace(-radius, radius, grid, dtype=np.float32)
        offs = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
        cand = np.tile(p0, (len(offs), 1))
        cand[:, :3] = np.clip(poi + offs, 0.06, 0.94)
        cand = np.asarray(jax.vmap(lambda p: params_to_pose(spec, p))(jnp.asarray(cand)))
        min_d, s = (np.asarray(v) for v in score_all(jnp.asarray(cand)))
        s = np.where(min_d > clearance, s, -np.inf)
        if np.isfinite(s).any():
            break
    i = int(np.argmax(s)) if np.isfinite(s).any() else int(np.argmax(min_d))
    return cand[i], {"poi": poi, "radius": radius, "n_feasible": int(np.isfinite(s).sum()),
                     "min_sdf": float(min_d[i])}


# One compiled forward rollout per (config, tool, shapes), shared by stages and rounds.
_rollout_jit = jax.jit(rollout, static_argnums=(0, 1))


def probe_starts(cfg: SimConfig, spec: ToolSpec, mat: Materials, x_start: np.ndarray,
                 poses: np.ndarray, objective, horizon: int, iters: int, lr: float):
    """Optimise from each of R start poses for a few iterations; return the best pose.

    The R problems are one vmapped loss whose sum Adam minimises: Adam is elementwise, so
    that is R independent Adam runs, compiled once. A start whose loss turns non-finite
    keeps its gradient at zero and its best loss at +inf.

    Args:
        poses: (R, pose_dim) tool poses.

    Returns:
        (chosen pose (pose_dim,), info with every start's pose, best probe loss, and the
        chosen index).
    """
    x = jnp.asarray(x_start, jnp.float32)

    def loss_one(a, q, x):
        _, traj = rollout(cfg, spec, mat, init_state(x, spec, q), a)
        return objective(traj)[0]

    def total(A, Q, x):
        ls = jax.vmap(loss_one, in_axes=(0, 0, None))(A, Q, x)
        return jnp.sum(jnp.where(jnp.isfinite(ls), ls, 0.0)), ls

    opt = optax.adam(lr)

    # The start positions are an argument, as in solve_stage's update: a probe from another
    # start state lowers to the same program.
    @jax.jit
    def update(A, s, Q, x):
        (_, ls), g = jax.value_and_grad(total, has_aux=True)(A, Q, x)
        g = jnp.where(jnp.isfinite(g), g, 0.0)
        u, s = opt.update(g, s, A)
        return jnp.clip(optax.apply_updates(A, u), -1.0, 1.0), s, ls

    Q = jnp.asarray(poses, jnp.float32)
    A = jnp.zeros((len(poses), horizon, spec.action_dim), jnp.float32)
    s = opt.init(A)
    best = np.full(len(poses), np.inf)
    for _ in range(iters):
        A, s, ls = update(A, s, Q, x)
        ls = np.asarray(ls, np.float64)
        best = np.where(np.isfinite(ls), np.minimum(best, ls), best)
    k = int(np.argmin(best))
    return np.asarray(poses[k], np.float32), {
        "poses": np.asarray(poses).tolist(), "probe_best_loss": best.tolist(),
        "chosen": k, "probe_iters": iters}


def _check_final(state: SimState, label: str, none_finite: bool = False) -> None:
    """NaN in the best trajectory is an error; CFL / domain flags are warnings.
    `none_finite`: no iteration had a finite loss, so there is no best, only the first
    actions, and the message says so (the scene blows up whatever the tool does)."""
    soft = ERROR_CFL | ERROR_OUT_OF_DOMAIN
    try:
        check_state(state, allow=soft)
    except SimulationError as e:
        if none_finite:
            raise SimulationError(
                f"{label}: no iteration had a finite loss or gradient, and the rollout of the "
                f"first actions failed too: {e}. The scene blows up whatever the tool does: "
                "look at the time step (dt) and the materials (a stiffer material needs a "
                "smaller dt)") from None
        raise SimulationError(f"{label}: the best trajectory's rollout failed: {e}") from None
    flags = int(np.asarray(state.error)) & soft
    if flags:
        warnings.warn(f"{label}: {'; '.join(describe_error(flags))}")


def _rollout_loss(cfg: SimConfig, spec: ToolSpec, mat: Materials, objective,
                  feasible: Callable | None = None):
    """(actions, start state) -> (loss, terms) through the rollout; with `feasible`
    ((traj) -> bool), the terms also carry the iterate's feasibility under `FEASIBLE_KEY`.

    The start state is an argument, not a constant of the compiled update, so a stage
    solved again from another start (a later stage after an edit, CPDeform's next round)
    lowers to the same program and loads it from the compile cache."""
    def loss_fn(actions, state0):
        _, traj = rollout(cfg, spec, mat, state0, actions)
        loss, terms = objective(traj)
        if feasible is not None:
            terms = {**terms, FEASIBLE_KEY: feasible(traj).astype(loss.dtype)}
        return loss, terms

    return loss_fn


def start_pose(cfg: SimConfig, mat: Materials, x_start: np.ndarray, compiled_stage,
               goal_x: np.ndarray, horizon: int, scfg: SolveConfig,
               stream: str = "stage") -> tuple[np.ndarray, dict]:
    """The tool pose a stage's optimisation starts from, by `scfg.method`, and what
    chose it: the program's sampler ("ours", "- Optimize"; with `scfg.starts` > 1 the
    best of the probed starts), a random pose drawn from `stream`'s key ("- Sample"), or
    CPDeform's contact point."""
    spec = get_tool(compiled_stage.tool)
    info: dict = {}
    if scfg.method in SAMPLED_POSE_METHODS:
        res = sample_pose(spec, compiled_stage.sample, x_start, jax.random.PRNGKey(scfg.seed),
                          n=scfg.n_samples, refine_steps=scfg.refine_steps,
                          target_mask=getattr(compiled_stage, "touch_mask", None),
                          n_starts=scfg.starts)
        q0 = res.q
        info = dataclasses.asdict(res)
        if res.others is not None and len(res.others):
            probe_obj = compiled_stage.objective if scfg.method == "ours" else emd_objective(goal_x)
            q0, info["probe"] = probe_starts(
                cfg, spec, mat, x_start, np.concatenate([res.q[None], res.others]), probe_obj,
                horizon, scfg.probe_iters, scfg.lr)
    elif scfg.method == "no-sample":
        q0, info = random_pose(spec, x_start, stream_key(scfg.seed, stream), n=scfg.n_samples)
    else:
        q0, info = cpdeform_pose(spec, x_start, goal_x)
    return q0, info


def solve_stage(
    cfg: SimConfig,
    mat: Materials,
    x_start: np.ndarray,
    compiled_stage,
    goal_x: np.ndarray,
    horizon: int,
    scfg: SolveConfig = SolveConfig(),
    *,
    prev_tool_q: np.ndarray | None = None,
    checkpoint_dir: Path | None = None,
    label: str = "stage",
    reached: Callable[[np.ndarray], bool] | None = None,
    stream: str | None = None,
    start_q: np.ndarray | None = None,
    init_required: bool = False,
) -> StageSolution:
    """Solve one compiled stage from x_start towards goal_x (both (n, 3)).

    `reached` (final positions (n, 3) -> bool) is the stage's success test; with
    `scfg.max_iters` set, the optimisation ends as soon as the best actions pass it (at or
    after `scfg.iters` iterations) and goes on to `scfg.max_iters` while they do not.
    `stream` (default: `label`) names the random stream "- Sample" draws its pose from
    (`stream_key(scfg.seed, stream)`); `run_task` passes the task's name and the stage.
    `start_q` (the tool's pose, of `compiled_stage.tool`) starts the stage there instead of
    at a pose the method chooses, with no approach path: the tool stays where it is
    (`run_task`'s "no-actuator-sample" passes the previous stage's last pose).
    `init_required`: raise `InitNotUsed` (after the sample, before any optimisation)
    where the warm start `scfg.init` asks for does not apply, instead of solving from
    zeros (a retry with the grasp script that would repeat the zeros solve).
    """
    if scfg.init == GRASP_ON_MISS:  # its first attempt; run_task makes the retry
        scfg = dataclasses.replace(scfg, init="zero")
    if cfg.dtype != "float32":  # the sampler, the EMD objective and the probes are float32
        raise ValueError(f"solve_stage solves in float32, got SimConfig.dtype {cfg.dtype!r}; "
                         "float64 is for the simulator itself (gradient checks: init_state("
                         "..., dtype='float64'))")
    spec = get_tool(compiled_stage.tool)
    x_start = np.asarray(x_start, np.float32)
    if start_q is None:
        q0, info = start_pose(cfg, mat, x_start, compiled_stage, goal_x, horizon, scfg,
                              label if stream is None else stream)
    else:
        q0 = np.asarray(start_q, np.float32)
        if q0.shape != (spec.pose_dim,):
            raise ValueError(f"start_q has shape {q0.shape}; the {spec.name}'s pose has "
                             f"{spec.pose_dim} entries")
        info = {"kept": "the tool stays where the previous stage left it"}
    objective = compiled_stage.objective if scfg.method in ("ours", "no-sample") \
        else emd_objective(goal_x)
    # the program's hard conditions go with its objective (the EMD-only one has none)
    feasible = (getattr(compiled_stage, "feasible", None)
                if scfg.method in ("ours", "no-sample") and scfg.select == "feasible" else None)

    if scfg.teleport or start_q is not None:
        approach, approach_ok = [np.asarray(q0)], True
    else:
        approach, approach_ok = approach_path(spec, prev_tool_q, q0, x_start)

    # The grasp script starts where the program's sample(...) put the fingers, so only the
    # methods that use that pose get it; the others start from zeros as before.
    if scfg.init != "zero" and (scfg.method not in SAMPLED_POSE_METHODS
                                or start_q is not None):
        init, init_info = None, {"init": "zero", "why": (
            f"{scfg.method} does not start at the program's sampled pose" if start_q is None
            else "the tool starts where the previous stage left it, not at a sampled grasp")}
    else:
        init, init_info = initial_actions(scfg.init, spec, compiled_stage.sample, q0, x_start,
                                          goal_x, horizon,
                                          getattr(compiled_stage, "touch_mask", None),
                                          dx=cfg.dx)
    if init_info:
        info["init"] = init_info
    if init_required and scfg.init != "zero" and init is None:
        raise InitNotUsed(label, {"asked": scfg.init, **init_info})
    ocfg = OptimConfig(iters=scfg.iters, lr=scfg.lr, progress=scfg.progress,
                       checkpoint_every=scfg.checkpoint_every,
                       patience=scfg.patience, schedule=scfg.lr_schedule)
    rounds = scfg.cpdeform_rounds if scfg.method == "cpdeform" else 1
    x_cur, q_cur = x_start, np.asarray(q0, np.float32)
    all_losses, all_terms, seconds, skipped = [], {}, 0.0, 0
    seconds_earlier = 0.0
    actions_all, best_total, traj_x, traj_q = [], 0.0, [], []
    best_feasible, feas_curves = None, []
    per_round = max(1, scfg.iters // rounds)
    adaptive = scfg.max_iters is not None and reached is not None
    max_round = max(per_round, scfg.max_iters // rounds) if adaptive else per_round
    iters_run, stopped, restarts = 0, False, []
    prev_emd = np.inf
    # One loss and one compiled update for every round: only the start state changes.
    loss_fn = _rollout_loss(cfg, spec, mat, objective, feasible)
    update_fn = make_update_fn(loss_fn, scfg.lr)
    for r in range(rounds):
        state0 = init_state(jnp.asarray(x_cur), spec, jnp.asarray(q_cur))
        ck = None if checkpoint_dir is None else Path(checkpoint_dir) / f"checkpoint_{r}.npz"
        stop = None
        if adaptive:
            def stop(a, state0=state0):
                fin, _ = _rollout_jit(cfg, spec, mat, state0, jnp.asarray(a))
                x = np.asarray(fin.x)
                return bool(np.all(np.isfinite(x))) and bool(reached(x))
        o = optimize_actions(
            loss_fn, horizon, spec.action_dim,
            dataclasses.replace(ocfg, iters=max_round if rounds > 1 else
                                (scfg.max_iters if adaptive else scfg.iters)),
            init=init if r == 0 else None, checkpoint=ck,
            label=f"{label}" + (f" round {r}" if rounds > 1 else ""),
            stop=stop, min_iters=per_round if rounds > 1 else scfg.iters,
            check_every=scfg.check_every, data=state0, update_fn=update_fn,
        )
        restarts += [iters_run + i for i in o.restarts]  # as indices into the joined curve
        iters_run += o.iters_run
        stopped = o.stopped
        all_losses.append(o.losses)
        for k, v in o.terms.items():
            all_terms.setdefault(k, []).append(v)
        seconds += o.seconds
        seconds_earlier += o.seconds_earlier
        skipped += o.skipped
        final, traj = _rollout_jit(cfg, spec, mat, state0, jnp.asarray(o.actions))
        _check_final(final, label, none_finite=not np.isfinite(o.best_loss))
        traj_x.append(np.asarray(traj.x))
        traj_q.append(np.asarray(traj.tool_q))
        actions_all.append(o.actions)
        best_total, best_feasible = o.best_loss, o.best_feasible
        if o.feasible_curve is not None:
            feas_curves.append(o.feasible_curve)
        x_cur, q_cur = np.asarray(final.x), np.asarray(final.tool_q)
        if rounds > 1:
            if stopped:
                break
            emd = float(geom.sinkhorn_divergence(jnp.asarray(x_cur), jnp.asarray(goal_x)))
            if emd >= prev_emd or r == rounds - 1:
                break
            prev_emd = emd
            q_cur, _ = cpdeform_pose(spec, x_cur, goal_x)
    return StageSolution(
        tool=compiled_stage.tool,
        tool_q0=np.asarray(q0, np.float32),
        actions=np.concatenate(actions_all, 0),
        best_loss=float(best_total),
        losses=np.concatenate(all_losses),
        terms={k: np.concatenate(v) for k, v in all_terms.items()},
        skipped=skipped,
        x_final=x_cur,
        tool_q_final=q_cur,
        approach=[np.asarray(a) for a in approach],
        approach_ok=bool(approach_ok),
        seconds=seconds,
        traj_x=np.concatenate(traj_x, 0),
        traj_q=np.concatenate(traj_q, 0) if len({q.shape[1:] for q in traj_q}) == 1 else traj_q[-1],
        sample_info={k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in info.items()},
        iters_run=iters_run,
        stopped=stopped,
        restarts=restarts,
        feasible=best_feasible,
        feasible_curve=np.concatenate(feas_curves) if feas_curves else None,
        seconds_earlier=seconds_earlier,
    )


__all__ = ["METHODS", "RANDOM_POSE_VERSION", "SELECTS", "SolveConfig", "StageSolution",
           "cpdeform_pose", "emd_objective", "random_pose", "random_tool", "solve_stage",
           "start_pose",
           "stream_key"]
