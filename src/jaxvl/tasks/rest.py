"""Are a task's goal key frames at rest?

A key frame is loaded as the start of a stage with zero velocities and undeformed
particles (F = I), so a frame saved while something was still moving is a goal the
scene does not stay in: a cube saved at the top of a bounce falls the moment the next
stage starts, and the stage before it is asked to leave it hanging in the air. Such
frames come from demonstrations and from the annotator alike (a speed test alone passes
the top of a bounce, where the speed is zero).

The test: load key frame K (K >= 1) as the solver does, with the tool that made it held
still at the pose the frame records, run `steps` env steps and measure how far each
object's centre moves. An unsupported object falls 0.5 g t^2 = 0.054 in 30 env steps at
the task set's settings (g = 30, 2 ms per env step); a soft object resting as it should
still sags ~0.01 when reloaded with F = I. The default tolerance, 0.02, sits between.
Key frame 0 has no tool pose and is not checked.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

REST_STEPS = 30
REST_TOL = 0.02


def rest_motion(frame, tool: str, cfg, steps: int = REST_STEPS) -> dict[str, float]:
    """How far each object's centre moves in `steps` env steps from `frame` at rest.

    Args:
        frame: a `jaxvl.scene.Scene` with a tool pose (`frame.tool_q`).
        tool: the tool's name; it is held still at `frame.tool_q`.
        cfg: the `jaxvl.sim.SimConfig` to simulate with (the task's).
        steps: env steps to run.
    Returns:
        object name -> distance its centre of mass moved.
    """
    from jaxvl.sim import get_tool, init_state
    from jaxvl.solve.stage import _rollout_jit

    if frame.tool_q is None:
        raise ValueError("the frame has no tool pose; a goal key frame records one")
    spec = get_tool(tool)
    cfg = cfg.replace(checkpoint=False, checkpoint_substeps=False)  # forward only
    state = init_state(jnp.asarray(frame.positions()), spec, jnp.asarray(frame.tool_q))
    still = jnp.zeros((int(steps), spec.action_dim), jnp.float32)
    end, _ = _rollout_jit(cfg, spec, frame.materials(), state, still)
    x0, x1, oid = frame.positions(), np.asarray(end.x), frame.object_ids()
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
