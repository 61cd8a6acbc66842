"""jaxvl.sim gradients and transformations: check_grads, long rollouts, vmap, no retrace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxvl import sim

H16 = 1 / 32  # particle spacing dx / 2 on a 16^3 grid


def _block(lo, counts, h):
    axes = [lo_d + h / 2 + h * np.arange(c) for lo_d, c in zip(lo, counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _tiny_scene(dtype):
    cfg = sim.SimConfig(n_grid=16, dt=2e-4, substeps=3, dtype=jnp.dtype(dtype).name)
    spec = sim.get_tool("pusher")
    x = _block((0.4, cfg.lower + 0.01, 0.4), (4, 4, 4), H16)
    # Pusher overlapping the block's left side and moving into it, slightly turned.
    q = (0.4 - 0.02, cfg.lower + 0.07, 0.46, 0.05, 0.1, 0.02)
    st = sim.init_state(x, spec, q, dtype=dtype)
    st = st.replace(v=st.v.at[:, 1].set(-0.5))  # falling onto the floor too
    return cfg, spec, st


@pytest.mark.slow
def test_check_grads_wrt_actions_and_E_float64():
    with jax.enable_x64(True):
        cfg, spec, st = _tiny_scene(jnp.float64)
        n = st.n
        w = jnp.asarray(np.random.default_rng(0).normal(size=(n, 3)))
        yield_stress = jnp.full((n,), 1e4)  # elastic: no plastic kink inside the FD stencil

        def loss(actions, E):
            mat = sim.Materials(
                E=E * jnp.ones(n), nu=jnp.full((n,), 0.2), yield_stress=yield_stress
            )
            final, traj = sim.rollout(cfg, spec, mat, st, actions)
            return jnp.sum(traj.x[-1] * w) + jnp.sum(final.v * w) * 1e-2

        acts = jnp.asarray([[1.0, -0.3, 0.2, 0.1, 0.0, -0.2], [0.8, 0.1, 0.0, 0.0, 0.3, 0.0]])
        f = jax.jit(lambda a, e: loss(a, e * 1000.0))  # E = 5000 at e = 5 (O(1) input)
        # The scene is not trivial: the loss reacts to both inputs (FD, no extra compile).
        base = float(f(acts, 5.0))
        assert abs(float(f(acts.at[0, 0].add(1e-3), 5.0)) - base) > 1e-7
        assert abs(float(f(acts, 5.001)) - base) > 1e-9
        # float64, FD step 1e-6 on O(1) inputs: truncation ~1e-12, round-off ~1e-10; the rest
        # is the FD of a piecewise-smooth function (contact switches), kept away here.
        check_grads(f, (acts, 5.0), order=1, modes=("rev",), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.slow
def test_check_grads_through_the_plastic_return_mapping_float64():
    """The elastic check above never yields. Here every particle starts deformed well past
    its yield surface (log-strain deviator ~0.1 against ys / 2 mu ~ 0.005), so the return
    mapping's plastic branch is taken by all of them, away from its kink, for one substep
    (after it they sit on the surface, where a finite difference would straddle the kink).
    Gradients with respect to E, the yield stress and the actions against FD."""
    with jax.enable_x64(True):
        cfg, spec, st = _tiny_scene(jnp.float64)
        cfg = cfg.replace(substeps=1)
        n = st.n
        rng = np.random.default_rng(1)
        st = st.replace(F=jnp.asarray(np.eye(3) + 0.1 * rng.normal(size=(n, 3, 3))))
        w = jnp.asarray(rng.normal(size=(n, 3)))

        def loss(actions, e, ys):
            mat = sim.Materials(E=jnp.full((n,), e * 1000.0), nu=jnp.full((n,), 0.2),
                                yield_stress=jnp.full((n,), ys * 10.0))
            final, _ = sim.rollout(cfg, spec, mat, st, actions)
            return jnp.sum(final.x * w) + jnp.sum(final.v * w) * 1e-2 + jnp.sum(final.F) * 1e-2

        f = jax.jit(loss)
        acts = jnp.asarray([[1.0, -0.3, 0.2, 0.1, 0.0, -0.2]])
        # plastic: the same step with a yield stress out of reach ends elsewhere
        plastic = jax.jit(lambda ys: sim.rollout(cfg, spec, sim.Materials(
            E=jnp.full((n,), 5000.0), nu=jnp.full((n,), 0.2),
            yield_stress=jnp.full((n,), ys)), st, acts)[0].F)
        assert float(jnp.abs(plastic(20.0) - plastic(1e9)).max()) > 1e-2
        # the loss reacts to the yield stress itself (it is only felt while yielding)
        assert abs(float(f(acts, 5.0, 2.0)) - float(f(acts, 5.0, 2.001))) > 1e-9
        # float64, FD step 1e-6 on O(1) inputs, as above
        check_grads(f, (acts, 5.0, 2.0), order=1, modes=("rev",), eps=1e-6, atol=1e-6,
                    rtol=1e-5)


@pytest.mark.slow
def test_gradients_finite_through_80_step_rollout():
    cfg = sim.SimConfig.reduced()
    spec = sim.get_tool("gripper")
    h = 1 / 64
    x = _block((0.46, cfg.lower, 0.46), (5, 5, 5), h)
    st = sim.init_state(x, spec, (0.46 + 2.5 * h, cfg.lower + 0.07, 0.46 + 2.5 * h, 0, 0, 0, 0.16))
    mat = sim.Materials.uniform(st.n, "dough")
    acts = np.zeros((80, 7), np.float32)
    acts[:10, 6] = -1.0
    acts[10:, 1] = 0.5
    acts[10:, 3] = 0.2

    def loss(a, E):
        m = mat.replace(E=mat.E * E)
        _final, traj = sim.rollout(cfg, spec, m, st, a)
        return jnp.mean(traj.x[-1, :, 1]) + jnp.mean(traj.x[40, :, 0] ** 2)

    val, (g_a, g_e) = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))(jnp.asarray(acts), 1.0)
    assert np.isfinite(float(val))
    assert np.all(np.isfinite(np.asarray(g_a))) and np.isfinite(float(g_e))
    assert np.abs(np.asarray(g_a)).max() > 0


@pytest.mark.slow
def test_vmap_equals_loop_and_no_retrace():
    cfg, spec, st = _tiny_scene(jnp.float32)
    mat = sim.Materials.uniform(st.n, "dough")
    traces = []

    def one(state, action):
        traces.append(1)  # runs only while tracing
        return sim.step(cfg, spec, mat, state, action)

    rng = np.random.default_rng(0)
    states = [st, st.replace(x=st.x + 0.01, tool_q=st.tool_q.at[0].add(0.01))]
    acts = jnp.asarray(rng.uniform(-1, 1, size=(2, 6)), jnp.float32)
    batched = jax.tree.map(lambda *a: jnp.stack(a), *states)
    out_v = jax.jit(jax.vmap(one))(batched, acts)
    f = jax.jit(one)
    n_before = len(traces)
    outs = [f(s, a) for s, a in zip(states, acts)]
    # Second and later calls with the same shapes reuse the compiled function.
    assert len(traces) == n_before + 1
    f(states[0], acts[1] * 0.5)
    assert len(traces) == n_before + 1
    for i, o in enumerate(outs):
        # Same float32 program batched vs not: XLA may reorder sums. C = 4 / dx (sum w v o -
        # v fx) cancels two terms of size ~|v| / dx, so its error is ~1e-5 of its largest entry.
        for field in ("x", "v", "F", "C", "tool_q"):
            np.testing.assert_allclose(
                getattr(out_v, field)[i],
                getattr(o, field),
                rtol=1e-4,
                atol=1e-4 * float(jnp.abs(getattr(o, field)).max()),
                err_msg=field,
            )
        assert int(out_v.error[i]) == int(o.error)
