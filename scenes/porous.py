"""Fines migrating through fixed rock grains (the source study's section 4, figures 5-6).

350 x 100 lattice, Inamuro walls top and bottom, periodic left-right with a pressure difference
(fluid enters on the left, leaves on the right and re-enters: a periodic sample of a longer
rock). Neutrally buoyant fines start on the left; fixed grains (the rock matrix) fill the right.
The first grain column leaves three throats: the three flow paths into the rock. Model 1 and
model 2 differ only in the pressure drop: ``--set model=2`` runs dp2 = 2.5 dp1.

Choices for what the paper leaves open (lattice units, dx = dt = 1):
- fines: 36 discs of D = 6 (R = 3: the smallest size whose drag the tests resolve to a few
  per cent), random non-overlapping positions (seeded) in 8 <= x <= 78; density 1 (neutral:
  gravity and buoyancy cancel and are switched off).
- grains: D = 16, columns 26 apart from x = 100 to 334; even columns hold 4 grains (y = 11,
  37, 63, 89), odd ones 3 (y = 24, 50, 76). The entry throats between the first column's
  grains are 9 nodes wide, 1.5 fines diameters: two or three fines arching across one jam it,
  as the paper observes.
- tau = 0.65 (nu = 0.05); dp1 = 8e-3 per period (a density difference 3 dp = 2.4 %): throat
  speeds ~0.02-0.03 in model 1, throat Reynolds numbers u w / nu ~ 5 (laminar, as pore
  flow), Mach < 0.1 (model 2: 2.5 times the speeds, Mach ~0.15); dp2 = 2.5 dp1.
- DEM: restitution 0.5, friction 0.3, overlap at most 5 % of R at an impact speed of 0.02.

Scale (``--set scale=s``, README "Scale and seeds", taichi_lbmdem/scaling.py): the same run with
s times the nodes per length. The Params stay the s = 1 values; the scene applies
- lengths x s: the period nx and the channel height ny - 1 (to the nearest node, halves up:
  ny - 1 = 99 at s = 1.5 gives 149), the diameters, the fines' region (8 <= x <= 78, 2 nodes from
  the walls, 1 node apart), the grains' positions (from the origin: the top wall and the period's
  end sit up to half a node from s times their place), FACE_X, and the node indices THROAT_X and
  the frame crop (nearest node, halves up); the throats' node rows follow the scaled grains;
- tau fixed (nu = 0.05), so that the throat Reynolds number keeps the velocities ~ 1/s: the DEM
  impact speed / s; the time ~ s^2: steps, output_every, frame_every x s^2 (nearest step, halves
  up); the pressure drop per period: the viscous gradient mu U / D^2 ~ s^-3 over a period ~ s,
  so dp1 / s^2; the Mach number falls as 1/s;
- not scaled: stress_points (a count; see scenes/sediment.py) and the density ratio (1).
A scale below 1 that takes the fines below D = 6 nodes (at the defaults: any scale below 1) is
refused. The reference velocity of :func:`groups` is the mean speed in a throat from lubrication
theory: the pressure drop split evenly over the 10 grain columns, each throat a gap h0 between
two cylinders of radius R, where Reynolds' equation gives dp = 12 mu Q int dx / h(x)^3 with
h = h0 + x^2 / R, i.e. dp = (9 pi / 2) mu Q sqrt(R) / h0^(5/2), and so U = Q / h0 =
dp h0^(3/2) / ((9 pi / 2) mu sqrt(R)): 0.0126 in model 1 (h0 = 10, R = 8), against the measured
mean 0.011 (flow_path / 9 rows, the three throats, 1000-2000 steps). At the defaults
Re_p = U D_fine / nu = 1.52 (model 1), St = 0.17, Ga = 0 (neutrally buoyant), Ma = 0.022 / s.

Ensemble members: ``--set perturbation=a`` (in fines diameters) moves every fine of ``seed``'s
layout by a random vector of length <= a D drawn from ``perturbation_seed`` (the member), never
into contact (taichi_lbmdem/ensemble.py). ``seed`` makes the scene's only other random choice,
the fines' positions; the grains are fixed.

Physical units (README, "Physical units", taichi_lbmdem/units.py): ``dx_m`` with
``fluid_viscosity_m2_s`` (dt = (tau - 1/2)/3 dx^2 / nu) or ``time_step_s``, and
``fluid_density_kg_m3``, declare the physical system; ``dp1_pa``, ``fine_diameter_um``,
``grain_diameter_um`` and ``impact_speed_m_s`` then replace dp1, fine_diameter, grain_diameter
and impact_speed (SI_PARAMETERS; converted at scale 1, then scaled as those are; the grains'
centres stay where they are in nodes). Giving both fields of a pair is refused. params.json's
``units`` records dx, dt, rho and every pair's lattice and SI values at the run's scale, and the
``time`` column is in seconds.

Diagnostics (timeseries.csv, summary.json):
- ``penetration_max``, ``penetration_mean``: how far the fines have gone past the rock face
  x_face = 92 (the first grains' upstream edge), following them across the periodic boundary
  [lattice units; negative: still upstream];
- ``flow_path1..3``: flow rate through each entry throat, sum of u_x over its nodes at x = 100
  [lattice units^2 per step], paths numbered from the bottom;
- ``permeability``: Darcy's k = mu <u_x> L / dp with <u_x> the superficial velocity (mean over
  all nodes, solids counting zero), L = nx, mu = rho nu [lattice units^2];
- ``clogged_throats``: throats carrying less than 20 % of the largest flow they have carried.
The same at every scale (D = the fines' diameter at the scale, nu = (tau - 1/2)/3):
- ``time_star``: t nu / D^2 (t in steps);
- ``penetration_max_D``, ``penetration_mean_D``: the penetrations / D;
- ``permeability_D2``: permeability / D^2.
The flow rates are scale-free already (a sum of u_x ~ 1/s over ~ s rows), up to the rounding of
the throats' rows; the ``clogged_throats`` count too.
summary.json's ``groups``: Re_p, Ga (0), St, Ma (scaling.run_groups) at the run's peak mean
speed in the three entry throats over its rows (the flow_path rates' sum over the throats' node
rows) and the fines' diameter.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from taichi_lbmdem import ensemble, scaling, units
from taichi_lbmdem.coupling import SurfaceStressConfig
from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.domain import Domain
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.pore_geometry import darcy_permeability
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.units import Quantity, SIParameter, viscosity_from_tau

FACE_X = 92.0  # upstream edge of the first grain column, at scale 1
THROAT_X = 100  # the column of nodes through the first grains' centres, at scale 1
GRAIN_COLUMNS_X = range(100, 335, 26)  # the grain columns' x at scale 1
#: SI fields that replace lattice fields, converted at scale 1 (README, "Physical units")
SI_PARAMETERS = {
    "dp1_pa": SIParameter("dp1", Quantity.PRESSURE, "Pa"),
    "fine_diameter_um": SIParameter("fine_diameter", Quantity.LENGTH, "um", 1e-6),
    "grain_diameter_um": SIParameter("grain_diameter", Quantity.LENGTH, "um", 1e-6),
    "impact_speed_m_s": SIParameter("impact_speed", Quantity.VELOCITY, "m/s"),
}


@dataclass
class Params:
    nx: int = 350  # lattice nodes along x (the period), at scale 1
    ny: int = 100  # lattice nodes along y (walls on the outer rows), at scale 1
    tau: float = 0.65  # relaxation time of the shear stress; nu = (tau - 1/2)/3
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    streaming: str = "pull"  # population streaming: pull (two buffers) or aa (one, in place; README, "Performance")
    # disc-fluid coupling: inamuro (the paper's), inamuro_exact, bounce_back or psm (README, "Couplings")
    coupling: str = "inamuro"
    model: int = 1  # 1: dp = dp1; 2: dp = 2.5 dp1 (the paper's two models)
    dp1: float = 8e-3  # pressure drop per period of model 1 [lattice pressure] at scale 1 (x scale^-2)
    fines: int = 36  # number of mobile fines
    fine_diameter: float = 6.0  # [lattice units] at scale 1 (x scale)
    grain_diameter: float = 16.0  # [lattice units] at scale 1 (x scale)
    restitution: float = 0.5  # DEM normal restitution
    friction: float = 0.3  # DEM Coulomb friction
    max_overlap: float = 0.05  # DEM overlap at impact_speed, fraction of the radius
    impact_speed: float = 0.02  # DEM reference impact speed [dx/dt] at scale 1 (x scale^-1)
    stress_points: int = 100  # surface-stress quadrature points per disc (the paper: 400)
    seed: int = 3  # seed of the fines' positions (every random choice of the scene)
    steps: int = 50000  # at scale 1 (x scale^2)
    output_every: int = 500  # steps between timeseries rows and particle frames, at scale 1 (x scale^2)
    frame_every: int = 500  # steps between video frames, at scale 1 (x scale^2)
    scale: float = 1.0  # nodes per length relative to the above; diffusive scaling (docstring, "Scale")
    perturbation: float = 0.0  # ensemble member: largest displacement of each fine [fine diameters]; 0: none
    perturbation_seed: int = 0  # ensemble member: seed of the displacements (the layout stays seed's)
    # physical system (README, "Physical units"): None = not given; without dx_m, lattice units only
    dx_m: float | None = None  # node spacing [m] at scale 1 (x 1/scale)
    fluid_viscosity_m2_s: float | None = None  # kinematic viscosity nu [m^2/s]: dt = (tau - 1/2)/3 dx^2 / nu
    time_step_s: float | None = None  # or the time step dt [s] at scale 1 (x 1/scale^2), instead of the viscosity
    fluid_density_kg_m3: float = 1000.0  # fluid density rho_f [kg/m^3] (water), the lattice density 1
    dp1_pa: float | None = None  # model 1's pressure drop per period [Pa], instead of dp1 (model 2: x 2.5)
    fine_diameter_um: float | None = None  # [micrometres], instead of fine_diameter
    grain_diameter_um: float | None = None  # [micrometres], instead of grain_diameter (the grains' centres stay)
    impact_speed_m_s: float | None = None  # DEM reference impact speed [m/s], instead of impact_speed


def lattice(p: Params) -> Params:
    """p with its SI fields converted into the lattice fields they replace (units.lattice_params)."""
    return units.lattice_params(p, SI_PARAMETERS)


def checked_scale(p: Params) -> float:
    """p.scale, refused where it is not positive and finite or takes the fines below 6 nodes."""
    return scaling.check_scale(p.scale, p.fine_diameter)


def channel(p: Params) -> tuple[int, int]:
    """nx, ny at p.scale."""
    return scaling.grid(p.nx, p.ny, checked_scale(p), walls_x=False, walls_y=True)


def pressure_drop(p: Params) -> float:
    """The model's pressure drop per period at p.scale."""
    if p.model not in (1, 2):
        raise ConfigError(f"model={p.model} is unknown; use --set model=1 or model=2")
    return scaling.pressure(p.dp1 * (1.0 if p.model == 1 else 2.5), checked_scale(p))


