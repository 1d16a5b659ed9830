"""Collision operators. Each is a small class with a ``collide`` ``ti.func``.

The stepper calls ``model.collision.collide(g, force)`` on the nine pulled populations of one
node, or ``collide_lanes(g0, ..., g8, force)`` on nine vectors of consecutive nodes, and receives
the post-collision populations and (rho - 1, u). Every operator has the same two methods, so the
kernels do not change with the operator:

- :class:`BGK`: one relaxation time (the paper's method, the default);
- :class:`TRT`: two relaxation times (Ginzburg), even and odd parts of each population pair;
- :class:`MRT`: multiple relaxation times in the moment space of Lallemand & Luo (2000).

Common to all (what the rest of the code relies on):

- tau keeps its meaning: the shear moments relax at ``shear_rate`` = 1/tau, so the kinematic
  viscosity is nu = (tau - 1/2)/3 whatever the operator;
- mass and momentum are conserved; with a body force F (Guo, Zheng & Shi 2002) the velocity is
  u = (sum f c + F/2)/rho and the post-collision momentum is sum f c + F;
- the periodic pressure jump is added to the post-collision populations as they stream across
  the face (w_i times the density jump, fluid.FluidModel.update_node), after the operator has
  acted, so it is the same for every operator;
- the populations entering ``collide`` are pre-collision values, with the wall nodes' unknowns
  already closed by boundary.inamuro_closure from mass and momentum alone, so the wall closure
  is operator-independent;
- the viscous stress is read from the pre-collision non-equilibrium second moment Pi^neq as
  -(1 - shear_rate/2) Pi^neq for its deviatoric part and -(1 - bulk_rate/2) Pi^neq for its trace
  (coupling.SurfaceStress).
"""


import dataclasses
import enum

import numpy as np
import taichi as ti
import taichi.math as tm

from .equilibrium import equilibrium_even, equilibrium_odd, vec9
from .errors import ConfigError
from .lattice import CX, CY, OPP, WEIGHTS, C, Q


class CollisionKind(str, enum.Enum):
    BGK = "bgk"
    TRT = "trt"
    MRT = "mrt"


def collision_kind(value) -> CollisionKind:
    """A CollisionKind from a name ("bgk", "trt", "mrt") or a kind; ConfigError otherwise."""
    try:
        return CollisionKind(value)
    except ValueError:
        names = ", ".join(k.value for k in CollisionKind)
        raise ConfigError(f"collision={value!r} is unknown; use --set collision=one of {names}") from None


@dataclasses.dataclass(frozen=True)
class CollisionParams:
    """The free parameters of the operators beyond tau (all dimensionless).

    magic: TRT's magic parameter Lambda = (1/omega+ - 1/2)(1/omega- - 1/2) > 0, with omega+ = 1/tau
        the rate of the even (viscous) part and omega- that of the odd part. It fixes where a
        bounce-back wall sits independently of tau: 3/16 (the default) puts it exactly half-way
        between nodes for Poiseuille flow; 1/4 is the linearly most stable choice; 1/12 cancels the
        fourth-order advection error. With the Inamuro walls (wet nodes, the wall on the node) it
        sets the slow odd rate omega- near tau -> 1/2: omega- = 1/(Lambda/(tau - 1/2) + 1/2).
    s_e: MRT rate of the energy moment e (the trace of the stress), in (0, 2): the bulk viscosity
        is zeta = (1/s_e - 1/2)/3 (sigma'_trace = 2 rho zeta div u); s_e = 1/tau gives zeta = nu.
    s_eps: MRT rate of the energy-squared moment epsilon (fourth order, a ghost), in (0, 2).
    s_q: MRT rate of the energy fluxes q_x, q_y (third order, ghosts), in (0, 2), or None (the
        default): the TRT odd rate omega-(Lambda), as TRT (q sets the drag on staircase
        surfaces: the fixed-disc drag error at tau = 1 is +0.17 % with it, -1.5 % with
        Lallemand & Luo's rates), but not below MRT_MIN_Q_RATE.

    The defaults come from the stability maps (README, "Collision operators"): near tau = 1/2
    the 33^2 cavity and the porous scene stay stable only if e and eps relax well below 2 (1: to
    their equilibrium in one step) and q neither near 0 nor near 2.
    """

    magic: float = 3.0 / 16.0
    s_e: float = 1.0
    s_eps: float = 1.0
    s_q: float | None = None

    def validate(self) -> None:
        if not self.magic > 0.0:
            raise ConfigError(f"TRT magic parameter Lambda={self.magic} must be > 0; use 3/16 (the default) or 1/4")
        for name in ("s_e", "s_eps", "s_q"):
            value = getattr(self, name)
            if value is not None and not 0.0 < value < 2.0:
                raise ConfigError(f"MRT relaxation rate {name}={value} must lie in (0, 2); use e.g. {name}=1.0")


