"""Static simulator settings.

A `SimConfig` is hashable and never traced: every field is a Python scalar or tuple, and
changing one recompiles. Units are those of the unit cube [0, 1]^3 (lengths), seconds
(time) and a density of 1 (mass = volume).

The defaults are DiffVL's: a 64^3 grid with dx = 1/64, dt = 1e-4 s, 20 substeps per env
step (one env step spans 2e-3 s), gravity (0, -30, 0), a 3-cell wall band and particles
clamped to [3 dx, (n_grid - 3) dx].

Quirk kept from PlasticineLab / DiffVL: the particle volume and mass are both (dx / 2)^2, a
2-D formula used in 3-D. It only scales the particle mass and the stress contribution by the
same factor, so the dynamics (which depend on stress / density) are those of density 1; it is
kept so that forces, momenta and the mass grid match the original's numbers.
"""

from __future__ import annotations

import math
import numbers

from flax import struct

# Sanity bounds, so that a typo in a task file is an error and not an allocation that
# never ends: the paper's grid is 64 and its substeps 20 (ANCHORS.md).
MAX_GRID = 512
MAX_SUBSTEPS = 10_000

# Fields added after task files and results were stored, with the value those were made
# with. A record of a config (a task's `sim`, a result's config and its key) leaves such a
# field out at that value, so every file and key made before it stays as it was; another
# value is recorded.
ADDED_FIELDS = {"contact": "window"}


@struct.dataclass
class SimConfig:
    """Static MLS-MPM settings; hashable, never traced. Changing one recompiles.

    Attributes:
        n_grid: grid nodes per axis; dx = 1 / n_grid.
        dt: substep length in seconds.
        substeps: substeps per env step (one env step lasts dt * substeps seconds).
        gravity: (3,) acceleration in unit-cube lengths / s^2.
        bound: wall band width in cells; grid velocity into a wall is zeroed in the band
            and particles are clamped to [bound dx, (n_grid - bound) dx].
        floor_friction: Coulomb coefficient of the floor (y = 0 wall band).
        softness: contact softness s; a node at SDF distance d feels a body with weight
            min(exp(-s d), 1).
        dtype: "float32" (default) or "float64" (needs jax x64 enabled).
        checkpoint: rematerialise each env step in the backward pass of `rollout`
            (memory grows with the env steps, not with the substeps).
        checkpoint_substeps: inside a rematerialised env step, also rematerialise each
            substep (one extra forward pass, but only one substep's intermediates are alive
            at a time in the backward pass; see benchmarks/bench_sim.py for the trade-off).
        contact: where the tool contact runs: "window" (default; every node of a static cube
            around each body) or "band" (only the nodes in each body's contact band, found
            anew each substep; the same physics up to float rounding, and cheaper for large
            bodies: benchmarks/bench_tools.py). Stored results were solved with "window",
            which a result's config therefore leaves out (`jaxvl.eval.run.sim_record`).
    """

    n_grid: int = struct.field(pytree_node=False, default=64)
    dt: float = struct.field(pytree_node=False, default=1e-4)
    substeps: int = struct.field(pytree_node=False, default=20)
    gravity: tuple = struct.field(pytree_node=False, default=(0.0, -30.0, 0.0))
    bound: int = struct.field(pytree_node=False, default=3)
    floor_friction: float = struct.field(pytree_node=False, default=0.9)
    softness: float = struct.field(pytree_node=False, default=666.0)
    dtype: str = struct.field(pytree_node=False, default="float32")
    checkpoint: bool = struct.field(pytree_node=False, default=True)
    checkpoint_substeps: bool = struct.field(pytree_node=False, default=True)
    contact: str = struct.field(pytree_node=False, default="window")

    def __post_init__(self):
        for name in ("n_grid", "substeps", "bound"):  # sizes of arrays and loops
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool):
                raise ValueError(f"SimConfig.{name} must be an int, got {v!r}")  # noqa: TRY004 - one error type for every bad field
        if self.n_grid < 2 * self.bound + 4:
            raise ValueError(f"SimConfig.n_grid={self.n_grid} is too small for bound={self.bound}")
        if self.n_grid > MAX_GRID:  # before anything allocates n_grid^3 nodes
            raise ValueError(f"SimConfig.n_grid={self.n_grid} is over {MAX_GRID} (a {MAX_GRID}^3 "
                             f"grid is {MAX_GRID ** 3 / 1e6:.0f} M nodes, per substep)")
        if not (self.bound >= 1):  # the floor and walls are the grid's outer `bound` cells
            raise ValueError(f"SimConfig.bound must be >= 1 (cells of floor and walls; 0 has "
                             f"none, and particles would fall off the grid), got {self.bound}")
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"SimConfig.dt must be > 0, got {self.dt}")
        if not (self.floor_friction >= 0 and math.isfinite(self.floor_friction)):
            raise ValueError(f"SimConfig.floor_friction must be >= 0 (Coulomb), got "
                             f"{self.floor_friction}")
        if not (self.softness > 0 and math.isfinite(self.softness)):
            raise ValueError(f"SimConfig.softness must be > 0 (the contact's sharpness), got "
                             f"{self.softness}")
        if not 1 <= self.substeps <= MAX_SUBSTEPS:
            raise ValueError(f"SimConfig.substeps must be in 1..{MAX_SUBSTEPS}, got "
                             f"{self.substeps}")
        if len(self.gravity) != 3 or not all(math.isfinite(g) for g in self.gravity):
            raise ValueError(f"SimConfig.gravity must have 3 finite components, got "
                             f"{self.gravity}")
        if self.contact not in ("window", "band"):
            raise ValueError(f"SimConfig.contact must be 'window' or 'band', got "
                             f"{self.contact!r}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"SimConfig.dtype must be 'float32' or 'float64', got {self.dtype!r}")

    @classmethod
    def reduced(cls, **changes) -> SimConfig:
        """The CPU-scale config: 32^3 grid, dt 2e-4, 10 substeps.

        One env step spans the same 2e-3 s as the default, and the elastic CFL number
        c dt / dx (c the P-wave speed) is the same as DiffVL's, since dt / dx is unchanged.
        Stable for every preset in `MATERIALS`: tests/test_sim_physics.py drops rubber, soft
        dough and the stiff iron preset (E 1e4) and checks shapes and error flags.
        Speed (benchmarks/bench_sim.py, 2-core shared CPU, float32): a 30-env-step rollout
        of 3000 particles with a pusher takes 0.72 s forward and 3.4 s forward+backward
        (compile 3.7 s / 6.5 s), i.e. ~1.2 M particle-substeps/s forward.
        """
        base = {"n_grid": 32, "dt": 2e-4, "substeps": 10}
        base.update(changes)
        return cls(**base)

    @property
    def dx(self) -> float:
        return 1.0 / self.n_grid

    @property
    def p_vol(self) -> float:
        """Particle volume (dx / 2)^2 (the PlasticineLab quirk, see the module docstring)."""
        return (0.5 * self.dx) ** 2

    @property
    def p_mass(self) -> float:
        """Particle mass, equal to the volume (density 1)."""
        return self.p_vol

    @property
    def env_dt(self) -> float:
        """Duration of one env step in seconds."""
        return self.dt * self.substeps

    @property
    def lower(self) -> float:
        """Lowest particle coordinate (the floor height for particles): bound * dx."""
        return self.bound * self.dx

    @property
    def upper(self) -> float:
        """Highest particle coordinate: (n_grid - bound) * dx."""
        return (self.n_grid - self.bound) * self.dx
