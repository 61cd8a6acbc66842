"""The Adam trajectory optimiser: convergence, projection, NaN skipping, best-kept, resume."""

import dataclasses
import re
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.solve.io import atomic_write_json, read_json, read_npz
from jaxvl.solve.optimize import FEASIBLE_KEY, OptimConfig, optimize_actions, schedule_factor

TARGET = jnp.asarray(np.linspace(-0.5, 0.5, 12).reshape(4, 3), jnp.float32)


def quad(a):
    d = jnp.sum((a - TARGET) ** 2)
    return d, {"d": d}


def test_converges_on_a_quadratic():
    r = optimize_actions(quad, 4, 3, OptimConfig(iters=300, lr=0.05, progress=False))
    # Adam with lr 0.05 reaches the interior optimum to well below 1e-6 in 300 steps.
    assert r.best_loss < 1e-6
    np.testing.assert_allclose(r.actions, np.asarray(TARGET), atol=2e-3)
    assert r.losses.shape == (300,) and r.terms["d"].shape == (300,)
    assert r.skipped == 0


def test_actions_stay_in_the_box():
    far = 3.0 * TARGET + 2.0  # optimum outside [-1, 1]: the projection must hold

    def lf(a):
        d = jnp.sum((a - far) ** 2)
        return d, {}

    r = optimize_actions(lf, 4, 3, OptimConfig(iters=100, lr=0.1, progress=False))
    assert np.all(np.abs(r.actions) <= 1.0)
    # Clipped coordinates sit exactly on the bound; interior ones (far in (-1, 1)) are
    # still settling after 100 Adam steps of lr 0.1, to within a few 1e-4.
    np.testing.assert_allclose(r.actions, np.clip(np.asarray(far), -1, 1), atol=2e-3)


def test_non_finite_iterations_are_skipped_and_never_best():
    def lf(a):
        d = jnp.sum((a - TARGET) ** 2)
        # NaN once the first action passes -0.3 on its way to -0.5: those steps are skipped.
        bad = a[0, 0] < -0.3
        return jnp.where(bad, jnp.nan, d), {"d": d}

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        r = optimize_actions(lf, 4, 3, OptimConfig(iters=40, lr=0.05, progress=False))
    assert r.skipped > 0 and any("skipped" in str(x.message) for x in w)
    assert np.isfinite(r.best_loss)
    assert r.actions[0, 0] >= -0.3  # the best actions are ones with a finite loss


def test_checkpoint_resume_matches_uninterrupted(tmp_path):
    cfg = OptimConfig(iters=60, lr=0.05, checkpoint_every=10, progress=False)
    full = optimize_actions(quad, 4, 3, cfg)
    ck = tmp_path / "ck.npz"
    first = optimize_actions(quad, 4, 3, OptimConfig(iters=30, lr=0.05, checkpoint_every=10,
                                                     progress=False), checkpoint=ck)
    assert int(read_npz(ck)["iteration"]) == 30
    resumed = optimize_actions(quad, 4, 3, cfg, checkpoint=ck)
    # The time of the first part is carried over, not lost with the restart.
    assert resumed.seconds >= float(read_npz(ck)["seconds"]) >= first.seconds * 0.99
    # Same arithmetic in the same order: identical up to float32 rounding.
    np.testing.assert_allclose(resumed.actions, full.actions, atol=1e-6)
    np.testing.assert_allclose(resumed.losses, full.losses, rtol=1e-5)


def test_wrong_initial_shape_is_a_clear_error():
    with pytest.raises(ValueError, match="shape"):
        optimize_actions(quad, 4, 3, OptimConfig(iters=1, progress=False), init=np.zeros((3, 3)))


def test_atomic_json_roundtrip_and_nan(tmp_path):
    p = tmp_path / "a" / "r.json"
    atomic_write_json(p, {"x": np.float32(1.5), "bad": float("nan"), "arr": np.arange(3)})
    assert read_json(p) == {"x": 1.5, "bad": None, "arr": [0, 1, 2]}
    assert [q.name for q in p.parent.iterdir()] == ["r.json"]  # no temp file left behind


