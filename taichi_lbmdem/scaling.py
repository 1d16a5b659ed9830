"""Diffusive scaling: the same physical run resolved with s times the nodes per length.

The experiment scenes take ``scale`` (s, default 1) on top of their Params, which stay the
s = 1 values: ``--set scale=2 --set gravity=1e-3`` runs g = 1e-3 / 8 on the doubled lattice.
The rules follow from keeping the dimensionless groups of the flow fixed while tau, and so the
lattice viscosity nu = (tau - 1/2)/3, stays (lattice units, dx = dt = 1; D a disc diameter):

- lengths (grid, diameters, positions, gaps): x s;
- particle Reynolds number Re_p = U D / nu, with D ~ s and nu fixed: velocities U ~ 1/s
  (the DEM reference impact speed too);
- time D / U ~ s^2: ``steps``, ``output_every`` and ``frame_every`` x s^2;
- Galileo number Ga = sqrt(|rho_s/rho_f - 1| g D^3) / nu with the density ratio fixed:
  gravity g ~ s^-3 (equivalently g ~ U^2 / D, the weight against the inertia);
- pressure: a viscous gradient mu U / D^2 ~ s^-3 over a period ~ s, so the pressure drop per
  period dp ~ s^-2 (the same as rho U^2, so the Euler number stays too);
- Stokes number (rho_s/rho_f) Re_p / 9: fixed with Re_p and the density ratio;
- DEM: restitution, friction and ``max_overlap`` (a fraction of R) are dimensionless and stay;
  with impact_speed v ~ 1/s the stiffness k_n = m_eff v^2 / delta_max^2 ~ s^2 s^-2 / s^2 = s^-2
  and the contact time pi sqrt(m_eff / k_n) ~ s^2, the same fraction of the flow time;
- the Mach number U / c_s falls as 1/s: the compressibility error (~ Ma^2) vanishes as the
  lattice refines, so a sequence of scales converges to the incompressible run.

Acoustic scaling (dt ~ dx: lattice velocities and the Mach number fixed) would keep Re_p only
by raising nu ~ s, tau - 1/2 ~ s (the sediment box's 0.8 would be 1.1 at s = 2), g ~ 1/s and
steps ~ s: cheaper (work ~ s^3 instead of s^4), but the compressibility error stays and the
error of the walls' closure, which depends on tau, changes with s, so runs at two scales
differ by more than resolution. Diffusive scaling keeps tau, the operating point at which the
scenes were validated.

Rounding: an extent (a walled axis's n - 1, a periodic axis's n) or a node index scales to the
nearest whole node, halves up (:func:`nodes`); a number of steps to the nearest whole step,
halves up, at least 1 (:func:`steps`). Lengths that are not node counts are not rounded.
"""

from __future__ import annotations

import dataclasses
import math

from .errors import ConfigError
from .simulation import MIN_RESOLVED_DIAMETER
from .units import mach, viscosity_from_tau


def check_scale(scale: float, smallest_diameter: float) -> float:
    """``scale`` as a float, refused (ConfigError, one line) where it is not a positive finite
    number or where a scale below 1 takes the smallest mobile disc (``smallest_diameter``
    at s = 1) below :data:`~taichi_lbmdem.simulation.MIN_RESOLVED_DIAMETER`, the coarsest
    disc whose drag the coupling resolves. A user's own small disc at s >= 1 keeps the
    library's warning; non-positive sizes are the Simulation's to refuse."""
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0.0):
        raise ConfigError(f"scale={scale} must be a positive finite number (1: the scene's own resolution); "
                          "use e.g. --set scale=1.5")
    if scale < 1.0 and 0.0 < smallest_diameter and scale * smallest_diameter < MIN_RESOLVED_DIAMETER:
        floor = math.ceil(MIN_RESOLVED_DIAMETER / smallest_diameter * 1000.0) / 1000.0
        raise ConfigError(f"scale={scale:g} makes the smallest mobile disc D = {scale * smallest_diameter:.3g} "
                          f"nodes, below the D = {MIN_RESOLVED_DIAMETER:g} the coupling resolves; "
                          f"use --set scale={min(floor, 1.0):g} or more")
    return scale


