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

from .equilibrium import equilibrium_polynomial, vec9
from .errors import ConfigError
from .lattice import CX, CY, OPP, WEIGHTS, Q


class NodeType(enum.IntEnum):
    FLUID = 0
    SOLID = 1  # inside a wall, obstacle or particle: carries no fluid
    BOUNDARY = 2  # on a solid surface (particle surface nodes); closed by Inamuro


class CouplingKind(str, enum.Enum):
    """How discs (mobile and fixed) meet the fluid (coupling.py, docs/method.md section 5):

    - INAMURO: a wall layer of nodes closed by the Inamuro condition at the rigid velocity, the
      force by surface-stress integration (the source study's method);
    - INAMURO_EXACT: the same wall layer and force, each wall node closed at the velocity that
      puts the no-slip point on the disc's exact surface (the linear profile through the
      surface's rigid velocity and the fluid one node outside it, FluidModel.wall_target);
    - BOUNCE_BACK: solid nodes inside the exact circle, interpolated bounce-back on the links that
      cross it (Bouzidi, Firdaouss & Lallemand 2001), the force by momentum exchange on those links;
    - PSM: no solid nodes; every node's cell carries the fraction the disc covers and the
      partially saturated collision of Noble & Torczynski (1998), the force from its solid term.
    """

    INAMURO = "inamuro"
    INAMURO_EXACT = "inamuro_exact"
    BOUNCE_BACK = "bounce_back"
    PSM = "psm"

    @property
    def wall_layers(self) -> bool:
        """Closed by Inamuro wall layers, the force by surface stress."""
        return self in (CouplingKind.INAMURO, CouplingKind.INAMURO_EXACT)

    @property
    def exact_surface(self) -> bool:
        """The wall nodes' velocity target extrapolated to the exact surface (FluidModel.wall_target)."""
        return self is CouplingKind.INAMURO_EXACT


class Face(str, enum.Enum):
    LEFT = "left"
    RIGHT = "right"
    BOTTOM = "bottom"
    TOP = "top"


class WallProfile(str, enum.Enum):
    """How a face wall's velocity varies along the face: UNIFORM (the same at every node) or
    PARABOLIC (Poiseuille's, velocity x 4 s (L - s) / L^2 at a node s nodes from the face's first
    node, L + 1 nodes in all: zero at the two perpendicular walls, the given velocity midway;
    an inflow or outflow of a channel)."""

    UNIFORM = "uniform"
    PARABOLIC = "parabolic"


@dataclasses.dataclass(frozen=True)
class Wall:
    """An Inamuro non-slip wall on a domain face, located on the face's row of nodes.

    velocity: (u_x, u_y) of the wall [lattice units, dx/dt]. A tangential component moves the
    wall along itself (a lid, a shear cell); a normal one models a wall that moves through the
    fluid in the Inamuro sense (the node velocity is prescribed, the geometry does not move): an
    inflow or outflow.
    profile: :class:`WallProfile` of the velocity along the face (a parabolic one needs the two
    perpendicular faces to be walls).
    """

    velocity: tuple[float, float] = (0.0, 0.0)
    profile: WallProfile = WallProfile.UNIFORM

    def __post_init__(self):
        try:
            object.__setattr__(self, "profile", WallProfile(self.profile))
        except ValueError:
            raise ConfigError(f"wall profile={self.profile!r} is unknown; use one of: "
                              f"{', '.join(k.value for k in WallProfile)}") from None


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
    normal on a curved surface. The slip u' = s t along the tangent t solves rho' h(s) = r, i.e.
    cross(h(s), r) = 0, with h(s) = sum_U w_i P_i(u_w + s t) (c_i - u_w) and r = A u_w - B (A, B:
    mass and momentum of the known populations). P_i is quadratic in s, so the condition is a
    quadratic a + b s + c s^2 = 0, solved in closed form for its root nearest 0 (on a flat wall
    it reproduces the paper's closed-form rho', u_x''). Closure rules, documented in the README:

    - 3 or more unknowns: slip solved as above (flat walls, corners, most staircase nodes); no
      real root, or a root of size 1 (the lattice speed) or more, drops the slip;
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
    # r = A u_w - B in deviations: A = A_g + W_K, B = B_g + (Wc)_K and (Wc)_K = -(Wc)_U, so
    # r = (1 + A_g) u_w - B_g + sum_U w_i (c_i - u_w); h(s) = h0 + s h1 + s^2 h2.
    r = (1.0 + a_g) * u_wall - b_g - half_force
    h0 = tm.vec2(0.0)
    h1 = tm.vec2(0.0)
    h2 = tm.vec2(0.0)
    uu, ut = u_wall.dot(u_wall), u_wall.dot(tangent)
    for i in ti.static(range(Q)):
        if unknown[i] != 0.0:  # typically 3 of 9
            c = tm.vec2(CX[i], CY[i])
            lever = WEIGHTS[i] * (c - u_wall)
            cu, ct = c.dot(u_wall), c.dot(tangent)
            r += lever
            h0 += equilibrium_polynomial(cu, uu) * lever
            h1 += (3.0 * ct + 9.0 * cu * ct - 3.0 * ut) * lever
            h2 += (4.5 * ct * ct - 1.5) * lever
    s = 0.0
    if count >= 2.5 and tn > 0:
        qa, qb, qc = cross2(h0, r), cross2(h1, r), cross2(h2, r)
        discriminant = qb * qb - 4.0 * qa * qc
        if discriminant >= 0.0:
            q = -0.5 * (qb + ti.select(qb >= 0.0, 1.0, -1.0) * ti.sqrt(discriminant))
            if q != 0.0:
                root = qa / q  # the root nearest 0 (the other is q / qc), without cancellation
                if ti.abs(root) < 1.0:  # no admissible slip otherwise (also catches NaN)
                    s = root
    h = h0 + s * (h1 + s * h2)
    d = r - h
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
                out[i] = WEIGHTS[i] * (rho_dev + rho_prime * (equilibrium_polynomial(c.dot(v), v.dot(v)) - 1.0))
    else:
        rho_est = 1.0 + g_here.sum()
        for i in ti.static(range(Q)):
            if unknown[i] > 0:
                out[i] = g_here[OPP[i]] + 6.0 * WEIGHTS[i] * rho_est * (CX[i] * u_wall[0] + CY[i] * u_wall[1])
    return out