def test_stop_ends_the_run_once_it_passes_and_never_before_min_iters(tmp_path):
    """`stop` is first asked at min_iters, then every check_every iterations; the run ends
    at the first ask it passes, the curves are cut there, and the stopped run is over when
    it is resumed (even with a larger budget)."""
    asked = []

    def reached(a):  # passes once the best actions are within 0.05 of the quadratic's optimum
        asked.append(float(np.sum((a - np.asarray(TARGET)) ** 2)))
        return asked[-1] < 0.05

    cfg = OptimConfig(iters=300, lr=0.05, progress=False, checkpoint_every=7)
    ck = tmp_path / "ck.npz"
    r = optimize_actions(quad, 4, 3, cfg, stop=reached, min_iters=10, check_every=5,
                         checkpoint=ck)
    assert r.stopped and asked[-1] < 0.05 and all(d >= 0.05 for d in asked[:-1])
    # Asked at 10, 15, 20, ...: the run length is 10 + 5 (asks - 1).
    assert r.iters_run == 10 + 5 * (len(asked) - 1) < 300
    assert r.losses.shape == (r.iters_run,) and r.terms["d"].shape == (r.iters_run,)
    assert np.all(np.isfinite(r.losses))
    # The same run without a stop goes on: its curve begins with the stopped one's.
    full = optimize_actions(quad, 4, 3, cfg)
    assert full.iters_run == 300 and not full.stopped
    np.testing.assert_allclose(full.losses[: r.iters_run], r.losses, rtol=1e-5)
    # The checkpoint was written at the stop, and a resume does not run past it.
    assert int(read_npz(ck)["iteration"]) == r.iters_run and bool(read_npz(ck)["stopped"])
    again = optimize_actions(quad, 4, 3, OptimConfig(iters=400, lr=0.05, progress=False),
                             stop=reached, min_iters=10, check_every=5, checkpoint=ck)
    assert again.stopped and again.iters_run == r.iters_run
    np.testing.assert_array_equal(again.actions, r.actions)


def test_a_run_stopped_after_n_iterations_ends_as_the_plain_n_iteration_run():
    """A plain run of N iterations evaluates the iterate its last update made, after the
    loop; the stop test at N sees that iterate too, so a run stopped there ends with the
    plain run's result to the bit (it tested the iterates before it only, and on a falling
    loss returned the one before the plain run's best). The evaluation made for the test
    is the next iteration's update: a run that goes on calls the update as often as a
    plain run of its budget and follows it to the bit."""
    from jaxvl.solve.optimize import make_update_fn

    calls = []

    def counted():
        opt, update = make_update_fn(quad, 0.01)

        def counting(*args):
            calls.append(1)
            return update(*args)
        return opt, counting

    # a step small enough that the loss falls at every iteration up to 50 (the optimum is
    # up to 0.5 away, Adam moves about lr a step): each plain run's best is its last iterate
    cfg = OptimConfig(iters=300, lr=0.01, progress=False)

    def plain(n):
        return optimize_actions(quad, 4, 3, dataclasses.replace(cfg, iters=n),
                                update_fn=counted())

    for stop_at in (1, 2):  # the first test (at 20) passes, or the second (at 30)
        def nth_test_passes(a, asked=[], stop_at=stop_at):  # noqa: B006 (one list a run)
            asked.append(1)
            return len(asked) == stop_at

        r = optimize_actions(quad, 4, 3, cfg, min_iters=20, check_every=10,
                             stop=nth_test_passes)
        p = plain(10 + 10 * stop_at)
        assert r.stopped and r.iters_run == 10 + 10 * stop_at
        assert r.best_iter == p.best_iter == r.iters_run  # the update's own iterate
        assert r.best_loss == p.best_loss
        np.testing.assert_array_equal(r.actions, p.actions)
        np.testing.assert_array_equal(r.losses, p.losses)
    calls.clear()
    p = plain(50)
    n_plain = len(calls)
    calls.clear()
    r = optimize_actions(quad, 4, 3, dataclasses.replace(cfg, iters=50), min_iters=20,
                         check_every=10, stop=lambda a: False, update_fn=counted())
    assert len(calls) == n_plain == 51  # 50 updates and the last one's evaluation
    assert not r.stopped and r.best_iter == p.best_iter and r.best_loss == p.best_loss
    np.testing.assert_array_equal(r.actions, p.actions)
    np.testing.assert_array_equal(r.losses, p.losses)