def check_tau(tau: float) -> None:
    if not tau > 0.5:
        raise ConfigError(f"tau={tau} must be > 0.5 (viscosity (tau-1/2)/3 must be positive); "
                          "set --set tau=0.6 or larger")


@ti.func
def node_velocity(g0, g1, g2, g3, g4, g5, g6, g7, g8, force: tm.vec2, with_force: ti.template()):
    """rho - 1, rho and u = (sum f c + F/2)/rho (Guo) of nine populations (scalars or lanes)."""
    drho = g0 + g1 + g2 + g3 + g4 + g5 + g6 + g7 + g8
    jx = g1 - g3 + g5 - g6 - g7 + g8
    jy = g2 - g4 + g5 + g6 - g7 - g8
    if ti.static(with_force):
        jx += 0.5 * force[0]
        jy += 0.5 * force[1]
    rho = 1.0 + drho
    inv_rho = 1.0 / rho
    return drho, rho, jx * inv_rho, jy * inv_rho


@ti.data_oriented
class BGK:
    """Single-relaxation-time BGK (docs/method.md eq. 1): f* = f - (f - f^eq)/tau, nu = (tau - 1/2)/3.

    With a body force the Guo scheme is used: u = (sum f c + F/2)/rho and a source term, so
    that the macroscopic equations carry F with second-order accuracy.
    """

    kind = CollisionKind.BGK

    def __init__(self, tau: float, with_force: bool):
        check_tau(tau)
        self.tau = float(tau)
        self.omega = 1.0 / self.tau
        self.with_force = with_force

    @property
    def shear_rate(self) -> float:
        """Relaxation rate of the deviatoric stress: 1/tau, so nu = (1/rate - 1/2)/3."""
        return self.omega

    @property
    def bulk_rate(self) -> float:
        """Relaxation rate of the trace of the stress (the bulk viscosity)."""
        return self.omega

    @ti.func
    def collide(self, g: vec9, force: tm.vec2):
        """One node: post-collision populations, rho - 1 and u of the pre-collision state."""
        o0, o1, o2, o3, o4, o5, o6, o7, o8, drho, ux, uy = self.collide_lanes(
            g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8], force)
        return vec9(o0, o1, o2, o3, o4, o5, o6, o7, o8), drho, tm.vec2(ux, uy)

    @ti.func
    def collide_lanes(self, g0, g1, g2, g3, g4, g5, g6, g7, g8, force: tm.vec2):
        """The same, elementwise: each g_i is a scalar or a ti.Vector of lanes (consecutive nodes),
        which LLVM turns into SIMD instructions. Returns the nine outputs, rho - 1, u_x, u_y."""
        g = [g0, g1, g2, g3, g4, g5, g6, g7, g8]
        drho, rho, ux, uy = node_velocity(g0, g1, g2, g3, g4, g5, g6, g7, g8, force, self.with_force)
        usq = ux * ux + uy * uy
        omega = ti.static(self.omega)
        out = [g0, g1, g2, g3, g4, g5, g6, g7, g8]
        for i in ti.static(range(Q)):
            cu = 0.0 * ux
            if ti.static(CX[i] != 0 or CY[i] != 0):
                cu = CX[i] * ux + CY[i] * uy
            geq = WEIGHTS[i] * (drho + rho * (equilibrium_odd(cu) + equilibrium_even(cu, usq)))
            out[i] = g[i] + omega * (geq - g[i])
            if ti.static(self.with_force):  # Guo, Zheng & Shi (2002) source term
                ex = 3.0 * (CX[i] - ux) + 9.0 * cu * CX[i]
                ey = 3.0 * (CY[i] - uy) + 9.0 * cu * CY[i]
                out[i] += (1.0 - 0.5 * omega) * WEIGHTS[i] * (ex * force[0] + ey * force[1])
        return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], drho, ux, uy


