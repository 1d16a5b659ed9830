"""Sub-grid solid surfaces: the pure laws the bounce-back and partially saturated couplings use.

Populations are deviations g = f - w (taichi_lbmdem/equilibrium.py); lattice units.

- :func:`link_fraction`: where a lattice link from a fluid node meets a disc's exact surface.
- :func:`bfl_population`: the interpolated bounce-back of Bouzidi, Firdaouss & Lallemand (Phys.
  Fluids 13, 3452, 2001) on a moving wall; :func:`wall_node_population`, its fallback where the
  second fluid node is missing (non-equilibrium bounce-back, the wall on the node).
- :func:`cell_overlap`: the fraction of a node's unit cell that a disc covers (exact).
- :func:`psm_weight`: the partially saturated method's weighting of Noble & Torczynski (Int. J.
  Mod. Phys. C 9, 1189, 1998).
- :func:`surface_target_velocity`: the velocity an Inamuro wall node off the exact surface must
  carry for the no-slip point to sit on the surface.
"""

import taichi as ti
import taichi.math as tm

from .equilibrium import equilibrium_polynomial


@ti.func
def link_fraction(offset: tm.vec2, c: tm.vec2, radius: float) -> float:
    """q in (0, 1]: the fraction of the link from a node at ``offset`` from a disc's centre along
    c (whose end lies inside the disc) at which it meets the circle |r| = R: the smaller root of
    |offset + q c|^2 = R^2. Clamped to [1e-6, 1] against round-off at grazing links."""
    a = c.dot(c)
    b = offset.dot(c)
    k = offset.dot(offset) - radius * radius
    disc = ti.max(b * b - a * k, 0.0)
    q = (-b - ti.sqrt(disc)) / a
    return ti.min(ti.max(q, 1e-6), 1.0)


#: Where the geometry-aware Inamuro wall samples the fluid: this far outside the exact surface
#: along its normal [lattice units]. The wall nodes lie between about R - 0.91 and R + 0.5 (the
#: covered nodes' outer layer), so the extrapolation factor depth / reach stays within
#: [-0.91, 0.5]: the target never amplifies the sampled velocity difference. The probe's
#: bilinear stencil (within sqrt(2) of it) reaches depth -0.41: fluid and wall nodes (a held
#: interior node, below about -0.42, is left out by FluidModel.probe_velocity). A probe at 1.5
#: gave a 0.2 % larger dense-array error (README, "Couplings").
SURFACE_PROBE = 1.0


@ti.func
def surface_target_velocity(u_wall: tm.vec2, u_probe: tm.vec2, depth: float, reach: float) -> tm.vec2:
    """The velocity at signed distance ``depth`` outside a wall (negative inside) of the linear
    profile through the wall's velocity u_wall at the surface and the fluid's u_probe at distance
    ``reach`` along the normal: u_wall + (u_probe - u_wall) depth / reach. An Inamuro wall node
    closed at this velocity puts the no-slip point on the exact surface to the profile's order
    (second: the error is the profile's curvature times depth (depth - reach)), instead of on
    the node (the staircase)."""
    return u_wall + (u_probe - u_wall) * (depth / reach)


