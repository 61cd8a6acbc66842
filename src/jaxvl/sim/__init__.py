"""jaxvl.sim: a differentiable MLS-MPM simulator of elastoplastic objects and rigid tools.

Pure functions over three kinds of data: a static `SimConfig`, differentiable `Materials`,
and a per-step `SimState`; tools are static `ToolSpec`s. `step` advances one env step
(`cfg.substeps` substeps), `rollout` a sequence of env steps under `lax.scan` with
`jax.checkpoint`. Everything jits, vmaps and differentiates in reverse mode (grad, vjp;
not jvp: the SVD has a custom_vjp) in float32 or float64.
"""

from jaxvl.sim.config import SimConfig
from jaxvl.sim.contact import collide_body, collide_tool
from jaxvl.sim.materials import (
    MATERIALS,
    MaterialPreset,
    Materials,
    get_material,
    materials_from_names,
)
from jaxvl.sim.mpm import g2p, grid_update, p2g, rollout, stencil, step, stress_update, substep
from jaxvl.sim.state import (
    ERROR_CFL,
    ERROR_NAMES,
    ERROR_NAN,
    ERROR_OUT_OF_DOMAIN,
    SimState,
    SimulationError,
    Trajectory,
    check_state,
    describe_error,
    init_state,
)
from jaxvl.sim.svd import svd3
from jaxvl.sim.tools import (
    TOOLS,
    BodySpec,
    ToolSpec,
    apply_action,
    get_tool,
    tool_body_poses,
    tool_sdf,
)

__all__ = [
    "ERROR_CFL",
    "ERROR_NAMES",
    "ERROR_NAN",
    "ERROR_OUT_OF_DOMAIN",
    "MATERIALS",
    "TOOLS",
    "BodySpec",
    "MaterialPreset",
    "Materials",
    "SimConfig",
    "SimState",
    "SimulationError",
    "ToolSpec",
    "Trajectory",
    "apply_action",
    "check_state",
    "collide_body",
    "collide_tool",
    "describe_error",
    "g2p",
    "get_material",
    "get_tool",
    "grid_update",
    "init_state",
    "materials_from_names",
    "p2g",
    "rollout",
    "stencil",
    "step",
    "stress_update",
    "substep",
    "svd3",
    "tool_body_poses",
    "tool_sdf",
]
