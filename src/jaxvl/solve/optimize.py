"""Trajectory optimisation: optax Adam over a stage's actions.

The decision variable is the (horizon, action_dim) action sequence in [-1, 1]
(zero initialised, as in DiffVL). One jit-compiled function computes the loss, its
per-term breakdown and the gradient through the whole differentiable rollout and
applies an Adam update; actions are projected back into [-1, 1] after every update.

Robustness: an iteration whose loss or gradient is not finite is skipped (the
parameters and the optimiser state stay as they were) and counted, and it can
never become the best result. The best-loss actions are kept, not the last ones.
A checkpoint (actions, optimiser state, history, best) is written atomically every
`checkpoint_every` iterations; `optimize_actions` resumes from it when it exists and
was written for the same problem shape and learning rate.

Stopping early (not in the original, which always ran its fixed budget): given a `stop`
test, `cfg.iters` is the most iterations; from `min_iters` on, every `check_every`
iterations the best actions so far are handed to `stop`, and the run ends when it says
so. The solver's test is "this stage's key frame is reached", so a stage that has not
reached it keeps the optimiser going and one that has gives the time back.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxvl.solve.io import atomic_write_npz, read_npz

LossFn = Callable[[jax.Array], tuple[jax.Array, dict[str, jax.Array]]]


@dataclasses.dataclass(frozen=True)
class OptimConfig:
    """Settings of one stage's optimisation (the original: Adam, lr 0.02, 300-500 iters)."""

    iters: int = 300
    lr: float = 0.02
    checkpoint_every: int = 25
    log_every: int = 10
    progress: bool = True


