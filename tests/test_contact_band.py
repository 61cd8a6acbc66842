"""`SimConfig(contact="band")`: the tool contact on the acting nodes of each body's window
alone, against the contact on every node of the window (the default, "window")."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl import sim
from jaxvl.eval.run import sim_record
from jaxvl.geom.sdf import euler_to_matrix
from jaxvl.sim.contact import (
    _dilated_volume,
    band_capacity,
    collide_tool,
    sdf_and_normal,
    window_size,
)

# Every body of the presets, and the two kinds no preset uses.
BODIES = sorted({b for spec in sim.TOOLS.values() for b in spec.bodies}, key=repr) + [
    sim.BodySpec("sphere", (0.07,)), sim.BodySpec("cylinder", (0.05, 0.12))]


def _np_distance(kind, size, p):
    """Exact distance from body-frame points p (N, 3) to the body (0 inside), in NumPy."""
    if kind == "box":
        return np.linalg.norm(np.maximum(np.abs(p) - np.asarray(size), 0.0), axis=-1)
    if kind == "sphere":
        return np.maximum(np.linalg.norm(p, axis=-1) - size[0], 0.0)
    r, h = size
    if kind == "capsule":
        q = p.copy()
        q[:, 1] -= np.clip(p[:, 1], -h, h)
        return np.maximum(np.linalg.norm(q, axis=-1) - r, 0.0)
    radial = np.maximum(np.hypot(p[:, 0], p[:, 2]) - r, 0.0)  # cylinder
    return np.hypot(radial, np.maximum(np.abs(p[:, 1]) - h, 0.0))


@pytest.mark.parametrize("body", BODIES, ids=lambda b: f"{b.kind}{b.size}")
def test_the_grown_volume_is_the_monte_carlo_one(body):
    """The closed-form volume of the body grown by r, against the fraction of uniform
    points in its bounding box within r of it (NumPy distances). 4e5 points: the standard
    error of the fraction is under 0.2% of the box, so 2% is some ten standard errors; the
    cylinder's figure is that of its enclosing capsule, so it only bounds its volume."""
    r = 0.02
    ext = np.asarray(body.size if body.kind == "box" else
                     (body.size[0], body.size[-1] + (body.size[0] if body.kind == "capsule"
                                                     else 0.0), body.size[0])) + r
    if body.kind == "sphere":
        ext = np.full(3, body.size[0] + r)
    pts = np.random.default_rng(0).uniform(-1.0, 1.0, (400_000, 3)) * ext
    mc = np.mean(_np_distance(body.kind, body.size, pts) <= r) * np.prod(2.0 * ext)
    got = _dilated_volume(body, r)
    if body.kind == "cylinder":
        assert got >= mc
    else:
        assert got == pytest.approx(mc, rel=0.02)


def _acting_counts(body, n, softness, poses):
    """How many nodes of the body's window pass the contact's act test, per pose (the
    window placed as `collide_tool` places it, every node with mass)."""
    w = window_size(body, n)
    ii = jnp.stack(jnp.meshgrid(*[jnp.arange(w)] * 3, indexing="ij"), -1).reshape(-1, 3)

    @jax.jit
    def count(q):
        pos, rot = q[:3], euler_to_matrix(q[3:])
        corner = jnp.clip(jnp.floor(pos * n).astype(jnp.int32) - w // 2, 0, n - w)
        p = (ii + corner[None, :]).astype(jnp.float32) / n
        d, _ = sdf_and_normal(body, (p - pos[None, :]) @ rot)
        return jnp.sum((jnp.exp(-softness * jnp.maximum(d, 0.0)) > 0.1) | (d <= 0.0))

    return np.asarray(jax.vmap(count)(jnp.asarray(poses, jnp.float32)))


@pytest.mark.parametrize("n", [32, 64])
def test_no_pose_puts_more_nodes_in_the_band_than_its_capacity(n):
    """`band_capacity` is a bound, so the band contact never leaves an acting node out. 400
    random poses per body at 32^3 and 200 at 64^3 (any rotation, anywhere in the grid's
    inner part), at the default softness and at 40 (a band of 0.058, near two cells at 32^3). The bound is also not far
    over what the poses reach: they fill 0.32-0.86 of it (least for the small and thin
    bodies at 32^3, where the half-diagonal of a cell that the bound adds is most of the
    band), so 0.3 is asserted. For the large bodies it is far under the window's nodes,
    which is what makes the band cheaper."""
    rng = np.random.default_rng(n)
    m = 400 if n == 32 else 200
    poses = np.concatenate([rng.uniform(0.3, 0.7, (m, 3)),
                            rng.uniform(-np.pi, np.pi, (m, 3))], axis=1)
    for body in BODIES:
        for softness in (666.0, 40.0):
            cap = band_capacity(body, n, softness)
            counts = _acting_counts(body, n, softness, poses)
            assert counts.max() <= cap, (body, softness)
            assert counts.max() > 0.3 * cap, (body, softness, counts.max(), cap)
    plate = sim.get_tool("double_pushers").bodies[0]
    assert band_capacity(plate, n, 666.0) < window_size(plate, n) ** 3 / 10


@functools.cache
def _collide(name, contact):
    spec = sim.get_tool(name)
    return jax.jit(lambda q0, q1, v, has: collide_tool(spec, q0, q1, 666.0, 1e-4, v, has,
                                                        contact=contact))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(sim.TOOLS))
