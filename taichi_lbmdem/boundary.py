"""Boundaries as data: node types, domain faces, and the Inamuro non-slip closure.

Every node carries a :class:`NodeType`. Domain faces are either periodic or Inamuro walls with a
velocity. The kernels do not branch per face: a node on the domain edge, next to a static
obstacle, or on a particle surface runs the same code, which classifies each of its nine
incoming directions as *known* (pulled from a non-solid node, through periodic images where the
domain is periodic) or *unknown* (its source is solid or outside the domain) and closes the
unknown set with :func:`inamuro_closure`.
"""


import dataclasses
import enum

import taichi as ti
import taichi.math as tm

from . import runtime
from .equilibrium import vec9
from .lattice import CX, CY, OPP, WEIGHTS, Q


class NodeType(enum.IntEnum):
    FLUID = 0
    SOLID = 1  # inside a wall, obstacle or particle: carries no fluid
    BOUNDARY = 2  # on a solid surface (particle surface nodes); closed by Inamuro


class Face(str, enum.Enum):
    LEFT = "left"
    RIGHT = "right"
    BOTTOM = "bottom"
    TOP = "top"


@dataclasses.dataclass(frozen=True)
class Wall:
    """An Inamuro non-slip wall on a domain face, located on the face's row of nodes.

    velocity: (u_x, u_y) of the wall [lattice units, dx/dt]. A tangential component moves the
    wall along itself (a lid, a shear cell); a normal one models a wall that moves through the
    fluid in the Inamuro sense (the node velocity is prescribed, the geometry does not move).
    """

    velocity: tuple[float, float] = (0.0, 0.0)


@ti.func
def equilibrium_poly_dir(c: tm.vec2, v: tm.vec2) -> float:
    """1 + 3 c.v + 9/2 (c.v)^2 - 3/2 v.v for a direction c given as a vector."""
    cv = c.dot(v)
    return 1.0 + 3.0 * cv + 4.5 * cv * cv - 1.5 * v.dot(v)


@ti.func
def _slip_residual(unknown: vec9, u_wall: tm.vec2, v: tm.vec2, t: tm.vec2, base: tm.vec2):
    """h(v) = sum_U w_i P_i(v) (c_i - u_w); d = r - h; dh/ds along the tangent t.

    Derivation (METHOD.md section 2, generalised): the unknowns are f_i = rho' w_i P_i(v). Mass
    and momentum of the node equal rho_w and rho_w u_w, hence rho' h(v) = r with
    r = A u_w - B (A, B: mass and momentum of the known populations). ``base`` holds the part of
    d that does not depend on v, (1 + A_g) u_w - B_g, in deviation variables.
    """
    h = tm.vec2(0.0)
    dh = tm.vec2(0.0)
    d = base
    vv, vt = v.dot(v), v.dot(t)
    for i in ti.static(range(Q)):
        if unknown[i] != 0.0:  # typically 3 of 9: skip the known directions' terms
            c = tm.vec2(CX[i], CY[i])
            cv = c.dot(v)
            ct = c.dot(t)
            p = 1.0 + 3.0 * cv + 4.5 * cv * cv - 1.5 * vv
            dp = 3.0 * ct + 9.0 * cv * ct - 3.0 * vt
            lever = WEIGHTS[i] * (c - u_wall)
            h += p * lever
            dh += dp * lever
            d -= (p - 1.0) * lever
    return h, dh, d


def slip_tolerance() -> float:
    """|sin| of the angle between h(s) and d(s) at which the slip has converged: a few round-offs."""
    return 1e-6 if runtime.precision() == 32 else 1e-12


@ti.func
def cross2(a: tm.vec2, b: tm.vec2) -> float:
    return a[0] * b[1] - a[1] * b[0]


