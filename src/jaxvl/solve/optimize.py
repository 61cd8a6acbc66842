"""Trajectory optimisation: optax Adam over a stage's actions.

The decision variable is the (horizon, action_dim) action sequence in [-1, 1]
(zero initialised, as in DiffVL). One jit-compiled function computes the loss, its
per-term breakdown and the gradient through the whole differentiable rollout and
applies an Adam update; actions are projected back into [-1, 1] after every update.

Robustness: an iteration whose loss or gradient is not finite is skipped (the
parameters and the optimiser state stay as they were) and counted, and it can
never become the best result. The best-loss actions are kept, not the last ones.

Feasible first (not in the original, which kept the lowest loss whatever it was): a
loss function may report, under `FEASIBLE_KEY` among its terms, whether its iterate keeps
the program's hard conditions (the stage's `no_break`s: no tear). An iterate that keeps
them then ranks above every iterate that does not, and the lowest loss decides among
equals. The no_break penalty is a weak term (weight 0.2, as in the original), so late in a
long run the lowest loss can be a torn rope that the stage's success test rejects, while
an earlier iterate with a slightly higher loss kept it whole. When the lowest-loss iterate
keeps the conditions, as it does when nothing tears, the ranking picks it, so the result
is the original's.
A checkpoint (actions, optimiser state, history, best) is written atomically every
`checkpoint_every` iterations; `optimize_actions` resumes from it when it exists and
was written for the same problem shape, learning rate, patience and ranking (a checkpoint
ranked by loss alone, as all were before the feasible-first ranking, is not resumed by a
loss that reports feasibility: its best may be an iterate that ranking puts last). A
checkpoint that cannot be read (not an .npz, cut short, lacking a field) is renamed to
`<name>.unreadable` with a warning, and the run starts afresh. A first Ctrl-C (SIGINT) or
SIGTERM ends a checkpointed run after the iteration it falls in, with a checkpoint of that
iteration, and raises KeyboardInterrupt (`Terminated` for SIGTERM).

Stopping early (not in the original, which always ran its fixed budget): given a `stop`
test, `cfg.iters` is the most iterations; from `min_iters` on, every `check_every`
iterations the best actions so far are handed to `stop`, and the run ends when it says
so. The solver's test is "this stage's key frame is reached", so a stage that has not
reached it keeps the optimiser going and one that has gives the time back. The best the
test sees includes the iterate that the last update made (evaluated then; that evaluation
is the next iteration's update, kept for it, so it costs nothing where the run goes on):
a plain run of N iterations evaluates it last, and so a run stopped at N ends with the
plain N-iteration run's result, to the bit with the constant step (`STOP_VERSION` 2;
version 1 tested the iterates before it only, and a stage that passed at N could end on a
worse iterate than the plain run's and hand the next stage another scene).

Back to the best on a plateau (not in the original, whose Adam runs at a constant 0.02
wherever it goes): with `cfg.patience` set, when the best loss has not improved for
`patience` iterations the actions go back to the best ones, Adam's moments are reset and
the step size is multiplied by `cfg.decay`, down to `cfg.min_lr`; at that floor the run
goes on without further restarts. A contact-rich stage often passes its best loss early
(the knife cuts, then Adam's momentum carries it through and out of the goal) and never
finds it again at the same step size; this returns to it and searches it more finely.

A decaying step (not in the original either): `cfg.schedule="cosine"` lowers the step from
`cfg.lr` at the first iteration to `cfg.min_lr` at the last (`cfg.iters`) along a half
cosine, `min_lr + (lr - min_lr) (1 + cos(pi t / (iters - 1))) / 2`, so a run takes large
steps while it is far from a minimum and small ones at the end, where the constant step
wanders. The step is the compiled update's `scale` argument, so the schedule compiles
nothing new; with `patience` too, a restart's halving multiplies the scheduled step.
"constant" (the default) is the original's step, bit for bit.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvl.solve.io import UnreadableFileError, atomic_write_npz, read_npz, set_aside

LossFn = Callable[[jax.Array], tuple[jax.Array, dict[str, jax.Array]]]

# The terms' key under which a loss function may report its iterate's feasibility (a
# boolean-valued scalar); popped before the terms are logged. Not a DSL term name.
FEASIBLE_KEY = "@feasible"
# What `stop` is shown (recorded with every early-stopping solve, `solve_record`): 1, the
# best of the iterates before the last update; 2, that and the iterate the update made.
STOP_VERSION = 2

# What every checkpoint holds (later fields are optional, for older checkpoints).
_CHECKPOINT_KEYS = ("actions", "iteration", "lr", "losses", "best_loss", "best_iter",
                    "best_actions", "skipped")

# The step-size schedules over a run's iterations (see the module docstring).
SCHEDULES = ("constant", "cosine")


def schedule_factor(schedule: str, it: int, iters: int, lr: float, min_lr: float) -> float:
    """The scheduled step at iteration `it` of `iters`, as a multiple of `lr`: 1 throughout
    for "constant"; for "cosine", from 1 at it = 0 down to min_lr / lr at it = iters - 1."""
    if schedule == "constant":
        return 1.0
    if schedule == "cosine":
        frac = min(max(it, 0), iters - 1) / max(iters - 1, 1)
        return (min_lr + (lr - min_lr) * 0.5 * (1.0 + math.cos(math.pi * frac))) / lr
    raise ValueError(f"schedule {schedule!r} is unknown; expected one of {list(SCHEDULES)}")


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Settings of one stage's optimisation (the original: Adam, lr 0.02, 300-500 iters)."""

    iters: int = 300
    lr: float = 0.02
    checkpoint_every: int = 25
    log_every: int = 10
    progress: bool = True
    # Restart from the best actions with a smaller step after `patience` iterations without
    # a new best (None: the original's constant step); see the module docstring.
    patience: int | None = None
    decay: float = 0.5
    # The restarts' floor, and the last step of the "cosine" schedule.
    min_lr: float = 1e-3
    # The step over the run: "constant" (the original's) or "cosine" (lr down to min_lr).
    schedule: str = "constant"

    def __post_init__(self):
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule {self.schedule!r} is unknown; expected one of "
                             f"{list(SCHEDULES)}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"patience must be >= 1 or None, got {self.patience}")
        if not 0.0 < self.decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {self.decay}")
        if not 0.0 < self.min_lr <= self.lr:
            raise ValueError(f"min_lr must be in (0, lr={self.lr}], got {self.min_lr}")


