"""Solving stages: tool-pose sampling, Adam trajectory optimisation, baselines."""

from jaxvl.solve.diagnose import descent_profile
from jaxvl.solve.optimize import (
    SCHEDULES,
    OptimConfig,
    OptimResult,
    make_update_fn,
    optimize_actions,
    schedule_factor,
)
from jaxvl.solve.sampling import (
    PoseBox,
    SampleResult,
    approach_path,
    params_to_pose,
    pose_box,
    sample_pose,
)
from jaxvl.solve.stage import (
    METHODS,
    RANDOM_POSE_VERSION,
    SolveConfig,
    StageSolution,
    cpdeform_pose,
    emd_objective,
    random_pose,
    random_tool,
    solve_stage,
    start_pose,
    stream_key,
)

__all__ = [
    "METHODS",
    "RANDOM_POSE_VERSION",
    "SCHEDULES",
    "OptimConfig",
    "OptimResult",
    "PoseBox",
    "SampleResult",
    "SolveConfig",
    "StageSolution",
    "approach_path",
    "cpdeform_pose",
    "descent_profile",
    "emd_objective",
    "make_update_fn",
    "optimize_actions",
    "params_to_pose",
    "pose_box",
    "random_pose",
    "random_tool",
    "sample_pose",
    "schedule_factor",
    "solve_stage",
    "start_pose",
    "stream_key",
]
