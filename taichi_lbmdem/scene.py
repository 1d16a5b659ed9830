"""The public scene API: what a scene file builds and the runner executes.

A scene file is plain Python with no side effects at import. It defines

- ``Params``: a dataclass of every parameter (with defaults and units in the field comments);
  every scene has ``nx`` and ``ny``. ``--set key=value`` overrides any field.
- ``build(p: Params) -> Scene``: returns a :class:`Scene`.

Example (a channel driven by a pressure drop)::

    from dataclasses import dataclass
    from taichi_lbmdem.scene import Scene, Wall, Face

    @dataclass
    class Params:
        nx: int = 64        # nodes along x
        ny: int = 33        # nodes along y (walls on the first and last row)
        tau: float = 0.8    # BGK relaxation time
        dp: float = 1e-3    # pressure drop per period [lattice pressure]
        steps: int = 5000

    def build(p):
        scene = Scene("channel", nx=p.nx, ny=p.ny, tau=p.tau, steps=p.steps,
                      walls={Face.BOTTOM: Wall(), Face.TOP: Wall()}, pressure_drop=p.dp)
        scene.add_diagnostic("centre_speed", lambda sim: float(sim.velocity()[p.nx // 2, p.ny // 2, 0]))
        return scene
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable

import numpy as np

from .boundary import CouplingKind, Face, Wall, WallProfile
from .collision import CollisionKind, CollisionParams, collision_kind
from .errors import ConfigError
from .fluid import FluidConfig
from .render import ColourScale

__all__ = ["CollisionKind", "CollisionParams", "CouplingKind", "Face", "Scene", "Wall", "WallProfile"]

log = logging.getLogger(__name__)

@dataclasses.dataclass
class ParticleSpec:
    """The discs of a scene, as given to :meth:`Scene.add_particles`."""

    x: np.ndarray
    y: np.ndarray
    diameter: np.ndarray
    density: np.ndarray
    fixed: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    omega: np.ndarray
    gravity: tuple
    fluid_density: float
    contact: object
    stress: object
    fixed_forces: np.ndarray
    save_every: int
    coupling: CouplingKind = CouplingKind.INAMURO


Diagnostic = Callable[["object"], float]
Finisher = Callable[["object"], dict]


class Scene:
    """A complete run description: fluid set-up, initial state, diagnostics, run controls.

    Parameters (lattice units unless stated):
        name: scene name written to summary.json.
        nx, ny: grid nodes. tau: relaxation time of the shear stress (> 1/2), nu = (tau - 1/2)/3.
        collision: "bgk" (default), "trt" or "mrt" (README, "Collision operators");
        collision_params: TRT's magic parameter and the MRT rates (default CollisionParams()).
        streaming: "pull" (two buffers) or "aa" (one, in place): FluidConfig.streaming.
        walls: {Face: Wall}; faces not given are periodic (in opposite pairs).
        pressure_drop: p(left) - p(right) per period along x (periodic left/right only).
        body_force: uniform force density (F_x, F_y), Guo forcing.
        obstacle: boolean mask (nx, ny) of static solid nodes.
        steps: default number of steps (the CLI's --steps overrides it).
        output_every: steps between rows of timeseries.csv (and guard checks).
        max_mach: stop the run when max |u| / c_s exceeds this (compressibility error grows as Ma^2).
        time_step: physical seconds per lattice step, for the ``time`` column (1.0: lattice time).

    Attributes set after construction: ``frame_every`` (steps between frames of frames.h5 and
    animation.mp4; 0, the default, records none), ``frame_field`` ("vy" or "speed"),
    ``frame_crop`` ((x0, x1, y0, y1), half-open), ``video`` (False: no MP4), ``video_scale``
    (the MP4's colour scale, see render.ColourScale: "global" over the run, the default,
    "frame" or "fixed:VMAX" in lattice units; the CLI's --video-scale sets it), ``derived`` (a
    dict of what the scene derives from its Params, e.g. its lattice values at a scale and its
    dimensionless groups; params.json records it under ``derived``) and ``units`` (the physical
    system, :func:`taichi_lbmdem.units.record`: dx [m], dt [s], rho [kg/m^3], ...; params.json's
    ``units``, null where None, the default: lattice units only).
    """

    def __init__(
        self,
        name: str,
        nx: int,
        ny: int,
        tau: float,
        steps: int = 1000,
        walls: dict | None = None,
        pressure_drop: float = 0.0,
        body_force: tuple[float, float] = (0.0, 0.0),
        obstacle: np.ndarray | None = None,
        collision: CollisionKind | str = CollisionKind.BGK,
        collision_params: CollisionParams | None = None,
        streaming: str = "pull",
        output_every: int = 100,
        max_mach: float = 0.5,
        time_step: float = 1.0,
    ):
        self.name = name
        self.fluid = FluidConfig(
            nx=int(nx),
            ny=int(ny),
            tau=float(tau),
            faces=dict(walls or {}),
            pressure_drop=float(pressure_drop),
            body_force=tuple(float(v) for v in body_force),
            obstacle=None if obstacle is None else np.asarray(obstacle, dtype=bool),
            collision=collision_kind(collision),
            collision_params=collision_params or CollisionParams(),
            streaming=streaming,
        )
        self.fluid.validate()  # fail on bad input before the scene derives anything from it
        self.steps = int(steps)
        self.output_every = int(output_every)
        self.max_mach = float(max_mach)
        self.time_step = float(time_step)
        self.initial_density: np.ndarray | float = 1.0
        self.initial_velocity: np.ndarray | None = None
        self.diagnostics: list[tuple[str, Diagnostic]] = []
        self.finishers: list[Finisher] = []
        self.kept: dict[str, dict | list | np.ndarray] = {}
        self.params: dict = {}
        self.particles: ParticleSpec | None = None
        self.frame_every = 0  # steps between saved velocity frames (frames.h5) and MP4 frames; 0: none
        self.frame_field = "vy"  # background of the frames: "vy" (vertical velocity) or "speed"
        self.frame_crop: tuple | None = None  # (x0, x1, y0, y1) window of the frames, half-open; None: all
        self.video = True  # write animation.mp4 (the CLI's --no-video turns it off)
        # the MP4's colour scale: "global" (over the run), "frame" or "fixed:VMAX" (lattice units)
        self.video_scale = "global"
        self.derived: dict = {}  # values derived from the Params, recorded in params.json
        self.units: dict | None = None  # the physical system (units.record), params.json's "units"; None: lattice only

    # -- particles -------------------------------------------------------------------
    def add_particles(self, x, y, diameter, density, fixed=None, vx=None, vy=None, omega=None, *,
                      gravity: tuple[float, float] = (0.0, 0.0), fluid_density: float = 1.0,
                      contact=None, stress=None, fixed_forces: bool = False, save_every: int = 0,
                      coupling: str = "inamuro") -> None:
        """Rigid discs (one call per scene; arrays or scalars, lattice units).

        x, y: centres; diameter; density rho_s (the fluid's is ``fluid_density``, normally 1);
        fixed: True for fixed grains (part of the static geometry: no-slip walls the fluid sees,
        DEM partners of the mobile discs, never moved); vx, vy, omega: initial velocities.
        gravity: (g_x, g_y) [dx/dt^2], applied with buoyancy to the discs only (the fluid carries no
        hydrostatic gradient, docs/method.md section 3); zero or neutrally buoyant discs switch it off.
        contact: :class:`taichi_lbmdem.dem.ContactParams` (DEM springs, damping, friction).
        stress: :class:`taichi_lbmdem.coupling.SurfaceStressConfig` (quadrature points, offset).
        fixed_forces: also integrate the fluid force on fixed grains (off: a scene pays for it
        only where it reports the grains' drag).
        save_every: steps between frames of particles.npz (0: every ``output_every`` steps).
        coupling: how the discs (mobile and fixed) meet the fluid, a
        :class:`~taichi_lbmdem.boundary.CouplingKind`: "inamuro" (the default, the source study's:
        Inamuro wall layers and the surface-stress force; ``stress`` configures it),
        "inamuro_exact" (the same, its wall nodes closed at the velocity extrapolated to the exact
        surface),
        "bounce_back" (interpolated bounce-back links, momentum-exchange force) or "psm"
        (partially saturated cells, Noble & Torczynski 1998).
        """
        if self.particles is not None:
            raise ConfigError("add_particles was already called: pass all discs in one call")
        n = np.atleast_1d(np.asarray(x, dtype=np.float64)).size
        try:
            kind = CouplingKind(coupling)
        except ValueError:
            raise ConfigError(f"coupling={coupling!r} is unknown; use one of: "
                              f"{', '.join(k.value for k in CouplingKind)} (e.g. --set coupling=inamuro)") from None

        def full(v, default=0.0):
            return np.broadcast_to(np.asarray(default if v is None else v, dtype=np.float64), (n,)).copy()

        self.particles = ParticleSpec(
            x=full(x), y=full(y), diameter=full(diameter), density=full(density),
            fixed=np.broadcast_to(np.asarray(False if fixed is None else fixed, dtype=bool), (n,)).copy(),
            vx=full(vx), vy=full(vy), omega=full(omega), gravity=tuple(float(g) for g in gravity),
            fluid_density=float(fluid_density), contact=contact, stress=stress,
            fixed_forces=np.broadcast_to(np.asarray(fixed_forces, dtype=bool), (n,)).copy(), save_every=int(save_every),
            coupling=kind,
        )

    # -- geometry --------------------------------------------------------------------
    def obstacle_from_image(self, path, threshold: float | None = None, invert: bool = False,
                            origin: str = "upper", clean: bool = True, nodes_per_pixel: int = 1) -> np.ndarray:
        """Set the obstacle from a segmented PNG or TIFF image and return it.

        Each pixel becomes nodes_per_pixel x nodes_per_pixel nodes (nearest neighbour; default
        1): the image has ny / nodes_per_pixel rows and nx / nodes_per_pixel columns (else a
        ConfigError names the sizes to set).
        Solid: grey level above ``threshold`` (None: Otsu's threshold; colour channels are
        averaged); ``invert``: solid at or below it instead. ``origin="upper"``: image row 0 is the
        top of the domain, y = ny - 1 (as the image is shown), so that node (x, y) is pixel
        (row ny - 1 - y, column x); ``"lower"``: row 0 is y = 0. ``clean``: thin features removed
        or thickened so that every solid and pore is at least 3 nodes across
        (:func:`~taichi_lbmdem.pore_geometry.clean_thin_features`); without it a thin solid is
        refused when the simulation is built. What the cleaning changed is logged and recorded in
        ``derived["image"]`` (params.json). Needs SciPy: ``pip install taichi_lbmdem[image]``.
        """
        from . import pore_geometry

        nx, ny = self.fluid.nx, self.fluid.ny
        grey = pore_geometry.read_grey(path)
        mask, level = pore_geometry.image_to_mask(grey, nx, ny, threshold, invert, origin, nodes_per_pixel)
        record = {"path": str(path), "threshold": level, "otsu": threshold is None, "invert": bool(invert),
                  "origin": origin, "clean": bool(clean), "nodes_per_pixel": int(nodes_per_pixel)}
        if clean:
            mask, report = pore_geometry.clean_thin_features(mask, self.fluid.domain())
            log.info(report.line())
            record["cleaning"] = dataclasses.asdict(report)
        self.fluid.obstacle = mask
        self.fluid.validate()
        self.derived["image"] = record
        return mask

    # -- initial state ---------------------------------------------------------------
    def set_initial(self, density: np.ndarray | float = 1.0, velocity: np.ndarray | None = None) -> None:
        """Start from equilibrium at this density (nx, ny) and velocity (nx, ny, 2)."""
        nx, ny = self.fluid.nx, self.fluid.ny
        density = np.broadcast_to(np.asarray(density, dtype=np.float64), (nx, ny))
        if velocity is not None:
            velocity = np.asarray(velocity, dtype=np.float64)
            if velocity.shape != (nx, ny, 2):
                raise ConfigError(f"initial velocity has shape {velocity.shape}, "
                                  f"expected (nx, ny, 2) = ({nx}, {ny}, 2)")
        self.initial_density = density
        self.initial_velocity = velocity

    # -- outputs ---------------------------------------------------------------------
    def add_diagnostic(self, name: str, fn: Diagnostic) -> None:
        """A column of timeseries.csv: fn(sim) -> float, evaluated every output_every steps.

        Its last value is also written to summary.json under the same name.
        """
        if not name.isidentifier():
            raise ConfigError(f"diagnostic name {name!r} must be an identifier (letters, digits, _)")
        self.diagnostics.append((name, fn))

    def keep(self, name: str, container: dict | list | np.ndarray) -> None:
        """Register state a diagnostic keeps between rows (a running peak, an unwrapped position):
        a dict of numbers or arrays, a list of numbers or an array, changed in place. Checkpoints
        save it and a resumed run restores it, so that its columns continue as if never stopped."""
        if not name.isidentifier() or name in self.kept:
            raise ConfigError(f"kept state name {name!r} must be a new identifier")
        self.kept[name] = container

    def on_finish(self, fn: Finisher) -> None:
        """fn(sim) -> dict of final results merged into summary.json at the end of the run."""
        self.finishers.append(fn)

    def validate(self) -> None:
        self.fluid.validate()
        if self.steps < 0:
            raise ConfigError(f"steps={self.steps} must be >= 0")
        if self.output_every < 1:
            raise ConfigError(f"output_every={self.output_every} must be >= 1")
        if self.frame_every < 0:
            raise ConfigError(f"frame_every={self.frame_every} must be >= 0 (0: no frames)")
        ColourScale.parse(self.video_scale, "video_scale")
        if not (math.isfinite(self.time_step) and self.time_step > 0):
            raise ConfigError(f"time_step={self.time_step} must be a positive number of seconds per step")


def dataclass_fields(params_type) -> dict:
    return {f.name: f for f in dataclasses.fields(params_type)}