def test_stop_that_never_passes_runs_the_whole_budget():
    n = []
    r = optimize_actions(quad, 4, 3, OptimConfig(iters=50, lr=0.05, progress=False),
                         stop=lambda a: n.append(1) is not None, min_iters=20, check_every=10)
    # Asked at 20, 30, 40 (never at the last iteration, after which the run ends anyway).
    assert len(n) == 3 and r.iters_run == 50 and not r.stopped
    with pytest.raises(ValueError, match="check_every"):
        optimize_actions(quad, 4, 3, OptimConfig(iters=5, progress=False), stop=lambda a: True,
                         check_every=0)


def l1(a):
    # Adam at a constant step cannot settle on an L1 minimum: the gradient's sign flips
    # there, so the step stays about lr and the iterate keeps circling it.
    d = jnp.sum(jnp.abs(a - TARGET))
    return d, {"d": d}


def test_plateau_restarts_return_to_the_best_with_a_smaller_step():
    const = optimize_actions(l1, 4, 3, OptimConfig(iters=200, lr=0.1, progress=False))
    cfg = OptimConfig(iters=200, lr=0.1, progress=False, patience=10)
    r = optimize_actions(l1, 4, 3, cfg)
    assert const.restarts == [] and np.all(const.lrs == 0.1)
    # Measured: 0.049 at the constant step against 0.0014 with the restarts; a factor of
    # 10 leaves room for another XLA build's rounding and still fails if they do nothing.
    assert r.best_loss < const.best_loss / 10
    # lr 0.1 halves to 0.05 ... 0.0015625, the last one above min_lr 1e-3: six restarts.
    assert len(r.restarts) == 6
    assert r.lrs[-1] == pytest.approx(0.1 / 2**6) and r.lrs.min() >= cfg.min_lr
    best_so_far = np.minimum.accumulate(np.nan_to_num(r.losses, nan=np.inf))
    for k, i in enumerate(r.restarts):
        # The step halves exactly there, and nowhere else.
        assert r.lrs[i] == pytest.approx(r.lrs[i - 1] / 2)
        # A restart comes once the `patience` iterations after the last new best (or
        # restart) have not improved on it ...
        b = i - cfg.patience - 1
        assert best_so_far[b] < best_so_far[b - 1] or b in r.restarts
        assert np.all(r.losses[b + 1:i] >= best_so_far[b])
        # ... and evaluates the best actions again: the loss there is the best so far.
        assert r.losses[i] == pytest.approx(best_so_far[i - 1], rel=1e-6)
    assert np.count_nonzero(np.diff(r.lrs)) == len(r.restarts)


def test_plateau_restarts_resume_from_a_checkpoint(tmp_path):
    cfg = OptimConfig(iters=120, lr=0.1, checkpoint_every=10, progress=False, patience=10)
    full = optimize_actions(l1, 4, 3, cfg)
    assert len(full.restarts) >= 2
    ck = tmp_path / "ck.npz"
    # Stop between two restarts, so the step, its countdown and the restarts must be read back.
    cut = (full.restarts[0] + full.restarts[1]) // 20 * 10
    assert full.restarts[0] < cut < full.restarts[1]
    optimize_actions(l1, 4, 3, dataclasses.replace(cfg, iters=cut), checkpoint=ck)
    resumed = optimize_actions(l1, 4, 3, cfg, checkpoint=ck)
    assert resumed.restarts == full.restarts
    np.testing.assert_allclose(resumed.lrs, full.lrs)
    np.testing.assert_allclose(resumed.losses, full.losses, rtol=1e-5)
    np.testing.assert_allclose(resumed.actions, full.actions, atol=1e-6)
    # A checkpoint of a constant-step run is another problem for a run with restarts.
    ck2 = tmp_path / "ck2.npz"
    optimize_actions(l1, 4, 3, dataclasses.replace(cfg, iters=20, patience=None), checkpoint=ck2)
    with pytest.warns(UserWarning, match="another problem"):
        optimize_actions(l1, 4, 3, dataclasses.replace(cfg, iters=30), checkpoint=ck2)


