"""Collision operators. Each is a small class with a ``collide`` ``ti.func``.

The stepper calls ``model.collision.collide(g, force)`` on the nine pulled populations of one
node and receives the post-collision populations and the node's (rho - 1, u). New operators
(TRT, MRT) are new classes with the same method; the kernels do not change.
"""


import enum

import taichi as ti
import taichi.math as tm

from .equilibrium import density_deviation, equilibrium_deviation, momentum, vec9
from .errors import ConfigError
from .lattice import CX, CY, WEIGHTS, Q


class CollisionKind(str, enum.Enum):
    BGK = "bgk"


@ti.func
def guo_source(i: ti.template(), u: tm.vec2, force: tm.vec2, omega: float) -> float:
    """Guo, Zheng & Shi (2002) forcing term: (1 - omega/2) w_i [3 (c_i - u) + 9 (c_i.u) c_i].F."""
    cu = CX[i] * u[0] + CY[i] * u[1]
    ex = 3.0 * (CX[i] - u[0]) + 9.0 * cu * CX[i]
    ey = 3.0 * (CY[i] - u[1]) + 9.0 * cu * CY[i]
    return (1.0 - 0.5 * omega) * WEIGHTS[i] * (ex * force[0] + ey * force[1])


@ti.data_oriented
class BGK:
    """Single-relaxation-time BGK (METHOD.md eq. 1): f* = f - (f - f^eq)/tau, nu = (tau - 1/2)/3.

    With a body force the Guo scheme is used: u = (sum f c + F/2)/rho and a source term, so
    that the macroscopic equations carry F with second-order accuracy.
    """

    kind = CollisionKind.BGK

    def __init__(self, tau: float, with_force: bool):
        if not tau > 0.5:
            raise ConfigError(f"tau={tau} must be > 0.5 (viscosity (tau-1/2)/3 must be positive); set --set tau=0.6 or larger")
        self.tau = float(tau)
        self.omega = 1.0 / self.tau
        self.with_force = with_force

    @ti.func
    def velocity(self, drho: float, j: tm.vec2, force: tm.vec2) -> tm.vec2:
        """Macroscopic velocity of pre-collision populations (Guo: half the force added)."""
        u = j / (1.0 + drho)
        if ti.static(self.with_force):
            u = (j + 0.5 * force) / (1.0 + drho)
        return u

    @ti.func
    def collide(self, g: vec9, force: tm.vec2):
        drho = density_deviation(g)
        u = self.velocity(drho, momentum(g), force)
        omega = ti.static(self.omega)
        out = g + omega * (equilibrium_deviation(drho, u) - g)
        if ti.static(self.with_force):
            for i in ti.static(range(Q)):
                out[i] += guo_source(i, u, force, omega)
        return out, drho, u


def make_collision(kind: CollisionKind | str, tau: float, with_force: bool):
    kind = CollisionKind(kind)
    if kind is CollisionKind.BGK:
        return BGK(tau, with_force)
    raise ConfigError(f"collision={kind!r} is unknown; use one of: {', '.join(k.value for k in CollisionKind)}")