@dataclasses.dataclass
class OptimResult:
    """Outcome of `optimize_actions`.

    Attributes:
        actions: (horizon, action_dim) best actions found (lowest finite loss).
        best_loss: their loss.
        best_iter: the iteration at which they were evaluated.
        losses: (iters,) loss at each iteration (NaN where skipped).
        terms: name -> (iters,) per-term losses.
        skipped: number of iterations skipped for a non-finite loss or gradient.
        seconds: wall time of the iterations (compile included), summed over the runs a
            resumed optimisation was split into.
        iters_run: iterations run (fewer than cfg.iters when `stop` ended the run); the
            loss curves have this length.
        stopped: whether `stop` ended the run.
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


def _tree_where(pred, new, old):
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), new, old)


def make_update_fn(loss_fn: LossFn, lr: float):
    """A jit-compiled (actions, opt_state) -> (actions', opt_state', loss, terms, ok)."""
    opt = optax.adam(lr)
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    @jax.jit
    def update(actions, opt_state):
        (loss, terms), g = grad_fn(actions)
        ok = jnp.isfinite(loss) & jnp.all(jnp.isfinite(g))
        g = jnp.where(ok, g, 0.0)
        updates, new_state = opt.update(g, opt_state, actions)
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

    def show(self, it: int, loss: float, best: float, terms: dict[str, float]):
        if not self.enabled or (it % self.log_every and it != self.total - 1):
            return
        width = 20
        done = int(width * (it + 1) / self.total)
        bar = "#" * done + "." * (width - done)
        tt = " ".join(f"{k}={v:.3g}" for k, v in terms.items())
        el = time.perf_counter() - self.t0
        line = f"{self.label} [{bar}] {it + 1}/{self.total} loss={loss:.4g} best={best:.4g} {tt} ({el:.0f}s)"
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
) -> OptimResult:
    """Minimise loss_fn over a (horizon, action_dim) action sequence in [-1, 1].

    Args:
        loss_fn: actions -> (loss, terms); pure and differentiable (a rollout + objective).
        horizon, action_dim: shape of the actions.
        cfg: optimiser settings.
        init: initial actions (default zeros, as the original).
        checkpoint: a .npz path; written every cfg.checkpoint_every iterations and read
            back on start to resume a killed run.
        label: the progress bar's label.
        stop: best actions -> whether to end the run; asked after iteration `min_iters`
            and every `check_every` iterations after it (never before `min_iters`).
            None runs all cfg.iters iterations.
        min_iters: iterations always run (default cfg.iters, i.e. `stop` is never asked).
        check_every: iterations between two asks of `stop`.
    """
    if check_every < 1:
        raise ValueError(f"check_every must be >= 1, got {check_every}")
    min_iters = cfg.iters if min_iters is None else min(int(min_iters), cfg.iters)
    shape = (horizon, action_dim)
    actions = jnp.zeros(shape, jnp.float32) if init is None else jnp.asarray(init, jnp.float32)
    if actions.shape != shape:
        raise ValueError(f"initial actions have shape {actions.shape}, expected {shape}")
    opt, update = make_update_fn(loss_fn, cfg.lr)
    opt_state = opt.init(actions)
    leaves, treedef = jax.tree.flatten(opt_state)

    losses = np.full(cfg.iters, np.nan, np.float64)
    terms: dict[str, np.ndarray] = {}
    best_loss, best_iter, best_actions, skipped, start = np.inf, -1, np.asarray(actions), 0, 0
    seconds_before = 0.0  # time spent by earlier runs of a resumed optimisation
    stopped = False

    if checkpoint is not None and Path(checkpoint).exists():
        ck = read_npz(Path(checkpoint))
        if tuple(ck["actions"].shape) == shape and float(ck["lr"]) == cfg.lr:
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
            seconds_before = float(ck["seconds"]) if "seconds" in ck else 0.0
            # A run that `stop` ended is over, whatever budget it is resumed with.
            stopped = bool(ck["stopped"]) if "stopped" in ck else False
        else:
            warnings.warn(f"checkpoint {checkpoint} is for another problem; starting afresh")

    def save(it_next: int):
        if checkpoint is None:
            return
        atomic_write_npz(
            Path(checkpoint),
            actions=np.asarray(actions), iteration=it_next, lr=cfg.lr, losses=losses,
            best_loss=best_loss, best_iter=best_iter, best_actions=best_actions,
            skipped=skipped, seconds=seconds_before + time.perf_counter() - t0, stopped=stopped,
            **{f"opt_{i}": np.asarray(v) for i, v in enumerate(jax.tree.leaves(opt_state))},
            **{f"term_{k}": v for k, v in terms.items()},
        )

    bar = _Progress(cfg.iters, cfg.progress, cfg.log_every, label)
    t0 = time.perf_counter()
    n_done = start
    for it in range(start, cfg.iters):
        if stopped:
            break
        evaluated = np.asarray(actions)
        actions, opt_state, loss, tvals, ok = update(actions, opt_state)
        loss = float(loss)
        tvals = {k: float(v) for k, v in tvals.items()}
        for k, v in tvals.items():
            terms.setdefault(k, np.full(cfg.iters, np.nan))[it] = v
        if bool(ok):
            losses[it] = loss
            if loss < best_loss:
                best_loss, best_iter, best_actions = loss, it, evaluated
        else:
            skipped += 1
            warnings.warn(f"{label}: iteration {it} skipped: non-finite loss or gradient")
        bar.show(it, loss, best_loss, tvals)
        n_done = it + 1
        if (stop is not None and n_done >= min_iters and n_done < cfg.iters
                and (n_done - min_iters) % check_every == 0 and np.isfinite(best_loss)):
            stopped = bool(stop(np.asarray(best_actions)))
            if stopped:
                bar.done(it, f"stopped: the stop test passed at iteration {n_done}")
        if stopped or n_done % cfg.checkpoint_every == 0 or it == cfg.iters - 1:
            save(n_done)
    n_run = min(n_done, cfg.iters) if stopped else cfg.iters
    # The last update's actions were never evaluated; evaluate them once.
    if start < cfg.iters and not stopped:
        # Reuse the compiled update (its loss is evaluated at its input); discard the step.
        _, _, final_loss, _, final_ok = update(actions, opt_state)
        final_loss = float(final_loss) if bool(final_ok) else np.inf
        if np.isfinite(final_loss) and final_loss < best_loss:
            best_loss, best_iter, best_actions = final_loss, cfg.iters, np.asarray(actions)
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
    )
