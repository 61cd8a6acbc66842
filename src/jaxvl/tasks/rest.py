"""Are a task's goal key frames at rest?

A key frame is loaded as the start of a stage with zero velocities and undeformed
particles (F = I), so a frame saved while something was still moving is a goal the
scene does not stay in: a cube saved at the top of a bounce falls the moment the next
stage starts, and the stage before it is asked to leave it hanging in the air. Such
frames come from demonstrations and from the annotator alike (a speed test alone passes
the top of a bounce, where the speed is zero).

The test: load key frame K (K >= 1) as the solver does, with the tool that made it held
still at the pose the frame records (parked above the scene where the frame records
none: the format lets a goal frame leave its tool pose out), run `steps` env steps and measure how far each
object's centre moves. An unsupported object falls 0.5 g t^2 = 0.054 in 30 env steps at
the task set's settings (g = 30, 2 ms per env step); a soft object resting as it should
still sags ~0.01 when reloaded with F = I. The default tolerance, 0.02, sits between.
Key frame 0 has no tool pose and is not checked.

Each particle count is its own compiled rollout, so `rest_motion` pads a frame to the
next power of two (at least 256) with inert particles: all of them at one point in a
floor corner of the domain, at least `PAD_CLEARANCE` cells from every particle and from
the tool. The B-spline and the grid contact reach 1.5 cells, so the pad shares no grid
node with the scene and the scene's motion is that of the unpadded frame (a test checks
it). A frame with no free corner is run unpadded. The task set's 17 gripper goals then
take two compiles instead of eleven.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

REST_STEPS = 30
REST_TOL = 0.02
PAD_CLEARANCE = 4.0  # cells between the inert pad and anything else (the kernels reach 1.5)


def _pad_size(n: int) -> int:
    return max(256, 1 << (int(n) - 1).bit_length())


def pad_spot(x, spec, tool_q, cfg) -> np.ndarray | None:
    """A floor corner of the domain at least PAD_CLEARANCE cells from every particle of x
    and from every body of the tool at tool_q, or None when no corner is that free."""
    from jaxvl.sim.tools import tool_sdf

    dx = 1.0 / cfg.n_grid
    lo, hi = (cfg.bound + 0.5) * dx, 1.0 - (cfg.bound + 0.5) * dx
    corners = np.float32([[a, lo, b] for a in (lo, hi) for b in (lo, hi)])
    x = np.asarray(x, np.float32)
    gap = np.sqrt(((corners[:, None, :] - x[None, :, :]) ** 2).sum(-1)).min(1)
    tool_gap = np.asarray(tool_sdf(spec, jnp.asarray(tool_q, jnp.float32),
                                   jnp.asarray(corners))).min(0)
    free = (gap > PAD_CLEARANCE * dx) & (tool_gap > PAD_CLEARANCE * dx)
    return corners[int(np.argmax(free))] if free.any() else None


def rest_motion(frame, tool: str, cfg, steps: int = REST_STEPS,
                pad: bool = True) -> dict[str, float]:
    """How far each object's centre moves in `steps` env steps from `frame` at rest.

    Args:
        frame: a `jaxvl.scene.Scene`.
        tool: the tool's name; it is held still at `frame.tool_q`, or, where the frame
            records no tool pose (the format allows that), parked clear of the scene
            (`jaxvl.scene.validate.parked_tool_pose`).
        cfg: the `jaxvl.sim.SimConfig` to simulate with (the task's).
        steps: env steps to run.
        pad: pad to the next power of two with inert particles (see the module's
            docstring), so that frames of different sizes share a compiled rollout.
    Returns:
        object name -> distance its centre of mass moved.
    """
    from jaxvl.scene.validate import parked_tool_pose
    from jaxvl.sim import get_tool, init_state
    from jaxvl.solve.stage import _rollout_jit

    spec = get_tool(tool)
    cfg = cfg.replace(checkpoint=False, checkpoint_substeps=False)  # forward only
    x0, oid = frame.positions(), frame.object_ids()
    tool_q = frame.tool_q if frame.tool_q is not None else parked_tool_pose(spec, x0, cfg)
    mat = frame.materials()
    x = x0
    spot = pad_spot(x0, spec, tool_q, cfg) if pad else None
    if spot is not None and _pad_size(len(x0)) > len(x0):
        extra = _pad_size(len(x0)) - len(x0)
        x = np.concatenate([x0, np.broadcast_to(spot, (extra, 3))]).astype(np.float32)
        mat = jax.tree.map(lambda a: jnp.concatenate([a, jnp.broadcast_to(a[:1], (extra,))]),
                           mat)
    state = init_state(jnp.asarray(x), spec, jnp.asarray(tool_q, jnp.float32))
    still = jnp.zeros((int(steps), spec.action_dim), jnp.float32)
    end, _ = _rollout_jit(cfg, spec, mat, state, still)
    x1 = np.asarray(end.x)[: len(x0)]
    return {
        o.name: float(np.linalg.norm(x1[oid == i].mean(0) - x0[oid == i].mean(0)))
        for i, o in enumerate(frame.objects)
    }


def check_rest(task, steps: int = REST_STEPS, tol: float = REST_TOL) -> list[str]:
    """Problems with a task's goal key frames: one line per frame that is not at rest."""
    cfg = task.sim_config()
    problems = []
    for k, stage in enumerate(task.stages):
        moved = rest_motion(task.keyframes[k + 1], stage.tool, cfg, steps)
        worst = max(moved, key=moved.get)
        if moved[worst] > tol:
            problems.append(
                f"key frame {k + 1} (goal of stage {k}, {stage.tool}) is not at rest: loaded "
                f"with zero velocities, {worst!r} moves {moved[worst]:.4f} in {steps} env "
                f"steps (tolerance {tol})"
            )
    return problems