@dataclasses.dataclass
class OptimResult:
    """Outcome of `optimize_actions`.

    Attributes:
        actions: (horizon, action_dim) best actions found: the lowest finite loss among
            the feasible iterates when the loss function reports feasibility and any
            iterate was feasible, else the lowest finite loss.
        best_loss: their loss.
        best_feasible: whether they are feasible; None when the loss function reports no
            feasibility.
        feasible_curve: (iters_run,) 1 where an iterate was feasible, 0 where not, NaN where
            skipped; None when the loss function reports no feasibility.
        best_iter: the iteration at which they were evaluated.
        losses: (iters,) loss at each iteration (NaN where skipped).
        terms: name -> (iters,) per-term losses.
        skipped: number of iterations skipped for a non-finite loss or gradient.
        seconds: wall time of the iterations (compile included), summed over the runs a
            resumed optimisation was split into.
        iters_run: iterations run (fewer than cfg.iters when `stop` ended the run); the
            loss curves have this length.
        stopped: whether `stop` ended the run.
        restarts: the iterations at which the run went back to the best actions with a
            smaller step (`cfg.patience`); empty without it.
        lrs: (iters_run,) the step size used at each iteration.
        seconds_earlier: the part of `seconds` spent by earlier runs of a resumed
            optimisation (read from its checkpoint); 0 for a run from the start.
    """

    actions: np.ndarray
    best_loss: float
    best_iter: int
    losses: np.ndarray
    terms: dict[str, np.ndarray]
    skipped: int
    seconds: float
    iters_run: int = 0
    stopped: bool = False
    restarts: list[int] = dataclasses.field(default_factory=list)
    lrs: np.ndarray | None = None
    best_feasible: bool | None = None
    feasible_curve: np.ndarray | None = None
    seconds_earlier: float = 0.0


