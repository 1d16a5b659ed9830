"""Sub-grid solid surfaces: the pure laws the bounce-back and partially saturated couplings use.

Populations are deviations g = f - w (taichi_lbmdem/equilibrium.py); lattice units.

- :func:`link_fraction`: where a lattice link from a fluid node meets a disc's exact surface.
- :func:`bfl_population`: the interpolated bounce-back of Bouzidi, Firdaouss & Lallemand (Phys.
  Fluids 13, 3452, 2001) on a moving wall.
- :func:`cell_overlap`: the fraction of a node's unit cell that a disc covers.
- :func:`psm_weight`: the partially saturated method's weighting of Noble & Torczynski (Int. J.
  Mod. Phys. C 9, 1189, 1998).
"""

import taichi as ti
import taichi.math as tm

#: Gauss-Legendre nodes and weights on [0, 1] (8 points), for cell_overlap's integral along x.
_GAUSS_X = (0.019855071751231856, 0.10166676129318664, 0.2372337950418355, 0.4082826787521751,
            0.5917173212478249, 0.7627662049581645, 0.8983332387068134, 0.9801449282487681)
_GAUSS_W = (0.05061426814518813, 0.11119051722668724, 0.15685332293894364, 0.18134189168918100,
            0.18134189168918100, 0.15685332293894364, 0.11119051722668724, 0.05061426814518813)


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


@ti.func
def bfl_population(q: float, out_here: float, out_behind: float, in_here: float, moving: float,
                   behind_ok: int) -> float:
    """The population entering a fluid node x from the wall, along c_i (into the fluid), after
    its partner left x along c_o = -c_i towards the wall at link fraction q (BFL 2001):

        q < 1/2:  g_i(x) = 2q g*_o(x) + (1 - 2q) g*_o(x + c_i) + moving
        q >= 1/2: g_i(x) = [g*_o(x) + (2q - 1) g*_i(x) + moving] / (2q)

    with g* post-collision values and moving = 6 w_i rho_0 c_i.u_w the moving-wall term. Where the
    node behind x (x + c_i) holds no fluid, the q < 1/2 branch falls back to the half-way
    bounce-back g*_o(x) + moving."""
    value = 0.0
    if q < 0.5:
        if behind_ok != 0:
            value = 2.0 * q * out_here + (1.0 - 2.0 * q) * out_behind + moving
        else:
            value = out_here + moving
    else:
        value = (out_here + (2.0 * q - 1.0) * in_here + moving) / (2.0 * q)
    return value


@ti.func
def cell_overlap(offset: tm.vec2, radius: float) -> float:
    """Fraction of the unit cell [-1/2, 1/2]^2 around a node at ``offset`` from a disc's centre
    that lies inside the disc: the chord length inside the cell, exact along y, integrated
    along x by 8-point Gauss-Legendre. Zero or one at once when the cell lies wholly outside or
    inside (accuracy: tests/test_couplings.py, against a 2000^2 sampling)."""
    dist = offset.norm()
    area = 0.0
    if dist - 0.7072 >= radius:
        area = 0.0
    elif dist + 0.7072 <= radius:
        area = 1.0
    else:
        for k in ti.static(range(8)):
            x = offset[0] - 0.5 + _GAUSS_X[k]
            if x * x < radius * radius:
                h = ti.sqrt(radius * radius - x * x)
                top = ti.min(offset[1] + 0.5, h)
                bottom = ti.max(offset[1] - 0.5, -h)
                area += _GAUSS_W[k] * ti.max(top - bottom, 0.0)
    return area


@ti.func
def psm_weight(solid_fraction: float, tau: float) -> float:
    """Noble & Torczynski's weighting B(eps) = eps (tau - 1/2) / ((1 - eps) + (tau - 1/2)): 0 in
    the fluid, 1 in the solid, and, in between, making the viscous wall layer independent of tau."""
    t = tau - 0.5
    return solid_fraction * t / ((1.0 - solid_fraction) + t)


def cell_overlap_np(dx, dy, radius: float):
    """cell_overlap in NumPy, for arrays of node offsets (dx, dy) from a disc's centre (the fixed
    grains' fractions, set up once)."""
    import numpy as np

    dx, dy = np.asarray(dx, dtype=np.float64), np.asarray(dy, dtype=np.float64)
    area = np.zeros(np.broadcast(dx, dy).shape)
    for gx, gw in zip(_GAUSS_X, _GAUSS_W):
        x = dx - 0.5 + gx
        h = np.sqrt(np.clip(radius * radius - x * x, 0.0, None))
        area += gw * np.clip(np.minimum(dy + 0.5, h) - np.maximum(dy - 0.5, -h), 0.0, None)
    dist = np.hypot(dx, dy)
    area[dist - 0.7072 >= radius] = 0.0
    area[dist + 0.7072 <= radius] = 1.0
    return area


def cell_overlap_reference(offset, radius: float, samples: int = 2000) -> float:
    """NumPy reference for cell_overlap: the covered fraction of samples^2 points of the cell."""
    import numpy as np

    s = (np.arange(samples) + 0.5) / samples - 0.5
    gx, gy = np.meshgrid(offset[0] + s, offset[1] + s, indexing="ij")
    return float(((gx * gx + gy * gy) <= radius * radius).mean())