@pytest.mark.parametrize("kw, what", [({"patience": 0}, "patience"), ({"decay": 1.0}, "decay"),
                                      ({"min_lr": 0.5}, "min_lr")])
def test_plateau_settings_are_checked(kw, what):
    with pytest.raises(ValueError, match=what):
        OptimConfig(**kw)


# ----- the cosine schedule -----------------------------------------------------------------
def _cosine(t, n, lr, min_lr):
    """The half-cosine from lr (t = 0) to min_lr (t = n - 1), written out independently."""
    return min_lr + (lr - min_lr) * (1 + np.cos(np.pi * t / (n - 1))) / 2


SIGNS = jnp.asarray(np.where(np.arange(12) % 2, 1.0, -1.0).reshape(4, 3), jnp.float32)


def linear(a):
    # A constant gradient: Adam's bias-corrected step is then lr * g / (|g| + eps), i.e.
    # lr_t * sign(g) to 1e-8, so after n steps every action has moved by the sum of the
    # steps taken, the closed form this checks the schedule against.
    d = jnp.sum(SIGNS * a)
    return d, {"d": d}


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_the_scheduled_steps_are_the_ones_the_update_takes(schedule):
    n, lr, min_lr = 20, 0.02, 1e-3
    r = optimize_actions(linear, 4, 3, OptimConfig(iters=n, lr=lr, min_lr=min_lr,
                                                   schedule=schedule, progress=False))
    want = (_cosine(np.arange(n), n, lr, min_lr) if schedule == "cosine"
            else np.full(n, lr))
    np.testing.assert_allclose(r.lrs, want, rtol=1e-12)
    assert [schedule_factor(schedule, k, n, lr, min_lr) * lr for k in range(n)] == \
        pytest.approx(want, rel=1e-12)
    # The loss falls at every step, so the best actions are the last ones: each coordinate
    # has moved against its gradient's sign by the sum of the steps (at most 0.4, inside
    # the box). Adam's bias corrections are float32: 1 - 0.999^t ~ 1e-3 carries a relative
    # error up to ~6e-5, ~3e-5 after the square root, so 20 steps near 0.02 may be off by
    # ~1e-5 in all (measured 1.6e-6); 2e-5 allows that and is far below the 0.19 between
    # the two schedules' sums.
    np.testing.assert_allclose(r.actions, -np.asarray(SIGNS) * want.sum(), atol=2e-5)
    assert r.best_iter == n


def test_the_cosine_step_settles_where_the_constant_step_circles():
    """On an L1 minimum a constant step keeps circling at about lr; the cosine step ends at
    min_lr and settles there."""
    const = optimize_actions(l1, 4, 3, OptimConfig(iters=200, lr=0.1, progress=False))
    cos = optimize_actions(l1, 4, 3, OptimConfig(iters=200, lr=0.1, schedule="cosine",
                                                 progress=False))
    # Measured: 0.049 at the constant step against 0.0017 with the cosine one (0.0014 with
    # restarts at patience 10, the test above); a factor of
    # 10 leaves room for another XLA build's rounding and fails if the step never shrinks.
    assert cos.best_loss < const.best_loss / 10
    assert cos.lrs[0] == 0.1 and cos.lrs[-1] == pytest.approx(1e-3) and np.all(np.diff(cos.lrs) <= 0)


def test_a_cosine_run_resumes_from_its_checkpoint_and_only_its_own(tmp_path):
    cfg = OptimConfig(iters=60, lr=0.1, checkpoint_every=10, progress=False, schedule="cosine")
    full = optimize_actions(l1, 4, 3, cfg)
    ck = tmp_path / "ck.npz"

    def killed(actions):  # the process dies when first asked, after iteration 35
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        optimize_actions(l1, 4, 3, cfg, checkpoint=ck, stop=killed, min_iters=35)
    # the same budget's schedule, cut at its last checkpoint before the kill
    assert int(read_npz(ck)["iteration"]) == 30 and str(read_npz(ck)["schedule"]) == "cosine"
    resumed = optimize_actions(l1, 4, 3, cfg, checkpoint=ck)
    np.testing.assert_allclose(resumed.lrs, full.lrs)
    np.testing.assert_allclose(resumed.losses, full.losses, rtol=1e-5)
    np.testing.assert_allclose(resumed.actions, full.actions, atol=1e-6)
    # Another schedule, or the same schedule over another budget (another step at every
    # iteration), is another problem: the checkpoint is not resumed.
    for other in (dataclasses.replace(cfg, schedule="constant"),
                  dataclasses.replace(cfg, iters=80)):
        ck2 = tmp_path / "ck2.npz"
        optimize_actions(l1, 4, 3, dataclasses.replace(cfg, iters=20), checkpoint=ck2)
        with pytest.warns(UserWarning, match="another problem"):
            optimize_actions(l1, 4, 3, other, checkpoint=ck2)
        ck2.unlink()