# The slowest default rate of MRT's energy fluxes: with s_q <= 0.3 the porous scene at tau = 0.51
# and the model-2 pressure drop diverges within 5000 steps, with 0.5 it does not.
MRT_MIN_Q_RATE = 0.5


def trt_odd_rate(tau: float, magic: float) -> float:
    """omega- = 1 / (Lambda / (tau - 1/2) + 1/2), from Lambda = (tau - 1/2)(1/omega- - 1/2)."""
    return 1.0 / (magic / (tau - 0.5) + 0.5)


# The direction pairs (i, opposite i) with i = 1, 2, 5, 6: TRT works on each pair's even and odd parts.
PAIRS = tuple((i, OPP[i]) for i in (1, 2, 5, 6))


@ti.data_oriented
class TRT(BGK):
    """Two-relaxation-time operator (Ginzburg, Verhaeghe & d'Humieres 2008).

    Each population pair (i, i') with c_i' = -c_i is split into even and odd parts,
    f+ = (f_i + f_i')/2 and f- = (f_i - f_i')/2 (likewise f^eq), and
    f*_i = f_i - omega+ (f+ - f^eq+) - omega- (f- - f^eq-), omega+ = 1/tau (the even part carries
    the stress: nu = (tau - 1/2)/3), omega- from the magic parameter Lambda (CollisionParams).
    The deviations g = f - w are even, so the even/odd split holds for them unchanged.

    Guo forcing: the source S_i = w_i [3 (c_i - u) + 9 (c_i.u) c_i].F splits into its even part
    w_i [9 (c_i.u)(c_i.F) - 3 u.F] and its odd part 3 w_i c_i.F, weighted by (1 - omega+/2) and
    (1 - omega-/2): the moment-space Guo scheme with the rate of each moment (Seta 2013), which
    keeps the momentum gain F and the second-order stress correction of the BGK case.
    """

    kind = CollisionKind.TRT

    def __init__(self, tau: float, with_force: bool, magic: float = 3.0 / 16.0):
        super().__init__(tau, with_force)
        CollisionParams(magic=magic).validate()
        self.magic = float(magic)
        self.omega_odd = trt_odd_rate(self.tau, self.magic)

    @ti.func
    def collide_lanes(self, g0, g1, g2, g3, g4, g5, g6, g7, g8, force: tm.vec2):
        """Elementwise on scalars or lane vectors, as :meth:`BGK.collide_lanes`."""
        g = [g0, g1, g2, g3, g4, g5, g6, g7, g8]
        drho, rho, ux, uy = node_velocity(g0, g1, g2, g3, g4, g5, g6, g7, g8, force, self.with_force)
        usq = ux * ux + uy * uy
        wp, wm = ti.static(self.omega, self.omega_odd)
        out = [g0, g1, g2, g3, g4, g5, g6, g7, g8]
        uf = 0.0 * ux
        if ti.static(self.with_force):
            uf = ux * force[0] + uy * force[1]
        # the rest population is even
        out[0] = g0 + wp * (WEIGHTS[0] * (drho + rho * equilibrium_even(0.0, usq)) - g0)
        if ti.static(self.with_force):
            out[0] -= (1.0 - 0.5 * wp) * WEIGHTS[0] * 3.0 * uf
        for p in ti.static(range(len(PAIRS))):
            i, o = ti.static(PAIRS[p])
            w = ti.static(WEIGHTS[i])
            cu = CX[i] * ux + CY[i] * uy
            even = wp * (w * (drho + rho * equilibrium_even(cu, usq)) - 0.5 * (g[i] + g[o]))
            odd = wm * (w * rho * equilibrium_odd(cu) - 0.5 * (g[i] - g[o]))
            if ti.static(self.with_force):
                cf = CX[i] * force[0] + CY[i] * force[1]
                even += (1.0 - 0.5 * wp) * w * (9.0 * cu * cf - 3.0 * uf)
                odd += (1.0 - 0.5 * wm) * w * 3.0 * cf
            out[i] = g[i] + even + odd
            out[o] = g[o] + even - odd
        return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], drho, ux, uy