def nodes(count: float, scale: float) -> int:
    """A count of lattice spacings (an extent, a node index) at scale s: count s rounded to the
    nearest integer, halves up (99 at s = 1.5 gives 149)."""
    return math.floor(count * scale + 0.5)


def grid(nx: int, ny: int, scale: float, walls_x: bool, walls_y: bool) -> tuple[int, int]:
    """The grid at scale s. Along a walled axis the walls sit on the outer rows, so the extent
    between them, n - 1, is what scales; along a periodic axis the period n."""

    def axis(n: int, walled: bool) -> int:
        return nodes(n - 1, scale) + 1 if walled else nodes(n, scale)

    return axis(nx, walls_x), axis(ny, walls_y)


def steps(count: int, scale: float) -> int:
    """A number of steps at scale s: count s^2 to the nearest step, halves up; a positive count
    stays at least 1 and 0 (none) stays 0."""
    if count <= 0:
        return int(count)
    return max(1, math.floor(count * scale**2 + 0.5))


def velocity(value: float, scale: float) -> float:
    """A lattice velocity at scale s: value / s (Re_p = U D / nu fixed)."""
    return value / scale


def acceleration(value: float, scale: float) -> float:
    """A lattice acceleration (gravity) at scale s: value / s^3 (Ga fixed)."""
    return value / scale**3


def pressure(value: float, scale: float) -> float:
    """A lattice pressure (the pressure drop per period) at scale s: value / s^2."""
    return value / scale**2


def viscous_time(diameter: float, tau: float) -> float:
    """D^2 / nu [steps]: the unit of the scenes' ``time_star`` column, the same at every scale
    (D ~ s, steps ~ s^2)."""
    return diameter**2 / viscosity_from_tau(tau)


@dataclasses.dataclass(frozen=True)
class Groups:
    """A scene's dimensionless groups at its reference velocity U and diameter D (lattice units).

    reynolds: particle Reynolds number Re_p = U D / nu.
    galileo: Ga = sqrt(|rho_s/rho_f - 1| g D^3) / nu (0 for neutrally buoyant discs or g = 0).
    density_ratio: rho_s / rho_f.
    stokes: St = (rho_s/rho_f) Re_p / 9: the disc's viscous response time rho_s D^2 / (18 mu)
        over the time D / (2 U) it takes to move one radius.
    mach: Ma = U / c_s; the only one of these that changes with the scale (~ 1/s).
    """

    reynolds: float
    galileo: float
    density_ratio: float
    stokes: float
    mach: float


def dimensionless_groups(velocity: float, diameter: float, tau: float, density_ratio: float,
                         gravity: float) -> Groups:
    """The groups of discs of ``diameter`` and ``density_ratio`` moving at ``velocity`` in the
    fluid of ``tau``, under ``gravity`` (lattice units)."""
    nu = viscosity_from_tau(tau)
    reynolds = abs(velocity) * diameter / nu
    galileo = math.sqrt(abs(density_ratio - 1.0) * abs(gravity) * diameter**3) / nu
    return Groups(reynolds=reynolds, galileo=galileo, density_ratio=density_ratio,
                  stokes=density_ratio * reynolds / 9.0, mach=mach(velocity))


def run_groups(velocity: float, diameter: float, tau: float, density_ratio: float, gravity: float,
               source: str) -> dict:
    """summary.json's ``groups``: :func:`dimensionless_groups` at a speed measured in the run
    (``velocity``, lattice units), with that speed, the ``diameter`` and which speed it is
    (``velocity_source``: e.g. "peak mean_settling_speed")."""
    groups = dimensionless_groups(velocity, diameter, tau, density_ratio, gravity)
    return {**dataclasses.asdict(groups), "velocity": velocity, "diameter": diameter, "velocity_source": source}