@ti.func
def bfl_population(q: float, out_here: float, out_behind: float, in_here: float, moving: float,
                   behind_ok: int, at_wall: float) -> float:
    """The population entering a fluid node x from the wall, along c_i (into the fluid), after
    its partner left x along c_o = -c_i towards the wall at link fraction q (BFL 2001):

        q < 1/2:  g_i(x) = 2q g*_o(x) + (1 - 2q) g*_o(x + c_i) + moving
        q >= 1/2: g_i(x) = [g*_o(x) + (2q - 1) g*_i(x) + moving] / (2q)

    with g* post-collision values and moving = 6 w_i rho_0 c_i.u_w the moving-wall term. Where the
    node behind x (x + c_i) holds no fluid, the q < 1/2 branch has no second point; it then takes
    ``at_wall``, the non-equilibrium bounce-back with the wall on the node (Zou & He, Phys.
    Fluids 9, 1591, 1997; the single-node form of Guo, Zheng & Shi, Chin. Phys. 11, 366, 2002):

        g_i(x) = g*_o(x) - g_o^eq(rho, u) + g_i^eq(rho, u_w),

    rho, u the node's own. Its wall sits within q <= 1/2 of the node (half-way bounce-back's at
    |1/2 - q|: the same first order), but it returns the wall's velocity, not the node's own
    momentum reversed: between two walls under a link apart (touching discs) a node bouncing
    its momentum off both would keep it for ever, and the discs' moving-wall terms, which answer
    the force it exerts, make that period-2 mode grow by about (sum 6 w c c) / M per step."""
    value = 0.0
    if q < 0.5:
        if behind_ok != 0:
            value = 2.0 * q * out_here + (1.0 - 2.0 * q) * out_behind + moving
        else:
            value = at_wall
    else:
        value = (out_here + (2.0 * q - 1.0) * in_here + moving) / (2.0 * q)
    return value


@ti.func
def wall_node_population(out_here: float, weight: float, rho: float, cu_node: float, usq_node: float, cu_wall: float,
                         usq_wall: float) -> float:
    """Non-equilibrium bounce-back with the wall on the node (bfl_population's ``at_wall``):
    g_i = g*_o - g_o^eq(rho, u) + g_i^eq(rho, u_w), with out_here = g*_o, weight = w_i = w_o,
    cu_node = c_o.u, cu_wall = c_i.u_w and the squares |u|^2, |u_w|^2 (the deviations' rest
    parts w_i drho cancel). At rest it is half-way bounce-back, g*_o; a node at equilibrium at the
    wall's velocity gets g_i^eq(rho, u_w) (Galilean invariance)."""
    return out_here + weight * rho * (equilibrium_polynomial(cu_wall, usq_wall)
                                      - equilibrium_polynomial(cu_node, usq_node))


@ti.func
def _chord_primitive(t: float, radius: float) -> float:
    """H(t) = integral of h(s) = sqrt(R^2 - s^2) from 0 to t, for |t| <= R."""
    tc = ti.min(ti.max(t, -radius), radius)
    return 0.5 * (tc * ti.sqrt(ti.max(radius * radius - tc * tc, 0.0)) + radius * radius * ti.asin(tc / radius))


@ti.func
def cell_overlap(offset: tm.vec2, radius: float) -> float:
    """Fraction of the unit cell [-1/2, 1/2]^2 around a node at ``offset`` from a disc's centre
    that lies inside the disc, exact: the area is the integral over x of the chord inside the
    cell, min(y1, h) - max(y0, -h) with h = sqrt(R^2 - x^2); between the breakpoints (the cell's
    sides, x = +-R and the x where h meets y0 or y1) each bound is either a constant or +-h, whose
    integral is known in closed form. Zero or one at once when the cell lies wholly outside or
    inside."""
    dist = offset.norm()
    area = 0.0
    if dist - 0.7072 >= radius:
        area = 0.0
    elif dist + 0.7072 <= radius:
        area = 1.0
    else:
        x0, x1 = offset[0] - 0.5, offset[0] + 0.5
        y0, y1 = offset[1] - 0.5, offset[1] + 0.5
        r2 = radius * radius
        s0 = ti.sqrt(ti.max(r2 - y0 * y0, 0.0))
        s1 = ti.sqrt(ti.max(r2 - y1 * y1, 0.0))
        cuts = ti.Vector([x0, x1, -radius, radius, -s0, s0, -s1, s1])
        for k in ti.static(range(8)):
            cuts[k] = ti.min(ti.max(cuts[k], x0), x1)
        for i in ti.static(range(8)):  # sort (a fixed network: eight values)
            for j in ti.static(range(7 - i)):
                lo = ti.min(cuts[j], cuts[j + 1])
                hi = ti.max(cuts[j], cuts[j + 1])
                cuts[j], cuts[j + 1] = lo, hi
        for k in ti.static(range(7)):
            a, b = cuts[k], cuts[k + 1]
            if b > a:
                mid = 0.5 * (a + b)
                if mid * mid < r2:
                    h = ti.sqrt(r2 - mid * mid)
                    top_is_h = h < y1
                    bottom_is_h = -h > y0
                    top = y1 if not top_is_h else h
                    bottom = y0 if not bottom_is_h else -h
                    if top > bottom:
                        primitive = _chord_primitive(b, radius) - _chord_primitive(a, radius)
                        upper = primitive if top_is_h else y1 * (b - a)
                        lower = -primitive if bottom_is_h else y0 * (b - a)
                        area += upper - lower
    return area