def mrt_matrix() -> np.ndarray:
    """Lallemand & Luo (2000) moment basis for this velocity numbering, rows
    (rho, e, epsilon, j_x, q_x, j_y, q_y, p_xx, p_xy): 1, 3|c|^2 - 4, 4 - 21/2 |c|^2 + 9/2 |c|^4,
    c_x, (3|c|^2 - 5) c_x, c_y, (3|c|^2 - 5) c_y, c_x^2 - c_y^2, c_x c_y. The rows are orthogonal."""
    cx, cy = C[:, 0].astype(np.float64), C[:, 1].astype(np.float64)
    c2 = cx * cx + cy * cy
    return np.array([np.ones(Q), 3 * c2 - 4, 4 - 10.5 * c2 + 4.5 * c2 * c2, cx, (3 * c2 - 5) * cx, cy,
                     (3 * c2 - 5) * cy, cx * cx - cy * cy, cx * cy])


MRT_M = mrt_matrix()
MRT_NORM = tuple(float(v) for v in (MRT_M * MRT_M).sum(axis=1))  # M M^T = diag(norm): M^-1 = M^T / norm
MRT_ROWS = tuple(tuple(int(v) for v in row) for row in MRT_M.round().astype(int))
E, EPS, JX, QX, JY, QY, PXX, PXY = 1, 2, 3, 4, 5, 6, 7, 8  # moment indices


def mrt_q_rate(tau: float, params: CollisionParams) -> float:
    """s_q as set, or by default max(omega-(Lambda), MRT_MIN_Q_RATE) (CollisionParams.s_q)."""
    if params.s_q is not None:
        return float(params.s_q)
    return max(trt_odd_rate(tau, params.magic), MRT_MIN_Q_RATE)


