"""Solving stages: tool-pose sampling, Adam trajectory optimisation, baselines."""

from jaxvl.solve.diagnose import descent_profile
from jaxvl.solve.optimize import OptimConfig, OptimResult, make_update_fn, optimize_actions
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
    solve_stage,
    start_pose,
    stream_key,
)

__all__ = [
    "METHODS",
    "RANDOM_POSE_VERSION",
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
    "sample_pose",
    "solve_stage",
    "start_pose",
    "stream_key",
]
