"""One stage end to end on a tiny scene: sample, optimise through the rollout, improve."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.eval.metrics import scene_iou
from jaxvl.sim import SimConfig, get_tool, materials_from_names, tool_sdf
from jaxvl.solve.stage import (
    SolveConfig,
    cpdeform_pose,
    emd_objective,
    probe_starts,
    solve_stage,
)

CFG = SimConfig(n_grid=16, dt=4e-4, substeps=5)


@dataclasses.dataclass
class Constraint:
    kind: str
    mask: np.ndarray | None = None
    value: float | None = None
    axis: int | None = None


@dataclasses.dataclass
class Sample:
    tool: str
    constraints: tuple
    score_fn: object = None


@dataclasses.dataclass
class Stage:  # the fields of jaxvl.dsl's CompiledStage that the solver reads
    tool: str
    sample: Sample
    objective: object


def block(centre, half=0.06, n=5):
    g = np.linspace(-half, half, n, dtype=np.float32)
    return np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + np.asarray(
        centre, np.float32)


X0 = block((0.45, 0.26, 0.5))
GOAL = block((0.6, 0.26, 0.5))
MAT = materials_from_names(["dough"] * len(X0))


def stage_towards_goal():
    # Sample the pusher left of the block at its height: x below the block, y, z at its centre.
    cons = (Constraint("set_center", np.ones(len(X0), bool), axis=1),
            Constraint("set_center", np.ones(len(X0), bool), axis=2),
            Constraint("set_x", value=0.33))
    emd = emd_objective(GOAL)
    spec = get_tool("pusher")

    def objective(traj):
        # EMD to the goal plus touch (mean over frames): from zero actions the tool is not
        # in contact and the EMD alone has no gradient, which is why programs say touch.
        loss, terms = emd(traj)
        d = jax.vmap(lambda x, q: jnp.min(tool_sdf(spec, q, x)))(traj.x, traj.tool_q)
        touch = jnp.mean(jnp.maximum(d - 0.01, 0.0))
        return loss + touch, {**terms, "touch": touch}

    return Stage("pusher", Sample("pusher", cons), objective)


@pytest.mark.slow
def test_stage_solve_moves_towards_the_goal():
    method = "ours"
    # Gravity is off so the block hangs where it is: the test is about pushing, not falling.
    cfg = dataclasses.replace(CFG, gravity=(0.0, 0.0, 0.0))
    sol = solve_stage(cfg, MAT, X0, stage_towards_goal(), GOAL, horizon=6,
                      scfg=SolveConfig(method=method, iters=15, lr=0.3, n_samples=64,
                                       progress=False))
    assert sol.actions.shape == (6, 6) and np.all(np.abs(sol.actions) <= 1)
    assert np.isfinite(sol.best_loss) and sol.skipped == 0
    first = sol.losses[0]
    assert sol.best_loss < first  # Adam improved on the zero-action trajectory
    # The block's centre moved right, towards the goal: by 0.025 in these 15 iterations
    # (this EPYC, 2026-12-21), against 2e-6 for the zero actions (gravity off, nothing else
    # moves it). 0.005, a fifth of the solve's move, leaves room for another processor's
    # rounding and still fails a solve that barely pushes.
    assert sol.x_final[:, 0].mean() > X0[:, 0].mean() + 0.005
    assert scene_iou(sol.x_final, GOAL, 16) >= scene_iou(X0, GOAL, 16)


def test_unknown_method_is_a_clear_error():
    with pytest.raises(ValueError, match="method 'rrt' is unknown"):
        SolveConfig(method="rrt")


def test_cpdeform_contact_point_is_where_material_must_move():
    # Goal: the block's left half moved right. The contact point lies on the block, and the
    # chosen pose is collision-free with CPDeform's clearance (the +-0.1 window is too small
    # for this block and the pusher, so the search widens).
    goal = X0.copy()
    left = X0[:, 0] < X0[:, 0].mean()
    goal[left, 0] += 0.12
    _q, info = cpdeform_pose(get_tool("pusher"), X0, goal, grid=8)
    assert np.all(info["poi"] >= X0.min(0)) and np.all(info["poi"] <= X0.max(0))
    assert info["n_feasible"] > 0 and info["min_sdf"] > 0.015 and info["radius"] > 0.1


@pytest.mark.slow
def test_probe_picks_the_start_that_can_reach_the_goal():
    # Two starts at the block's height: left of it (a push to the right reaches the goal)
    # and right of it (it would have to go around). Ten probe iterations tell them apart.
    cfg = dataclasses.replace(CFG, gravity=(0.0, 0.0, 0.0))
    spec = get_tool("pusher")
    left = np.float32([0.33, 0.26, 0.5, 0.0, 0.0, 0.0])
    right = np.float32([0.57, 0.26, 0.5, 0.0, 0.0, 0.0])
    q, info = probe_starts(cfg, spec, MAT, X0, np.stack([right, left]),
                           stage_towards_goal().objective, horizon=6, iters=10, lr=0.3)
    assert info["chosen"] == 1 and np.allclose(q, left)
    best = info["probe_best_loss"]
    assert np.all(np.isfinite(best)) and best[1] < best[0]


def test_the_probe_ranks_starts_by_their_best_loss_not_their_last():
    """The probe keeps each start's lowest loss over its iterations. The tool alone,
    high above the block: the loss is (x_end - 0.33)^2. From x 0.30 Adam at lr 1 overshoots
    (losses x 1e4: 9, 36, 7.3, 3.3, 17, 12); from 0.21 the actions saturate and the loss
    settles at (0.33 - 0.21 - 6 x 0.015)^2 = 9e-4. By best, 0.30 wins (3.3e-4); by last,
    0.21 would (9e-4 < 12e-4)."""
    cfg = dataclasses.replace(CFG, gravity=(0.0, 0.0, 0.0))

    def objective(traj):
        e = traj.tool_q[-1, 0] - 0.33
        return e * e, {}

    poses = np.float32([[0.21, 0.8, 0.5, 0, 0, 0], [0.30, 0.8, 0.5, 0, 0, 0]])
    q, info = probe_starts(cfg, get_tool("pusher"), MAT, X0, poses, objective, horizon=6,
                           iters=6, lr=1.0)
    best = np.asarray(info["probe_best_loss"])
    assert info["chosen"] == 1 and np.allclose(q, poses[1])
    # the settled start's best is its plateau; the other's best is well below it
    np.testing.assert_allclose(best[0], 9e-4, rtol=1e-3)  # float32 positions
    assert best[1] < 0.5 * best[0]


@pytest.mark.slow
def test_a_probe_that_keeps_the_sampler_best_is_the_single_start_solve():
    # The multi-start adds a choice and nothing else: where the probe keeps the sampler's
    # own best pose (seed 1 here), the solve that follows is the single-start solve to the
    # last bit (benchmarks/probe_choice.py relies on it); where it picks another (seed 0),
    # the stage starts from that pose instead.
    cfg = dataclasses.replace(CFG, gravity=(0.0, 0.0, 0.0))
    st = stage_towards_goal()
    st = Stage(st.tool, Sample("pusher", st.sample.constraints[:2]), st.objective)  # x free

    def solve(seed, starts):
        return solve_stage(cfg, MAT, X0, st, GOAL, horizon=6,
                           scfg=SolveConfig(iters=3, lr=0.3, n_samples=64, progress=False,
                                            seed=seed, starts=starts, probe_iters=2))

    one, many = solve(1, 1), solve(1, 3)
    assert many.sample_info["probe"]["chosen"] == 0
    for f in ("tool_q0", "actions", "losses", "x_final", "tool_q_final"):
        np.testing.assert_array_equal(getattr(one, f), getattr(many, f), err_msg=f)
    assert one.best_loss == many.best_loss
    many = solve(0, 3)
    probe = many.sample_info["probe"]
    assert probe["chosen"] != 0  # not the sampler's best (poses[0], the single start)
    assert not np.allclose(many.tool_q0, probe["poses"][0])
    # The sampler handed over distinct near-best poses, the probe ran on them, and the
    # chosen one, the lowest probe loss, is the stage's initial pose.
    poses = np.asarray(probe["poses"])
    assert 2 <= len(poses) <= 3 and len(probe["probe_best_loss"]) == len(poses)
    centres = poses[:, :3]
    gaps = [np.linalg.norm(a - b) for i, a in enumerate(centres) for b in centres[i + 1:]]
    assert min(gaps) >= 0.03 - 1e-6  # distinct starts (start_sep)
    np.testing.assert_allclose(many.tool_q0, poses[probe["chosen"]], atol=1e-6)
    assert probe["chosen"] == int(np.argmin(probe["probe_best_loss"]))


@pytest.mark.slow
def test_a_stage_solved_from_another_start_loads_its_update_from_the_cache(caplog):
    # The start state (particles and tool pose) is an argument of the compiled update (and
    # of the probe's), not a constant in it, so a stage solved again from another start (a later stage after an
    # edit, CPDeform's next round) lowers to the same program: the run's persistent cache
    # (conftest) serves it. With the start baked in, the second solve missed and compiled.
    import logging

    if not jax.config.jax_compilation_cache_dir:
        pytest.skip("no persistent compile cache in this run")
    cfg = dataclasses.replace(CFG, gravity=(0.0, 0.0, 0.0))
    st = stage_towards_goal()
    st = Stage(st.tool, Sample("pusher", st.sample.constraints[:2]), st.objective)
    scfg = SolveConfig(iters=3, lr=0.3, n_samples=64, progress=False, seed=1)
    first = solve_stage(cfg, MAT, X0, st, GOAL, horizon=6, scfg=scfg)  # the probe test's
    # the multi-start probe's update too (the probe test's starts, from either state)
    starts = np.float32([[0.57, 0.26, 0.5, 0, 0, 0], [0.33, 0.26, 0.5, 0, 0, 0]])
    probe = {"horizon": 6, "iters": 1, "lr": 0.3}
    probe_starts(cfg, get_tool("pusher"), MAT, X0, starts, st.objective, **probe)
    shifted = X0 + np.float32([0.02, 0.0, 0.0])
    with caplog.at_level(logging.DEBUG, logger="jax._src.compiler"):  # JAX's cache log
        second = solve_stage(cfg, MAT, shifted, st, GOAL, horizon=6, scfg=scfg)
        probe_starts(cfg, get_tool("pusher"), MAT, shifted, starts, st.objective, **probe)
    update = [r.getMessage() for r in caplog.records if "'jit_update'" in r.getMessage()]
    assert len(update) >= 2  # the solve's and the probe's
    assert all(m.startswith("Persistent compilation cache hit") for m in update), update
    # ... and it is another solve: another start pose, other actions
    assert not np.array_equal(first.tool_q0, second.tool_q0)
    assert not np.array_equal(first.actions, second.actions)


def test_starts_must_be_positive():
    with pytest.raises(ValueError, match="starts and probe_iters must be >= 1"):
        SolveConfig(starts=0)


def test_a_sample_needs_candidates_and_enough_of_them_for_the_starts():
    # --samples 0 once reached the sampler's argmin of nothing (a traceback)
    with pytest.raises(ValueError, match=r"n_samples \(candidate poses per sample\) must be >= 1"):
        SolveConfig(n_samples=0)
    with pytest.raises(ValueError, match=r"starts \(3\) cannot exceed n_samples \(2\)"):
        SolveConfig(n_samples=2, starts=3)
    assert SolveConfig(n_samples=3, starts=3).starts == 3


def test_random_pose_draws_its_own_pose_per_stream():
    # "- Sample" once drew from PRNGKey(seed) on every task, so every task began from the
    # same rotation. Each stream (task and stage) now has its own draw; the same stream
    # draws the same pose again, and every draw is collision-free with its clearance.
    from jaxvl.solve.stage import random_pose, stream_key

    spec = get_tool("knife")
    draws = {s: random_pose(spec, X0, stream_key(0, s), n=256)
             for s in ("cut_left/stage 0", "cut_half/stage 0", "cut_left/stage 1")}
    rots = np.stack([q[3:6] for q, _ in draws.values()])  # a knife pose: x, y, z, 3 angles
    assert len({tuple(r) for r in rots}) == 3  # three different rotations
    again, _ = random_pose(spec, X0, stream_key(0, "cut_left/stage 0"), n=256)
    np.testing.assert_array_equal(again, draws["cut_left/stage 0"][0])
    other_seed, _ = random_pose(spec, X0, stream_key(1, "cut_left/stage 0"), n=256)
    assert not np.array_equal(other_seed, again)
    for q, info in draws.values():
        assert info["n_feasible"] > 0 and info["min_sdf"] >= 0.005
        assert float(jnp.min(tool_sdf(spec, jnp.asarray(q), jnp.asarray(X0)))) >= 0.005 - 1e-6


def test_random_tool_draws_every_preset_evenly_and_again_per_stream():
    # "no-sample-tool" draws each stage's tool from its own stream: the same stream gives
    # the same tool, and over many streams every preset comes up about equally often. 800
    # streams, 8 presets: 100 expected each, standard deviation 9.4 (binomial); the bounds
    # 60-140 are more than 4 of them away, so only a biased draw fails.
    from collections import Counter

    from jaxvl.sim import TOOLS
    from jaxvl.solve.stage import random_tool

    streams = [f"task{i}/stage {i % 3}" for i in range(800)]
    counts = Counter(random_tool(0, s) for s in streams)
    assert set(counts) == set(TOOLS) and len(TOOLS) == 8
    assert all(60 <= c <= 140 for c in counts.values()), counts
    assert [random_tool(0, s) for s in streams[:20]] == [random_tool(0, s) for s in streams[:20]]
    # another seed draws again, independently of the stream's pose (a key of its own)
    assert sum(random_tool(0, s) != random_tool(1, s) for s in streams) > 600


def test_no_sample_records_its_draw_version():
    # A result drawn with another version of "- Sample"'s draw must not be reused: the
    # version goes into the stored (hashed) settings of "- Sample" runs, and only theirs.
    from jaxvl.eval.run import solve_record
    from jaxvl.solve.stage import RANDOM_POSE_VERSION

    assert solve_record(SolveConfig(method="no-sample"))["sample_version"] == RANDOM_POSE_VERSION
    for m in ("ours", "no-optimize", "cpdeform"):
        assert "sample_version" not in solve_record(SolveConfig(method=m))


def test_no_sample_stage_starts_from_its_streams_pose():
    # solve_stage's start (start_pose) draws "- Sample"'s pose from its stream's key, not
    # from PRNGKey(seed) as version 1 did; nothing is compiled for it but the SDF.
    from jaxvl.solve.stage import random_pose, start_pose, stream_key

    scfg = SolveConfig(method="no-sample", n_samples=64, progress=False)
    q0, info = start_pose(CFG, MAT, X0, stage_towards_goal(), GOAL, 2, scfg, "a/stage 0")
    spec = get_tool("pusher")
    want, _ = random_pose(spec, X0, stream_key(0, "a/stage 0"), n=64)
    np.testing.assert_array_equal(q0, want)
    assert info["min_sdf"] >= 0.005
    v1, _ = random_pose(spec, X0, jax.random.PRNGKey(0), n=64)
    assert not np.array_equal(q0, v1)


def test_a_float64_config_is_refused_by_the_solver_with_the_way_out():
    """The solver's sampler, EMD objective and probes are float32; a float64 config is
    refused at once, naming where float64 does work (the simulator), instead of failing
    inside the rollout with advice the caller cannot follow."""
    from jaxvl.solve.stage import solve_stage

    with pytest.raises(ValueError, match="solve_stage solves in float32, got SimConfig.dtype "
                                         "'float64'"):
        solve_stage(SimConfig.reduced(dtype="float64"), None, np.zeros((4, 3)), None,
                    np.zeros((4, 3)), 2)


@pytest.mark.slow
def test_a_scene_that_blows_up_whatever_the_tool_does_says_so():
    """dt 100 times the stable one: every iteration's loss is NaN, so no iteration is ever
    the best, and the error says that no trajectory was finite and where to look (it used
    to speak of "the best trajectory" there was none of)."""
    from jaxvl.sim import SimulationError

    cfg = dataclasses.replace(CFG, dt=4e-2)  # the block falls, is squeezed and blows up
    with pytest.warns(UserWarning, match="skipped: non-finite"), \
            pytest.raises(SimulationError, match=r"no iteration had a finite loss .* rollout "
                                                 r"of the first actions failed too: .*NaN.* "
                                                 r"time step \(dt\)"):
        solve_stage(cfg, MAT, X0, stage_towards_goal(), GOAL, horizon=6,
                    scfg=SolveConfig(iters=2, n_samples=16, progress=False))
