"""Simulation state, trajectories and runtime error flags.

`SimState` holds the particles (x positions in the unit cube, v velocities, F deformation
gradients, C APIC affine velocity fields), the tool pose vector and a uint8 error bitmask.
Inside jit the step ORs flags into `error`; `check_state` reads them on the host and raises
`SimulationError` with a readable message, so a broken rollout is never lost silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxvl.sim.tools import ToolSpec

ERROR_NAN = 1
"""A position, velocity or deformation gradient became NaN or infinite."""
ERROR_OUT_OF_DOMAIN = 2
"""A particle moved more than dx / 2 past the clamp range in one substep (clamped hard)."""
ERROR_CFL = 4
"""A particle moved faster than one grid cell per substep (|v| dt > dx): CFL exceeded."""

ERROR_NAMES = {
    ERROR_NAN: "NaN or inf in the particle state",
    ERROR_OUT_OF_DOMAIN: "a particle left the domain and was clamped hard",
    ERROR_CFL: "a particle exceeded the CFL bound (|v| dt > dx): dt too large or a blow-up",
}


class SimulationError(RuntimeError):
    """Raised on the host when a state's error bitmask is set."""


@struct.dataclass
class SimState:
    """Per-step simulator state.

    Attributes:
        x: (n, 3) particle positions in the unit cube.
        v: (n, 3) particle velocities (unit-cube lengths / s).
        F: (n, 3, 3) deformation gradients.
        C: (n, 3, 3) APIC affine velocity matrices (1 / s).
        tool_q: (pose_dim,) tool pose vector (see `jaxvl.sim.tools`).
        error: () uint8 bitmask of ERROR_* flags, OR-ed over every substep so far.
    """

    x: jax.Array
    v: jax.Array
    F: jax.Array
    C: jax.Array
    tool_q: jax.Array
    error: jax.Array

    @property
    def n(self) -> int:
        return int(self.x.shape[-2])


@struct.dataclass
class Trajectory:
    """Per env-step observations of a rollout; frame 0 is the initial state.

    Attributes:
        x: (T + 1, n, 3) particle positions.
        tool_q: (T + 1, pose_dim) tool poses.
    """

    x: jax.Array
    tool_q: jax.Array


def init_state(x, tool_spec: ToolSpec, tool_q=None, dtype=None) -> SimState:
    """A state at rest: v = 0, F = I, C = 0.

    Args:
        x: (n, 3) particle positions.
        tool_spec: the tool (its default pose is used when tool_q is None).
        tool_q: (pose_dim,) tool pose.
        dtype: float dtype of the state; default float32 (float64 when x is float64 and x64
            is enabled).
    """
    x = jnp.asarray(x)
    if dtype is None:
        dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.float32
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.read("jax_enable_x64"):
        # JAX would quietly make the state float32, and the rollout then refuse it
        raise ValueError("init_state: a float64 state needs JAX's 64-bit mode: call "
                         "jax.config.update('jax_enable_x64', True) first (or set "
                         "JAX_ENABLE_X64=1)")
    x = x.astype(dtype)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"init_state: x must have shape (n, 3), got {x.shape}")
    if x.shape[0] == 0:
        raise ValueError("init_state: x has no particles; a scene needs at least one")
    if tool_q is None:
        tool_q = tool_spec.default_pose
    tool_q = jnp.asarray(tool_q, dtype)
    if tool_q.shape != (tool_spec.pose_dim,):
        raise ValueError(
            f"init_state: tool {tool_spec.name!r} needs a pose of shape ({tool_spec.pose_dim},), "
            f"got {tool_q.shape}"
        )
    if not isinstance(tool_q, jax.core.Tracer) and not bool(jnp.isfinite(tool_q).all()):
        # the step's error flags watch the particles and actions; a NaN pose would only
        # make the tool vanish from the contact
        raise ValueError(f"init_state: the {tool_spec.name} pose holds NaN or inf: "
                         f"{np.asarray(tool_q).tolist()}")
    n = x.shape[0]
    eye = jnp.broadcast_to(jnp.eye(3, dtype=dtype), (n, 3, 3))
    return SimState(
        x=x,
        v=jnp.zeros_like(x),
        F=eye,
        C=jnp.zeros((n, 3, 3), dtype),
        tool_q=tool_q,
        error=jnp.zeros((), jnp.uint8),
    )


def describe_error(error: int) -> list[str]:
    """Names of the flags set in an error bitmask."""
    return [msg for flag, msg in ERROR_NAMES.items() if int(error) & flag]


def check_state(state: SimState, *, allow: int = 0) -> None:
    """Raise SimulationError if any flag (other than those in `allow`) is set.

    Works on a single state or a batch (vmap) of states; the message lists every flag and,
    for a batch, which members are affected.
    """
    err = np.asarray(jax.device_get(state.error)).astype(np.uint8) & np.uint8(~allow & 0xFF)
    if not err.any():
        return
    if err.ndim == 0:
        raise SimulationError("simulation failed: " + "; ".join(describe_error(int(err))))
    bad = np.flatnonzero(err.reshape(-1))
    flags = int(np.bitwise_or.reduce(err.reshape(-1)))
    raise SimulationError(
        f"simulation failed in batch members {bad.tolist()}: " + "; ".join(describe_error(flags))
    )
