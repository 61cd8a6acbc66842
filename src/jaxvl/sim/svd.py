"""3x3 singular value decomposition for MPM: vectorised, branch-free, safe derivative.

`svd3(F)` works on any batch of 3x3 matrices (..., 3, 3) and returns U, s, V with
F = U diag(s) V^T, where U and V are rotations (det +1) and s is sorted by decreasing
magnitude of its first two entries; s[..., 2] is negative when det F < 0 (the
"rotation-variant" SVD used by MPM: U V^T is then the closest rotation to F).

Forward: cyclic Jacobi on the symmetric F^T F (a fixed number of sweeps, every entry an
elementwise array so XLA fuses the whole thing), then a Gram-Schmidt QR of F V that gives U
and the signed singular values. `jnp.linalg.svd` is avoided: on the CPU it loops over the
batch in LAPACK and is ~50x slower (PERF_NOTES.md), and its derivative is NaN at repeated
singular values.

Backward (custom VJP): the standard formula
    dF = U [diag(ds) + (G o (J - J^T)) diag(s) + diag(s) (G o (K - K^T))] V^T,
    J = U^T dU, K = V^T dV, G_ij = 1 / (s_j^2 - s_i^2) (i != j),
is evaluated in the split form (a = (J - J^T)_ij, b = (K - K^T)_ij)
    inner_ij = (a + b) / (2 (s_j - s_i)) + (a - b) / (2 (s_i + s_j)),
with each denominator clamped away from 0 (keeping its sign), in the spirit of the clamped
1 / (s_j^2 - s_i^2) of PlasticineLab / DiffVL. The split matters at F = I: the polar
rotation's derivative lives entirely in the 1 / (s_i + s_j) term, which stays exact, while
the 1 / (s_j - s_i) term multiplies a + b, which is 0 for every rotation-invariant function
of F (U V^T, functions of s). A plain clamp of s_j^2 - s_i^2 would return 0 instead of the
true derivative of U V^T at F = I.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_PAIRS = ((0, 1), (0, 2), (1, 2))


def _sweeps(dtype) -> int:
    # Jacobi converges quadratically; 4 sweeps reach float32 round-off for 3x3, 6 float64.
    return 6 if jnp.dtype(dtype) == jnp.float64 else 4


def _clamp_eps(dtype) -> float:
    # Gaps between singular values (s ~ 1) below this are round-off in the forward pass.
    return 1e-12 if jnp.dtype(dtype) == jnp.float64 else 1e-6


def _jacobi_eig(a):
    """Eigen-decomposition of symmetric (..., 3, 3) a: returns (w (..., 3), V (..., 3, 3))."""
    dtype = a.dtype
    tiny = jnp.asarray(jnp.finfo(dtype).tiny * 1e4, dtype)
    A = [[a[..., i, j] for j in range(3)] for i in range(3)]
    one = jnp.ones_like(A[0][0])
    zero = jnp.zeros_like(A[0][0])
    V = [[one if i == j else zero for j in range(3)] for i in range(3)]
    for _ in range(_sweeps(dtype)):
        for p, q in _PAIRS:
            apq = A[p][q]
            big = jnp.abs(apq) > tiny
            theta = (A[q][q] - A[p][p]) / jnp.where(big, 2.0 * apq, 1.0)
            sgn = jnp.where(theta >= 0, 1.0, -1.0).astype(dtype)
            t = sgn / (jnp.abs(theta) + jnp.sqrt(theta * theta + 1.0))
            t = jnp.where(big, t, 0.0)
            c = 1.0 / jnp.sqrt(t * t + 1.0)
            s = t * c
            r = 3 - p - q
            app = A[p][p] - t * apq
            aqq = A[q][q] + t * apq
            arp = c * A[r][p] - s * A[r][q]
            arq = s * A[r][p] + c * A[r][q]
            A[p][p], A[q][q] = app, aqq
            A[p][q] = A[q][p] = zero
            A[r][p] = A[p][r] = arp
            A[r][q] = A[q][r] = arq
            for i in range(3):
                vip, viq = V[i][p], V[i][q]
                V[i][p] = c * vip - s * viq
                V[i][q] = s * vip + c * viq
    w = [A[0][0], A[1][1], A[2][2]]
    # Sort eigenvalues descending with a 3-element network; a swap negates one column so
    # that V stays a rotation.
    for i, j in ((0, 1), (1, 2), (0, 1)):
        swap = w[j] > w[i]
        w[i], w[j] = jnp.where(swap, w[j], w[i]), jnp.where(swap, w[i], w[j])
        for k in range(3):
            vi, vj = V[k][i], V[k][j]
            V[k][i] = jnp.where(swap, vj, vi)
            V[k][j] = jnp.where(swap, -vi, vj)
    Vm = jnp.stack([jnp.stack(row, axis=-1) for row in V], axis=-2)
    return jnp.stack(w, axis=-1), Vm


def _cross(a, b):
    return jnp.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _unit_or(v, fallback, tiny):
    n = jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    ok = n > tiny
    return jnp.where(ok, v / jnp.where(ok, n, 1.0), fallback), n[..., 0]


def _svd3_impl(F):
    dtype = F.dtype
    tiny = jnp.asarray(jnp.finfo(dtype).eps * 1e-3, dtype)
    _, V = _jacobi_eig(jnp.swapaxes(F, -1, -2) @ F)
    B = F @ V
    b0, b1, b2 = B[..., :, 0], B[..., :, 1], B[..., :, 2]
    ex = jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], dtype), b0.shape)
    u0, s0 = _unit_or(b0, ex, tiny)
    r1 = b1 - jnp.sum(u0 * b1, axis=-1, keepdims=True) * u0
    # Fallback for rank < 2: any unit vector orthogonal to u0 (cross with the axis u0 is
    # least aligned with).
    axis = jnp.argmin(jnp.abs(u0), axis=-1)
    e_min = jax.nn.one_hot(axis, 3, dtype=dtype)
    perp, _ = _unit_or(_cross(u0, e_min), ex, tiny)
    u1, s1 = _unit_or(r1, perp, tiny)
    u2 = _cross(u0, u1)
    s2 = jnp.sum(u2 * b2, axis=-1)
    U = jnp.stack([u0, u1, u2], axis=-1)
    return U, jnp.stack([s0, s1, s2], axis=-1), V


@jax.custom_vjp
def svd3(F: jax.Array):
    """SVD of (..., 3, 3) F -> (U (..., 3, 3), s (..., 3), V (..., 3, 3)), F = U diag(s) V^T."""
    return _svd3_impl(F)


def _svd3_fwd(F):
    U, s, V = _svd3_impl(F)
    return (U, s, V), (U, s, V)


def _svd3_bwd(res, g):
    U, s, V = res
    gU, gs, gV = g
    eps = _clamp_eps(s.dtype)

    def clamp(d):
        return jnp.where(d >= 0, jnp.maximum(d, eps), jnp.minimum(d, -eps))

    shape = s.shape + (3,)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=s.dtype), shape)
    off = 1.0 - eye
    g_minus = off / clamp(s[..., None, :] - s[..., :, None])  # [i, j] = 1 / (s_j - s_i)
    g_plus = off / clamp(s[..., None, :] + s[..., :, None])  # [i, j] = 1 / (s_i + s_j)
    Ut, Vt = jnp.swapaxes(U, -1, -2), jnp.swapaxes(V, -1, -2)
    J = Ut @ gU
    K = Vt @ gV
    a = J - jnp.swapaxes(J, -1, -2)
    b = K - jnp.swapaxes(K, -1, -2)
    inner = gs[..., :, None] * eye + 0.5 * ((a + b) * g_minus + (a - b) * g_plus)
    return (U @ inner @ Vt,)


svd3.defvjp(_svd3_fwd, _svd3_bwd)
