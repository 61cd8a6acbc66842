"""The grasp warm start: the script's arithmetic, its physics on a real task, its wiring
into the solver, and that adding it left every stored result's key unchanged."""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxvl.solve.stage as stage_mod
from jaxvl.eval.metrics import scene_iou
from jaxvl.eval.run import (
    _RECORD_IF_SET,
    DERIVED_RECORD,
    NEVER_RECORDED,
    _compile,
    _config_hash,
    init_unused,
    sim_config_of,
    solve_record,
)
from jaxvl.sim import get_tool, init_state, rollout
from jaxvl.solve.sampling import sample_pose
from jaxvl.solve.stage import SolveConfig, solve_stage
from jaxvl.solve.warmstart import (
    FINGER_CLEAR,
    GRASP_SQUEEZE,
    GRASP_VERSION,
    LIFT_CLEAR,
    NODE_REACH,
    OPEN,
    RELEASE_MAX,
    grasp_actions,
    grasp_mask,
    initial_actions,
)
from jaxvl.tasks import load_task

REPO = Path(__file__).resolve().parents[1]
GRIPPER = get_tool("gripper")
T = GRIPPER.action_scale[0]
DX = 1.0 / 32  # the task set's CPU-scale cell


def _box(lo, hi, n=6):
    g = np.stack(np.meshgrid(*[np.linspace(a, b, n) for a, b in zip(lo, hi)], indexing="ij"), -1)
    return g.reshape(-1, 3).astype(np.float32)


def _scene():
    part = _box((0.40, 0.00, 0.45), (0.46, 0.08, 0.55))   # 0.06 wide in x, 0.10 in z
    other = _box((0.60, 0.00, 0.40), (0.70, 0.12, 0.50))  # something taller elsewhere
    x = np.concatenate([part, other])
    mask = np.arange(len(x)) < len(part)
    goal = x.copy()
    goal[mask] += np.array([0.20, 0.05, -0.10], np.float32)
    return x, goal, mask


def test_script_distances_add_up():
    x, goal, mask = _scene()
    q0 = np.array([0.43, 0.08, 0.50, 0.0, 0.0, 0.0, 0.06 + 0.06 + 0.03], np.float32)
    # carried = everything: nothing for the fingers to land on, the part goes to its goal
    a, info = grasp_actions(GRIPPER, q0, x, goal, mask, horizon=200,
                            carried=np.ones(len(x), bool))
    assert a.shape == (200, 7) and np.abs(a).max() <= 1.0 and not info["cut"]
    assert np.abs(a[:, 3:6]).max() == 0.0  # no rotation is scripted
    # the fingers close first, and only they move then
    k = info["close_steps"]
    assert k > 0 and np.all(a[:k, 6] < 0) and np.abs(a[:k, :6]).max() == 0.0
    # closing axis is x (no rotation): touching = part width 0.06 + two finger half widths
    np.testing.assert_allclose(info["gap_target"], 0.06 + 0.06 - GRASP_SQUEEZE, atol=1e-5)
    # float32 actions: the sums below hold to float32 rounding over ~100 steps (1e-5)
    np.testing.assert_allclose(a[:k, 6].sum() * T, info["gap_target"] - q0[6], atol=1e-5)
    np.testing.assert_allclose(a[k:, 6].sum() * T, OPEN, atol=1e-5)
    d = goal[mask].mean(0) - x[mask].mean(0)
    np.testing.assert_allclose(a[:, [0, 2]].sum(0) * T, d[[0, 2]], atol=1e-5)
    np.testing.assert_allclose(a[:, 1].sum() * T, goal[mask][:, 1].min() - x[mask][:, 1].min(),
                               atol=1e-5)
    # the lift clears the taller object (0.12) by 0.04 before any sideways move
    y = q0[1] + np.cumsum(a[:, 1]) * T
    first_xz = int(np.argmax(np.abs(a[:, 0]) > 0))
    lifted_bottom = x[mask][:, 1].min() + (y[first_xz - 1] - q0[1])
    np.testing.assert_allclose(lifted_bottom, 0.12 + 0.04, atol=1e-5)
    # and the carry ends before the descent starts
    assert np.all(a[first_xz:, 1][np.abs(a[first_xz:, 0]) > 0] == 0)


