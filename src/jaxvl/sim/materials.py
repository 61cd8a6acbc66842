"""Per-particle material parameters and the named presets.

Elasticity is fixed-corotated with Young's modulus E and Poisson ratio nu (Lame parameters
mu = E / (2 (1 + nu)), lambda = E nu / ((1 + nu) (1 - 2 nu))); plasticity is von Mises on the
log singular values with a yield stress (the deviatoric log-strain is projected back to a
radius of yield_stress / (2 mu)). Units: stress over density, with density 1.

The presets are the GUI materials of the DiffVL paper. Only dough is given by the original
code (E 5000, nu 0.2, yield 50, the default of every object); the others are chosen here to
span the same range the original's tasks used (yield 2 for cutting, which the task set's cut
tasks raise to 5 per object; 1000 for near-rigid), and
every E is kept inside the explicit stability bound of both `SimConfig()` and
`SimConfig.reduced()` (P-wave CFL number c dt / dx <= 0.7, c = sqrt((lambda + 2 mu) / rho)):

| preset | E     | nu   | yield  | behaviour                                                    |
|--------|-------|------|--------|--------------------------------------------------------------|
| dough  | 5000  | 0.2  | 50     | DiffVL default: plastic, keeps a new shape                   |
| rubber | 5000  | 0.3  | 1e4    | elastic: yield strain ~2.6 in log space is never reached    |
| fiber  | 5000  | 0.25 | 200    | between dough and rubber: springs back from small bends     |
| iron   | 10000 | 0.2  | 1000   | near rigid: twice as stiff, yield like the original's rigid |
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class MaterialPreset:
    """A named material: Young's modulus E, Poisson ratio nu, yield stress (all static)."""

    E: float = struct.field(pytree_node=False)
    nu: float = struct.field(pytree_node=False)
    yield_stress: float = struct.field(pytree_node=False)


MATERIALS: dict[str, MaterialPreset] = {
    "dough": MaterialPreset(E=5000.0, nu=0.2, yield_stress=50.0),
    "rubber": MaterialPreset(E=5000.0, nu=0.3, yield_stress=1.0e4),
    "fiber": MaterialPreset(E=5000.0, nu=0.25, yield_stress=200.0),
    "iron": MaterialPreset(E=10000.0, nu=0.2, yield_stress=1000.0),
}


def get_material(name: str) -> MaterialPreset:
    """The preset called `name`; unknown names raise ValueError listing the presets."""
    if name not in MATERIALS:
        raise ValueError(f"material {name!r} is unknown; expected one of {sorted(MATERIALS)}")
    return MATERIALS[name]


@struct.dataclass
class Materials:
    """Per-particle material parameters (differentiable).

    Attributes:
        E: (n,) Young's modulus.
        nu: (n,) Poisson ratio in [0, 0.5).
        yield_stress: (n,) von Mises yield stress.
    """

    E: jax.Array
    nu: jax.Array
    yield_stress: jax.Array

    @classmethod
    def uniform(cls, n: int, preset: str | MaterialPreset = "dough", dtype=jnp.float32):
        """n particles of one material (a preset name or a `MaterialPreset`)."""
        p = get_material(preset) if isinstance(preset, str) else preset
        full = lambda v: jnp.full((n,), v, dtype=dtype)
        return cls(E=full(p.E), nu=full(p.nu), yield_stress=full(p.yield_stress))

    def lame(self) -> tuple[jax.Array, jax.Array]:
        """(mu, lambda): (n,) Lame parameters."""
        mu = self.E / (2.0 * (1.0 + self.nu))
        lam = self.E * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))
        return mu, lam

    @property
    def n(self) -> int:
        return int(self.E.shape[-1])


def materials_from_names(names_per_particle: Sequence[str], dtype=jnp.float32) -> Materials:
    """Materials from one preset name per particle (e.g. from `Scene`)."""
    names = list(names_per_particle)
    presets = [get_material(nm) for nm in names]
    return Materials(
        E=jnp.asarray([p.E for p in presets], dtype=dtype),
        nu=jnp.asarray([p.nu for p in presets], dtype=dtype),
        yield_stress=jnp.asarray([p.yield_stress for p in presets], dtype=dtype),
    )
