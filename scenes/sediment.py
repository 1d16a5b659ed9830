"""Sedimentation in a closed box (the source study's section 3, figures 3-4).

81 x 81 lattice, Inamuro walls on all four sides, heavier-than-fluid discs released at rest
from a loose packing in the upper part. They settle under gravity minus buoyancy (added to the
discs; the fluid carries no hydrostatic gradient), push the fluid out from under them (it rises
along the side walls) and consolidate into a bed.

Choices for what the paper leaves open (lattice units, dx = dt = 1):
- 35 discs, D = 7 +- 10 % (uniform, seeded), in 5 staggered rows of 7 with gaps of ~3 nodes:
  the stress circle at R + 1 is resolved (the settling test gives 3.5 % drag error at R = 5).
- rho_s / rho_f = 2.5 (quartz-like grains in water).
- tau = 0.8: nu = 0.1. g = 5e-4: the block sinks at ~0.01-0.02 (measured), so the particle
  Reynolds number U D / nu ~ 1-1.5, the Mach number U sqrt(3) < 0.05 and the Stokes number
  (rho_s / rho_f) Re / 9 ~ 0.3-0.4: viscous drag dominates, inertia is not negligible, as for
  fine sand. The bed forms by ~10,000 steps; the run then follows the slow consolidation to
  70,000 steps, as the paper did.
- DEM: restitution 0.5 (wet impacts are strongly damped), friction 0.3, overlap at most 5 % of
  the radius at an impact speed of 0.02.

Scale (``--set scale=s``, README "Scale and seeds", taichi_lbmdem/scaling.py): the same run with
s times the nodes per length. The Params stay the s = 1 values; the scene applies
- lengths x s: the box's inner width and height (nx - 1, ny - 1, to the nearest node, halves up),
  the diameters, the packing's gaps (1 node beside the walls and between rows, 1.5 below the lid)
  and its jitter (+-0.3); the packing's columns fit the rounded width and its rows hang from the
  rounded lid, so the geometry is exactly similar where (nx - 1) s and (ny - 1) s are whole;
- tau fixed (nu = 0.1), so that the particle Reynolds number U D / nu keeps U ~ 1/s: the DEM
  impact speed / s; the time D / U ~ s^2: steps, output_every, frame_every x s^2 (nearest step,
  halves up); the Galileo number sqrt((rho_s/rho_f - 1) g D^3) / nu: g / s^3; the density ratio
  and the DEM's dimensionless restitution, friction and max_overlap stay, and so does the Stokes
  number (rho_s/rho_f) Re_p / 9; the Mach number falls as 1/s.
- not scaled: stress_points, a count: 25 points on a D = 6 disc, about one per node of the
  stress circle, give the drag of 400 to 0.1 % (README "Speed against accuracy"), and 100 keep
  more than one per node up to s = 3.
A scale below 1 that takes the smallest disc, D (1 - spread) s, below 6 nodes is refused.
The reference velocity of :func:`groups` is Stokes' law (rho_s/rho_f - 1) g D^2 / (18 nu) of a
sphere of the mean diameter: 0.0204 at the defaults, against the block's measured 0.01-0.02 (a
cylinder has no Stokes solution and the box's walls slow it; it is a scale, not a prediction).
At the defaults Re_p = 1.43, Ga = 5.07, St = 0.40, Ma = 0.035 / s.

Ensemble members: ``--set perturbation=a`` (in mean diameters) moves every disc of ``seed``'s
packing by a random vector of length <= a D drawn from ``perturbation_seed`` (the member), never
into contact (taichi_lbmdem/ensemble.py). ``seed`` makes every other random choice (sizes, jitter).

Physical units (README, "Physical units", taichi_lbmdem/units.py): ``dx_m`` with
``fluid_viscosity_m2_s`` (dt = (tau - 1/2)/3 dx^2 / nu) or ``time_step_s``, and
``fluid_density_kg_m3``, declare the physical system; ``gravity_m_s2``, ``diameter_um``,
``particle_density_kg_m3`` and ``impact_speed_m_s`` then replace gravity, diameter, density
and impact_speed (SI_PARAMETERS; converted at scale 1, then scaled as those are). Giving both
fields of a pair is refused. params.json's ``units`` records dx, dt, rho and every pair's
lattice and SI values at the run's scale, and the ``time`` column is in seconds.

Diagnostics (timeseries.csv, summary.json):
- ``bed_height``: 90th percentile of the disc tops y + R [lattice units, from the bottom wall];
- ``bed_porosity``: 1 - the disc area fraction of the box interior below ``bed_height`` (area
  sampled on a 4x finer grid);
- ``lower_porosity``: the same in the fixed region y <= (ny - 1) / 4 (it falls from 1 as the bed
  forms, then slowly as it consolidates);
- ``bed_sag``: mean top height of the outer thirds minus that of the middle third (> 0: the bed
  sags in the middle, as the paper's final state);
- ``particle_kinetic_energy``: sum of M v^2/2 + I Omega^2/2; ``mean_settling_speed``: -<v_y>.
Total fluid mass is the ``mass`` column.
The same at every scale (D = the mean diameter at the scale, nu = (tau - 1/2)/3):
- ``time_star``: t nu / D^2 (t in steps);
- ``bed_height_D``, ``bed_sag_D``: bed_height / D, bed_sag / D;
- ``settling_reynolds``: mean_settling_speed D / nu.
The porosities and ``particle_kinetic_energy`` are scale-free already (in 2D M ~ s^2, v^2 ~ s^-2).
summary.json's ``groups``: Re_p, Ga, St, Ma (scaling.run_groups) at the run's peak
``mean_settling_speed`` over its rows (the block's terminal speed once it has reached it) and the
mean diameter.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np

from taichi_lbmdem import ensemble, scaling, units
from taichi_lbmdem.coupling import SurfaceStressConfig
from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.domain import Domain
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.units import Quantity, SIParameter, viscosity_from_tau

#: SI fields that replace lattice fields, converted at scale 1 (README, "Physical units")
SI_PARAMETERS = {
    "gravity_m_s2": SIParameter("gravity", Quantity.ACCELERATION, "m/s^2"),
    "diameter_um": SIParameter("diameter", Quantity.LENGTH, "um", 1e-6),
    "particle_density_kg_m3": SIParameter("density", Quantity.DENSITY, "kg/m^3"),
    "impact_speed_m_s": SIParameter("impact_speed", Quantity.VELOCITY, "m/s"),
}


@dataclass
class Params:
    nx: int = 81  # lattice nodes along x (walls on the outer rows), at scale 1
    ny: int = 81  # lattice nodes along y, at scale 1
    tau: float = 0.8  # relaxation time of the shear stress; nu = (tau - 1/2)/3
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    streaming: str = "pull"  # population streaming: pull (two buffers) or aa (one, in place; README, "Performance")
    # disc-fluid coupling: inamuro (the paper's), inamuro_exact, bounce_back or psm (README, "Couplings")
    coupling: str = "inamuro"
    rows: int = 5  # rows of discs in the initial packing
    columns: int = 7  # discs per row
    diameter: float = 7.0  # mean disc diameter [lattice units] at scale 1 (x scale)
    spread: float = 0.1  # relative half-width of the uniform diameter distribution
    density: float = 2.5  # disc density rho_s (fluid: 1)
    gravity: float = 5e-4  # g [dx/dt^2] at scale 1 (x scale^-3), pointing down
    restitution: float = 0.5  # DEM normal restitution
    friction: float = 0.3  # DEM Coulomb friction
    max_overlap: float = 0.05  # DEM overlap at impact_speed, fraction of the radius
    impact_speed: float = 0.02  # DEM reference impact speed [dx/dt] at scale 1 (x scale^-1)
    stress_points: int = 100  # surface-stress quadrature points per disc (the paper: 400; see README)
    seed: int = 1  # seed of the packing's random jitter and sizes (every random choice of the scene)
    steps: int = 70000  # at scale 1 (x scale^2)
    output_every: int = 500  # steps between timeseries rows and particle frames, at scale 1 (x scale^2)
    frame_every: int = 500  # steps between video frames, at scale 1 (x scale^2)
    scale: float = 1.0  # nodes per length relative to the above; diffusive scaling (docstring, "Scale")
    perturbation: float = 0.0  # ensemble member: largest displacement of each disc [mean diameters]; 0: none
    perturbation_seed: int = 0  # ensemble member: seed of the displacements (the packing stays seed's)
    # physical system (README, "Physical units"): None = not given; without dx_m, lattice units only
    dx_m: float | None = None  # node spacing [m] at scale 1 (x 1/scale)
    fluid_viscosity_m2_s: float | None = None  # kinematic viscosity nu [m^2/s]: dt = (tau - 1/2)/3 dx^2 / nu
    time_step_s: float | None = None  # or the time step dt [s] at scale 1 (x 1/scale^2), instead of the viscosity
    fluid_density_kg_m3: float = 1000.0  # fluid density rho_f [kg/m^3] (water), the lattice density 1
    gravity_m_s2: float | None = None  # g [m/s^2], instead of gravity
    diameter_um: float | None = None  # mean disc diameter [micrometres], instead of diameter
    particle_density_kg_m3: float | None = None  # disc density rho_s [kg/m^3], instead of density (= rho_s / rho_f)
    impact_speed_m_s: float | None = None  # DEM reference impact speed [m/s], instead of impact_speed


def lattice(p: Params) -> Params:
    """p with its SI fields converted into the lattice fields they replace (units.lattice_params)."""
    return units.lattice_params(p, SI_PARAMETERS)


def checked_scale(p: Params) -> float:
    """p.scale, refused where it is not positive and finite or takes the smallest disc below 6 nodes."""
    return scaling.check_scale(p.scale, p.diameter * (1.0 - p.spread))


def box(p: Params) -> tuple[int, int]:
    """nx, ny at p.scale."""
    return scaling.grid(p.nx, p.ny, checked_scale(p), walls_x=True, walls_y=True)


def settling_speed(p: Params) -> float:
    """The reference velocity at p.scale: Stokes' law (rho_s/rho_f - 1) g D^2 / (18 nu) for a
    sphere of the mean diameter (a scale; see the module docstring)."""
    s = checked_scale(p)
    g = scaling.acceleration(p.gravity, s)
    return (p.density - 1.0) * g * (p.diameter * s) ** 2 / (18.0 * viscosity_from_tau(p.tau))


def groups(p: Params) -> scaling.Groups:
    """Re_p, Ga, density ratio, St, Ma at the settling speed and the mean diameter."""
    p = lattice(p)
    s = checked_scale(p)
    return scaling.dimensionless_groups(settling_speed(p), p.diameter * s, p.tau, p.density,
                                        scaling.acceleration(p.gravity, s))


def packing(p: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Staggered rows in the upper part of the box, with small seeded jitter; no overlaps.
    At p.scale, fitted to the box's rounded width and lid; a perturbation > 0 then moves the discs."""
    for name in ("rows", "columns"):
        if getattr(p, name) < 1:
            raise ConfigError(f"{name}={getattr(p, name)}: the packing needs at least one; use --set {name}=1 or more")
    if p.seed < 0:
        raise ConfigError(f"seed={p.seed} must be >= 0 (a seed of NumPy's generator); use --set seed=1")
    s = checked_scale(p)
    nx, ny = box(p)
    rng = np.random.default_rng(p.seed)
    d = p.diameter * s * (1.0 + p.spread * rng.uniform(-1.0, 1.0, p.rows * p.columns))
    d_max = p.diameter * s * (1.0 + p.spread)
    width = nx - 1
    margin = 1.0 * s + 0.5 * d_max  # centre distance from a side wall
    pitch_x = (width - 2 * margin) / (p.columns - 0.5)
    pitch_y = d_max + 1.0 * s
    xs, ys = [], []
    for row in range(p.rows):
        shift = 0.5 * pitch_x if row % 2 else 0.0
        y = ny - 1 - 0.5 * d_max - 1.5 * s - row * pitch_y
        for col in range(p.columns):
            xs.append(margin + shift + col * pitch_x)
            ys.append(y)
    x = np.array(xs) + s * rng.uniform(-0.3, 0.3, len(xs))
    y = np.array(ys) + s * rng.uniform(-0.3, 0.3, len(ys))
    x, y = ensemble.perturb(x, y, d / 2, np.ones(len(d), bool), p.perturbation, p.diameter * s, p.seed,
                            p.perturbation_seed, Domain.from_walls(nx, ny, walls=list(Face)))
    return x, y, d