def test_an_unknown_schedule_is_refused():
    with pytest.raises(ValueError, match=r"schedule 'linear' is unknown; expected one of "
                                         r"\['constant', 'cosine'\]"):
        OptimConfig(schedule="linear")


# ----- feasible first ----------------------------------------------------------------------
def _torn_past(limit):
    """The quadratic, feasible only while the first action is above `limit` (on its way
    from 0 to -0.5): the lowest losses come after the iterates stop being feasible."""
    def lf(a):
        d = jnp.sum((a - TARGET) ** 2)
        return d, {"d": d, FEASIBLE_KEY: (a[0, 0] > limit).astype(d.dtype)}

    return lf


def test_feasible_iterates_rank_above_lower_infeasible_ones():
    cfg = OptimConfig(iters=60, lr=0.05, progress=False)
    r = optimize_actions(_torn_past(-0.2), 4, 3, cfg)
    ref = optimize_actions(quad, 4, 3, cfg)  # same path: feasibility does not steer Adam
    np.testing.assert_allclose(r.losses, ref.losses, rtol=1e-6)
    assert FEASIBLE_KEY not in r.terms  # a flag, not a loss term
    assert r.best_feasible is True and r.actions[0, 0] > -0.2
    assert r.best_loss > ref.best_loss  # a loss the loss-only ranking would have beaten
    # It is the lowest loss among the feasible iterates: every later iterate is infeasible
    # and has a lower loss, every earlier one a higher loss.
    assert r.best_loss == pytest.approx(np.min(r.losses[: r.best_iter + 1]), rel=0)
    assert np.all(r.losses[r.best_iter + 1:] < r.best_loss)
    # The per-iteration record: the path is feasible up to the best and not after it.
    assert r.feasible_curve.shape == r.losses.shape
    assert np.all(r.feasible_curve[: r.best_iter + 1] == 1)
    assert np.all(r.feasible_curve[r.best_iter + 1:] == 0)
    assert ref.feasible_curve is None


def test_no_feasible_iterate_falls_back_to_the_lowest_loss():
    cfg = OptimConfig(iters=40, lr=0.05, progress=False)
    r = optimize_actions(_torn_past(1.0), 4, 3, cfg)  # never feasible
    ref = optimize_actions(quad, 4, 3, cfg)
    assert r.best_feasible is False
    assert r.best_loss == ref.best_loss and r.best_iter == ref.best_iter
    np.testing.assert_array_equal(r.actions, ref.actions)
    assert ref.best_feasible is None  # not reported


@pytest.mark.parametrize("limit, flag", [(-0.2, 1), (1.0, 0)])
def test_feasible_ranking_resumes_from_a_checkpoint(tmp_path, limit, flag):
    # limit -0.2: the best (feasible) is found early, the checkpoint comes in the infeasible
    # stretch after it. limit 1.0: never feasible, so the best so far is infeasible and
    # every later lower loss must still replace it (it would not if the flag came back as
    # "not reported", which ranks as feasible).
    lf, cfg = _torn_past(limit), OptimConfig(iters=60, lr=0.05, checkpoint_every=10,
                                             progress=False)
    full = optimize_actions(lf, 4, 3, cfg)
    ck = tmp_path / "ck.npz"
    optimize_actions(lf, 4, 3, dataclasses.replace(cfg, iters=30), checkpoint=ck)
    assert int(read_npz(ck)["best_feasible"]) == flag
    resumed = optimize_actions(lf, 4, 3, cfg, checkpoint=ck)
    assert resumed.best_feasible is bool(flag) and resumed.best_iter == full.best_iter
    np.testing.assert_array_equal(resumed.feasible_curve, full.feasible_curve)
    np.testing.assert_allclose(resumed.actions, full.actions, atol=1e-6)


