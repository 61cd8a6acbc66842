"""jaxvl.sim kernels: SVD, tools, config, materials, transfers, error flags."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxvl import sim


# ---------------------------------------------------------------- SVD
def test_svd_matches_numpy():
    rng = np.random.default_rng(0)
    F = np.concatenate(
        [
            rng.normal(size=(500, 3, 3)),
            np.eye(3) + 0.01 * rng.normal(size=(200, 3, 3)),
            np.broadcast_to(np.eye(3), (4, 3, 3)),
            np.diag([2.0, 1.0, 1.0])[None],  # repeated pair
            np.diag([1.0, 1.0, -1.0])[None],  # reflection
        ]
    ).astype(np.float32)
    U, s, V = jax.jit(sim.svd3)(jnp.asarray(F))
    U, s, V = map(np.asarray, (U, s, V))
    rec = np.einsum("nij,nj,nkj->nik", U, s, V)
    # float32 Jacobi: a few ulps of |F| ~ 1-5.
    np.testing.assert_allclose(rec, F, atol=2e-5)
    np.testing.assert_allclose(np.linalg.det(U), 1.0, atol=2e-5)
    np.testing.assert_allclose(np.linalg.det(V), 1.0, atol=2e-5)
    np.testing.assert_allclose(np.abs(s), np.linalg.svd(F, compute_uv=False), atol=2e-5)
    # Negative determinant shows up as a negative last singular value.
    assert np.all(np.sign(s[:, 2]) == np.sign(np.linalg.det(F)))


def test_svd_grad_finite_at_identity_and_matches_fd():
    def rot_and_log(F):
        U, s, V = sim.svd3(F)
        R = U @ jnp.swapaxes(V, -1, -2)
        return jnp.sum(R * jnp.arange(9.0).reshape(3, 3)) + jnp.sum(jnp.log(jnp.abs(s)) ** 2)

    rot_and_log = jax.jit(rot_and_log)  # op by op its Jacobi sweeps compile for seconds
    g = jax.grad(rot_and_log)(jnp.eye(3))
    assert np.all(np.isfinite(np.asarray(g)))
    # d/dF of tr(W^T polar(F)) at F = I is the skew part of W (known in closed form).
    W = np.arange(9.0).reshape(3, 3)
    np.testing.assert_allclose(g, 0.5 * (W - W.T), atol=1e-5)  # float32 round-off
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        F = jnp.asarray(rng.normal(size=(3, 3)) + 2 * np.eye(3))
        # distinct singular values: the clamp is inactive and the VJP must be exact.
        check_grads(rot_and_log, (F,), order=1, modes=("rev",), atol=1e-6, rtol=1e-6)


# ---------------------------------------------------------------- config, materials
def test_config_defaults_and_reduced():
    c = sim.SimConfig()
    assert (c.n_grid, c.dt, c.substeps, c.bound) == (64, 1e-4, 20, 3)
    assert c.gravity == (0.0, -30.0, 0.0) and c.floor_friction == 0.9 and c.softness == 666.0
    assert c.p_vol == c.p_mass == (0.5 / 64) ** 2
    assert c.lower == 3 / 64 and c.upper == 61 / 64
    r = sim.SimConfig.reduced()
    assert r.n_grid == 32 and np.isclose(r.env_dt, c.env_dt)
    assert hash(r) != hash(c) and hash(r) == hash(sim.SimConfig.reduced())
    with pytest.raises(ValueError, match="dtype"):
        sim.SimConfig(dtype="float16")
    # physics no simulation can mean: refused when made (a task.json with them loaded)
    for field, bad, says in (("bound", 0, "bound must be >= 1"), ("dt", float("inf"), "dt"),
                             ("floor_friction", -1.0, "floor_friction must be >= 0"),
                             ("softness", -5.0, "softness must be > 0"),
                             ("softness", float("nan"), "softness must be > 0"),
                             ("gravity", (0.0, float("nan"), 0.0), "gravity must have 3 finite")):
        with pytest.raises(ValueError, match=f"SimConfig.{says}"):
            sim.SimConfig(**{field: bad})


def test_materials():
    assert set(sim.MATERIALS) == {"dough", "rubber", "fiber", "iron"}
    d = sim.MATERIALS["dough"]
    assert (d.E, d.nu, d.yield_stress) == (5000.0, 0.2, 50.0)
    m = sim.materials_from_names(["dough", "iron", "dough"])
    np.testing.assert_allclose(m.yield_stress, [50.0, 1000.0, 50.0])
    u = sim.Materials.uniform(4, "rubber")
    assert u.E.shape == (4,)
    with pytest.raises(ValueError, match="expected one of"):
        sim.materials_from_names(["clay"])


# ---------------------------------------------------------------- tools
def test_get_tool_names():
    assert sim.get_tool("rolling pin").name == "rolling_pin"
    assert sim.get_tool("double pushers").pose_dim == 12
    for name, spec in sim.TOOLS.items():
        assert sim.get_tool(name) is spec
        assert len(spec.default_pose) == spec.pose_dim and len(spec.action_scale) == spec.action_dim
    with pytest.raises(ValueError, match="knif.*expected one of"):
        sim.get_tool("knif")


def test_gripper_poses_and_sdf():
    g = sim.get_tool("gripper")
    q = jnp.asarray([0.5, 0.4, 0.5, 0.0, 0.0, np.pi / 2, 0.2])
    pos, _rot = sim.tool_body_poses(g, q)
    # yaw by 90 degrees turns the local x axis onto world y: fingers at y = 0.4 -+ 0.1.
    np.testing.assert_allclose(pos, [[0.5, 0.3, 0.5], [0.5, 0.5, 0.5]], atol=1e-6)
    pts = jnp.asarray([[0.5, 0.3, 0.5], [0.5, 0.4, 0.5], [0.5, 0.3, 0.6]])
    d = np.asarray(sim.tool_sdf(g, q, pts))
    assert d.shape == (2, 3)
    # centre of finger 0: depth = smallest half extent (0.03); the midpoint lies 0.1 - 0.03
    # from finger 0 along world y (its rotated x half extent is 0.03); 0.1 off in z: 0.07.
    np.testing.assert_allclose(d[0], [-0.03, 0.07, 0.07], atol=1e-6)
    q2 = sim.apply_action(g, q, jnp.asarray([1, 0, 0, 0, 0, 0, -1.0]))
    np.testing.assert_allclose(q2, q + jnp.asarray([0.015, 0, 0, 0, 0, 0, -0.015]), atol=1e-7)


def test_gripper_gap_stops_where_fingers_touch():
    g = sim.get_tool("gripper")
    # The fingers are 0.06 wide along the closing axis: they touch at a gap of 0.06.
    assert g.min_gap == pytest.approx(0.06)
    assert sim.get_tool("knife").min_gap is None
    q = jnp.asarray([0.5, 0.3, 0.5, 0.0, 0.0, 0.0, 0.08])
    close = jnp.asarray([0, 0, 0, 0, 0, 0, -1.0])
    q1 = sim.apply_action(g, q, close)  # 0.08 - 0.015 = 0.065: above the stop, unchanged
    np.testing.assert_allclose(q1[6], 0.065, atol=1e-7)
    q2 = sim.apply_action(g, q1, close)  # 0.05 would overlap: held at 0.06
    np.testing.assert_allclose(q2[6], 0.06, atol=1e-7)
    # Held closed, the two finger boxes do not overlap: no point is inside both.
    pts = jnp.stack(jnp.meshgrid(*[jnp.linspace(0.4, 0.6, 41)] * 3, indexing="ij"), -1)
    d = sim.tool_sdf(g, q2, pts.reshape(-1, 3))
    assert float(jnp.min(jnp.maximum(d[0], d[1]))) >= -1e-6
    # At the stop the gap's gradient is zero (a hard stop); above it the action moves it.
    grad = jax.grad(lambda a: sim.apply_action(g, q1, a)[6])(close)
    assert float(grad[6]) == 0.0
    grad = jax.grad(lambda a: sim.apply_action(g, q, a)[6])(close)
    assert float(grad[6]) == pytest.approx(0.015)


def test_rolling_pin_and_pair():
    rp = sim.get_tool("rolling_pin")
    q = jnp.asarray(rp.default_pose)
    # default pin lies along world x: a point 0.14 along x from the centre is 0.03 inside.
    d = sim.tool_sdf(rp, q, jnp.asarray([[0.64, 0.3, 0.5], [0.5, 0.4, 0.5]]))
    np.testing.assert_allclose(d[0], [-0.03, 0.07], atol=1e-6)
    dp = sim.get_tool("double_pushers")
    pos, _ = sim.tool_body_poses(dp, jnp.asarray(dp.default_pose))
    np.testing.assert_allclose(pos[:, 0], [0.3, 0.7], atol=1e-7)


# ---------------------------------------------------------------- transfers
def _cfg16(**kw):
    base = {"n_grid": 16, "dt": 2e-4, "substeps": 4}
    base.update(kw)
    return sim.SimConfig(**base)


def test_p2g_conserves_mass_and_momentum():
    cfg = _cfg16()
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.uniform(cfg.lower, cfg.upper, size=(300, 3)), jnp.float32)
    v = jnp.asarray(rng.normal(size=(300, 3)), jnp.float32)
    affine = jnp.asarray(rng.normal(size=(300, 3, 3)), jnp.float32) * 1e-3
    idx, w, fx = sim.stencil(cfg, x)
    grid = sim.p2g(cfg, idx, w, fx, v, affine)
    # B-spline weights sum to 1, so mass is exact up to float32 summation (~1e-6 rel).
    np.testing.assert_allclose(grid[:, 3].sum(), 300 * cfg.p_mass, rtol=1e-5)
    # The affine term integrates to 0 over the stencil (sum_k w_k (x_k - x_p) = 0).
    np.testing.assert_allclose(grid[:, :3].sum(0), cfg.p_mass * v.sum(0), rtol=1e-4, atol=1e-8)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)


def test_momentum_conserved_without_gravity_walls_tools():
    cfg = _cfg16(gravity=(0.0, 0.0, 0.0))
    rng = np.random.default_rng(1)
    n = 200
    x = rng.uniform(0.4, 0.6, size=(n, 3))
    spec = sim.get_tool("pusher")
    far = (0.5, 5.0, 0.5, 0.0, 0.0, 0.0)  # tool outside the domain: no contact
    st = sim.init_state(x, spec, far).replace(
        v=jnp.asarray(rng.normal(scale=0.3, size=(n, 3)), jnp.float32),
        F=jnp.asarray(np.eye(3) + 0.05 * rng.normal(size=(n, 3, 3)), jnp.float32),
    )
    mat = sim.Materials.uniform(n, "dough")
    p0 = np.asarray(st.v).sum(0)
    out = jax.jit(lambda s: sim.step(cfg, spec, mat, s, jnp.zeros(6)))(st)
    # Stress is active (F was perturbed) but internal forces cancel; float32 sums of ~200
    # terms of size 0.3: ~1e-5 absolute.
    assert np.abs(np.asarray(out.v) - np.asarray(st.v)).max() > 1e-3
    np.testing.assert_allclose(np.asarray(out.v).sum(0), p0, atol=2e-4)
    assert np.abs(np.asarray(out.x) - x).max() < 0.1  # stayed away from the walls


# ---------------------------------------------------------------- errors
def test_error_flag_on_nan_and_check_state():
    cfg = _cfg16()
    spec = sim.get_tool("pusher")
    rng = np.random.default_rng(2)
    x = rng.uniform(0.4, 0.6, size=(50, 3)).astype(np.float32)
    mat = sim.Materials.uniform(50, "dough")
    f = jax.jit(lambda s: sim.step(cfg, spec, mat, s, jnp.zeros(6)))
    good = f(sim.init_state(x, spec, (0.5, 5.0, 0.5, 0, 0, 0)))
    sim.check_state(good)
    x[3, 1] = np.nan
    bad = f(sim.init_state(x, spec, (0.5, 5.0, 0.5, 0, 0, 0)))
    assert int(bad.error) & sim.ERROR_NAN
    with pytest.raises(sim.SimulationError, match="NaN"):
        sim.check_state(bad)
    # A velocity of 1000 moves a particle by 3 cells per substep: CFL and domain flags.
    x[3, 1] = 0.5
    fast = sim.init_state(x, spec, (0.5, 5.0, 0.5, 0, 0, 0))
    fast = fast.replace(v=fast.v.at[:, 0].set(1000.0), C=fast.C)
    out = f(fast)
    assert int(out.error) & sim.ERROR_OUT_OF_DOMAIN
    with pytest.raises(sim.SimulationError, match="domain"):
        sim.check_state(out)
    sim.check_state(out, allow=sim.ERROR_OUT_OF_DOMAIN | sim.ERROR_CFL)


def test_bad_inputs_are_named():
    cfg = _cfg16()
    spec = sim.get_tool("gripper")
    st = sim.init_state(np.full((5, 3), 0.5), spec)
    with pytest.raises(ValueError, match="actions of shape"):
        sim.step(cfg, spec, sim.Materials.uniform(5), st, jnp.zeros(6))
    with pytest.raises(ValueError, match="materials"):
        sim.step(cfg, spec, sim.Materials.uniform(4), st, jnp.zeros(7))
    with pytest.raises(ValueError, match="pose of shape"):
        sim.init_state(np.full((5, 3), 0.5), spec, np.zeros(6))
    # every material field's length, not only E's
    nu_short = sim.Materials.uniform(5).replace(nu=jnp.full(4, 0.2))
    with pytest.raises(ValueError, match=r"materials.nu has shape \(4,\), expected \(5,\)"):
        sim.step(cfg, spec, nu_short, st, jnp.zeros(7))
    # a state made for another tool (a 6-D pusher pose stepped with the 7-D gripper)
    pushed = sim.init_state(np.full((5, 3), 0.5), sim.get_tool("pusher"))
    with pytest.raises(ValueError, match="made for another tool"):
        sim.step(cfg, spec, sim.Materials.uniform(5), pushed, jnp.zeros(7))
    # a NaN pose would only make the tool vanish from the contact; no particles at all
    with pytest.raises(ValueError, match="pose holds NaN or inf"):
        sim.init_state(np.full((5, 3), 0.5), spec, np.full(7, np.nan))
    with pytest.raises(ValueError, match="x has no particles"):
        sim.init_state(np.zeros((0, 3)), spec)
    # sizes must be ints; float64 needs JAX's 64-bit mode, which is said, not ignored
    with pytest.raises(ValueError, match="SimConfig.n_grid must be an int, got 32.0"):
        sim.SimConfig.reduced(n_grid=32.0)
    with jax.enable_x64(False), pytest.raises(ValueError, match="jax_enable_x64"):
        sim.init_state(np.full((5, 3), 0.5), spec, dtype="float64")
    with jax.enable_x64(True):  # float64 materials would change a float32 state's carry
        st32 = sim.init_state(np.full((5, 3), 0.5, np.float32), spec)
        with pytest.raises(ValueError, match="materials.E is float64 but the state is float32"):
            sim.step(cfg, spec, sim.Materials.uniform(5, dtype=jnp.float64), st32, jnp.zeros(7))


def test_contact_sdf_and_normal_match_geom_autodiff():
    from jaxvl.sim.contact import sdf_and_normal
    from jaxvl.sim.tools import body_sdf_local

    rng = np.random.default_rng(4)
    p = jnp.asarray(rng.uniform(-0.3, 0.3, size=(400, 3)), jnp.float32)
    for body in (
        sim.BodySpec("box", (0.05, 0.1, 0.2)),
        sim.BodySpec("capsule", (0.03, 0.15)),
        sim.BodySpec("sphere", (0.1,)),
        sim.BodySpec("cylinder", (0.08, 0.1)),
    ):
        d, n = jax.jit(sdf_and_normal, static_argnums=0)(body, p)
        ref_d, ref_g = jax.jit(jax.vmap(jax.value_and_grad(
            lambda x, b=body: body_sdf_local(b, x))))(p)
        np.testing.assert_allclose(d, ref_d, atol=1e-6, err_msg=body.kind)  # float32 ulps
        ref_n = ref_g / np.linalg.norm(ref_g, axis=-1, keepdims=True)
        np.testing.assert_allclose(n, ref_n, atol=1e-5, err_msg=body.kind)


@pytest.mark.slow
def test_windowed_contact_equals_contact_on_every_node():
    """The window of nodes each body's contact is evaluated on covers every node the body
    can reach. At the task set's CPU grid (32): at 24, a window 4 nodes too small lost no
    node only because the lattice missed the gripper's edge."""
    from jaxvl.sim.contact import collide_body, collide_tool

    n = 32

    rng = np.random.default_rng(5)
    v = jnp.asarray(rng.normal(size=(n, n, n, 3)), jnp.float32)
    ii = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    p = jnp.asarray(ii / n, jnp.float32)

    # Both evaluations jitted, once per tool (op by op they compiled some 20 s of kernels).
    @functools.partial(jax.jit, static_argnums=0)
    def windowed(name, q0, q1):
        return collide_tool(sim.get_tool(name), q0, q1, 666.0, 1e-4, v)

    @functools.partial(jax.jit, static_argnums=0)
    def every_node(name, q0, q1):
        spec = sim.get_tool(name)
        pos0, rot0 = sim.tool_body_poses(spec, q0)
        pos1, rot1 = sim.tool_body_poses(spec, q1)
        ref = v.reshape(-1, 3)
        for b, body in enumerate(spec.bodies):
            ref = collide_body(
                body, pos0[b], rot0[b], pos1[b], rot1[b], spec.friction, 666.0, 1e-4, p, ref
            )
        return ref

    for name, q in [
        ("gripper", [0.5, 0.3, 0.5, 0.3, 0.2, 0.1, 0.2]),
        ("gripper", [0.1, 0.9, 0.05, 0.0, 0.0, 0.0, 0.4]),  # window clamped at the walls
        ("gripper", list(sim.get_tool("gripper").default_pose)),
        ("knife", list(sim.get_tool("knife").default_pose)),
        ("double_pushers", [0.3, 0.3, 0.5, 0.1, 0.0, 0.0, 0.7, 0.3, 0.5, 0.0, 0.0, 0.0]),
        ("rolling_pin", [0.5, 0.2, 0.5, 0.0, 0.0, 1.5]),
    ]:
        # Off-lattice poses: on the lattice, nodes sit exactly on the box's face-tie planes,
        # where the two evaluations may round to different faces.
        q0 = jnp.asarray(q, jnp.float32) + 0.00123
        q1 = q0 + 0.002
        got = windowed(name, q0, q1)
        ref = every_node(name, q0, q1)
        changed = np.abs(np.asarray(ref) - np.asarray(v).reshape(-1, 3)).max(-1) > 0
        assert changed.sum() > 10, name  # the scene has contact
        # Same arithmetic on the same nodes, but node positions are formed differently
        # (i / n in float32 vs float64 rounded): ~1e-7 in p becomes ~1e-3 in the body
        # velocity (moved - p) / dt with dt = 1e-4.
        np.testing.assert_allclose(got.reshape(-1, 3), ref, rtol=1e-4, atol=3e-3, err_msg=name)