def covered_fraction(x, y, radius, x0, x1, y0, y1, refine: int = 4) -> float:
    """Fraction of the rectangle [x0, x1] x [y0, y1] inside any disc (sampled refine x finer than the lattice)."""
    if x1 <= x0 or y1 <= y0:
        return 0.0
    sx = np.arange(x0 + 0.5 / refine, x1, 1.0 / refine)
    sy = np.arange(y0 + 0.5 / refine, y1, 1.0 / refine)
    gx, gy = np.meshgrid(sx, sy, indexing="ij")
    inside = np.zeros(gx.shape, dtype=bool)
    for cx, cy, r in zip(x, y, radius):
        inside |= (gx - cx) ** 2 + (gy - cy) ** 2 <= r * r
    return float(inside.mean())


def build(p: Params) -> Scene:
    p = lattice(p)
    s = checked_scale(p)
    nx, ny = box(p)
    walls = {face: Wall() for face in Face}
    scene = Scene("sediment", nx, ny, p.tau, steps=scaling.steps(p.steps, s), collision=p.collision,
                  streaming=p.streaming, walls=walls,
                  output_every=scaling.steps(p.output_every, s))
    x, y, d = packing(p)
    gravity = scaling.acceleration(p.gravity, s)
    impact_speed = scaling.velocity(p.impact_speed, s)
    contact = ContactParams(restitution=p.restitution, friction=p.friction, max_overlap=p.max_overlap,
                            impact_speed=impact_speed)
    scene.add_particles(x, y, d, p.density, gravity=(0.0, -gravity), contact=contact,
                        stress=SurfaceStressConfig(points=p.stress_points), coupling=p.coupling)
    scene.frame_every = scaling.steps(p.frame_every, s)
    scene.frame_field = "vy"
    radius = d / 2
    mass = p.density * np.pi * radius**2
    inertia = mass * d**2 / 8
    top_wall = ny - 1
    d_mean = p.diameter * s
    nu = viscosity_from_tau(p.tau)
    t_viscous = scaling.viscous_time(d_mean, p.tau)
    scene.derived = {"lattice": {"nx": nx, "ny": ny, "diameter": d_mean, "gravity": gravity,
                                 "impact_speed": impact_speed, "steps": scene.steps,
                                 "output_every": scene.output_every, "frame_every": scene.frame_every},
                     "reference_velocity": settling_speed(p), "viscous_time": t_viscous,
                     "groups": dataclasses.asdict(groups(p))}
    system = units.physical_system(p)
    if system is not None:
        system = system.refined(s)
        scene.time_step = system.dt
        scene.units = units.record(system, p.tau, SI_PARAMETERS, {"gravity": gravity, "diameter": d_mean,
                                                                  "density": p.density, "impact_speed": impact_speed})

    def discs(sim):
        pos = sim.particles.state.pos.to_numpy().astype(np.float64)
        return pos[:, 0], pos[:, 1]

    def bed_height(sim) -> float:
        _, py = discs(sim)
        return float(np.percentile(py + radius, 90))

    def bed_porosity(sim) -> float:
        px, py = discs(sim)
        return 1.0 - covered_fraction(px, py, radius, 0.0, nx - 1.0, 0.0, min(bed_height(sim), top_wall))

    def lower_porosity(sim) -> float:
        px, py = discs(sim)
        return 1.0 - covered_fraction(px, py, radius, 0.0, nx - 1.0, 0.0, top_wall / 4)

    def bed_sag(sim) -> float:
        px, py = discs(sim)
        tops = py + radius
        third = (nx - 1) / 3
        heights = [tops[(px >= k * third) & (px < (k + 1) * third)].max(initial=0.0) for k in range(3)]
        return float(0.5 * (heights[0] + heights[2]) - heights[1])

    def kinetic_energy(sim) -> float:
        v = sim.particles.state.vel.to_numpy().astype(np.float64)
        w = sim.particles.state.omega.to_numpy().astype(np.float64)
        return float(0.5 * (mass * (v**2).sum(axis=1)).sum() + 0.5 * (inertia * w**2).sum())

    scene.add_diagnostic("bed_height", bed_height)
    scene.add_diagnostic("bed_porosity", bed_porosity)
    scene.add_diagnostic("lower_porosity", lower_porosity)
    scene.add_diagnostic("bed_sag", bed_sag)
    scene.add_diagnostic("particle_kinetic_energy", kinetic_energy)
    peak = {"settling_speed": 0.0}  # the largest mean_settling_speed of the rows so far
    scene.keep("settling_peak", peak)

    def settling_speed_now(sim) -> float:
        speed = float(-sim.particles.state.vel.to_numpy()[:, 1].mean())
        peak["settling_speed"] = max(peak["settling_speed"], speed)
        return speed

    scene.add_diagnostic("mean_settling_speed", settling_speed_now)
    scene.add_diagnostic("time_star", lambda sim: sim.step_count / t_viscous)
    scene.add_diagnostic("bed_height_D", lambda sim: bed_height(sim) / d_mean)
    scene.add_diagnostic("bed_sag_D", lambda sim: bed_sag(sim) / d_mean)
    scene.add_diagnostic("settling_reynolds", lambda sim: settling_speed_now(sim) * d_mean / nu)
    area = float(np.pi * (radius**2).sum() / (nx - 1) / (ny - 1))
    scene.on_finish(lambda sim: {"particles": len(d), "solid_area_fraction": area,
                                 "groups": scaling.run_groups(peak["settling_speed"], d_mean, p.tau, p.density,
                                                              gravity, "peak mean_settling_speed")})
    return scene
