"""Plane Poiseuille flow: a channel between two Inamuro walls, periodic along x.

Driven either by the periodic pressure difference (``drive=pressure``, Kim & Pitsch 2007 ghost
nodes) or by an equivalent body force (``drive=force``, Guo forcing): G = dp / nx per unit
length. The walls sit on the rows y = 0 and y = ny - 1, so the width is H = ny - 1 and the
analytic profile is u(y) = G / (2 rho nu) y (H - y), nu = (tau - 1/2)/3.

Summary: ``l2_error`` = ||u - u_exact||_2 / ||u_exact||_2 over all nodes, ``u_max`` and
``u_max_exact``. This is also the fluid-only scene used for timing (``mlups`` in summary.json).

Physical units (README, "Physical units"): ``--set dx_m=... --set fluid_viscosity_m2_s=...``
(or ``time_step_s``) and ``dp_pa`` (instead of ``dp``); summary.json then also has
``u_max_exact_m_s``, the analytic centre speed G H^2 / (8 rho nu) in m/s.
"""

from dataclasses import dataclass

import numpy as np

from taichi_lbmdem import units
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.units import Quantity, SIParameter

#: SI fields that replace lattice fields (README, "Physical units")
SI_PARAMETERS = {"dp_pa": SIParameter("dp", Quantity.PRESSURE, "Pa")}


@dataclass
class Params:
    nx: int = 64  # nodes along the flow (period length)
    ny: int = 33  # nodes across, walls included (H = ny - 1)
    tau: float = 0.8  # relaxation time of the shear stress (nu = (tau - 1/2)/3)
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    streaming: str = "pull"  # population streaming: pull (two buffers) or aa (one, in place; README, "Performance")
    dp: float = 1e-4  # pressure drop per period [lattice pressure]: G = dp / nx
    drive: str = "pressure"  # "pressure" (periodic pressure difference) or "force" (body force G)
    steps: int = 20000  # enough for ~5 viscous times H^2/nu at the defaults
    output_every: int = 500
    # physical system (README, "Physical units"): None = not given; without dx_m, lattice units only
    dx_m: float | None = None  # node spacing [m]
    fluid_viscosity_m2_s: float | None = None  # kinematic viscosity nu [m^2/s]: dt = (tau - 1/2)/3 dx^2 / nu
    time_step_s: float | None = None  # or the time step dt [s], instead of the viscosity
    fluid_density_kg_m3: float = 1000.0  # fluid density [kg/m^3] (water), the lattice density 1
    dp_pa: float | None = None  # pressure drop per period [Pa], instead of dp


def lattice(p: Params) -> Params:
    """p with its SI fields converted into the lattice fields they replace (units.lattice_params)."""
    return units.lattice_params(p, SI_PARAMETERS)


def exact_profile(p: Params) -> np.ndarray:
    p = lattice(p)
    nu = units.viscosity_from_tau(p.tau)
    gradient = p.dp / p.nx
    y = np.arange(p.ny, dtype=np.float64)
    return gradient / (2.0 * nu) * y * (p.ny - 1 - y)


def build(p: Params) -> Scene:
    if p.drive not in ("pressure", "force"):
        from taichi_lbmdem.errors import ConfigError

        raise ConfigError(f"drive={p.drive!r} is unknown; use --set drive=pressure or drive=force")
    p = lattice(p)
    walls = {Face.BOTTOM: Wall(), Face.TOP: Wall()}
    if p.drive == "pressure":
        scene = Scene("poiseuille", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision,
                      streaming=p.streaming, walls=walls,
                      pressure_drop=p.dp, output_every=p.output_every)
    else:
        scene = Scene("poiseuille", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision,
                      streaming=p.streaming, walls=walls,
                      body_force=(p.dp / p.nx, 0.0), output_every=p.output_every)
    system = units.physical_system(p)
    if system is not None:
        scene.time_step = system.dt
        scene.units = units.record(system, p.tau, SI_PARAMETERS, {"dp": p.dp})
    exact = exact_profile(p)

    def l2_error(sim) -> float:
        ux = sim.velocity()[:, :, 0]
        return float(np.sqrt(((ux - exact[None, :]) ** 2).sum() / (p.nx * (exact**2).sum())))

    scene.add_diagnostic("l2_error", l2_error)
    scene.add_diagnostic("u_max", lambda sim: float(sim.velocity()[:, :, 0].max()))
    final = {"u_max_exact": float(exact.max())}
    if system is not None:
        final["u_max_exact_m_s"] = system.to_physical(Quantity.VELOCITY, final["u_max_exact"])
    scene.on_finish(lambda sim: final)
    return scene