@ti.func
def inamuro_closure(g: vec9, unknown: vec9, u_wall: tm.vec2, g_here: vec9, half_force: tm.vec2) -> vec9:
    """Fill the unknown populations of a wall node (Inamuro, Yoshino & Ogino 1995).

    Populations are deviations g = f - w. ``half_force`` is F/2 of the Guo scheme, whose
    velocity is (sum f c + F/2)/rho: the wall node's momentum sum f c is rho_w u_w - F/2. The unknowns are set to an equilibrium
    f_i = f_i^eq(rho', u_w + u') with u' a slip velocity tangent to the wall; rho', u' and the node
    density rho_w follow from requiring mass rho_w and momentum rho_w u_w at the node.

    The wall normal is the sum of the unknown directions' c_i, which is the face normal on a flat
    wall, the bisector in a corner (the paper's "virtual reflecting plane") and the staircase
    normal on a curved surface. The slip u' = s t is found by Newton on
    cross(h(s), r) = 0 (exact in one iteration for a flat wall, where it reproduces the paper's
    closed-form rho', u_x''). Closure rules, documented in the README:

    - 3 or more unknowns: slip solved as above (flat walls, corners, most staircase nodes); a
      slip that does not converge to a finite value below 1 (the lattice speed) is dropped;
    - 1 or 2 unknowns (a lone diagonal or a notch): no slip (s = 0) and rho' from the
      least-squares fit of the momentum condition, as the two conditions cannot both hold;
    - if rho' departs from 1 by more than 1/2 (a flow the closure cannot carry), the unknowns
      fall back to moving-wall bounce-back, f_i = f*_opp(i) + 6 w_i rho c_i.u_w.
    """
    count = unknown.sum()
    a_g = 0.0
    b_g = tm.vec2(0.0)
    normal = tm.vec2(0.0)
    for i in ti.static(range(Q)):
        known = 1.0 - unknown[i]
        a_g += known * g[i]
        b_g += known * g[i] * tm.vec2(CX[i], CY[i])
        normal += unknown[i] * tm.vec2(CX[i], CY[i])
    tangent = tm.vec2(-normal[1], normal[0])
    tn = tangent.norm()
    if tn > 0:
        tangent /= tn
    # d(s) = r - h(s). With r = A u_w - B written in deviations: A = A_g + W_K, B = B_g + (Wc)_K,
    # and (Wc)_K = -(Wc)_U, one finds d = (1 + A_g) u_w - B_g - sum_U w_i (P_i - 1)(c_i - u_w).
    base = (1.0 + a_g) * u_wall - b_g - half_force
    # Newton on cross(h(s), d(s)) = 0 (its slope is cross(h', h + d)); one call site, so that
    # the residual is compiled once: the last pass only evaluates h and d at the final s.
    solve_slip = count >= 2.5 and tn > 0
    s = 0.0
    h = tm.vec2(0.0)
    d = tm.vec2(0.0)
    for iteration in range(4):
        h, dh, d = _slip_residual(unknown, u_wall, u_wall + s * tangent, tangent, base)
        residual = cross2(h, d)
        # stop once h(s) and d(s) are parallel to round-off (a flat wall: after one step)
        if iteration == 3 or not solve_slip or ti.abs(residual) <= ti.static(slip_tolerance()) * h.norm() * d.norm():
            break
        slope = cross2(dh, h + d)
        if ti.abs(slope) > 1e-12:
            s -= residual / slope
        if iteration == 2 and not (ti.abs(s) < 1.0):  # no admissible slip (also catches NaN)
            s = 0.0
    v = u_wall + s * tangent
    hh = h.dot(h)
    rho_dev = 0.0  # rho' - 1 = h.(r - h) / h.h
    if hh > 0:
        rho_dev = h.dot(d) / hh
    out = g
    if ti.abs(rho_dev) < 0.5:
        rho_prime = 1.0 + rho_dev
        for i in ti.static(range(Q)):
            if unknown[i] > 0:
                c = tm.vec2(CX[i], CY[i])
                out[i] = WEIGHTS[i] * (rho_dev + rho_prime * (equilibrium_poly_dir(c, v) - 1.0))
    else:
        rho_est = 1.0 + g_here.sum()
        for i in ti.static(range(Q)):
            if unknown[i] > 0:
                out[i] = g_here[OPP[i]] + 6.0 * WEIGHTS[i] * rho_est * (CX[i] * u_wall[0] + CY[i] * u_wall[1])
    return out
