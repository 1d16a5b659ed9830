"""Pressure-driven flow through a rock given as a segmented image, with or without fines.

The rock is an image (PNG or TIFF), one node per pixel, read by ``Scene.obstacle_from_image``:
solid where the grey level is above ``threshold`` (none: Otsu's threshold), ``invert`` for
images with dark grains; ``origin=upper``: image row 0 is the top of the domain, y = ny - 1.
``nodes_per_pixel=n`` refines the lattice under the same image (each pixel n x n nodes; keep the
Reynolds number with dp / n^2). Features thinner than 3 nodes are cleaned (``clean``; what
changed is logged and recorded in params.json under ``derived.image.cleaning``). The default
image, scenes/data/rock.png (192 x 96, written by scenes/data/make_rock.py from a seeded,
periodic Gaussian random field), is periodic along both axes, so the flow is too: a periodic
sample of a larger rock, driven left to right by the pressure drop ``dp`` per period (as
scenes/porous.py). ``side_walls=true`` puts Inamuro walls on the rows y = 0 and y = ny - 1
instead, for images that are not periodic across y (their left and right edges still meet
across the periodic x face).

Choices (lattice units, dx = dt = 1):
- tau = 0.8 (nu = 0.1); dp = 1e-2 per period: at the default image the largest speed is 0.012
  (Mach 0.02) and the pore Reynolds number u_max d50 / nu = 1.7 (laminar: Darcy's regime).
- 8,000 steps: the permeability is steady to 1e-6 by 4,000 (README, "Rock from an image").
- fines (``fines=N``, default 0): neutrally buoyant discs of D = 6 placed at random (seeded) in
  the pore where their covered nodes keep 1 node from the solid and 1 node from each other; the
  DEM contact law of scenes/porous.py. The DEM knows discs and planes, not masks, so the rock
  meets the fines through contact grains: fixed discs of D = 0.9 on every node of the solid's
  interior shell (the solid nodes with no pore neighbour next to those with one), each covering
  its own node only, never a wall node: the fluid sees the image's geometry unchanged. On a flat
  face their surfaces lie 0.55 nodes behind the wall nodes, and a fine touching them covers the
  rock's wall layer, as a fine touching a grain in scenes/porous.py covers the grain's. The
  small grains stiffen the contact (the law resolves the smallest pair's overlap), so the DEM
  takes more sub-steps than in scenes/porous.py. Couplings: inamuro or inamuro_exact (the contact
  grains hold no fluid of their own).

Diagnostics (params.json ``derived.geometry``, computed once from the cleaned mask, side walls
counted as solid rows): ``porosity``, ``connected_porosity`` (the pore connected across the
period along x, taichi_lbmdem/pore_geometry.py), ``pore_size`` (local thickness: mean, d10, d50,
d90 and a histogram). Timeseries and summary.json: ``permeability`` = mu <u_x> L / dp
(pore_geometry.darcy_permeability, as scenes/porous.py) [lattice units^2], ``permeability_d50``
= k / d50^2, ``permeability_pixel2`` = k / nodes_per_pixel^2 [pixels^2, compares across
``nodes_per_pixel``], and
with fines ``penetration_mean`` (mean displacement of the fines along x, unwrapped across the
period [lattice units]).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from taichi_lbmdem import pore_geometry
from taichi_lbmdem.coupling import WALL_LAYER_OFFSET, SurfaceStressConfig
from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.units import viscosity_from_tau

ROCK = Path(__file__).resolve().parent / "data" / "rock.png"
COUPLINGS = ("inamuro", "inamuro_exact")
CONTACT_DIAMETER = 0.9  # of the contact grains: R + 1/2 < 1, a grain covers its own node only


@dataclass
class Params:
    image: str = ""  # segmented PNG or TIFF, one pixel per node; "": scenes/data/rock.png
    nx: int = 192  # nodes along x: the image's columns
    ny: int = 96  # nodes along y: the image's rows
    threshold: float | None = None  # grey level above which a pixel is solid; None: Otsu's threshold
    invert: bool = False  # solid at or below the threshold (dark grains) instead
    origin: str = "upper"  # upper: image row 0 is the top (y = ny - 1); lower: row 0 is y = 0
    clean: bool = True  # clean features thinner than 3 nodes (README, "Rock from an image")
    nodes_per_pixel: int = 1  # each pixel becomes n x n nodes (nearest neighbour): nx, ny = n x the image's
    side_walls: bool = False  # Inamuro walls on the rows y = 0 and y = ny - 1 (False: periodic across y)
    tau: float = 0.8  # relaxation time of the shear stress; nu = (tau - 1/2)/3
    collision: str = "bgk"  # collision operator: bgk, trt or mrt (README, "Collision operators")
    streaming: str = "pull"  # population streaming: pull or aa (README, "Performance")
    coupling: str = "inamuro"  # disc-fluid coupling of the fines: inamuro or inamuro_exact
    dp: float = 1e-2  # pressure drop per period along x [lattice pressure]
    fines: int = 0  # number of mobile fines (0: fluid only)
    fine_diameter: float = 6.0  # [lattice units]
    restitution: float = 0.5  # DEM normal restitution
    friction: float = 0.3  # DEM Coulomb friction
    max_overlap: float = 0.05  # DEM overlap at impact_speed, fraction of the radius
    impact_speed: float = 0.01  # DEM reference impact speed [dx/dt]
    stress_points: int = 100  # surface-stress quadrature points per fine
    seed: int = 0  # seed of the fines' positions
    steps: int = 8000
    output_every: int = 500  # steps between timeseries rows
    frame_every: int = 1000  # steps between video frames


def image_path(p: Params) -> Path:
    return Path(p.image) if p.image else ROCK


def disc_footprint(radius: float) -> np.ndarray:
    """Offsets (dx, dy) of the nodes a disc centred on a node covers: |d| <= R + 1/2
    (coupling.WALL_LAYER_OFFSET)."""
    reach = int(np.floor(radius + WALL_LAYER_OFFSET))
    d = np.arange(-reach, reach + 1)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    inside = dx * dx + dy * dy <= (radius + WALL_LAYER_OFFSET) ** 2
    return np.stack([dx[inside], dy[inside]], axis=-1)


def fits(region: np.ndarray, radius: float, domain, outside: bool = False) -> np.ndarray:
    """Nodes where a disc of this radius centred there covers only nodes of ``region``
    (periodic axes wrap; beyond a wall face counts as ``outside``)."""
    out = region.copy()
    nx, ny = region.shape
    for dx, dy in disc_footprint(radius):
        shifted = np.roll(region, (-dx, -dy), axis=(0, 1))
        if not domain.periodic_x:  # node x looks at x + dx
            if dx > 0:
                shifted[nx - dx:, :] = outside
            elif dx < 0:
                shifted[:-dx, :] = outside
        if not domain.periodic_y:
            if dy > 0:
                shifted[:, ny - dy:] = outside
            elif dy < 0:
                shifted[:, :-dy] = outside
        out &= shifted
    return out


def spread(candidates: np.ndarray, spacing: float, domain, rng=None) -> np.ndarray:
    """Greedy choice among candidate nodes (k, 2), in order (or shuffled by rng), of those at
    least ``spacing`` from every one chosen before (periodic minimum image)."""
    order = np.arange(len(candidates)) if rng is None else rng.permutation(len(candidates))
    chosen = np.zeros((0, 2))
    for k in order:
        c = candidates[k]
        dx, dy = domain.min_image_np(chosen[:, 0] - c[0], chosen[:, 1] - c[1])
        if len(chosen) and (dx * dx + dy * dy).min() < spacing**2:
            continue
        chosen = np.vstack([chosen, c[None].astype(np.float64)])
    return chosen


def contact_grains(solid: np.ndarray, domain) -> np.ndarray:
    """Centres (k, 2) of the contact grains: every node of the solid's interior shell (solid nodes
    with no pore 8-neighbour, next to one that has one), each grain covering its own node only."""
    interior = fits(solid, 1.0, domain, outside=True)  # |d| <= 1.5: the 3 x 3 neighbourhood is solid
    shell = interior & ~fits(interior, 1.0, domain, outside=True)
    return np.argwhere(shell).astype(np.float64)


def fines_layout(p: Params, solid: np.ndarray, domain) -> np.ndarray:
    """Centres (fines, 2) at random pore nodes (seeded) where a fine's covered nodes keep one
    node from the solid, their covered nodes one node apart."""
    if p.seed < 0:
        raise ConfigError(f"seed={p.seed} must be >= 0 (a seed of NumPy's generator); use --set seed=0")
    if not p.fine_diameter >= 6.0:
        raise ConfigError(f"fine_diameter={p.fine_diameter}: the fines' drag needs D >= 6 nodes; "
                          "use --set fine_diameter=6 or more")
    room = fits(fits(~solid, 1.0, domain), 0.5 * p.fine_diameter, domain)
    rng = np.random.default_rng(p.seed)
    spacing = p.fine_diameter + 2.0 * WALL_LAYER_OFFSET + 1.0
    chosen = spread(np.argwhere(room), spacing, domain, rng)
    if len(chosen) < p.fines:
        raise ConfigError(f"fines={p.fines} do not fit in the pore (room for {len(chosen)} of D = "
                          f"{p.fine_diameter:g}); use --set fines={len(chosen)} or fewer")
    return chosen[: p.fines]


def add_fines(scene: Scene, p: Params, solid: np.ndarray, geometry_mask: np.ndarray, domain) -> None:
    """The fines, the contact grains that hold them out of the rock, and their diagnostic."""
    fines = fines_layout(p, geometry_mask, domain)
    grains = contact_grains(solid, domain)
    x = np.concatenate([fines[:, 0], grains[:, 0]])
    y = np.concatenate([fines[:, 1], grains[:, 1]])
    d = np.concatenate([np.full(len(fines), p.fine_diameter), np.full(len(grains), CONTACT_DIAMETER)])
    fixed = np.arange(len(x)) >= len(fines)
    contact = ContactParams(restitution=p.restitution, friction=p.friction, max_overlap=p.max_overlap,
                            impact_speed=p.impact_speed)
    scene.add_particles(x, y, d, 1.0, fixed=fixed, contact=contact, stress=SurfaceStressConfig(points=p.stress_points),
                        coupling=p.coupling)
    scene.derived["fines"] = {"fines": len(fines), "contact_grains": len(grains)}
    n, nx = len(fines), p.nx
    track = {"last": fines[:, 0].copy(), "shift": np.zeros(n), "start": fines[:, 0].copy()}
    scene.keep("fines_track", track)

    def penetration_mean(sim) -> float:
        now = sim.particles.state.pos.to_numpy()[:n, 0].astype(np.float64)
        track["shift"] -= nx * np.round((now - track["last"]) / nx)  # a fine that crossed the period
        track["last"] = now
        return float((now + track["shift"] - track["start"]).mean())

    scene.add_diagnostic("penetration_mean", penetration_mean)


def build(p: Params) -> Scene:
    if p.coupling not in COUPLINGS:
        raise ConfigError(f"coupling={p.coupling!r}: the rock's contact grains need an Inamuro coupling; "
                          f"use --set coupling=inamuro or coupling=inamuro_exact")
    if p.fines < 0:
        raise ConfigError(f"fines={p.fines} must be >= 0 (0: fluid only); use --set fines=12")
    if p.dp <= 0:
        raise ConfigError(f"dp={p.dp} must be > 0: the permeability is measured under a pressure drop; "
                          "use --set dp=1e-2")
    walls = {Face.BOTTOM: Wall(), Face.TOP: Wall()} if p.side_walls else {}
    scene = Scene("rock_image", p.nx, p.ny, p.tau, steps=p.steps, collision=p.collision, streaming=p.streaming,
                  walls=walls, pressure_drop=p.dp, output_every=p.output_every)
    solid = scene.obstacle_from_image(image_path(p), threshold=p.threshold,
                                      invert=p.invert, origin=p.origin, clean=p.clean,
                                      nodes_per_pixel=p.nodes_per_pixel)
    domain = scene.fluid.domain()
    geometry_mask = solid | pore_geometry.face_rows(domain)  # the wall faces' rows are wall nodes
    geometry = pore_geometry.geometry_summary(geometry_mask, domain)
    scene.derived["geometry"] = geometry
    nu = viscosity_from_tau(p.tau)
    d50 = geometry["pore_size"]["d50"]

    def permeability(sim) -> float:
        return pore_geometry.darcy_permeability(float(sim.velocity()[..., 0].mean()), nu, p.nx, p.dp)

    scene.add_diagnostic("permeability", permeability)
    scene.add_diagnostic("permeability_d50", lambda sim: permeability(sim) / d50**2 if d50 > 0 else 0.0)
    scene.add_diagnostic("permeability_pixel2", lambda sim: permeability(sim) / p.nodes_per_pixel**2)
    scene.frame_every = p.frame_every
    scene.frame_field = "speed"
    if p.fines > 0:
        add_fines(scene, p, solid, geometry_mask, domain)
    scene.on_finish(lambda sim: {"porosity": geometry["porosity"],
                                 "connected_porosity": geometry["connected_porosity"],
                                 "pore_size_d50": d50})
    return scene