def test_descent_stops_above_what_the_fingers_would_land_on():
    """A cube put on a wider box: the fingers reach below the cube, so the descent must end
    with their bottoms FINGER_CLEAR above the box top, not at the cube's goal height."""
    part = _box((0.40, 0.00, 0.45), (0.46, 0.06, 0.51))
    box = _box((0.55, 0.00, 0.38), (0.75, 0.12, 0.58), n=8)
    x = np.concatenate([part, box])
    mask = np.arange(len(x)) < len(part)
    goal = x.copy()
    goal[mask] += np.array([0.22, 0.12, 0.0], np.float32)  # on top of the box
    q0 = np.array([0.43, 0.076, 0.48, 0, 0, 0, 0.15], np.float32)  # finger bottoms at -0.004
    a, info = grasp_actions(GRIPPER, q0, x, goal, mask, horizon=200)
    # lifted 0.16 (clear of the 0.12 box by 0.04); down to the box would be 0.04
    np.testing.assert_allclose(info["drop"], info["lift"] - 0.12 - 0.004 - FINGER_CLEAR,
                               atol=1e-6)
    y_end = q0[1] + a[:, 1].sum() * T
    finger_bottom = y_end - GRIPPER.bodies[0].size[1]
    np.testing.assert_allclose(finger_bottom, 0.12 + FINGER_CLEAR, atol=1e-5)
    # the cube is then held 0.014 above its goal height (0.004 + FINGER_CLEAR), not pressed
    np.testing.assert_allclose(y_end - q0[1], 0.12 + 0.004 + FINGER_CLEAR, atol=1e-5)
    # with the box far from where the fingers end, the cube goes all the way down
    far = x.copy()
    far[~mask, 2] += 0.5
    a2, _ = grasp_actions(GRIPPER, q0, far, goal, mask, horizon=200)
    np.testing.assert_allclose(a2[:, 1].sum() * T, 0.12, atol=1e-5)


def _on_box(finger_drop):
    """A cube to put on a wider box, the fingers reaching finger_drop below the cube."""
    part = _box((0.40, 0.00, 0.45), (0.46, 0.06, 0.51))
    box = _box((0.55, 0.00, 0.38), (0.75, 0.12, 0.58), n=8)
    x = np.concatenate([part, box])
    mask = np.arange(len(x)) < len(part)
    goal = x.copy()
    goal[mask] += np.array([0.22, 0.12, 0.0], np.float32)
    q0 = np.array([0.43, GRIPPER.bodies[0].size[1] - finger_drop, 0.48, 0, 0, 0, 0.15],
                  np.float32)
    return x, goal, mask, q0


def _grasping(mask):
    """The pick-and-place task's compiled sample spec, grasping `mask` instead."""
    spec = _compile(*_pick_place_stage()[1:]).stages[0].sample
    cons = tuple(dataclasses.replace(c, mask=mask) if c.kind == "grasp" else c
                 for c in spec.constraints)
    return dataclasses.replace(spec, constraints=cons)


def test_clearances_count_the_grid_cells_a_finger_shares():
    """With the cell size given, the fingers stay NODE_REACH cells further from what they
    pass over and land on (within 1.5 cells a particle shares grid nodes with them)."""
    x, goal, mask, q0 = _on_box(0.004)
    reach = NODE_REACH * DX
    a, info = grasp_actions(GRIPPER, q0, x, goal, mask, horizon=200, dx=DX)
    y = q0[1] + np.cumsum(a[:, 1]) * T
    finger_bottom = y - GRIPPER.bodies[0].size[1]
    first_xz = int(np.argmax(np.abs(a[:, 0]) > 0))
    # the lift clears the box by LIFT_CLEAR + the reach, measured from the fingers' bottoms
    # (0.004 below the cube's), so they cannot sweep through it on the way over
    np.testing.assert_allclose(finger_bottom[first_xz - 1], 0.12 + LIFT_CLEAR + reach, atol=1e-5)
    np.testing.assert_allclose(finger_bottom[-1], 0.12 + FINGER_CLEAR + reach, atol=1e-5)
    # the box particles under either finger's box (at x 0.65 -+ 0.045, z 0.48), widened by
    # the reach: the box is wider than that in z (0.38-0.58), so not all of it
    box = x[~mask]
    under = np.zeros(len(box), bool)
    for cx in (0.65 - info["gap_target"] / 2, 0.65 + info["gap_target"] / 2):
        under |= (np.abs(box[:, 0] - cx) <= 0.03 + reach) & (np.abs(box[:, 2] - 0.48) <= 0.03 + reach)
    assert 0 < info["blocked_by"] == under.sum() < len(box)
    # the cube is let go 0.004 + 0.01 + 0.047 = 0.061 above its goal: within RELEASE_MAX
    np.testing.assert_allclose(info["release_above"], 0.004 + FINGER_CLEAR + reach, atol=1e-5)
    got, got_info = initial_actions("grasp", GRIPPER, _grasping(mask), q0, x, goal, 200, dx=DX)
    np.testing.assert_array_equal(got, a)
    assert got_info == info


