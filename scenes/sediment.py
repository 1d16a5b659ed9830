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
"""

from dataclasses import dataclass

import numpy as np

from taichi_lbmdem.coupling import SurfaceStressConfig
from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.scene import Face, Scene, Wall


@dataclass
class Params:
    nx: int = 81  # lattice nodes along x (walls on the outer rows)
    ny: int = 81  # lattice nodes along y
    tau: float = 0.8  # relaxation time of the shear stress; nu = (tau - 1/2)/3
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    # disc-fluid coupling: inamuro (the paper's), inamuro_exact, bounce_back or psm (README, "Couplings")
    coupling: str = "inamuro"
    rows: int = 5  # rows of discs in the initial packing
    columns: int = 7  # discs per row
    diameter: float = 7.0  # mean disc diameter [lattice units]
    spread: float = 0.1  # relative half-width of the uniform diameter distribution
    density: float = 2.5  # disc density rho_s (fluid: 1)
    gravity: float = 5e-4  # g [dx/dt^2], pointing down
    restitution: float = 0.5  # DEM normal restitution
    friction: float = 0.3  # DEM Coulomb friction
    max_overlap: float = 0.05  # DEM overlap at impact_speed, fraction of the radius
    impact_speed: float = 0.02  # DEM reference impact speed [dx/dt]
    stress_points: int = 100  # surface-stress quadrature points per disc (the paper: 400; see README)
    seed: int = 1  # seed of the packing's random jitter and sizes
    steps: int = 70000
    output_every: int = 500  # steps between timeseries rows and particle frames
    frame_every: int = 500  # steps between video frames


def packing(p: Params) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Staggered rows in the upper part of the box, with small seeded jitter; no overlaps."""
    for name in ("rows", "columns"):
        if getattr(p, name) < 1:
            raise ConfigError(f"{name}={getattr(p, name)}: the packing needs at least one; use --set {name}=1 or more")
    if p.seed < 0:
        raise ConfigError(f"seed={p.seed} must be >= 0 (a seed of NumPy's generator); use --set seed=1")
    rng = np.random.default_rng(p.seed)
    d = p.diameter * (1.0 + p.spread * rng.uniform(-1.0, 1.0, p.rows * p.columns))
    d_max = p.diameter * (1.0 + p.spread)
    width = p.nx - 1
    margin = 1.0 + 0.5 * d_max  # centre distance from a side wall
    pitch_x = (width - 2 * margin) / (p.columns - 0.5)
    pitch_y = d_max + 1.0
    xs, ys = [], []
    for row in range(p.rows):
        shift = 0.5 * pitch_x if row % 2 else 0.0
        y = p.ny - 1 - 0.5 * d_max - 1.5 - row * pitch_y
        for col in range(p.columns):
            xs.append(margin + shift + col * pitch_x)
            ys.append(y)
    x = np.array(xs) + rng.uniform(-0.3, 0.3, len(xs))
    y = np.array(ys) + rng.uniform(-0.3, 0.3, len(ys))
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
    walls = {face: Wall() for face in Face}
    scene = Scene("sediment", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision, walls=walls,
                  output_every=p.output_every)
    x, y, d = packing(p)
    contact = ContactParams(restitution=p.restitution, friction=p.friction, max_overlap=p.max_overlap,
                            impact_speed=p.impact_speed)
    scene.add_particles(x, y, d, p.density, gravity=(0.0, -p.gravity), contact=contact,
                        stress=SurfaceStressConfig(points=p.stress_points), coupling=p.coupling)
    scene.frame_every = p.frame_every
    scene.frame_field = "vy"
    radius = d / 2
    mass = p.density * np.pi * radius**2
    inertia = mass * d**2 / 8
    top_wall = p.ny - 1

    def discs(sim):
        pos = sim.particles.state.pos.to_numpy().astype(np.float64)
        return pos[:, 0], pos[:, 1]

    def bed_height(sim) -> float:
        _, py = discs(sim)
        return float(np.percentile(py + radius, 90))

    def bed_porosity(sim) -> float:
        px, py = discs(sim)
        return 1.0 - covered_fraction(px, py, radius, 0.0, p.nx - 1.0, 0.0, min(bed_height(sim), top_wall))

    def lower_porosity(sim) -> float:
        px, py = discs(sim)
        return 1.0 - covered_fraction(px, py, radius, 0.0, p.nx - 1.0, 0.0, top_wall / 4)

    def bed_sag(sim) -> float:
        px, py = discs(sim)
        tops = py + radius
        third = (p.nx - 1) / 3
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
    scene.add_diagnostic("mean_settling_speed", lambda sim: float(-sim.particles.state.vel.to_numpy()[:, 1].mean()))
    area = float(np.pi * (radius**2).sum() / (p.nx - 1) / (p.ny - 1))
    scene.on_finish(lambda sim: {"particles": len(d), "solid_area_fraction": area})
    return scene
