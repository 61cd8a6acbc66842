"""A Taichi (CPU) implementation of the jaxvl.sim substep, the peer of bench_sim.py.

Same equations as `jaxvl.sim.mpm` (PlasticineLab's MLS-MPM): F <- (I + dt C) F, SVD, von Mises
on log singular values (clipped at 0.05), fixed-corotated stress, quadratic B-spline P2G,
grid update with gravity, one axis-aligned box tool (the benchmark's pusher, translating
only) with the soft contact rule and friction, wall bands with floor friction, G2P, clamp.
Forward only: Taichi's reverse-mode kernels for this step took 6-8 minutes to compile on
this machine (PERF_NOTES.md), longer than the whole benchmark budget.
"""

from __future__ import annotations

import numpy as np
import taichi as ti

_INITIALISED = False


def init(threads: int = 2):
    global _INITIALISED
    if not _INITIALISED:
        ti.init(arch=ti.cpu, default_fp=ti.f32, cpu_max_num_threads=threads, log_level=ti.ERROR)
        _INITIALISED = True


@ti.data_oriented
class TaichiMPM:
    """One box tool (half extents `half`), per-particle materials, a fixed scene size."""

    def __init__(self, cfg, n_particles, half, friction):
        init()
        self.n = n_particles
        self.ng = cfg.n_grid
        self.dx = 1.0 / cfg.n_grid
        self.dt = cfg.dt
        self.p_vol = (0.5 * self.dx) ** 2
        self.bound = cfg.bound
        self.floor_mu = cfg.floor_friction
        self.softness = cfg.softness
        self.gravity = ti.Vector(list(cfg.gravity))
        self.half = ti.Vector(list(half))
        self.mu_tool = friction
        n, ng = n_particles, cfg.n_grid
        self.x = ti.Vector.field(3, ti.f32, n)
        self.v = ti.Vector.field(3, ti.f32, n)
        self.F = ti.Matrix.field(3, 3, ti.f32, n)
        self.C = ti.Matrix.field(3, 3, ti.f32, n)
        self.mu = ti.field(ti.f32, n)
        self.lam = ti.field(ti.f32, n)
        self.ys = ti.field(ti.f32, n)
        self.gv = ti.Vector.field(3, ti.f32, (ng, ng, ng))
        self.gm = ti.field(ti.f32, (ng, ng, ng))
        self.tool = ti.Vector.field(3, ti.f32, 2)  # pose at the substep's start and end

    def load(self, x, E, nu, ys):
        self.x.from_numpy(np.asarray(x, np.float32))
        self.v.from_numpy(np.zeros((self.n, 3), np.float32))
        self.F.from_numpy(np.broadcast_to(np.eye(3, dtype=np.float32), (self.n, 3, 3)).copy())
        self.C.from_numpy(np.zeros((self.n, 3, 3), np.float32))
        E, nu = np.asarray(E, np.float32), np.asarray(nu, np.float32)
        self.mu.from_numpy(E / (2 * (1 + nu)))
        self.lam.from_numpy(E * nu / ((1 + nu) * (1 - 2 * nu)))
        self.ys.from_numpy(np.asarray(ys, np.float32))

    @ti.kernel
    def clear(self):
        for I in ti.grouped(self.gm):
            self.gm[I] = 0.0
            self.gv[I] = ti.Vector.zero(ti.f32, 3)

    @ti.kernel
    def p2g(self):
        inv_dx = 1.0 / self.dx
        for p in range(self.n):
            Xp = self.x[p] * inv_dx
            base = ti.cast(Xp - 0.5, ti.i32)
            fx = Xp - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            F = (ti.Matrix.identity(ti.f32, 3) + self.dt * self.C[p]) @ self.F[p]
            U, sig, V = ti.svd(F)
            eps = ti.Vector([ti.log(ti.max(sig[d, d], 0.05)) for d in ti.static(range(3))])
            eh = eps - eps.sum() / 3.0
            nh = eh.norm() + 1e-30
            dg = nh - self.ys[p] / (2.0 * self.mu[p])
            if dg > 0:
                eps -= dg / nh * eh
                F = (
                    U
                    @ ti.Matrix(
                        [[ti.exp(eps[0]), 0, 0], [0, ti.exp(eps[1]), 0], [0, 0, ti.exp(eps[2])]]
                    )
                    @ V.transpose()
                )
            self.F[p] = F
            J = F.determinant()
            R = U @ V.transpose()
            tau = 2.0 * self.mu[p] * (F - R) @ F.transpose() + ti.Matrix.identity(
                ti.f32, 3
            ) * self.lam[p] * J * (J - 1.0)
            affine = (-self.dt * self.p_vol * 4.0 * inv_dx * inv_dx) * tau + self.p_vol * self.C[p]
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i, j, k])
                dpos = (ti.cast(off, ti.f32) - fx) * self.dx
                wt = w[i][0] * w[j][1] * w[k][2]
                self.gv[base + off] += wt * (self.p_vol * self.v[p] + affine @ dpos)
                self.gm[base + off] += wt * self.p_vol

    @ti.kernel
    def grid_op(self):
        for I in ti.grouped(self.gm):
            if self.gm[I] > 1e-10:
                v = self.gv[I] / self.gm[I] + self.dt * self.gravity
                p = ti.cast(I, ti.f32) * self.dx
                c0, c1 = self.tool[0], self.tool[1]
                lp = p - c0
                q = ti.abs(lp) - self.half
                qp = ti.max(q, 0.0)
                out = qp.norm()
                qmax = ti.max(q[0], ti.max(q[1], q[2]))
                d = out + ti.min(qmax, 0.0)
                sgn = ti.Vector([1.0 if lp[a] >= 0 else -1.0 for a in ti.static(range(3))])
                nrm = ti.Vector.zero(ti.f32, 3)
                if qmax > 0:
                    nrm = sgn * qp / out
                else:
                    if q[0] >= ti.max(q[1], q[2]):
                        nrm[0] = sgn[0]
                    elif q[1] >= q[2]:
                        nrm[1] = sgn[1]
                    else:
                        nrm[2] = sgn[2]
                infl = ti.exp(-self.softness * ti.max(d, 0.0))
                if infl > 0.1 or d <= 0:
                    bv = (c1 - c0) / self.dt
                    rel = v - bv
                    vn = rel.dot(nrm)
                    vt = rel - ti.min(vn, 0.0) * nrm
                    lt = vt.norm()
                    if vn < 0 and lt > 1e-12:
                        vt = vt * ti.max(0.0, 1.0 + self.mu_tool * vn / lt)
                    v = bv + rel * (1.0 - infl) + vt * infl
                for a in ti.static(range(3)):
                    if I[a] < self.bound and v[a] < 0:
                        if ti.static(a == 1):
                            lin = v[1]
                            vt = ti.Vector([v[0], 0.0, v[2]])
                            lt = vt.norm()
                            k = 0.0
                            if lt > 1e-10:
                                k = ti.max(1.0 + self.floor_mu * lin / lt, 0.0)
                            v = vt * k
                        else:
                            v[a] = 0.0
                    if I[a] > self.ng - self.bound and v[a] > 0:
                        v[a] = 0.0
                self.gv[I] = v
            else:
                self.gv[I] = ti.Vector.zero(ti.f32, 3)

    @ti.kernel
    def g2p(self):
        inv_dx = 1.0 / self.dx
        lo, hi = self.bound * self.dx, (self.ng - self.bound) * self.dx
        for p in range(self.n):
            Xp = self.x[p] * inv_dx
            base = ti.cast(Xp - 0.5, ti.i32)
            fx = Xp - ti.cast(base, ti.f32)
            w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2]
            nv = ti.Vector.zero(ti.f32, 3)
            nC = ti.Matrix.zero(ti.f32, 3, 3)
            for i, j, k in ti.static(ti.ndrange(3, 3, 3)):
                off = ti.Vector([i, j, k])
                g = self.gv[base + off]
                wt = w[i][0] * w[j][1] * w[k][2]
                nv += wt * g
                nC += 4.0 * inv_dx * wt * g.outer_product(ti.cast(off, ti.f32) - fx)
            self.v[p] = nv
            self.C[p] = nC
            self.x[p] = ti.min(ti.max(self.x[p] + self.dt * nv, lo), hi)

    def run(self, tool_path):
        """tool_path: (S + 1, 3) box positions at the substep boundaries."""
        for s in range(len(tool_path) - 1):
            self.tool[0] = tool_path[s].tolist()
            self.tool[1] = tool_path[s + 1].tolist()
            self.clear()
            self.p2g()
            self.grid_op()
            self.g2p()
        ti.sync()
        return self.x.to_numpy()