def test_band_contact_gives_the_windows_velocities(name):
    """The same rule on the same nodes: only the nodes the rule leaves alone are skipped.
    Random velocities, a random 90% of the nodes with mass, the tool at its preset pose
    and at a random turned one, moved within the substep. What differs is XLA's fusion of
    the two programs (rounding, up to a few float32 ulps of the body velocity, which
    (moved - p) / dt with dt 1e-4 makes ~1e-3 of a node's 1-sized velocity); a node the
    band missed would differ by its whole contact change, O(1)."""
    n = 32
    spec = sim.get_tool(name)
    rng = np.random.default_rng(3)
    v = jnp.asarray(rng.normal(size=(n, n, n, 3)), jnp.float32)
    has = jnp.asarray(rng.uniform(size=(n, n, n)) < 0.9)
    turned = np.array(spec.default_pose, np.float32)
    for k in range(0, spec.pose_dim - 2, 6):  # each body's position and angles
        turned[k:k + 3] += rng.uniform(-0.1, 0.1, 3)
        turned[k + 3:k + 6] += rng.uniform(-0.6, 0.6, 3)
    for q in (np.array(spec.default_pose, np.float32), turned):
        q0 = jnp.asarray(q) + 0.00123  # off the lattice, as in test_sim_core's window test
        q1 = q0 + 0.002
        win = np.asarray(_collide(name, "window")(q0, q1, v, has))
        band = np.asarray(_collide(name, "band")(q0, q1, v, has))
        changed = np.abs(win - np.asarray(v)).max(-1) > 0
        assert changed.sum() > 10, name  # the body is among nodes with mass
        np.testing.assert_allclose(band, win, rtol=1e-4, atol=3e-3, err_msg=name)
        assert np.abs(band - win).max() < 1e-2