def _better(feasible: bool | None, loss: float, best_feasible: bool | None,
            best_loss: float) -> bool:
    """Whether an iterate (finite loss) beats the best so far (none yet: best_loss inf).

    Iterates compare by (infeasible, loss), so any feasible one beats every infeasible
    one; None (feasibility not reported) counts as feasible."""
    if not np.isfinite(best_loss):
        return True
    rank = 0 if feasible is None or feasible else 1
    best_rank = 0 if best_feasible is None or best_feasible else 1
    return (rank, loss) < (best_rank, best_loss)


def _tree_where(pred, new, old):
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


def make_update_fn(loss_fn: LossFn, lr: float):
    """A jit-compiled (actions, opt_state[, scale[, data]]) -> (actions', opt_state', loss,
    terms, ok).

    `scale` (a traced scalar, default 1) multiplies Adam's step, so the step size can change
    during a run without a recompile: the step is lr * scale. `data` (a pytree, default
    None) is passed on as loss_fn's second argument when it is not None; it is traced, so
    problems that differ only in it lower to the same program.
    """
    opt = optax.adam(lr)
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    @jax.jit
    def update(actions, opt_state, scale=1.0, data=None):
        (loss, terms), g = grad_fn(actions) if data is None else grad_fn(actions, data)
        ok = jnp.isfinite(loss) & jnp.all(jnp.isfinite(g))
        g = jnp.where(ok, g, 0.0)
        updates, new_state = opt.update(g, opt_state, actions)
        updates = jax.tree.map(lambda u: u * scale, updates)
        new_actions = jnp.clip(optax.apply_updates(actions, updates), -1.0, 1.0)
        return (
            jnp.where(ok, new_actions, actions),
            _tree_where(ok, new_state, opt_state),
            loss,
            terms,
            ok,
        )

    return opt, update


class _Progress:
    """A one-line progress bar with the loss and its terms (stderr)."""

    def __init__(self, total: int, enabled: bool, log_every: int, label: str):
        self.total, self.enabled, self.log_every, self.label = total, enabled, log_every, label
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self.first: tuple[int, float] | None = None  # (iteration, time) of the first one

    def eta(self, it: int, now: float) -> str:
        """The time left at the pace since the first iteration shown (which carries the
        compile, so it is left out), or "" before there is a pace to go by."""
        if self.first is None or it - self.first[0] < 2:
            return ""
        left = (now - self.first[1]) / (it - self.first[0]) * (self.total - 1 - it)
        return (f", ~{left:.0f}s left" if left < 120 else f", ~{left / 60:.0f} min left"
                if left < 7200 else f", ~{left / 3600:.1f} h left")

    def show(self, it: int, loss: float, best: float, terms: dict[str, float]):
        now = time.perf_counter()
        if self.first is None:
            self.first = (it, now)
        if not self.enabled or (it % self.log_every and it != self.total - 1):
            return
        width = 20
        done = int(width * (it + 1) / self.total)
        bar = "#" * done + "." * (width - done)
        tt = " ".join(f"{k}={v:.3g}" for k, v in terms.items())
        el = now - self.t0
        eta = self.eta(it, now) if it < self.total - 1 else ""
        # the time before the terms: a long line is cut at 200 characters on a terminal
        line = (f"{self.label} [{bar}] {it + 1}/{self.total} loss={loss:.4g} best={best:.4g} "
                f"({el:.0f}s{eta}) {tt}")
        if self.tty:
            sys.stderr.write("\r" + line[:200])
            if it == self.total - 1:
                sys.stderr.write("\n")
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()

    def done(self, it: int, why: str):
        if self.enabled:
            sys.stderr.write(("\n" if self.tty else "") + f"{self.label}: {why} "
                             f"({time.perf_counter() - self.t0:.0f}s)\n")
            sys.stderr.flush()