def test_a_script_that_cannot_land_the_part_is_not_used():
    """Fingers reaching 0.05 below the cube would let it go 0.107 above its goal (more than
    RELEASE_MAX cells, 0.094): the stage starts from zeros and says why. So does a script
    longer than the horizon, which would never open the fingers."""
    x, goal, mask, q0 = _on_box(0.05)
    spec = _grasping(mask)
    a, info = initial_actions("grasp", GRIPPER, spec, q0, x, goal, 200, dx=DX)
    assert a is None and info["init"] == "zero" and "land on something" in info["why"]
    assert info["script"]["release_above"] > RELEASE_MAX * DX
    a, info = initial_actions("grasp", GRIPPER, spec, q0, x, goal, 20, dx=DX)
    assert a is None and "steps, the stage has 20" in info["why"]
    # the box moved away: nothing under the fingers, the cube goes down to its goal
    far = x.copy()
    far[~mask, 2] += 0.5
    a, info = initial_actions("grasp", GRIPPER, spec, q0, far, goal, 200, dx=DX)
    assert a is not None and info["blocked_by"] == 0 and abs(info["release_above"]) < 1e-6


def test_closing_axis_follows_the_pose_and_short_horizons_cut():
    x, goal, mask = _scene()
    turned = np.array([0.43, 0.08, 0.50, 0.0, -np.pi / 2, 0.0, 0.25], np.float32)
    _, info = grasp_actions(GRIPPER, turned, x, goal, mask, horizon=200)
    # fingers along z: the part is 0.10 deep there
    np.testing.assert_allclose(info["gap_target"], 0.10 + 0.06 - GRASP_SQUEEZE, atol=1e-5)
    a, info = grasp_actions(GRIPPER, turned, x, goal, mask, horizon=10)
    assert a.shape == (10, 7) and info["cut"] and info["script_steps"] > 10


def test_dispatch_and_errors():
    x, goal, _ = _scene()
    q0 = np.array([0.43, 0.08, 0.50, 0, 0, 0, 0.15], np.float32)
    spec = _compile(*_pick_place_stage()[1:]).stages[0].sample
    assert initial_actions("zero", GRIPPER, spec, q0, x, goal, 5, dx=DX) == (None, {})
    a, info = initial_actions("grasp", get_tool("pusher"), spec, q0[:6], x, goal, 5, dx=DX)
    assert a is None and "gripper" in info["why"]
    no_grasp = dataclasses.replace(spec, constraints=())
    a, info = initial_actions("grasp", GRIPPER, no_grasp, q0, x, goal, 5, dx=DX)
    assert a is None and "grasps nothing" in info["why"]
    with pytest.raises(ValueError, match="init 'push' is unknown"):
        initial_actions("push", GRIPPER, spec, q0, x, goal, 5, dx=DX)
    with pytest.raises(ValueError, match="init 'push' is unknown"):
        SolveConfig(init="push")
    with pytest.raises(ValueError, match="at least one grasped particle"):
        grasp_actions(GRIPPER, q0, x, goal, np.zeros(len(x), bool), 5)


def _pick_place_stage():
    task = load_task(REPO / "dataset" / "tasks" / "move_pick_place")
    return task, task.stages[0], task.keyframes[0], task.keyframes[1]


def test_script_alone_carries_the_cube_to_its_goal():
    """On a shipped task, the scripted pick-and-place (no optimisation) puts the cube where
    the goal has it: a test of the script and of the simulator's grip together."""
    task, st, f0, f1 = _pick_place_stage()
    cfg = sim_config_of(task)
    cs = _compile(st, f0, f1).stages[0]
    spec = get_tool(cs.tool)
    x0, g = f0.positions(), f1.positions()
    q0 = np.asarray(sample_pose(spec, cs.sample, x0, jax.random.PRNGKey(0), n=256).q)
    mask = grasp_mask(cs.sample)
    a, info = grasp_actions(spec, q0, x0, g, mask, st.horizon, cs.touch_mask, dx=cfg.dx)
    assert not info["cut"] and info["blocked_by"] == 0
    final, _ = jax.jit(lambda a: rollout(cfg, spec, f0.materials(),
                                         init_state(jnp.asarray(x0), spec, jnp.asarray(q0)), a)
                       )(jnp.asarray(a))
    x1 = np.asarray(final.x)
    start = np.linalg.norm(x0[mask].mean(0) - g[mask].mean(0))
    end = np.linalg.norm(x1[mask].mean(0) - g[mask].mean(0))
    # 0.22 to carry; the script (79 of the 80 steps) lands it 0.012 away. 0.03 is one grid
    # cell (1/32): a cube that slipped, was flung (as at full speed) or bounced misses by
    # far more.
    assert start > 0.2 and end < 0.03
    # IoU 0.34 at the start, 0.89 after the script (the stage's threshold is 0.60)
    assert scene_iou(x1, g, cfg.n_grid) > 0.8
    # the other objects stay put
    assert np.abs(x1[~mask] - x0[~mask]).max() < 0.01