def test_the_cfl_flag_is_set_just_above_the_bound_and_not_just_below():
    """|v| dt > dx sets ERROR_CFL (a warning of the solver's, not an error). A uniform
    velocity with F = I and C = 0 carries no stress and comes back from the grid as it
    went in (B-spline weights sum to 1), so the particles' speed is the one set here."""
    cfg = _cfg16(substeps=1, gravity=(0.0, 0.0, 0.0))
    spec = sim.get_tool("pusher")
    rng = np.random.default_rng(4)
    x = rng.uniform(0.45, 0.55, size=(200, 3)).astype(np.float32)
    mat = sim.Materials.uniform(200, "dough")
    f = jax.jit(lambda s: sim.step(cfg, spec, mat, s, jnp.zeros(6)))
    for factor, flagged in ((0.9, False), (1.1, True)):
        st = sim.init_state(x, spec, (0.5, 5.0, 0.5, 0, 0, 0))
        st = st.replace(v=st.v.at[:, 0].set(factor * cfg.dx / cfg.dt))
        out = f(st)
        np.testing.assert_allclose(np.asarray(out.v[:, 0]), factor * cfg.dx / cfg.dt,
                                   rtol=1e-4)  # float32 round-off of a 280 m/s velocity
        assert bool(int(out.error) & sim.ERROR_CFL) == flagged, factor
        assert not int(out.error) & (sim.ERROR_NAN | sim.ERROR_OUT_OF_DOMAIN)