class Terminated(KeyboardInterrupt):
    """A checkpointed run was sent SIGTERM (`kill`, a scheduler's time limit, a container's
    stop) and ended at an iteration boundary with a checkpoint of that iteration, as after
    a first Ctrl-C. A KeyboardInterrupt, so whatever handles a Ctrl-C handles this; a
    command line exits 143 (128 + SIGTERM) for it, as a shell reports a terminated tool."""


# The signals that end a checkpointed run at an iteration boundary: Ctrl-C, and the
# polite stop that `kill`, schedulers (SLURM, Kubernetes) and `docker stop` send first.
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def _interrupt_after_iteration(active: bool):
    """While active and in the main thread, a first SIGINT or SIGTERM only marks the
    returned list (with the signal's name; truthy once set) and says so on stderr; the
    caller ends at an iteration boundary. Each signal's previous handler is back after
    the first of either, so a second signal acts at once (the default: stop), and after
    the block. A signal the process was told to ignore (a shell's background job ignores
    SIGINT) is left ignored."""
    flag: list[str] = []
    if not active or threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = {s: signal.getsignal(s) for s in _STOP_SIGNALS}
    mine = [s for s, h in previous.items() if h not in (signal.SIG_IGN, None)]

    def restore():
        for s in mine:
            signal.signal(s, previous[s])

    def first(signum, frame):
        flag.append(signal.Signals(signum).name)
        restore()
        again = "Ctrl-C" if signum == signal.SIGINT else "the signal"
        print(f"\n{flag[-1]}: stopping after this iteration with a checkpoint ({again} "
              "again to stop at once)", file=sys.stderr, flush=True)

    for s in mine:
        signal.signal(s, first)
    try:
        yield flag
    finally:
        restore()


def _stopped_by(flag: list[str], message: str) -> KeyboardInterrupt:
    return (Terminated if "SIGTERM" in flag else KeyboardInterrupt)(message)


