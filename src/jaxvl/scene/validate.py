"""Validity checks of a scene: inside the domain, no overlaps, stable at rest.

Each check returns a list of problems (plain sentences naming the object and the
numbers); an empty list means the scene passes. `validate` runs them together and,
with `strict=True`, raises one `SceneError` listing every problem.

- Domain: the simulator clamps particles to [bound dx, (n_grid - bound) dx] on every
  axis (the wall band of `bound` cells); a particle outside that box would be moved by
  the first substep, so the scene must lie inside it.
- Overlap: two objects that are not merged must not interpenetrate. Their closest
  particles must be farther apart than `min_frac` times the particle spacing (the
  smaller median nearest-neighbour distance of the two objects); within one object the
  builders keep particles at least half a spacing apart, so 0.5 is the default.
- Rest: a short simulation (`steps` env steps with the tool parked away from every
  object and zero actions) must not move any particle more than `tol` (default half a
  grid cell). An object floating in the air falls, an overlapping pair pushes apart.
"""

from __future__ import annotations

import numpy as np

from jaxvl.scene.core import Scene, SceneError


def domain_bounds(cfg=None) -> tuple[float, float]:
    """(lower, upper): the particle box of a `SimConfig` (default `SimConfig.reduced()`)."""
    cfg = _config(cfg)
    return float(cfg.lower), float(cfg.upper)


def _config(cfg):
    from jaxvl.sim.config import SimConfig

    if cfg is None:
        return SimConfig.reduced()
    if isinstance(cfg, dict):
        return SimConfig(**cfg)
    return cfg


def check_domain(scene: Scene, cfg=None) -> list[str]:
    """Problems for objects with particles outside the simulator's particle box."""
    lo, hi = domain_bounds(cfg)
    problems = []
    for o in scene.objects:
        if o.n == 0:
            problems.append(f"object {o.name!r} has no particles")
            continue
        bad = np.any((o.x < lo) | (o.x > hi), axis=1)
        if bad.any():
            mn, mx = o.x.min(axis=0), o.x.max(axis=0)
            problems.append(
                f"object {o.name!r}: {int(bad.sum())} of {o.n} particles lie outside the domain "
                f"[{lo:.4f}, {hi:.4f}]^3 (its bounding box is {np.round(mn, 4).tolist()} .. "
                f"{np.round(mx, 4).tolist()})"
            )
    return problems


def object_spacing(x: np.ndarray) -> float:
    """Median nearest-neighbour distance of a particle set (n >= 2)."""
    from scipy.spatial import cKDTree

    if x.shape[0] < 2:
        return float("inf")
    d, _ = cKDTree(x).query(x, k=2)
    return float(np.median(d[:, 1]))


def check_overlap(scene: Scene, min_frac: float = 0.5) -> list[str]:
    """Problems for pairs of objects whose particles come closer than min_frac spacing."""
    from scipy.spatial import cKDTree

    problems = []
    objs = [o for o in scene.objects if o.n > 0]
    trees = [cKDTree(o.x) for o in objs]
    spacings = [object_spacing(o.x) for o in objs]
    for i in range(len(objs)):
        for j in range(i + 1, len(objs)):
            limit = min_frac * min(spacings[i], spacings[j])
            if not np.isfinite(limit):
                limit = 0.0
            d, _ = trees[j].query(objs[i].x, k=1)
            dmin = float(d.min())
            if dmin <= limit:
                # How many particles of each are that close: how much of the pair is
                # concerned, a few at a touching surface or a good part of one object.
                e, _ = trees[i].query(objs[j].x, k=1)
                problems.append(
                    f"objects {objs[i].name!r} and {objs[j].name!r} overlap: closest particles "
                    f"{dmin:.4f} apart, need > {limit:.4f} ({min_frac} x spacing); "
                    f"{int((d <= limit).sum())} of {objs[i].n} and {int((e <= limit).sum())} "
                    f"of {objs[j].n} particles that close; merge them or move them apart"
                )
    return problems


