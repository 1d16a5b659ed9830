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

Diagnostics (timeseries.csv, summary.json):
- ``penetration_max``, ``penetration_mean``: how far the fines have gone past the rock face
  x_face = 92 (the first grains' upstream edge), following them across the periodic boundary
  [lattice units; negative: still upstream];
- ``flow_path1..3``: flow rate through each entry throat, sum of u_x over its nodes at x = 100
  [lattice units^2 per step], paths numbered from the bottom;
- ``permeability``: Darcy's k = mu <u_x> L / dp with <u_x> the superficial velocity (mean over
  all nodes, solids counting zero), L = nx, mu = rho nu [lattice units^2];
- ``clogged_throats``: throats carrying less than 20 % of the largest flow they have carried.
"""

from dataclasses import dataclass

import numpy as np

from taichi_lbmdem.coupling import SurfaceStressConfig
from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.scene import Face, Scene, Wall

FACE_X = 92.0  # upstream edge of the first grain column
THROAT_X = 100  # the column of nodes through the first grains' centres


@dataclass
class Params:
    nx: int = 350  # lattice nodes along x (the period)
    ny: int = 100  # lattice nodes along y (walls on the outer rows)
    tau: float = 0.65  # relaxation time of the shear stress; nu = (tau - 1/2)/3
    collision: str = "bgk"  # collision operator: bgk (the paper's), trt or mrt (README, "Collision operators")
    # disc-fluid coupling: inamuro (the paper's), inamuro_exact, bounce_back or psm (README, "Couplings")
    coupling: str = "inamuro"
    model: int = 1  # 1: dp = dp1; 2: dp = 2.5 dp1 (the paper's two models)
    dp1: float = 8e-3  # pressure drop per period of model 1 [lattice pressure]
    fines: int = 36  # number of mobile fines
    fine_diameter: float = 6.0  # [lattice units]
    grain_diameter: float = 16.0  # [lattice units]
    restitution: float = 0.5  # DEM normal restitution
    friction: float = 0.3  # DEM Coulomb friction
    max_overlap: float = 0.05  # DEM overlap at impact_speed, fraction of the radius
    impact_speed: float = 0.02  # DEM reference impact speed [dx/dt]
    stress_points: int = 100  # surface-stress quadrature points per disc (the paper: 400)
    seed: int = 3  # seed of the fines' positions
    steps: int = 50000
    output_every: int = 500  # steps between timeseries rows and particle frames
    frame_every: int = 500  # steps between video frames


def grain_layout(p: Params) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for k, x in enumerate(range(100, 335, 26)):
        column = (11.0, 37.0, 63.0, 89.0) if k % 2 == 0 else (24.0, 50.0, 76.0)
        xs += [float(x)] * len(column)
        ys += list(column)
    return np.array(xs), np.array(ys) * (p.ny - 1) / 99.0


def throats(p: Params) -> list[tuple[int, int]]:
    """Node rows (first, last) of the three gaps between the first column's grains."""
    _, ys = grain_layout(p)
    first = np.sort(ys[:4])
    cover = 0.5 * p.grain_diameter + 0.5  # grains cover R + 1/2 (coupling.WALL_LAYER_OFFSET)
    return [(int(np.ceil(a + cover)), int(np.floor(b - cover))) for a, b in zip(first[:-1], first[1:])]


def fines_layout(p: Params) -> tuple[np.ndarray, np.ndarray]:
    """Random non-overlapping positions (at least 1 node apart) in the inflow region."""
    if p.fines < 1:
        raise ConfigError(f"fines={p.fines}: the scene follows at least one fine; use --set fines=1 or more")
    if p.seed < 0:
        raise ConfigError(f"seed={p.seed} must be >= 0 (a seed of NumPy's generator); use --set seed=3")
    rng = np.random.default_rng(p.seed)
    r = 0.5 * p.fine_diameter
    xs, ys = [], []
    for _ in range(200 * p.fines):
        if len(xs) == p.fines:
            break
        x, y = rng.uniform(8.0 + r, 78.0 - r), rng.uniform(2.0 + r, p.ny - 3.0 - r)
        if all((x - a) ** 2 + (y - b) ** 2 >= (2 * r + 1.0) ** 2 for a, b in zip(xs, ys)):
            xs.append(x)
            ys.append(y)
    if len(xs) < p.fines:
        raise ConfigError(f"fines={p.fines} do not fit in the inflow region; use --set fines=... fewer or smaller")
    return np.array(xs), np.array(ys)


def build(p: Params) -> Scene:
    if p.model not in (1, 2):
        raise ConfigError(f"model={p.model} is unknown; use --set model=1 or model=2")
    dp = p.dp1 * (1.0 if p.model == 1 else 2.5)
    walls = {Face.BOTTOM: Wall(), Face.TOP: Wall()}
    scene = Scene(f"porous_model{p.model}", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision, walls=walls,
                  pressure_drop=dp, output_every=p.output_every)
    fx, fy = fines_layout(p)
    gx, gy = grain_layout(p)
    n_fines = len(fx)
    x = np.concatenate([fx, gx])
    y = np.concatenate([fy, gy])
    d = np.concatenate([np.full(n_fines, p.fine_diameter), np.full(len(gx), p.grain_diameter)])
    fixed = np.concatenate([np.zeros(n_fines, bool), np.ones(len(gx), bool)])
    contact = ContactParams(restitution=p.restitution, friction=p.friction, max_overlap=p.max_overlap,
                            impact_speed=p.impact_speed)
    scene.add_particles(x, y, d, 1.0, fixed=fixed, contact=contact, stress=SurfaceStressConfig(points=p.stress_points),
                        coupling=p.coupling)
    scene.frame_every = p.frame_every
    scene.frame_field = "speed"
    scene.frame_crop = (80, 186, 0, p.ny)  # the paper shows 80 <= x <= 185
    nu = (p.tau - 0.5) / 3.0
    gaps = throats(p)
    track = {"last": fx.copy(), "shift": np.zeros(n_fines)}
    peak = [0.0, 0.0, 0.0]
    scene.keep("fines_track", track)
    scene.keep("path_peaks", peak)

    def unwrapped_x(sim) -> np.ndarray:
        now = sim.particles.state.pos.to_numpy()[:n_fines, 0].astype(np.float64)
        jump = now - track["last"]
        track["shift"] -= p.nx * np.round(jump / p.nx)  # a fine that crossed the period
        track["last"] = now
        return now + track["shift"]

    def path_flow(k: int):
        a, b = gaps[k]
        return lambda sim: float(sim.velocity()[THROAT_X, a : b + 1, 0].sum())

    def clogged(sim) -> float:
        count = 0
        for k in range(3):
            q = path_flow(k)(sim)
            if sim.step_count >= 1000:
                peak[k] = max(peak[k], q)
            count += int(peak[k] > 0 and q < 0.2 * peak[k])
        return float(count)

    def permeability(sim) -> float:
        return float(nu * sim.velocity()[..., 0].mean() * p.nx / dp)

    scene.add_diagnostic("penetration_max", lambda sim: float(unwrapped_x(sim).max() - FACE_X))
    scene.add_diagnostic("penetration_mean", lambda sim: float(track["last"].mean() + track["shift"].mean() - FACE_X))
    for k in range(3):
        scene.add_diagnostic(f"flow_path{k + 1}", path_flow(k))
    scene.add_diagnostic("permeability", permeability)
    scene.add_diagnostic("clogged_throats", clogged)
    scene.on_finish(lambda sim: {"dp": dp, "fines": n_fines, "grains": len(gx), "throat_rows": gaps})
    return scene