def test_a_loss_ranked_checkpoint_is_not_resumed_by_a_ranked_loss(tmp_path):
    # A checkpoint of a loss that reports no feasibility (and every checkpoint written
    # before the ranking) keeps a best chosen by loss alone, which may be infeasible.
    cfg = OptimConfig(iters=30, lr=0.05, checkpoint_every=10, progress=False)
    ck = tmp_path / "ck.npz"
    optimize_actions(quad, 4, 3, cfg, checkpoint=ck)
    lf = _torn_past(-0.2)
    with pytest.warns(UserWarning, match="another problem"):
        r = optimize_actions(lf, 4, 3, cfg, checkpoint=ck)
    fresh = optimize_actions(lf, 4, 3, cfg)
    assert r.best_feasible is True and r.best_iter == fresh.best_iter
    assert bool(read_npz(ck)["ranked"])


CTRL_C_SCRIPT = r"""
import json, os, signal, sys
import jax.numpy as jnp
import numpy as np
from jaxvl.solve.io import read_npz
from jaxvl.solve.optimize import OptimConfig, optimize_actions

TARGET = jnp.asarray(np.linspace(-0.5, 0.5, 12).reshape(4, 3), jnp.float32)

def quad(a):
    d = jnp.sum((a - TARGET) ** 2)
    return d, {"d": d}

cfg = OptimConfig(iters=40, lr=0.05, checkpoint_every=25, progress=False)
full = optimize_actions(quad, 4, 3, cfg)
ck = sys.argv[1]
# Ctrl-C as in a terminal: a shell's background job (CI's, say) starts with SIGINT ignored,
# and a process told to ignore it is left so (checked last)
signal.signal(signal.SIGINT, signal.default_int_handler)
calls = []

def interrupt_at_the_third_check(best):  # a `stop` test: called every 3 iterations
    calls.append(1)
    if len(calls) == 3:
        os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends
    return False

before = signal.getsignal(signal.SIGINT)
out = {}
try:
    optimize_actions(quad, 4, 3, cfg, checkpoint=ck, stop=interrupt_at_the_third_check,
                     min_iters=4, check_every=3)
except KeyboardInterrupt as e:
    out["message"] = str(e)
out["handler_back"] = signal.getsignal(signal.SIGINT) is before
out["saved_at"] = int(read_npz(ck)["iteration"])
resumed = optimize_actions(quad, 4, 3, cfg, checkpoint=ck)
out["same_losses"] = bool(np.array_equal(resumed.losses, full.losses))
out["same_actions"] = bool(np.array_equal(resumed.actions, full.actions))
try:  # without a checkpoint there is nothing to save: Python's own Ctrl-C, at once
    optimize_actions(quad, 4, 3, cfg, stop=lambda b: os.kill(os.getpid(), signal.SIGINT),
                     min_iters=4, check_every=3)
except KeyboardInterrupt as e:
    out["plain"] = str(e)
signal.signal(signal.SIGINT, signal.SIG_IGN)
calls.clear()
r = optimize_actions(quad, 4, 3, cfg, checkpoint=ck + ".3", stop=interrupt_at_the_third_check,
                     min_iters=4, check_every=3)  # the SIGINT is ignored: the run goes on
out["ignored_runs_on"] = r.iters_run == 40 and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
# SIGTERM (`kill`, a scheduler's time limit) stops it in the same way, as Terminated
from jaxvl.solve.optimize import Terminated
calls.clear()
term_before = signal.getsignal(signal.SIGTERM)

def terminate_at_the_third_check(best):
    calls.append(1)
    if len(calls) == 3:
        os.kill(os.getpid(), signal.SIGTERM)
    return False

try:
    optimize_actions(quad, 4, 3, cfg, checkpoint=ck + ".term", stop=terminate_at_the_third_check,
                     min_iters=4, check_every=3)
except Terminated as e:
    out["term_message"] = str(e)
out["term_handler_back"] = signal.getsignal(signal.SIGTERM) is term_before
out["term_saved_at"] = int(read_npz(ck + ".term")["iteration"])
resumed = optimize_actions(quad, 4, 3, cfg, checkpoint=ck + ".term")
out["term_same"] = bool(np.array_equal(resumed.losses, full.losses)
                        and np.array_equal(resumed.actions, full.actions))
print("@@" + json.dumps(out))
"""


