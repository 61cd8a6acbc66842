"""jaxvl.sim physics: invariants and tools acting, on the reduced (32^3) config.

Scenes are small (a few hundred particles at a spacing of dx / 2) and share compiled
rollouts: every pusher scene has 216 particles and 60 env steps, so it compiles once.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from jaxvl import sim

CFG = sim.SimConfig.reduced()
H = 1 / 64  # particle spacing (dx / 2 of the reduced grid)
FAR = (0.5, 5.0, 0.5, 0.0, 0.0, 0.0)  # a pusher pose outside the domain


def block(lo, counts):
    """Particles on a lattice of spacing H from corner `lo`, `counts` per axis."""
    axes = [lo_d + H / 2 + H * np.arange(c) for lo_d, c in zip(lo, counts)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3).astype(np.float32)


@functools.cache
def _rollout_fn(tool: str):
    spec = sim.get_tool(tool)
    return jax.jit(lambda st, acts, mat: sim.rollout(CFG, spec, mat, st, acts))


def run(tool, x, q, actions, mat):
    spec = sim.get_tool(tool)
    st = sim.init_state(x, spec, q)
    final, traj = _rollout_fn(tool)(st, jnp.asarray(actions, jnp.float32), mat)
    sim.check_state(final)
    return final, np.asarray(traj.x)


def mat_of(n, E=5000.0, nu=0.2, yield_stress=50.0):
    full = lambda v: jnp.full((n,), v, jnp.float32)
    return sim.Materials(E=full(E), nu=full(nu), yield_stress=full(yield_stress))


def test_block_at_rest_stays_at_rest():
    x = block((0.45, CFG.lower, 0.45), (6, 6, 6))
    final, xs = run("pusher", x, FAR, np.zeros((60, 6)), sim.Materials.uniform(len(x), "dough"))
    com = xs.mean(1)
    # It settles under its own weight by a fraction of a cell (gravity 30, E 5000: the
    # static strain is ~ rho g h / E ~ 1e-3) and must not slide, tip or sink.
    assert np.abs(com - com[0]).max() < 0.2 * CFG.dx  # measured ~0.07 dx
    assert np.abs(xs[-1] - xs[0]).max() < 0.25 * CFG.dx
    assert np.abs(np.asarray(final.v)).max() < 0.1  # free fall would reach ~3.6


def test_elastic_bounces_higher_plastic_flattens_iron_is_stable():
    x = block((0.45, CFG.lower + 0.06, 0.45), (6, 6, 6))
    out = {}
    for name, mat in [
        ("elastic", sim.Materials.uniform(len(x), "rubber")),
        ("plastic", mat_of(len(x), yield_stress=5.0)),
        ("iron", sim.Materials.uniform(len(x), "iron")),
    ]:
        out[name] = run("pusher", x, FAR, np.zeros((60, 6)), mat)[1]
    height = {k: xs[:, :, 1].max(1) - xs[:, :, 1].min(1) for k, xs in out.items()}
    com = {k: xs[:, :, 1].mean(1) for k, xs in out.items()}
    lowest = int(np.argmin(com["elastic"]))
    assert 10 < lowest < 55  # it hit the floor inside the rollout
    rebound = {k: com[k][lowest:].max() - com[k][lowest:].min() for k in com}
    # The rubber block springs back by a sizeable fraction of a cell; the plastic one stays.
    assert rebound["elastic"] > 2 * rebound["plastic"] + 0.1 * CFG.dx
    # The plastic block is flattened for good, the elastic one keeps its height (5 %).
    assert height["plastic"][-1] < 0.9 * height["plastic"][0]  # measured 0.76
    assert abs(height["elastic"][-1] - height["elastic"][0]) < 0.05 * height["elastic"][0]
    # The stiff preset is stable at the reduced dt (no error flag, shape kept).
    assert abs(height["iron"][-1] - height["iron"][0]) < 0.05 * height["iron"][0]


def test_pusher_moves_block():
    x = block((0.45, CFG.lower, 0.45), (6, 6, 6))
    q = (0.45 - 0.035, CFG.lower + 0.065, 0.45 + 3 * H, 0.0, 0.0, 0.0)  # just left of it
    acts = np.zeros((60, 6))
    acts[:20, 0] = 1.0  # 20 env steps at 0.015 per step to +x
    _, xs = run("pusher", x, q, acts, sim.Materials.uniform(len(x), "dough"))
    dcom = xs[-1].mean(0) - xs[0].mean(0)
    # The pusher travels 0.3, starting in contact: the block must follow most of the way.
    assert dcom[0] > 0.1
    # Mostly along the push (the narrower pusher carves the dough; the lattice is not
    # symmetric about the grid, so a small sideways drift is allowed).
    assert abs(dcom[2]) < 0.25 * dcom[0]


def test_gripper_lifts_cube():
    x = block((0.45, CFG.lower, 0.45), (6, 6, 6))
    half = 3 * H
    q = (0.45 + half, CFG.lower + 0.07, 0.45 + half, 0.0, 0.0, 0.0, 2 * half + 0.08)
    acts = np.zeros((25, 7))
    acts[:5, 6] = -1.0  # close the gap by 0.075: squeeze 0.055 into the cube
    acts[5:, 6] = -0.2  # keep squeezing a little while lifting
    acts[5:, 1] = 1.0  # lift by 0.3
    _final, xs = run("gripper", x, q, acts, sim.Materials.uniform(len(x), "rubber"))
    # Friction holds it: the whole cube leaves the floor and follows most of the lift.
    assert xs[-1, :, 1].min() > CFG.lower + 0.1
    assert xs[-1, :, 1].mean() - xs[0, :, 1].mean() > 0.2


def _components(x, r):
    pairs = cKDTree(x).query_pairs(r, output_type="ndarray")
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), (len(x),) * 2)
    return connected_components(graph, directed=False)[1]


def test_knife_cuts_soft_block_in_two():
    x = block((0.4, CFG.lower, 0.45), (13, 5, 6))
    q = (0.5, CFG.lower + 0.08 + 0.1 + 0.02, 0.5, 0.0, 0.0, 0.0)  # blade 2 cm above
    acts = np.zeros((16, 6))
    acts[:, 1] = -1.0  # down by 0.24: through the block into the floor band
    _, xs = run("knife", x, q, acts, mat_of(len(x), yield_stress=2.0))
    r = 2 * H  # links lattice neighbours (H) and diagonals (1.7 H) but not across the cut
    assert len(np.unique(_components(xs[0], r))) == 1
    lab = _components(xs[-1], r)
    counts = np.bincount(lab)
    a, b = np.argsort(-counts)[:2]
    # Two big pieces (each over a third), one on each side of the blade at x = 0.5.
    assert counts[a] > len(x) / 3 and counts[b] > len(x) / 3
    sides = sorted([xs[-1][lab == a, 0].mean(), xs[-1][lab == b, 0].mean()])
    assert sides[0] < 0.5 < sides[1]