class _Stop(Exception):
    pass


@pytest.mark.parametrize("method,expect_script", [("ours", True), ("cpdeform", False),
                                                  ("no-optimize", True), ("no-sample", False)])
def test_solver_hands_the_script_to_the_optimiser(monkeypatch, method, expect_script):
    # what `jaxvl solve` and the bench go by to refuse a warm start that changes nothing
    assert (init_unused(method, "grasp") is None) == expect_script
    task, st, f0, f1 = _pick_place_stage()
    cs = _compile(st, f0, f1).stages[0]
    seen = {}

    def fake_optimize(loss_fn, horizon, adim, cfg, *, init=None, **kw):
        seen["init"] = init
        raise _Stop

    monkeypatch.setattr(stage_mod, "optimize_actions", fake_optimize)
    scfg = SolveConfig(method=method, init="grasp", n_samples=64, progress=False, teleport=True)
    with pytest.raises(_Stop):
        solve_stage(sim_config_of(task), f0.materials(), f0.positions(), cs, f1.positions(),
                    st.horizon, scfg)
    if expect_script:
        q0 = np.asarray(sample_pose(get_tool("gripper"), cs.sample, f0.positions(),
                                    jax.random.PRNGKey(0), n=64).q)
        want, _ = grasp_actions(get_tool("gripper"), q0, f0.positions(), f1.positions(),
                                grasp_mask(cs.sample), st.horizon, cs.touch_mask,
                                dx=sim_config_of(task).dx)
        np.testing.assert_array_equal(seen["init"], want)
    else:  # CPDeform and "- Sample" do not start at the program's grasp pose
        assert seen["init"] is None
        # and asked to use the script or stop (grasp-on-miss's retry), it stops after the
        # sample, before any optimisation, and says why
        from jaxvl.solve.stage import InitNotUsed

        seen.clear()
        with pytest.raises(InitNotUsed, match=f"the grasp start does not apply: {method} "
                                              "does not start at the program's sampled pose"):
            solve_stage(sim_config_of(task), f0.materials(), f0.positions(), cs,
                        f1.positions(), st.horizon, scfg, init_required=True)
        assert seen == {}


def test_stored_results_keep_their_keys():
    """The init field is recorded only when set, so a stored result's solver record (and
    with it the config hash its stages are keyed by) is reproduced by today's code."""
    assert "init" not in solve_record(SolveConfig())
    assert solve_record(SolveConfig(init="grasp"))["init"] == "grasp"
    assert solve_record(SolveConfig(init="grasp"))["init_version"] == GRASP_VERSION
    stored = sorted((REPO / "benchmarks" / "results" / "solve").glob("*/ours*/summary.json"))
    checked = 0
    for f in stored:
        s = json.loads(f.read_text())
        rec = s["config"]["solve"]
        # Fields recorded only when set (init, max_iters, ...) may be absent.
        if (set(SolveConfig.__dataclass_fields__) - set(rec) - set(_RECORD_IF_SET)
                - set(NEVER_RECORDED)):
            continue  # stored before `starts` existed: keyed differently anyway
        fields = {k: v for k, v in rec.items() if k not in DERIVED_RECORD}
        assert solve_record(SolveConfig(**fields)) == rec, f
        assert _config_hash(s["config"]) == s["config_hash"], f
        checked += 1
    assert checked >= 3  # the multi-stage results at least


def _gripper_task(tmp_path):
    """A saved one-stage gripper task (a cube to lift 0.05), for the retry's bookkeeping."""
    from jaxvl.scene import Scene
    from jaxvl.scene.builders import cube
    from jaxvl.tasks import Stage, Task, save_task

    obj = cube("block", (0.5, 0.25, 0.5), 0.1, color="red")
    goal = Scene([obj.replace(x=obj.x + np.float32([0.0, 0.05, 0.0]))])
    prog = ("c = get('red cube')\nstage(sample('gripper', grasp(c)), "
            "optimize(require(similar(c, goal('red cube')))))")
    task = Task("lift", "move", [Scene([obj]), goal],
                [Stage("Lift the cube.", prog, "gripper", horizon=8, threshold=0.9)],
                sim={"n_grid": 16})
    return save_task(task, tmp_path / "lift")