@ti.func
def psm_weight(solid_fraction: float, tau: float) -> float:
    """Noble & Torczynski's weighting B(eps) = eps (tau - 1/2) / ((1 - eps) + (tau - 1/2)): 0 in
    the fluid, 1 in the solid, and, in between, making the viscous wall layer independent of tau."""
    t = tau - 0.5
    return solid_fraction * t / ((1.0 - solid_fraction) + t)


def cell_overlap_np(dx, dy, radius: float):
    """cell_overlap in NumPy (the same closed form), for arrays of node offsets (dx, dy) from a
    disc's centre (the fixed grains' fractions, set up once)."""
    import numpy as np

    dx, dy = np.broadcast_arrays(np.asarray(dx, dtype=np.float64), np.asarray(dy, dtype=np.float64))
    r2 = radius * radius
    x0, x1, y0, y1 = dx - 0.5, dx + 0.5, dy - 0.5, dy + 0.5
    s0 = np.sqrt(np.clip(r2 - y0 * y0, 0.0, None))
    s1 = np.sqrt(np.clip(r2 - y1 * y1, 0.0, None))
    full = np.full_like(dx, radius)
    cuts = np.stack([x0, x1, -full, full, -s0, s0, -s1, s1])
    cuts = np.sort(np.clip(cuts, x0, x1), axis=0)

    def primitive(t):
        t = np.clip(t, -radius, radius)
        return 0.5 * (t * np.sqrt(np.clip(r2 - t * t, 0.0, None)) + r2 * np.arcsin(t / radius))

    area = np.zeros_like(dx)
    for k in range(7):
        a, b = cuts[k], cuts[k + 1]
        mid = 0.5 * (a + b)
        h = np.sqrt(np.clip(r2 - mid * mid, 0.0, None))
        top_is_h, bottom_is_h = h < y1, -h > y0
        top = np.where(top_is_h, h, y1)
        bottom = np.where(bottom_is_h, -h, y0)
        p = primitive(b) - primitive(a)
        piece = np.where(top_is_h, p, y1 * (b - a)) - np.where(bottom_is_h, -p, y0 * (b - a))
        area += np.where((b > a) & (mid * mid < r2) & (top > bottom), piece, 0.0)
    dist = np.hypot(dx, dy)
    area[dist - 0.7072 >= radius] = 0.0
    area[dist + 0.7072 <= radius] = 1.0
    return area


def cell_overlap_reference(offset, radius: float, samples: int = 20000) -> float:
    """NumPy reference for cell_overlap by quadrature, independent of its closed form: the midpoint
    rule over ``samples`` columns of the cell, each column's covered height (the disc's chord
    clipped to the cell) exact. Error: O(samples^-1.5) where a column is tangent to the circle,
    under 1e-6 at the default."""
    import numpy as np

    x = offset[0] + (np.arange(samples) + 0.5) / samples - 0.5
    y0, y1 = offset[1] - 0.5, offset[1] + 0.5
    half_chord = np.sqrt(np.clip(radius * radius - x * x, 0.0, None))
    covered = np.clip(np.minimum(half_chord, y1) - np.maximum(-half_chord, y0), 0.0, None)
    return float(covered.mean())