def test_ctrl_c_ends_at_an_iteration_boundary_with_a_checkpoint_and_resumes_exactly(tmp_path):
    """A first SIGINT lets the iteration it falls in finish, writes that iteration's
    checkpoint (not the last multiple of checkpoint_every) and raises KeyboardInterrupt
    (SIGTERM too, as Terminated); the same call then resumes and ends where an uninterrupted run ends, to the bit. In a
    process of its own: signals reach only a main thread, and a test runner's worker may
    run tests elsewhere or ignore SIGINT."""
    import json
    import os
    import subprocess
    import sys

    ck = tmp_path / "ck.npz"
    run = subprocess.run([sys.executable, "-c", CTRL_C_SCRIPT, str(ck)], capture_output=True,
                         text=True, check=False, timeout=600,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(run.stdout.rsplit("@@", 1)[1])
    assert re.fullmatch(r"optimise: interrupted after iteration 10; its checkpoint .*ck.npz "
                        r"is saved, and the same call resumes from it", out["message"]), out
    assert out["handler_back"]  # the handler is given back
    assert out["saved_at"] == 10  # checkpoint_every alone would have kept none by then
    assert out["same_losses"] and out["same_actions"]
    assert "checkpoint" not in out["plain"]
    assert out["ignored_runs_on"]  # told to ignore SIGINT, it is not made to stop
    # SIGTERM: the same stop at the boundary, raised as Terminated (still SIGINT ignored)
    assert re.fullmatch(r"optimise: interrupted after iteration 10; its checkpoint "
                        r".*ck.npz.term is saved, and the same call resumes from it",
                        out.get("term_message", "")), out
    assert out["term_handler_back"] and out["term_saved_at"] == 10 and out["term_same"]
    assert "SIGTERM: stopping after this iteration with a checkpoint" in run.stderr


def test_the_progress_line_says_how_long_is_left_at_the_pace_after_the_compile(capsys):
    """The first iteration shown carries the compile, so the pace is taken from the ones
    after it; the estimate appears once there is a pace, and not on the last line."""
    from jaxvl.solve.optimize import _Progress

    bar = _Progress(total=100, enabled=True, log_every=1, label="stage 0")
    bar.first = (0, 0.0)  # the first iteration ended at t = 0 (after a long compile)
    assert bar.eta(1, 1.0) == ""  # one iteration of pace is not enough
    assert bar.eta(10, 5.0) == ", ~44s left"  # 0.5 s an iteration, 89 to go
    assert bar.eta(10, 100.0) == ", ~15 min left"  # 10 s an iteration
    assert bar.eta(2, 400.0) == ", ~5.4 h left"
    r = optimize_actions(quad, 4, 3, OptimConfig(iters=5, lr=0.05, log_every=1))
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 5 and lines[-1].startswith("optimise [####################] 5/5")
    assert "left" in lines[3] and "left" not in lines[-1]
    assert f"loss={r.losses[-1]:.4g}" in lines[-1]


def test_a_resumed_run_says_where_it_resumes(tmp_path, capsys):
    ck = tmp_path / "ck.npz"
    optimize_actions(quad, 4, 3, OptimConfig(iters=10, lr=0.05, checkpoint_every=5,
                                             progress=False), checkpoint=ck)
    best = float(read_npz(ck)["best_loss"])
    optimize_actions(quad, 4, 3, OptimConfig(iters=12, lr=0.05, checkpoint_every=5,
                                             log_every=100), checkpoint=ck, label="stage 0")
    err = capsys.readouterr().err
    assert err.startswith(f"stage 0: resuming from {ck} at iteration 10 of 12 (best loss "
                          f"{best:.4g} at ")


def test_a_run_killed_before_its_last_actions_were_evaluated_resumes_with_them(tmp_path):
    """After the last iteration's checkpoint the optimiser evaluates the last update's
    actions once more (on a falling loss they are the best). A run that died between that
    checkpoint and the evaluation (a kill, a Ctrl-C in the last iteration) must do it when
    resumed, or the resumed result is worse than an uninterrupted one's."""
    from jaxvl.solve.optimize import make_update_fn

    cfg = OptimConfig(iters=10, lr=0.05, checkpoint_every=3, progress=False)
    full = optimize_actions(quad, 4, 3, cfg)
    assert full.best_iter == cfg.iters  # the quadratic's loss falls: the last actions win

    class Killed(Exception):
        pass

    opt, update = make_update_fn(quad, cfg.lr)
    calls = []

    def dies_at_the_final_evaluation(*args):
        calls.append(1)
        if len(calls) == cfg.iters + 1:
            raise Killed
        return update(*args)

    ck = tmp_path / "ck.npz"
    with pytest.raises(Killed):
        optimize_actions(quad, 4, 3, cfg, checkpoint=ck,
                         update_fn=(opt, dies_at_the_final_evaluation))
    assert int(read_npz(ck)["iteration"]) == cfg.iters
    resumed = optimize_actions(quad, 4, 3, cfg, checkpoint=ck)
    assert resumed.best_iter == full.best_iter and resumed.best_loss == full.best_loss
    np.testing.assert_array_equal(resumed.actions, full.actions)  # same arithmetic: the bit
    # Once evaluated, it is not evaluated again: a further resume makes no update call.
    assert read_npz(ck)["final_checked"]
    calls.clear()
    again = optimize_actions(quad, 4, 3, cfg, checkpoint=ck,
                             update_fn=(opt, dies_at_the_final_evaluation))
    assert calls == [] and again.best_loss == full.best_loss
    # A longer budget goes on from there as an uninterrupted run of that length does.
    cfg13 = dataclasses.replace(cfg, iters=13)
    longer = optimize_actions(quad, 4, 3, cfg13, checkpoint=ck)
    assert not read_npz(ck)["final_checked"] or int(read_npz(ck)["iteration"]) == 13
    full13 = optimize_actions(quad, 4, 3, cfg13)
    assert (longer.best_iter, longer.best_loss) == (full13.best_iter, full13.best_loss)
    np.testing.assert_array_equal(longer.losses, full13.losses)


def test_a_nan_gradient_under_a_finite_loss_is_skipped_and_leaves_the_actions_as_they_were():
    """A loss can be finite where its gradient is not (sqrt at 0, a norm of a zero vector):
    that step must be skipped as a NaN loss is, or Adam's moments turn NaN and every later
    step with them. And a skipped step moves nothing: not even by Adam's momentum."""
    import jax

    from jaxvl.solve.optimize import make_update_fn

    def lf(a, it):
        d = jnp.sum((a - TARGET) ** 2)
        # On every third iteration (a counter passed as data) sqrt(|a - a|) adds 0 to the
        # loss and inf to its gradient; lax.cond differentiates only the branch taken.
        kink = jax.lax.cond(it % 3 == 1, lambda: jnp.sqrt(jnp.abs(a[0, 0] - a[0, 0])),
                            lambda: jnp.float32(0.0))
        return d + kink, {"d": d}

    opt, update = make_update_fn(lf, 0.05)
    a = jnp.zeros((4, 3), jnp.float32)
    state = opt.init(a)
    oks = []
    for it in range(12):
        before = np.asarray(a)
        a, state, loss, _, ok = update(a, state, 1.0, jnp.int32(it))
        oks.append(bool(ok))
        assert np.isfinite(float(loss))
        if not ok:  # skipped: the actions are those from before the step
            np.testing.assert_array_equal(np.asarray(a), before)
        assert np.all(np.isfinite(np.asarray(a)))
        assert all(np.all(np.isfinite(np.asarray(v))) for v in jax.tree.leaves(state))
    assert oks == [it % 3 != 1 for it in range(12)]
    assert float(jnp.sum((a - TARGET) ** 2)) < 0.5 * float(jnp.sum(TARGET ** 2))  # descends