def optimize_actions(
    loss_fn: LossFn,
    horizon: int,
    action_dim: int,
    cfg: OptimConfig = OptimConfig(),
    *,
    init: np.ndarray | None = None,
    checkpoint: Path | None = None,
    label: str = "optimise",
    stop: Callable[[np.ndarray], bool] | None = None,
    min_iters: int | None = None,
    check_every: int = 20,
    data=None,
    update_fn: tuple | None = None,
) -> OptimResult:
    """Minimise loss_fn over a (horizon, action_dim) action sequence in [-1, 1].

    Args:
        loss_fn: actions -> (loss, terms), or (actions, data) -> (loss, terms) with `data`;
            pure and differentiable (a rollout + objective).
        horizon, action_dim: shape of the actions.
        cfg: optimiser settings.
        init: initial actions (default zeros, as the original).
        checkpoint: a .npz path; written every cfg.checkpoint_every iterations and read
            back on start to resume a killed run.
        label: the progress bar's label.
        stop: best actions -> whether to end the run; asked after iteration `min_iters`
            and every `check_every` iterations after it (never before `min_iters`), with
            the best of the iterates so far and of the one the last update made (so a run
            stopped after N iterations has the result of a plain N-iteration run).
            None runs all cfg.iters iterations.
        min_iters: iterations always run (default cfg.iters, i.e. `stop` is never asked).
        check_every: iterations between two asks of `stop`.
        data: a pytree of arrays given to loss_fn as its second argument (None: loss_fn
            takes the actions alone). It is an argument of the compiled update, not a
            constant in it, so solves that differ only in `data` (a stage solved again from
            another start state, CPDeform's rounds) lower to the same program, and the
            persistent compile cache (`jaxvl.compile_cache`) serves the second one.
        update_fn: the (optimiser, update) pair of `make_update_fn(loss_fn, cfg.lr)`, to
            reuse its compiled update across calls in one process (None: a new pair).
    """
    if check_every < 1:
        raise ValueError(f"check_every must be >= 1, got {check_every}")
    min_iters = cfg.iters if min_iters is None else min(int(min_iters), cfg.iters)
    shape = (horizon, action_dim)
    actions = jnp.zeros(shape, jnp.float32) if init is None else jnp.asarray(init, jnp.float32)
    if actions.shape != shape:
        raise ValueError(f"initial actions have shape {actions.shape}, expected {shape}")
    opt, update = make_update_fn(loss_fn, cfg.lr) if update_fn is None else update_fn
    opt_state = opt.init(actions)
    # Whether the loss reports feasibility (an abstract trace, nothing runs): a checkpoint
    # ranked the other way has another best and is not resumed.
    ranked = FEASIBLE_KEY in (jax.eval_shape(loss_fn, actions) if data is None
                              else jax.eval_shape(loss_fn, actions, data))[1]
    leaves, treedef = jax.tree.flatten(opt_state)

    losses = np.full(cfg.iters, np.nan, np.float64)
    terms: dict[str, np.ndarray] = {}
    best_loss, best_iter, best_actions, skipped, start = np.inf, -1, np.asarray(actions), 0, 0
    best_feasible: bool | None = None
    seconds_before = 0.0  # time spent by earlier runs of a resumed optimisation
    stopped = False
    # Whether the last update's actions have been evaluated (after the loop). A run killed
    # or interrupted between the last iteration's checkpoint and that evaluation resumes
    # with it still to do; checkpoints from before this flag do it again, which changes
    # nothing where it was done (the same actions give the same loss, not a better one).
    final_checked = False
    # The plateau restarts' state: the step's multiplier, the iteration from which the
    # patience is counted (the last new best, or the last restart, whose iteration
    # evaluates the best actions again), and the restarts so far. A restart comes once
    # `patience` evaluated iterations in a row have not improved on the best.
    scale, since, restarts = 1.0, 0, []
    lrs = np.full(cfg.iters, cfg.lr, np.float64)
    feas_curve = np.full(cfg.iters, np.nan, np.float64)

    ck = None
    if checkpoint is not None and Path(checkpoint).exists():
        try:
            ck = read_npz(Path(checkpoint))
            missing = [k for k in _CHECKPOINT_KEYS + tuple(f"opt_{i}" for i in range(len(leaves)))
                       if k not in ck]
            if missing:
                raise UnreadableFileError(checkpoint, f"not a checkpoint of this optimiser "
                                                      f"(no {', '.join(missing)})")
        except UnreadableFileError as e:
            # Never deleted: renamed, so whatever it holds can still be looked at.
            moved = set_aside(Path(checkpoint))
            warnings.warn(f"checkpoint {e}; set aside as {moved.name}, starting afresh")
            ck = None
    if ck is not None:
        ck_patience = int(ck["patience"]) if "patience" in ck else -1
        ck_ranked = bool(ck["ranked"]) if "ranked" in ck else False  # older: loss alone
        ck_schedule = str(ck["schedule"]) if "schedule" in ck else "constant"  # older
        if (tuple(ck["actions"].shape) == shape and float(ck["lr"]) == cfg.lr
                and ck_patience == (-1 if cfg.patience is None else cfg.patience)
                and ck_ranked == ranked and ck_schedule == cfg.schedule
                and (cfg.schedule == "constant"
                     or (int(ck["losses"].shape[0]) == cfg.iters
                         and float(ck["min_lr"]) == cfg.min_lr))):
            actions = jnp.asarray(ck["actions"])
            opt_state = jax.tree.unflatten(
                treedef, [jnp.asarray(ck[f"opt_{i}"]) for i in range(len(leaves))]
            )
            start = int(ck["iteration"])
            n_old = min(start, cfg.iters)
            losses[:n_old] = ck["losses"][:n_old]
            for k in ck:
                if k.startswith("term_"):
                    terms[k[5:]] = np.full(cfg.iters, np.nan)
                    terms[k[5:]][:n_old] = ck[k][:n_old]
            best_loss, best_iter = float(ck["best_loss"]), int(ck["best_iter"])
            best_actions, skipped = ck["best_actions"], int(ck["skipped"])
            # -1: not reported (and checkpoints from before the ranking)
            bf = int(ck["best_feasible"]) if "best_feasible" in ck else -1
            best_feasible = None if bf < 0 else bool(bf)
            if "feasible_curve" in ck:
                feas_curve[:n_old] = ck["feasible_curve"][:n_old]
            seconds_before = float(ck["seconds"]) if "seconds" in ck else 0.0
            # A run that `stop` ended is over, whatever budget it is resumed with.
            stopped = bool(ck["stopped"]) if "stopped" in ck else False
            final_checked = bool(ck["final_checked"]) if "final_checked" in ck else False
            if "scale" in ck:
                scale, since = float(ck["scale"]), int(ck["since"])
                restarts = [int(i) for i in ck["restarts"]]
                lrs[:n_old] = ck["lrs"][:n_old]
        else:
            warnings.warn(f"checkpoint {checkpoint} is for another problem; starting afresh")

    def save(it_next: int):
        if checkpoint is None:
            return
        atomic_write_npz(
            Path(checkpoint),
            actions=np.asarray(actions), iteration=it_next, lr=cfg.lr, losses=losses,
            best_loss=best_loss, best_iter=best_iter, best_actions=best_actions,
            best_feasible=-1 if best_feasible is None else int(best_feasible), ranked=ranked,
            feasible_curve=feas_curve,
            skipped=skipped, seconds=seconds_before + time.perf_counter() - t0, stopped=stopped,
            final_checked=final_checked,
            patience=-1 if cfg.patience is None else cfg.patience, scale=scale, since=since, restarts=np.asarray(restarts, np.int64), lrs=lrs,
            schedule=np.asarray(cfg.schedule), min_lr=cfg.min_lr,
            **{f"opt_{i}": np.asarray(v) for i, v in enumerate(jax.tree.leaves(opt_state))},
            **{f"term_{k}": v for k, v in terms.items()},
        )

    bar = _Progress(cfg.iters, cfg.progress, cfg.log_every, label)
    if start and cfg.progress:
        print(f"{label}: resuming from {checkpoint} at iteration {start} of {cfg.iters}"
              + (f" (best loss {best_loss:.4g} at {best_iter})" if np.isfinite(best_loss)
                 else ""), file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    n_done = start
    ahead = None  # the next iteration's update, when a stop test has made it already
    # Ctrl-C or SIGTERM ends the run at the end of the iteration it falls in, with a
    # checkpoint of that iteration, so up to checkpoint_every - 1 iterations are not lost
    # (a second signal stops at once, as without this).
    with _interrupt_after_iteration(checkpoint is not None) as interrupted:
        for it in range(start, cfg.iters):
            if stopped:
                break
            final_checked = False  # the iterations go on past the evaluated last one
            evaluated = np.asarray(actions)
            step = scale * schedule_factor(cfg.schedule, it, cfg.iters, cfg.lr, cfg.min_lr)
            lrs[it] = cfg.lr * step
            if ahead is not None:  # this iteration's update, made at the last stop test
                (actions, opt_state, loss, tvals, ok), ahead = ahead, None
            else:
                actions, opt_state, loss, tvals, ok = update(actions, opt_state,
                                                             np.float32(step), data)
            loss = float(loss)
            tvals = {k: float(v) for k, v in tvals.items()}
            feas = tvals.pop(FEASIBLE_KEY, None)
            feas = None if feas is None else bool(feas)
            for k, v in tvals.items():
                terms.setdefault(k, np.full(cfg.iters, np.nan))[it] = v
            if bool(ok):
                losses[it] = loss
                if feas is not None:
                    feas_curve[it] = float(feas)
                if _better(feas, loss, best_feasible, best_loss):
                    best_loss, best_iter, best_actions, since = loss, it, evaluated, it
                    best_feasible = feas
            else:
                skipped += 1
                warnings.warn(f"{label}: iteration {it} skipped: non-finite loss or gradient")
            if (cfg.patience is not None and it - since >= cfg.patience
                    and cfg.lr * scale * cfg.decay >= cfg.min_lr * (1 - 1e-6)
                    and np.isfinite(best_loss) and it + 1 < cfg.iters):
                # A plateau: back to the best actions, with fresh moments and a smaller step.
                scale *= cfg.decay
                since = it + 1
                restarts.append(it + 1)
                actions, opt_state = jnp.asarray(best_actions), opt.init(jnp.asarray(best_actions))
            bar.show(it, loss, best_loss, tvals)
            n_done = it + 1
            if (stop is not None and n_done >= min_iters and n_done < cfg.iters
                    and (n_done - min_iters) % check_every == 0 and np.isfinite(best_loss)):
                # The test sees the best of the iterates so far and of the one this update
                # made, which a plain run of n_done iterations evaluates last: so a run that
                # stops here ends with that run's result (with the constant step). That
                # evaluation is the next iteration's update, kept for it if the run goes on.
                ahead = update(actions, opt_state, np.float32(scale * schedule_factor(
                    cfg.schedule, n_done, cfg.iters, cfg.lr, cfg.min_lr)), data)
                a_loss, a_ok = float(ahead[2]), bool(ahead[4])
                a_feas = ahead[3].get(FEASIBLE_KEY)
                a_feas = None if a_feas is None else bool(a_feas)
                if a_ok and np.isfinite(a_loss) and _better(a_feas, a_loss, best_feasible,
                                                            best_loss):
                    # (as iteration n_done will find it: it evaluates the same actions)
                    best_loss, best_iter, best_actions = a_loss, n_done, np.asarray(actions)
                    best_feasible, since = a_feas, n_done
                stopped = bool(stop(np.asarray(best_actions)))
                if stopped:
                    ahead = None
                    bar.done(it, f"stopped: the stop test passed at iteration {n_done}")
            if stopped or n_done % cfg.checkpoint_every == 0 or it == cfg.iters - 1:
                save(n_done)
            if interrupted:
                save(n_done)
                raise _stopped_by(interrupted,
                                  f"{label}: interrupted after iteration {n_done}; its "
                                  f"checkpoint {checkpoint} is saved, and the same call "
                                  "resumes from it")
    if interrupted:  # it came after the last iteration's checkpoint: stop all the same
        raise _stopped_by(interrupted, f"{label}: interrupted after its last iteration; its "
                                       f"checkpoint {checkpoint} is saved")
    n_run = min(n_done, cfg.iters) if stopped else cfg.iters
    # The last update's actions were never evaluated; evaluate them once (also when a
    # resumed checkpoint is of the last iteration but its run ended before this).
    if not stopped and (start < cfg.iters or (start == cfg.iters and not final_checked)):
        # Reuse the compiled update (its loss is evaluated at its input); discard the step.
        _, _, final_loss, final_terms, final_ok = update(actions, opt_state, np.float32(scale), data)
        final_loss = float(final_loss) if bool(final_ok) else np.inf
        final_feas = final_terms.get(FEASIBLE_KEY)
        final_feas = None if final_feas is None else bool(final_feas)
        if np.isfinite(final_loss) and _better(final_feas, final_loss, best_feasible, best_loss):
            # (as iteration cfg.iters would: a resumed longer run goes on from here)
            best_loss, best_iter, best_actions = final_loss, cfg.iters, np.asarray(actions)
            best_feasible = final_feas
            since = cfg.iters
        final_checked = True
        save(cfg.iters)
    return OptimResult(
        actions=np.asarray(best_actions, np.float32),
        best_loss=float(best_loss),
        best_iter=int(best_iter),
        losses=losses[:n_run],
        terms={k: v[:n_run] for k, v in terms.items()},
        skipped=skipped,
        seconds=seconds_before + time.perf_counter() - t0,
        iters_run=n_run,
        stopped=stopped,
        restarts=restarts,
        lrs=lrs[:n_run],
        best_feasible=best_feasible,
        feasible_curve=feas_curve[:n_run] if ranked else None,
        seconds_earlier=seconds_before,
    )