@pytest.mark.parametrize("grasp", ["reaches", "worse", "refused"])
def test_grasp_on_miss_solves_a_missed_stage_again_with_the_script(tmp_path, monkeypatch,
                                                                   grasp):
    """SolveConfig(init="grasp-on-miss"): the stage is solved from zeros; where it misses
    its key frame, once more with the grasp script (`init_required`: a script that does not
    apply is said so after the sample, not solved as zeros again), and the attempt that
    reaches the key frame, else the one of lower loss, is the result, with both attempts'
    figures and time recorded. The solves are stand-ins that return a chosen final state
    (zeros: where it began; the script: the goal, or nearly), so that this tests the
    choice and the records; the script's physics is tested above."""
    from jaxvl.eval import run as run_mod
    from jaxvl.eval.run import run_task
    from jaxvl.solve.stage import InitNotUsed, StageSolution

    task = load_task(_gripper_task(tmp_path))
    calls = []

    def fake_solve(cfg, mat, x, cs, goal_x, horizon, scfg, *, init_required=False,
                   label="", **kw):
        calls.append((scfg.init, init_required, label))
        if scfg.init == "grasp" and grasp == "refused":
            raise InitNotUsed(label, {"asked": "grasp", "why": "the stand-in says no"})
        x_end = (goal_x if grasp == "reaches" else x + np.float32([0.0, 0.01, 0.0])) \
            if scfg.init == "grasp" else x
        loss = {"zero": 2.0, "grasp-on-miss": 2.0}.get(scfg.init, 1.0 if grasp == "reaches"
                                                       else 3.0)
        q = np.zeros(7, np.float32)
        return StageSolution(
            tool=cs.tool, tool_q0=q, actions=np.zeros((horizon, 7), np.float32),
            best_loss=loss, losses=np.full(2, loss), terms={}, skipped=0, x_final=x_end,
            tool_q_final=q, approach=[q], approach_ok=True, seconds=5.0,
            traj_x=np.stack([x, x_end]), traj_q=np.stack([q, q]), sample_info={},
            iters_run=2)

    monkeypatch.setattr(run_mod, "solve_stage", fake_solve)
    scfg = SolveConfig(iters=2, n_samples=16, progress=False, init="grasp-on-miss")
    s = run_task(task, "ours", tmp_path / "out", scfg)
    st = s["stages"][0]
    assert [c[:2] for c in calls] == [("grasp-on-miss", False), ("grasp", True)]
    assert calls[1][2] == "lift stage 0 (again, init grasp)"
    zero, retry = st["attempts"]
    assert zero["init"] == "zero" and not zero["success"] and zero["best_loss"] == 2.0
    if grasp == "refused":
        assert retry == {"init": "grasp",
                         "skipped": "lift stage 0 (again, init grasp): the grasp start "
                                    "does not apply: the stand-in says no"}
        assert st["attempt"] == 0 and st["seconds"] == 5.0
    else:
        # the script's attempt is kept where it reaches the goal (IoU 1), not where it
        # neither reaches it nor lowers the loss (3 against zeros' 2)
        assert retry["init"] == "grasp" and retry["success"] == (grasp == "reaches")
        assert st["attempt"] == (1 if grasp == "reaches" else 0)
        assert st["metrics"]["iou"] == (1.0 if grasp == "reaches" else zero["iou"])
        assert st["best_loss"] == [1.0 if grasp == "reaches" else 2.0]
        assert st["seconds"] == 10.0  # both attempts' optimisation
        x = np.load(tmp_path / "out" / "stage_00" / "solution.npz")["x_final"]
        want = task.keyframes[1 if grasp == "reaches" else 0].positions()
        np.testing.assert_array_equal(x, want)
    assert s["config"]["solve"]["init"] == "grasp-on-miss"
    # read back, not solved again; and a stage that passes from zeros is not retried
    calls.clear()
    assert run_task(task, "ours", tmp_path / "out", scfg)["stages"][0] == st
    assert calls == []
    easy = dataclasses.replace(task, stages=[dataclasses.replace(task.stages[0],
                                                                 threshold=0.0)])
    s2 = run_task(easy, "ours", None, scfg)
    assert [c[0] for c in calls] == ["grasp-on-miss"] and s2["stages"][0]["attempt"] == 0