@pytest.mark.slow
@pytest.mark.parametrize("name", ["double_pushers"])  # two bodies, the most the band saves
def test_a_band_rollout_and_its_gradient_are_the_windows(name):
    """A 6-env-step rollout pressing a dough block (60 substeps), its final positions and
    the gradient of a weighted sum of them with respect to the actions. The forward pass
    differs from the window's by rounding only (above); over 60 substeps that grows to
    ~1e-6 of positions that are O(0.5), and the gradient's relative difference, measured
    2e-6 to 6e-5 over 20 env steps, is bounded at 1e-3."""
    cfg = {m: sim.SimConfig(n_grid=32, dt=2e-4, substeps=10, contact=m)
           for m in ("window", "band")}
    spec = sim.get_tool(name)
    rng = np.random.default_rng(0)
    x = (np.array([0.4, 0.1, 0.4]) + rng.uniform(0, 1, (300, 3)) * [0.2, 0.1, 0.2]
         ).astype(np.float32)
    q = np.array(spec.default_pose, np.float32)
    if spec.layout == "pair":
        q[[0, 1, 2, 6, 7, 8]] = [0.38, 0.15, 0.5, 0.62, 0.15, 0.5]
    elif spec.layout == "gripper":
        q[:3], q[6] = (0.5, 0.15, 0.5), 0.26
    else:
        q[:3] = (0.5, 0.2 + spec.bodies[0].size[1] - 0.002, 0.5)
    mat = sim.Materials.uniform(len(x), "dough")
    st = sim.init_state(x, spec, q)
    w = jnp.asarray(rng.normal(size=x.shape), jnp.float32)
    a = jnp.asarray(0.3 * rng.uniform(-1, 1, (6, spec.action_dim)), jnp.float32)
    got = {}
    for m, c in cfg.items():
        def loss(a, c=c):
            final, _ = sim.rollout(c, spec, mat, st, a)
            return jnp.sum(final.x * w), final.x
        (_, xf), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(a)
        got[m] = np.asarray(xf), np.asarray(g)
    assert np.abs(got["window"][0] - x).max() > 1e-3  # the tool moved the dough
    np.testing.assert_allclose(got["band"][0], got["window"][0], atol=1e-5)
    gw = got["window"][1]
    assert np.abs(gw).max() > 0
    assert np.abs(got["band"][1] - gw).max() <= 1e-3 * np.abs(gw).max()


def test_the_contact_setting_is_checked_and_kept_out_of_stored_keys():
    """"window" is what every stored result was solved with, so a config at it records
    no `contact` (their keys stay); "band" is recorded and keys results of its own."""
    with pytest.raises(ValueError, match="SimConfig.contact must be 'window' or 'band'"):
        sim.SimConfig(contact="sparse")
    with pytest.raises(ValueError, match="contact 'sparse' is unknown"):
        collide_tool(sim.get_tool("pusher"), jnp.zeros(6), jnp.zeros(6), 666.0, 1e-4,
                     jnp.zeros((8, 8, 8, 3)), contact="sparse")
    plain = sim_record(sim.SimConfig.reduced())
    assert "contact" not in plain
    assert sim_record(sim.SimConfig.reduced(contact="band")) == {**plain, "contact": "band"}


def test_the_band_capacity_formula_at_a_known_case():
    """A 0.1-sided cube at 1/32 cells and softness 666: grown by ln(10)/666 + 0.876 dx."""
    body = sim.BodySpec("box", (0.05, 0.05, 0.05))
    r = math.log(10.0) / 666.0 + 0.876 / 32
    want = 0.1**3 + 6 * 0.1**2 * r + 3 * math.pi * 0.1 * r**2 + 4 / 3 * math.pi * r**3
    assert band_capacity(body, 32, 666.0) == math.ceil(want * 32**3)


def test_band_contact_vmaps_over_poses():
    """The band has a static size (the capacity), so the contact vmaps as the window's does
    (the solver's several starts vmap whole rollouts): a batch of three board poses gives,
    pose by pose, what each gives alone, and each moves some nodes. Same program batched or
    not, up to the batching's own fusion: the tolerance of the window test above."""
    n = 24
    spec = sim.get_tool("board")
    rng = np.random.default_rng(7)
    v = jnp.asarray(rng.normal(size=(n, n, n, 3)), jnp.float32)
    has = jnp.asarray(rng.uniform(size=(n, n, n)) < 0.7)
    q0 = jnp.asarray([[0.5, 0.3, 0.5, 0.0, 0.0, 0.0], [0.4, 0.2, 0.6, 0.3, 0.0, 0.2],
                      [0.6, 0.5, 0.45, 0.0, 1.0, 0.0]], jnp.float32) + 0.00123
    q1 = q0 + 0.002

    def one(a, b):
        return collide_tool(spec, a, b, 666.0, 1e-4, v, has, contact="band")

    batched = np.asarray(jax.jit(jax.vmap(one))(q0, q1))
    for i in range(len(q0)):
        alone = np.asarray(jax.jit(one)(q0[i], q1[i]))
        assert (np.abs(alone - np.asarray(v)).max(-1) > 0).sum() > 10
        np.testing.assert_allclose(batched[i], alone, rtol=1e-4, atol=3e-3)