def parked_tool_pose(spec, x: np.ndarray, cfg=None) -> np.ndarray:
    """A pose of `spec` whose bodies are as far from the particles x as the domain allows.

    Tries the default pose raised to the top of the domain, over a 3 x 3 set of (x, z)
    positions, and keeps the pose with the largest smallest body-to-particle distance.
    """
    import jax.numpy as jnp

    from jaxvl.sim.tools import tool_sdf

    _, hi = domain_bounds(cfg)
    base = np.asarray(spec.default_pose, np.float64)
    best, best_d = base, -np.inf
    pts = jnp.asarray(x, jnp.float32)
    for px in (0.2, 0.5, 0.8):
        for pz in (0.2, 0.5, 0.8):
            q = base.copy()
            offsets = [0] if spec.layout != "pair" else [0, 6]
            for k, off in enumerate(offsets):
                q[off : off + 3] = (px + 0.1 * k, hi - 0.1, pz)
            d = float(jnp.min(tool_sdf(spec, jnp.asarray(q, jnp.float32), pts))) if len(x) else 1.0
            if d > best_d:
                best, best_d = q, d
    return best.astype(np.float32)


def rest_displacement(
    scene: Scene, cfg=None, steps: int = 30, tool: str | None = None
) -> np.ndarray:
    """(n,) displacement of every particle after `steps` env steps at rest.

    The tool (`tool`, else the scene's tool, else "pusher") is parked away from the
    objects and gets zero actions, so only gravity, the floor and the objects act.
    """
    import jax.numpy as jnp

    from jaxvl.sim import get_tool, init_state, rollout

    cfg = _config(cfg)
    x0 = scene.positions()
    spec = get_tool(tool or scene.tool or "pusher")
    q = parked_tool_pose(spec, x0, cfg)
    state = init_state(jnp.asarray(x0), spec, jnp.asarray(q))
    actions = jnp.zeros((int(steps), spec.action_dim), jnp.float32)
    # forward only: rematerialisation changes speed, not values
    fwd = cfg.replace(checkpoint=False, checkpoint_substeps=False)
    final, _ = rollout(fwd, spec, scene.materials(), state, actions)
    return np.linalg.norm(np.asarray(final.x) - x0, axis=1)


def check_rest(
    scene: Scene, cfg=None, steps: int = 30, tol: float | None = None, tool: str | None = None
) -> list[str]:
    """Problems for objects that move more than `tol` (default dx / 2) when left alone."""
    cfg = _config(cfg)
    tol = 0.5 * cfg.dx if tol is None else float(tol)
    disp = rest_displacement(scene, cfg, steps, tool)
    problems = []
    ids = scene.object_ids()
    for i, o in enumerate(scene.objects):
        if o.n == 0:
            continue
        m = float(disp[ids == i].max())
        if not np.isfinite(m) or m > tol:
            problems.append(
                f"object {o.name!r} is not at rest: a particle moved {m:.4f} in {steps} env "
                f"steps (tolerance {tol:.4f}); is it floating or overlapping?"
            )
    return problems


def validate(
    scene: Scene,
    cfg=None,
    *,
    rest: bool = False,
    min_frac: float = 0.5,
    rest_steps: int = 30,
    rest_tol: float | None = None,
    strict: bool = False,
) -> list[str]:
    """Run the checks (domain, overlap, and with `rest=True` the rest simulation).

    Returns the list of problems; with `strict=True` raises SceneError if there is any.
    """
    if not isinstance(scene, Scene):
        raise SceneError(f"validate: expected a Scene, got {type(scene).__name__}")
    problems = check_domain(scene, cfg) + check_overlap(scene, min_frac)
    if rest and not problems:
        problems += check_rest(scene, cfg, rest_steps, rest_tol)
    if strict and problems:
        raise SceneError("invalid scene:\n- " + "\n- ".join(problems))
    return problems
