"""Pure D2Q9 functions on populations stored as deviations from the rest state.

Populations are stored as ``g_i = f_i - w_i`` (the rest equilibrium at rho = 1 subtracted), as
lbmpy does: in f32 this keeps ~3 more significant digits of the small departures from rest that
carry the flow (docs/method.md section 1, "Storage"). Then ``rho = 1 + sum g_i`` and ``rho u = sum g_i c_i``.
"""

import taichi as ti
import taichi.math as tm

from .lattice import CX, CY, WEIGHTS, Q

vec9 = ti.types.vector(Q, float)


@ti.func
def density_deviation(g: vec9) -> float:
    """rho - 1 = sum_i g_i."""
    return g.sum()


@ti.func
def momentum(g: vec9) -> tm.vec2:
    """rho u = sum_i g_i c_i (the rest state carries no momentum)."""
    jx = 0.0
    jy = 0.0
    for i in ti.static(range(Q)):
        if ti.static(CX[i] != 0):
            jx += CX[i] * g[i]
        if ti.static(CY[i] != 0):
            jy += CY[i] * g[i]
    return tm.vec2(jx, jy)


@ti.func
def equilibrium_odd(cu):
    """The part of P_i odd in c_i: 3 c_i.u (c_i.u given; scalars or lane vectors)."""
    return 3.0 * cu


@ti.func
def equilibrium_even(cu, usq):
    """The velocity part of P_i even in c_i: 9/2 (c_i.u)^2 - 3/2 u.u (usq = u.u)."""
    return 4.5 * cu * cu - 1.5 * usq


@ti.func
def equilibrium_polynomial(cu, usq):
    """P_i = 1 + 3 c_i.u + 9/2 (c_i.u)^2 - 3/2 u.u, so that f_i^eq = w_i rho P_i (docs/method.md
    eq. 2). The one home of the D2Q9 equilibrium: the collision operators, the wall closures,
    refills and mass returns all build on it (and on its parts :func:`equilibrium_odd`,
    :func:`equilibrium_even`); ``lattice.equilibrium_numpy`` is its host-side twin for initial
    states, checked against it in tests/test_lattice.py."""
    return 1.0 + equilibrium_odd(cu) + equilibrium_even(cu, usq)


@ti.func
def equilibrium_deviation(drho: float, u: tm.vec2) -> vec9:
    """f_i^eq(rho, u) - w_i = w_i [drho + rho (P_i - 1)], written so that no O(1) term is rounded away in f32."""
    rho = 1.0 + drho
    usq = u.dot(u)
    geq = vec9(0.0)
    for i in ti.static(range(Q)):
        cu = CX[i] * u[0] + CY[i] * u[1]
        geq[i] = WEIGHTS[i] * (drho + rho * (equilibrium_odd(cu) + equilibrium_even(cu, usq)))
    return geq


@ti.func
def second_moment(g: vec9) -> tm.vec3:
    """(Pi_xx, Pi_xy, Pi_yy) = sum_i f_i c_i c_i, including the rest part sum w_i c c = I/3."""
    pxx = 1.0 / 3.0
    pxy = 0.0
    pyy = 1.0 / 3.0
    for i in ti.static(range(Q)):
        if ti.static(CX[i] != 0):
            pxx += g[i]
        if ti.static(CY[i] != 0):
            pyy += g[i]
        if ti.static(CX[i] * CY[i] != 0):
            pxy += CX[i] * CY[i] * g[i]
    return tm.vec3(pxx, pxy, pyy)