@ti.data_oriented
class MRT(BGK):
    """Multiple-relaxation-time operator, D2Q9 (Lallemand & Luo, Phys. Rev. E 61, 6546, 2000).

    Moments m = M f (:func:`mrt_matrix`) relax towards the moments of the D2Q9 equilibrium,
    e^eq = -2 rho + 3 rho u.u, eps^eq = rho - 3 rho u.u, q^eq = -rho u, p_xx^eq = rho (u_x^2 - u_y^2),
    p_xy^eq = rho u_x u_y (= M f^eq exactly, so all rates equal to 1/tau is BGK), each at its own rate:
    m* = m - S (m - m^eq) + (I - S/2) Psi, f* = M^-1 m*, with S = diag(-, s_e, s_eps, -, s_q, -, s_q,
    1/tau, 1/tau): the shear moments p_xx, p_xy at 1/tau (nu = (tau - 1/2)/3), the others from
    CollisionParams (s_q by default tied to tau, :func:`mrt_q_rate`). Psi = M S_Guo are the moments
    of the Guo source (Guo & Zheng 2008):
    (0, 6 u.F, -6 u.F, F_x, -F_x, F_y, -F_y, 2 (u_x F_x - u_y F_y), u_x F_y + u_y F_x); the conserved
    momentum gains F (its rate drops out: j* = j + F for any rate since j^eq = j + F/2).

    In deviation variables g = f - w the rest state's moments (rho, e, eps) = (1, -2, 1) cancel
    against those of the equilibrium, so no O(1) term is rounded in f32. The update is written as
    f* = f + M^-1 dm, dm the change of the six non-conserved moments (and of j with a force).
    """

    kind = CollisionKind.MRT

    def __init__(self, tau: float, with_force: bool, params: CollisionParams | None = None):
        super().__init__(tau, with_force)
        params = params or CollisionParams()
        params.validate()
        self.s_e, self.s_eps = float(params.s_e), float(params.s_eps)
        self.s_q = mrt_q_rate(self.tau, params)

    @property
    def bulk_rate(self) -> float:
        return self.s_e

    @ti.func
    def collide_lanes(self, g0, g1, g2, g3, g4, g5, g6, g7, g8, force: tm.vec2):
        """Elementwise on scalars or lane vectors, as :meth:`BGK.collide_lanes`."""
        drho, rho, ux, uy = node_velocity(g0, g1, g2, g3, g4, g5, g6, g7, g8, force, self.with_force)
        axis, diagonal = g1 + g2 + g3 + g4, g5 + g6 + g7 + g8
        e = 2.0 * diagonal - axis - 4.0 * g0  # the rows of mrt_matrix, written out
        eps = 4.0 * g0 - 2.0 * axis + diagonal
        qx = 2.0 * (g3 - g1) + g5 - g6 - g7 + g8
        qy = 2.0 * (g4 - g2) + g5 + g6 - g7 - g8
        pxx = g1 - g2 + g3 - g4
        pxy = g5 - g6 + g7 - g8
        jx, jy = rho * ux, rho * uy  # equilibrium momentum, j + F/2 with Guo
        energy = 3.0 * (jx * ux + jy * uy)
        s_e, s_eps, s_q, s_nu = ti.static(self.s_e, self.s_eps, self.s_q, self.omega)
        de = s_e * (energy - 2.0 * drho - e)
        deps = s_eps * (drho - energy - eps)
        dqx = s_q * (-jx - qx)
        dqy = s_q * (-jy - qy)
        dpxx = s_nu * (jx * ux - jy * uy - pxx)
        dpxy = s_nu * (jx * uy - pxy)
        if ti.static(self.with_force):  # (I - S/2) Psi
            uf = ux * force[0] + uy * force[1]
            de += (1.0 - 0.5 * s_e) * 6.0 * uf
            deps -= (1.0 - 0.5 * s_eps) * 6.0 * uf
            dqx -= (1.0 - 0.5 * s_q) * force[0]
            dqy -= (1.0 - 0.5 * s_q) * force[1]
            dpxx += (1.0 - 0.5 * s_nu) * 2.0 * (ux * force[0] - uy * force[1])
            dpxy += (1.0 - 0.5 * s_nu) * (ux * force[1] + uy * force[0])
        dm = [drho, de, deps, force[0], dqx, force[1], dqy, dpxx, dpxy]  # rho and j: see `changed`
        changed = ti.static((E, EPS, QX, QY, PXX, PXY) + ((JX, JY) if self.with_force else ()))
        out = [g0, g1, g2, g3, g4, g5, g6, g7, g8]
        for i in ti.static(range(Q)):
            for k in ti.static(changed):
                if ti.static(MRT_ROWS[k][i] != 0):
                    out[i] += ti.static(MRT_ROWS[k][i] / MRT_NORM[k]) * dm[k]
        return out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8], drho, ux, uy


def make_collision(kind: CollisionKind | str, tau: float, with_force: bool, params: CollisionParams | None = None):
    """The operator of a kind, at relaxation time tau, with or without a body force."""
    kind = collision_kind(kind)
    params = params or CollisionParams()
    if kind is CollisionKind.BGK:
        return BGK(tau, with_force)
    if kind is CollisionKind.TRT:
        return TRT(tau, with_force, params.magic)
    return MRT(tau, with_force, params)