def throat_speed(p: Params) -> float:
    """The reference velocity at p.scale: the mean speed in a throat from lubrication theory
    (the module docstring), the pressure drop split evenly over the grain columns."""
    s = checked_scale(p)
    gap = max(26.0 * (p.ny - 1) / 99.0 - p.grain_diameter, 0.0) * s  # h0 between a column's grains
    radius = 0.5 * p.grain_diameter * s
    mu = viscosity_from_tau(p.tau)  # fluid density 1
    per_column = pressure_drop(p) / len(GRAIN_COLUMNS_X)
    return per_column * gap**1.5 / (4.5 * math.pi * mu * math.sqrt(radius))


def groups(p: Params) -> scaling.Groups:
    """Re_p, Ga (0: no gravity acts on the neutrally buoyant fines), density ratio, St, Ma at the
    throat speed and the fines' diameter."""
    p = lattice(p)
    return scaling.dimensionless_groups(throat_speed(p), p.fine_diameter * checked_scale(p), p.tau, 1.0, 0.0)


def grain_layout(p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the fixed grains at p.scale (rows spaced for the s = 1 height ny - 1, then x s)."""
    s = checked_scale(p)
    xs, ys = [], []
    for k, x in enumerate(GRAIN_COLUMNS_X):
        column = (11.0, 37.0, 63.0, 89.0) if k % 2 == 0 else (24.0, 50.0, 76.0)
        xs += [float(x)] * len(column)
        ys += list(column)
    return np.array(xs) * s, np.array(ys) * (p.ny - 1) / 99.0 * s


def throats(p: Params) -> list[tuple[int, int]]:
    """Node rows (first, last) of the three gaps between the first column's grains."""
    _, ys = grain_layout(p)
    first = np.sort(ys[:4])
    cover = 0.5 * p.grain_diameter * checked_scale(p) + 0.5  # grains cover R + 1/2 (coupling.WALL_LAYER_OFFSET)
    return [(int(np.ceil(a + cover)), int(np.floor(b - cover))) for a, b in zip(first[:-1], first[1:])]


def fines_layout(p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Random non-overlapping positions (at least 1 node apart) in the inflow region, at p.scale.
    A perturbation > 0 then moves the fines (ensemble.perturb)."""
    if p.fines < 1:
        raise ConfigError(f"fines={p.fines}: the scene follows at least one fine; use --set fines=1 or more")
    if p.seed < 0:
        raise ConfigError(f"seed={p.seed} must be >= 0 (a seed of NumPy's generator); use --set seed=3")
    s = checked_scale(p)
    nx, ny = channel(p)
    rng = np.random.default_rng(p.seed)
    r = 0.5 * p.fine_diameter * s
    xs, ys = [], []
    for _ in range(200 * p.fines):
        if len(xs) == p.fines:
            break
        x, y = rng.uniform(8.0 * s + r, 78.0 * s - r), rng.uniform(2.0 * s + r, ny - 1 - 2.0 * s - r)
        if all((x - a) ** 2 + (y - b) ** 2 >= (2 * r + 1.0 * s) ** 2 for a, b in zip(xs, ys)):
            xs.append(x)
            ys.append(y)
    if len(xs) < p.fines:
        raise ConfigError(f"fines={p.fines} do not fit in the inflow region; use --set fines=... fewer or smaller")
    fx, fy = np.array(xs), np.array(ys)
    gx, gy = grain_layout(p)
    x, y = np.concatenate([fx, gx]), np.concatenate([fy, gy])
    radius = np.concatenate([np.full(len(fx), r), np.full(len(gx), 0.5 * p.grain_diameter * s)])
    mobile = np.arange(len(x)) < len(fx)
    x, y = ensemble.perturb(x, y, radius, mobile, p.perturbation, p.fine_diameter * s, p.seed, p.perturbation_seed,
                            Domain.from_walls(nx, ny, walls=[Face.TOP, Face.BOTTOM]))
    return x[mobile], y[mobile]


def build(p: Params) -> Scene:
    p = lattice(p)
    s = checked_scale(p)
    dp = pressure_drop(p)
    nx, ny = channel(p)
    walls = {Face.BOTTOM: Wall(), Face.TOP: Wall()}
    scene = Scene(f"porous_model{p.model}", nx, ny, p.tau, steps=scaling.steps(p.steps, s), collision=p.collision,
                  streaming=p.streaming,
                  walls=walls, pressure_drop=dp, output_every=scaling.steps(p.output_every, s))
    fx, fy = fines_layout(p)
    gx, gy = grain_layout(p)
    n_fines = len(fx)
    x = np.concatenate([fx, gx])
    y = np.concatenate([fy, gy])
    fine_diameter = p.fine_diameter * s
    d = np.concatenate([np.full(n_fines, fine_diameter), np.full(len(gx), p.grain_diameter * s)])
    fixed = np.concatenate([np.zeros(n_fines, bool), np.ones(len(gx), bool)])
    impact_speed = scaling.velocity(p.impact_speed, s)
    contact = ContactParams(restitution=p.restitution, friction=p.friction, max_overlap=p.max_overlap,
                            impact_speed=impact_speed)
    scene.add_particles(x, y, d, 1.0, fixed=fixed, contact=contact, stress=SurfaceStressConfig(points=p.stress_points),
                        coupling=p.coupling)
    scene.frame_every = scaling.steps(p.frame_every, s)
    scene.frame_field = "speed"
    scene.frame_crop = (scaling.nodes(80, s), scaling.nodes(186, s), 0, ny)  # the paper shows 80 <= x <= 185
    nu = viscosity_from_tau(p.tau)
    face_x = FACE_X * s
    throat_x = scaling.nodes(THROAT_X, s)
    t_viscous = scaling.viscous_time(fine_diameter, p.tau)
    scene.derived = {"lattice": {"nx": nx, "ny": ny, "fine_diameter": fine_diameter,
                                 "grain_diameter": p.grain_diameter * s, "pressure_drop": dp,
                                 "impact_speed": impact_speed, "steps": scene.steps,
                                 "output_every": scene.output_every, "frame_every": scene.frame_every,
                                 "face_x": face_x, "throat_x": throat_x},
                     "reference_velocity": throat_speed(p), "viscous_time": t_viscous,
                     "groups": dataclasses.asdict(groups(p))}
    system = units.physical_system(p)
    if system is not None:
        system = system.refined(s)
        scene.time_step = system.dt
        scene.units = units.record(system, p.tau, SI_PARAMETERS,
                                   {"dp1": scaling.pressure(p.dp1, s), "fine_diameter": fine_diameter,
                                    "grain_diameter": p.grain_diameter * s, "impact_speed": impact_speed})
    gaps = throats(p)
    throat_rows = sum(b - a + 1 for a, b in gaps)
    track = {"last": fx.copy(), "shift": np.zeros(n_fines)}
    peak = [0.0, 0.0, 0.0]
    throat_peak = {"speed": 0.0}  # the largest mean speed in the three throats of the rows so far
    scene.keep("fines_track", track)
    scene.keep("path_peaks", peak)
    scene.keep("throat_peak", throat_peak)

    def unwrapped_x(sim) -> np.ndarray:
        now = sim.particles.state.pos.to_numpy()[:n_fines, 0].astype(np.float64)
        jump = now - track["last"]
        track["shift"] -= nx * np.round(jump / nx)  # a fine that crossed the period
        track["last"] = now
        return now + track["shift"]

    def path_flow(k: int):
        a, b = gaps[k]
        return lambda sim: float(sim.velocity()[throat_x, a : b + 1, 0].sum())

    def clogged(sim) -> float:
        count, total = 0, 0.0
        for k in range(3):
            q = path_flow(k)(sim)
            total += q
            if sim.step_count >= 1000:
                peak[k] = max(peak[k], q)
            count += int(peak[k] > 0 and q < 0.2 * peak[k])
        throat_peak["speed"] = max(throat_peak["speed"], total / throat_rows)
        return float(count)

    def permeability(sim) -> float:
        return darcy_permeability(float(sim.velocity()[..., 0].mean()), nu, nx, dp)

    def penetration_max(sim) -> float:
        return float(unwrapped_x(sim).max() - face_x)

    def penetration_mean(sim) -> float:  # of the positions penetration_max has just unwrapped
        return float(track["last"].mean() + track["shift"].mean() - face_x)

    scene.add_diagnostic("penetration_max", penetration_max)
    scene.add_diagnostic("penetration_mean", penetration_mean)
    for k in range(3):
        scene.add_diagnostic(f"flow_path{k + 1}", path_flow(k))
    scene.add_diagnostic("permeability", permeability)
    scene.add_diagnostic("clogged_throats", clogged)
    scene.add_diagnostic("time_star", lambda sim: sim.step_count / t_viscous)
    # unwrapping the same positions again finds no jump: penetration_max_D repeats penetration_max
    scene.add_diagnostic("penetration_max_D", lambda sim: penetration_max(sim) / fine_diameter)
    scene.add_diagnostic("penetration_mean_D", lambda sim: penetration_mean(sim) / fine_diameter)
    scene.add_diagnostic("permeability_D2", lambda sim: permeability(sim) / fine_diameter**2)
    scene.on_finish(lambda sim: {"dp": dp, "fines": n_fines, "grains": len(gx), "throat_rows": gaps,
                                 "groups": scaling.run_groups(throat_peak["speed"], fine_diameter, p.tau, 1.0, 0.0,
                                                              "peak mean throat speed")})
    return scene
