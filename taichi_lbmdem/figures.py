"""The paper's figures 4 and 6 from saved run directories, the field recorder that feeds them, and
the ensemble figure of a sweep directory (taichi_lbmdem.sweep).

``frames.h5`` in a run directory, appended to at every saved frame and readable while the run
goes (taichi_lbmdem.store), exported to ``frames.npz`` with the same arrays when the run ends:

- ``step`` (frames,) int64 and ``time`` (frames,) float64;
- ``velocity`` (frames, wx, wy, 2) float32: the fluid velocity on the saved window, lattice units;
- ``density`` (frames, wx, wy) float32: the fluid density rho there, lattice units (the sheets'
  pressure is p = (rho - 1) / 3); every run records it, but the files of run directories written
  before it was recorded (and of such runs resumed since) have none;
- ``solid`` (wx, wy) bool: the solid nodes of the window;
- ``origin`` (2,) int64: the lattice node (x, y) of the window's first node (0, 0 when whole);
- ``grid`` (2,) int64: the full lattice size (nx, ny).

Command line::

    python -m taichi_lbmdem.figures fig4 RUN_DIR --steps 1000,7000,10000 --out assets/fig4.png
    python -m taichi_lbmdem.figures fig6 RUN1 RUN2 --steps 5000,17000,22000,27000 --out assets/fig6.png
        [--colour-scale global|shown|frame|fixed:VMAX[,PMAX]] [--field velocity|pressure|both] [--strict]

The sheets are matplotlib figures, PNG, PDF or SVG by the suffix of --out, with axes in nodes
or in the run's units (params.json ``units``: ``dx`` metres per node, ``dt`` seconds per step).
    python -m taichi_lbmdem.figures sweep SWEEP_DIR [--out FILE.png|.pdf|.svg] [--final KEY]
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .logs import configure as configure_logging
from .output import BASE_COLUMNS, TAIL_COLUMNS, atomic_write
from .render import (
    FIELD_LABELS,
    FIXED_FILL,
    GLOBAL_SCALE,
    MOBILE_FILL,
    OUTLINE,
    SOLID_NODE,
    ColourScale,
    Crop,
    colour_table,
    field_values,
    resolve_crop,
)
from .store import Recorder, read_saved, saved_path

log = logging.getLogger(__name__)

FRAMES_STEM, PARTICLES_STEM = "frames", "particles"
FRAMES_FILE = "frames.npz"
PARTICLES_FILE = "particles.npz"


# ---------------------------------------------------------------------------------------------
# Recording


class FieldRecorder:
    """Velocity (and density) frames of a lattice window, appended to ``frames.h5`` one by one
    (taichi_lbmdem.store: O(1) a frame, readable while the run goes); :meth:`close` exports
    ``frames.npz``. solid: the (nx, ny) solid mask of the full lattice; crop: the saved window
    (x0, x1, y0, y1), half-open, default the whole lattice."""

    def __init__(self, run_dir: str | os.PathLike, solid: np.ndarray, crop: Crop | None = None):
        solid = np.asarray(solid, bool)
        self.grid = solid.shape
        x0, x1, y0, y1 = resolve_crop(*self.grid, crop)
        self.window = (slice(x0, x1), slice(y0, y1))
        self.origin = (x0, y0)
        self.solid = solid[self.window].copy()
        static = {"solid": self.solid, "origin": np.asarray(self.origin, np.int64),
                  "grid": np.asarray(self.grid, np.int64)}
        self.recorder = Recorder(run_dir, FRAMES_STEM, static)
        self.path = self.recorder.npz_path
        self.saved: FieldFrames | None = None  # the frames a resumed recorder continues
        self.density: bool | None = None  # whether the frames hold the density (None: no frame yet)

    @classmethod
    def resume(cls, run_dir: str | os.PathLike, upto: int | None = None) -> FieldRecorder:
        """A recorder that continues the frames already in ``run_dir`` (``frames.h5``, else
        ``frames.npz``), cut back to those up to step ``upto`` (default all); ``saved`` holds
        them."""
        frames = load_frames(run_dir)
        wx, wy = frames.solid.shape
        ox, oy = frames.origin
        solid = np.zeros(frames.grid, bool)
        solid[ox:ox + wx, oy:oy + wy] = frames.solid
        recorder = cls(run_dir, solid, (ox, ox + wx, oy, oy + wy))
        kept = recorder.recorder.resume(int(frames.step[-1]) if upto is None else upto)
        recorder.saved = FieldFrames(step=kept["step"], time=kept["time"], velocity=kept["velocity"],
                                     solid=frames.solid, origin=frames.origin, grid=frames.grid,
                                     density=kept.get("density"))
        recorder.density = "density" in kept if len(kept["step"]) else None
        return recorder

    def add(self, step: int, velocity: np.ndarray, time: float | None = None,
            density: np.ndarray | None = None) -> None:
        """Append the (nx, ny, 2) velocity at ``step`` (``time`` defaults to the step: dt = 1)
        and, if given, the (nx, ny) density; a repeated step is ignored. The first frame decides
        whether the frames hold the density: a resumed recorder whose frames have none (those of
        an earlier version) leaves it out."""
        velocity = np.asarray(velocity)
        if velocity.shape != (*self.grid, 2):
            raise ValueError(f"velocity has shape {velocity.shape}, expected {(*self.grid, 2)}")
        frame = {"step": np.int64(step), "time": np.float64(step if time is None else time),
                 "velocity": velocity[self.window].astype(np.float32)}
        if self.density is None:
            self.density = density is not None
        if self.density:
            if density is None:
                raise ValueError("density: this recorder's frames hold the density; give it")
            density = np.asarray(density)
            if density.shape != self.grid:
                raise ValueError(f"density has shape {density.shape}, expected {self.grid}")
            frame["density"] = density[self.window].astype(np.float32)
        self.recorder.add(frame)

    def close(self, export: bool = True) -> None:
        """Close ``frames.h5``; export: write ``frames.npz`` from it."""
        self.recorder.close(export)


def save_field_frame(run_dir: str | os.PathLike, step: int, velocity: np.ndarray, *,
                     solid: np.ndarray | None = None, crop: Crop | None = None, time: float | None = None,
                     density: np.ndarray | None = None) -> None:
    """Append one frame to ``run_dir``'s frames without keeping a recorder: the first call
    creates them (solid: default no solid nodes; crop: default the whole lattice), later calls
    continue them (and ignore solid and crop). Each call rewrites the store and the npz (O(frames)):
    for many frames keep a :class:`FieldRecorder`."""
    if read_saved(run_dir, FRAMES_STEM) is not None:
        recorder = FieldRecorder.resume(run_dir)
    else:
        velocity = np.asarray(velocity)
        recorder = FieldRecorder(run_dir, np.zeros(velocity.shape[:2], bool) if solid is None else solid, crop)
    recorder.add(step, velocity, time, density)
    recorder.close()


# ---------------------------------------------------------------------------------------------
# Loading


@dataclass(frozen=True)
class FieldFrames:
    """The contents of ``frames.h5`` / ``frames.npz``; density is None in files without it."""

    step: np.ndarray
    time: np.ndarray
    velocity: np.ndarray
    solid: np.ndarray
    origin: tuple[int, int]
    grid: tuple[int, int]
    density: np.ndarray | None = None  # (frames, wx, wy) lattice density; None: not recorded

    def nearest(self, step: int) -> int:
        """Index of the frame nearest to ``step``."""
        return int(np.argmin(np.abs(self.step - step)))


def load_frames(run_dir: str | os.PathLike) -> FieldFrames:
    """The saved fluid frames of a run directory: ``frames.h5`` (also while its run goes on),
    else ``frames.npz``."""
    data = read_saved(run_dir, FRAMES_STEM)
    path = saved_path(run_dir, FRAMES_STEM) or Path(run_dir) / FRAMES_FILE
    if data is None:
        raise ConfigError(f"{path}: no saved fluid frames; run the scene with field frames enabled")
    if len(data["step"]) == 0:
        raise ConfigError(f"{path}: holds no frames")
    return FieldFrames(step=data["step"], time=data["time"], velocity=data["velocity"], solid=data["solid"],
                       origin=tuple(int(v) for v in data["origin"]), grid=tuple(int(v) for v in data["grid"]),
                       density=data.get("density"))


def load_particle_frames(run_dir: str | os.PathLike) -> dict[str, np.ndarray] | None:
    """The arrays of ``particles.h5`` (also while its run goes on), else ``particles.npz``; None
    for a run without discs."""
    data = read_saved(run_dir, PARTICLES_STEM)
    if data is None:
        return None
    return {k: data[k] for k in ("step", "x", "y", "angle", "diameter", "fixed")}


def particles_at(frames: dict[str, np.ndarray] | None, step: int, origin: tuple[int, int]) -> dict | None:
    """The discs of the particle frame nearest to ``step``, in the coordinates of a window whose
    first node is the lattice node ``origin`` (the renderer's input)."""
    if frames is None or len(frames["step"]) == 0:
        return None
    k = int(np.argmin(np.abs(frames["step"] - step)))
    return {"x": frames["x"][k] - origin[0], "y": frames["y"][k] - origin[1], "angle": frames["angle"][k],
            "diameter": frames["diameter"], "fixed": frames["fixed"]}


# ---------------------------------------------------------------------------------------------
# Figures

#: Formats a figure is written in, chosen by the extension of --out: raster PNG, vector PDF and
#: SVG (the shaded field is an image embedded in the vector file, the discs, lines and text vectors).
FIGURE_FORMATS = ("png", "pdf", "svg")
#: What a sheet shades (``--field``): the velocity (u_y for fig. 4, |u| for fig. 6), the
#: pressure p = c_s^2 (rho - 1) = (rho - 1) / 3 beside it, or both, velocity then pressure.
SHEET_FIELDS = ("velocity", "pressure", "both")
PANEL_INCHES = 2.4  # the width of one panel of a sheet


def figure_format(out: str | os.PathLike) -> str:
    """png, pdf or svg, from the extension of ``out``; ConfigError for another."""
    fmt = Path(out).suffix.lstrip(".").lower()
    if fmt not in FIGURE_FORMATS:
        raise ConfigError(f"--out {out}: give a file ending in {', '.join('.' + f for f in FIGURE_FORMATS)}")
    return fmt


@dataclass(frozen=True)
class RunUnits:
    """The physical units of a run directory: params.json's ``units`` block, ``dx`` (metres per
    node), ``dt`` (seconds per step) and ``rho`` (the fluid's density, kg/m^3); None where
    absent (lattice units)."""

    dx: float | None = None
    dt: float | None = None
    rho: float | None = None

    @classmethod
    def of(cls, run_dir: str | os.PathLike) -> RunUnits:
        try:
            units = json.loads((Path(run_dir) / "params.json").read_text()).get("units") or {}
        except (OSError, ValueError, AttributeError):
            return cls()

        def positive(key: str) -> float | None:
            value = units.get(key) if isinstance(units, dict) else None
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0
            return float(value) if ok else None

        return cls(positive("dx"), positive("dt"), positive("rho"))


NO_UNITS = RunUnits()  # lattice units


#: SI prefixes a length, speed or time is shown with: the largest whose value is >= 1.
_PREFIXES = ((1.0, ""), (1e-3, "m"), (1e-6, "\u00b5"))


def _prefixed(value: float, unit: str) -> tuple[float, str]:
    """(the factor from SI to the shown unit, its name) for a typical ``value`` in SI units."""
    for scale, prefix in _PREFIXES:
        if abs(value) >= scale:
            return 1.0 / scale, prefix + unit
    return 1.0 / _PREFIXES[-1][0], _PREFIXES[-1][1] + unit


@dataclass(frozen=True)
class Display:
    """How a sheet shows lattice quantities: in physical units where the run's dx (lengths) and
    dx, dt (speeds, pressure, time) are known, else in lattice units. Each quantity in the shown
    unit is the lattice value times its factor."""

    length: float  # shown length per node
    length_unit: str  # "nodes", "m", "mm" or "um" (micro sign)
    velocity: float
    velocity_unit: str  # "lattice", "m/s", "mm/s", ...
    pressure: float  # lattice p times rho (dx / dt)^2 [Pa], or times (dx / dt)^2 (p / rho_0) without rho
    pressure_unit: str  # "lattice", "Pa" or "m^2/s^2" (superscript two: p / rho_0)
    dt: float | None  # seconds per step; None: the frames' own time

    @classmethod
    def of(cls, units: RunUnits, width: int) -> Display:
        """For a window ``width`` nodes wide: lengths with the prefix that shows its width >= 1."""
        if units.dx is None:
            return cls(1.0, "nodes", 1.0, "lattice", 1.0, "lattice", units.dt)
        to_shown, length_unit = _prefixed(width * units.dx, "m")
        length = units.dx * to_shown
        if units.dt is None:
            return cls(length, length_unit, 1.0, "lattice", 1.0, "lattice", None)
        c = units.dx / units.dt  # metres per second per lattice speed
        to_shown, velocity_unit = _prefixed(0.01 * c, "m/s")  # 0.01: a typical lattice speed
        if units.rho is None:
            return cls(length, length_unit, c * to_shown, velocity_unit, c * c, "m\u00b2/s\u00b2", units.dt)
        return cls(length, length_unit, c * to_shown, velocity_unit, units.rho * c * c, "Pa", units.dt)

    def time(self, step: int, recorded: float) -> str:
        """The panel's time: step x dt in (prefixed) seconds, else the recorded time."""
        if self.dt is None:
            return f"t = {recorded:.6g}"
        to_shown, unit = _prefixed(step * self.dt, "s")
        return f"t = {step * self.dt * to_shown:.4g} {unit}"

    def label(self, quantity: str) -> str:
        """The colour bar's label of u_y, |u| or p."""
        if quantity == "pressure":
            if self.pressure_unit in ("lattice", "Pa"):
                return f"p [{self.pressure_unit}]"
            return f"p/\u03c1\u2080 [{self.pressure_unit}]"
        return f"{FIELD_LABELS[quantity].split(' ')[0]} [{self.velocity_unit}]"


def pressure_of(density: np.ndarray) -> np.ndarray:
    """The lattice pressure deviation p = c_s^2 (rho - 1) = (rho - 1) / 3 (D2Q9, rho_0 = 1)."""
    return (np.asarray(density, np.float64) - 1.0) / 3.0


def match_steps(recorded: np.ndarray, steps: list[int], strict: bool, what: str) -> list[int]:
    """The index of the recorded frame of each requested step. A step counts as recorded only
    when it is one exactly; otherwise the nearest frame stands in, with a warning naming the
    step asked and the one used, or, when ``strict``, a ConfigError. what: names the frames."""
    indices = []
    for step in steps:
        k = int(np.argmin(np.abs(recorded - step)))
        used = int(recorded[k])
        if used != step:
            every = np.unique(np.diff(recorded))
            spacing = f", every {int(every[0])}" if len(every) == 1 else ""
            where = f"{what} has no frame at step {step} (frames at {int(recorded[0])}..{int(recorded[-1])}{spacing})"
            if strict:
                raise ConfigError(f"--steps {step}: {where}; ask for recorded steps or drop --strict")
            log.warning("%s; showing step %d, the nearest", where, used)
        indices.append(k)
    return indices


@dataclass
class FigureRun:
    """A run opened for a figure: its fields, discs, units, the shown window and the chosen frames."""

    frames: FieldFrames
    particles: dict[str, np.ndarray] | None
    indices: list[int]
    crop: Crop  # the shown window, in the saved window's coordinates
    display: Display
    name: str  # the run, in messages
    files: tuple[str, str] = (FRAMES_FILE, PARTICLES_FILE)  # the names of its frame files, in messages

    @classmethod
    def open(cls, run_dir: str | os.PathLike, steps: list[int], crop: Crop | None = None,
             strict: bool = False) -> FigureRun:
        """A run directory's frames (frames.h5, else frames.npz), particle frames (particles.h5,
        else particles.npz) and params.json units."""
        frames = load_frames(run_dir)
        files = tuple((saved_path(run_dir, stem) or Path(default)).name
                      for stem, default in ((FRAMES_STEM, FRAMES_FILE), (PARTICLES_STEM, PARTICLES_FILE)))
        return cls.of(frames, load_particle_frames(run_dir), steps, crop=crop, strict=strict,
                      units=RunUnits.of(run_dir), name=str(run_dir), files=files)

    @classmethod
    def of(cls, frames: FieldFrames, particles: dict[str, np.ndarray] | None, steps: list[int], *,
           crop: Crop | None = None, strict: bool = False, units: RunUnits = NO_UNITS,
           name: str = "the run", files: tuple[str, str] = (FRAMES_FILE, PARTICLES_FILE)) -> FigureRun:
        """Frames and discs (as load_frames and load_particle_frames give them) at the requested
        steps (see :func:`match_steps`); crop: the shown lattice window, default the saved one;
        name: the run, and files: the names of its frame and particle files, in messages."""
        if not steps:
            raise ConfigError("--steps: give at least one step")
        indices = match_steps(frames.step, steps, strict, f"{name}/{files[0]}")
        if particles is not None and len(particles["step"]):
            match_steps(particles["step"], [int(frames.step[i]) for i in indices], strict,
                        f"{name}/{files[1]} (the discs)")
        ox, oy = frames.origin
        window = None if crop is None else (crop[0] - ox, crop[1] - ox, crop[2] - oy, crop[3] - oy)
        window = resolve_crop(*frames.solid.shape, window)
        return cls(frames, particles, indices, window, Display.of(units, window[1] - window[0]), name,
                   tuple(files))

    def quantities(self, velocity: str, field: str) -> list[str]:
        """What the panels of ``field`` (SHEET_FIELDS) shade, velocity (``velocity``: "vy" or
        "speed") first; ConfigError for pressure when the frames hold no density (every run
        records it beside the velocity; the frames of a run directory from a version before that
        have none)."""
        if field not in SHEET_FIELDS:
            raise ConfigError(f"--field {field}: use {', '.join(SHEET_FIELDS)}")
        if field != "velocity" and self.frames.density is None:
            raise ConfigError(f"--field {field}: no pressure recorded in this run ({self.name}/{self.files[0]} "
                              "holds no density frames: it was written by a version that recorded the velocity "
                              "only); rerun the scene, whose frames now hold the density, or use --field velocity")
        return {"velocity": [velocity], "pressure": ["pressure"], "both": [velocity, "pressure"]}[field]

    def values(self, quantity: str) -> np.ndarray:
        """u_y, |u| or p over every recorded frame, within the crop, in the shown units:
        (frames, wx, wy)."""
        x0, x1, y0, y1 = self.crop
        if quantity == "pressure":
            return pressure_of(self.frames.density[:, x0:x1, y0:y1]) * self.display.pressure
        return field_values(self.frames.velocity[:, x0:x1, y0:y1], quantity) * self.display.velocity

    def extent(self) -> tuple[float, float, float, float]:
        """The crop's (left, right, bottom, top) in shown lengths: node i covers i -+ 1/2."""
        x0, x1, y0, y1 = self.crop
        ox, oy = self.frames.origin
        f = self.display.length
        return ((ox + x0 - 0.5) * f, (ox + x1 - 0.5) * f, (oy + y0 - 0.5) * f, (oy + y1 - 0.5) * f)

    def step(self, k: int) -> tuple[int, str]:
        """Step and shown time of chosen frame number ``k``."""
        i = self.indices[k]
        return int(self.frames.step[i]), self.display.time(int(self.frames.step[i]), float(self.frames.time[i]))

    def discs(self, k: int) -> dict | None:
        """The discs at chosen frame number ``k``, in lattice coordinates."""
        return particles_at(self.particles, int(self.frames.step[self.indices[k]]), (0, 0))

    def solid(self) -> np.ndarray:
        x0, x1, y0, y1 = self.crop
        return self.frames.solid[x0:x1, y0:y1]

    def velocity(self, k: int) -> np.ndarray:
        x0, x1, y0, y1 = self.crop
        return self.frames.velocity[self.indices[k], x0:x1, y0:y1]


def _colour_map(quantity: str):
    """The paper's shading: grey ramp for u_y, viridis for |u|; a diverging map for p; solid
    nodes (masked) in slate blue."""
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    base = colormaps["RdBu_r"] if quantity == "pressure" else ListedColormap(colour_table(quantity) / 255.0)
    return base.with_extremes(bad=np.array(SOLID_NODE) / 255.0)


def _shade(ax, run: FigureRun, values: np.ndarray, vmax: float | None, quantity: str):
    """The field (wx, wy), solid nodes masked, on its colour scale (symmetric but for |u|)."""
    vmax = vmax or 1.0  # a fluid at rest: every value is 0 and the scale does not matter
    low = 0.0 if quantity == "speed" else -vmax
    shown = np.ma.array(values.T, mask=run.solid().T)
    return ax.imshow(shown, origin="lower", extent=run.extent(), cmap=_colour_map(quantity), vmin=low, vmax=vmax,
                     interpolation="nearest")


def _draw_discs(ax, discs: dict | None, length: float, rotation: bool = True) -> None:
    """Discs as vector circles (mobile near white, fixed grains brown) with, when ``rotation``,
    a line from the centre of each mobile disc to its rim along its angle."""
    from matplotlib.collections import LineCollection, PatchCollection
    from matplotlib.patches import Circle

    if discs is None or len(discs["x"]) == 0:
        return
    x, y = np.asarray(discs["x"], float) * length, np.asarray(discs["y"], float) * length
    r = 0.5 * np.asarray(discs["diameter"], float) * length
    fixed = np.asarray(discs["fixed"], bool)
    face = np.where(fixed[:, None], np.array(FIXED_FILL), np.array(MOBILE_FILL)) / 255.0
    ax.add_collection(PatchCollection([Circle((a, b), c) for a, b, c in zip(x, y, r)], facecolors=face,
                                      edgecolors=np.array(OUTLINE) / 255.0, linewidths=0.6, zorder=3))
    if rotation:
        mobile = ~fixed
        angle = np.asarray(discs["angle"], float)[mobile]
        rim = np.stack([x[mobile] + r[mobile] * np.cos(angle), y[mobile] + r[mobile] * np.sin(angle)], axis=1)
        segments = np.stack([np.stack([x[mobile], y[mobile]], axis=1), rim], axis=1)
        ax.add_collection(LineCollection(segments, colors=np.array(OUTLINE) / 255.0, linewidths=0.8, zorder=4))


def _streamlines(ax, run: FigureRun, k: int) -> None:
    """Streamlines of chosen frame ``k`` on white, solid nodes shaded, stopping at them, and the
    discs without rotation lines (vectors)."""
    from matplotlib.colors import ListedColormap

    velocity, solid = run.velocity(k), run.solid()
    left, right, bottom, top = run.extent()
    f = run.display.length
    ax.imshow(np.ma.array(np.ones(solid.shape).T, mask=~solid.T), origin="lower", extent=run.extent(),
              cmap=ListedColormap([np.array(SOLID_NODE) / 255.0]), vmin=0, vmax=1, interpolation="nearest")
    u, v = (np.ma.array(velocity[..., c].T, mask=solid.T) for c in (0, 1))
    xs = np.linspace(left + 0.5 * f, right - 0.5 * f, solid.shape[0])
    ys = np.linspace(bottom + 0.5 * f, top - 0.5 * f, solid.shape[1])
    ax.streamplot(xs, ys, u, v, density=1.5, linewidth=0.7, color="black", arrowsize=0.6)
    _draw_discs(ax, run.discs(k), f, rotation=False)


def _frame_axes(ax, run: FigureRun, title: str) -> None:
    """Limits, equal aspect, axis labels in the shown length unit and the panel's title."""
    left, right, bottom, top = run.extent()
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x [{run.display.length_unit}]")
    ax.set_ylabel(f"y [{run.display.length_unit}]")
    ax.set_title(title, fontsize=8)
    ax.tick_params(labelsize=7)


def scale_bar_length(width: float) -> float:
    """A round length (1, 2 or 5 x 10^k) near a fifth of ``width``, for the scale bar."""
    target = width / 5.0
    power = 10.0 ** math.floor(math.log10(target))
    return max((m * power for m in (1, 2, 5) if m * power <= target), default=power)


def _scale_bar(ax, run: FigureRun) -> None:
    """A scale bar in the lower left of the panel, labelled in the shown length unit."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    left, right, _, _ = run.extent()
    length = scale_bar_length(right - left)
    bar = AnchoredSizeBar(ax.transData, length, f"{length:g} {run.display.length_unit}", "lower left", pad=0.3,
                          sep=2, color="black", frameon=True, size_vertical=0, fontproperties={"size": 7})
    bar.patch.set_alpha(0.75)
    ax.add_artist(bar)


@dataclass
class Sheet:
    """A matplotlib figure of panels, rows x columns; the images of its shaded panels by their
    colour bar's label."""

    figure: object
    axes: np.ndarray  # (rows, columns)
    dpi: float
    images: dict[str, list]

    @classmethod
    def make(cls, run: FigureRun, rows: int, columns: int, pixels_per_node: int, bars_below: bool = False) -> Sheet:
        """bars_below: room for colour bars under the panels rather than beside them."""
        from matplotlib.figure import Figure

        x0, x1, y0, y1 = run.crop
        # a panel gets about 0.85 of its share of the width beside tick labels and colour bars
        height = (0.95 if bars_below else 0.85) * PANEL_INCHES * (y1 - y0) / (x1 - x0)
        size = ((PANEL_INCHES * columns + 0.6, (height + 0.35) * rows + 1.1) if bars_below
                else (PANEL_INCHES * columns + 1.6, (height + 0.35) * rows + 0.6))
        figure = Figure(figsize=size, layout="constrained")
        axes = figure.subplots(rows, columns, squeeze=False, sharex=True, sharey=True)
        # the raster resolution: pixels_per_node pixels per node (at least 150 dpi)
        return cls(figure, axes, max(150.0, pixels_per_node * (x1 - x0) / PANEL_INCHES), {})

    def shade(self, panels: list[tuple], run: FigureRun, scale: ColourScale, quantity: str, label: str,
              location: str = "right", beside: list | None = None) -> None:
        """Shade ``panels``, (axes, chosen frame k), of one run and quantity: one colour bar for
        them, or one each with ``--colour-scale frame``; ``location``: the bars' side; beside:
        the axes the one bar is placed by (default the panels')."""
        values = run.values(quantity)
        limits = scale.limits(values, [run.indices[k] for _, k in panels], 1 if quantity == "pressure" else 0)
        images = [_shade(ax, run, values[run.indices[k]], vmax, quantity) for (ax, k), vmax in zip(panels, limits)]
        self.images[label] = images
        if scale.mode == "frame":
            for (ax, _), image in zip(panels, images):
                self.figure.colorbar(image, ax=ax, label=label, shrink=0.9, location=location)
        else:
            beside = beside or [ax for ax, _ in panels]
            self.figure.colorbar(images[0], ax=beside, label=label, shrink=0.8, location=location)

    def write(self, out: str | os.PathLike) -> Path:
        out = Path(out)
        fmt = figure_format(out)
        for ax in self.axes.ravel():
            if ax.has_data():
                ax.label_outer()
            else:
                ax.set_visible(False)
        for column in self.axes.T:  # the x axis under the lowest panel of each column, also above an empty cell
            shown = [ax for ax in column if ax.get_visible()]
            if shown and shown[-1] is not column[-1]:
                shown[-1].tick_params(labelbottom=True)
                shown[-1].set_xlabel(self.axes[-1, 0].get_xlabel())  # the first cell of the last row has a panel
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(out, lambda tmp: self.figure.savefig(tmp, format=fmt, dpi=self.dpi))
        return out


def figure4(run_dir: str | os.PathLike, steps: list[int], out: str | os.PathLike, *, columns: int = 4,
            pixels_per_node: int = 4, field: str = "velocity", scale: ColourScale = GLOBAL_SCALE,
            strict: bool = False) -> Path:
    """Sediment snapshots (paper fig. 4) of a run directory, written as PNG, PDF or SVG by the
    extension of ``out``: see :func:`fig4_sheet`; a step without a recorded frame: see
    :func:`match_steps`."""
    figure_format(out)
    run = FigureRun.open(run_dir, steps, strict=strict)
    return fig4_sheet(run, columns=columns, pixels_per_node=pixels_per_node, field=field, scale=scale).write(out)


def fig4_sheet(run: FigureRun, *, columns: int = 4, pixels_per_node: int = 4, field: str = "velocity",
               scale: ColourScale = GLOBAL_SCALE) -> Sheet:
    """One panel per chosen frame, ``columns`` frames a row, u_y shading (``field`` "pressure":
    p, "both": u_y and p side by side), discs with rotation lines; axes in the run's units, a
    scale bar in the first panel, a colour bar per shaded quantity (per panel with the
    ``frame`` scale)."""
    if columns < 1:
        raise ConfigError(f"--columns {columns} must be >= 1")
    quantities = run.quantities("vy", field)
    count = len(run.indices)
    per_row = min(columns, count)
    sheet = Sheet.make(run, -(-count // per_row), per_row * len(quantities), pixels_per_node)
    panels: dict[str, list] = {q: [] for q in quantities}
    for k in range(count):
        row, column = divmod(k, per_row)
        step, when = run.step(k)
        for n, quantity in enumerate(quantities):
            ax = sheet.axes[row, column * len(quantities) + n]
            panels[quantity].append((ax, k))
            _draw_discs(ax, run.discs(k), run.display.length)
            _frame_axes(ax, run, f"step {step}, {when}" + ("  (p)" if len(quantities) > 1 and n else ""))
    for quantity in quantities:  # the bars right of the whole sheet, not between interleaved columns
        sheet.shade(panels[quantity], run, scale, quantity, run.display.label(quantity), beside=list(sheet.axes.flat))
    _scale_bar(sheet.axes[0, 0], run)
    return sheet


def figure6(run_dir_model1: str | os.PathLike, run_dir_model2: str | os.PathLike, steps: list[int],
            out: str | os.PathLike, crop: Crop | None = None, *, pixels_per_node: int = 4, field: str = "velocity",
            scale: ColourScale = GLOBAL_SCALE, strict: bool = False) -> Path:
    """Fines through porous rock (paper fig. 6) of two run directories (model 1, model 2),
    written as PNG, PDF or SVG by the extension of ``out``: see :func:`fig6_sheet`. crop: the
    lattice window (x0, x1, y0, y1), half-open; default the saved window (the porous scene saves
    the paper's x = 80-185, scaled by its ``scale``). Missing steps as in :func:`figure4`."""
    figure_format(out)
    runs = [FigureRun.open(run_dir, steps, crop, strict) for run_dir in (run_dir_model1, run_dir_model2)]
    return fig6_sheet(runs, pixels_per_node=pixels_per_node, field=field, scale=scale).write(out)


def fig6_sheet(runs: list[FigureRun], *, pixels_per_node: int = 4, field: str = "velocity",
               scale: ColourScale = GLOBAL_SCALE) -> Sheet:
    """One row per chosen frame; per model, its particles over speed shading (``field``
    "pressure": over p, "both": both panels) and its streamlines; each model its own colour
    scales. Axes, scale bar and colour bars as in :func:`fig4_sheet`."""
    quantities = runs[0].quantities("speed", field)
    for run in runs[1:]:
        run.quantities("speed", field)
    group = len(quantities) + 1  # the shaded panels, then the streamlines
    sheet = Sheet.make(runs[0], len(runs[0].indices), len(runs) * group, pixels_per_node, bars_below=True)
    for m, run in enumerate(runs):
        panels: dict[str, list] = {q: [] for q in quantities}
        for k in range(len(run.indices)):
            step, when = run.step(k)
            for n, quantity in enumerate(quantities):
                ax = sheet.axes[k, m * group + n]
                panels[quantity].append((ax, k))
                _draw_discs(ax, run.discs(k), run.display.length)
                name = "pressure" if quantity == "pressure" else "speed"
                _frame_axes(ax, run, f"model {m + 1} {name}, step {step}, {when}")
            ax = sheet.axes[k, m * group + len(quantities)]
            _streamlines(ax, run, k)
            _frame_axes(ax, run, f"model {m + 1} streamlines, step {step}")
        for quantity in quantities:
            sheet.shade(panels[quantity], run, scale, quantity, f"model {m + 1} {run.display.label(quantity)}",
                        location="bottom")  # under its column, not between a model's panels
    _scale_bar(sheet.axes[0, 0], runs[0])
    return sheet


# ---------------------------------------------------------------------------------------------
# Sweeps

def _read_sweep(sweep_dir: Path) -> tuple[list[tuple[str, list[str]]], list[dict]]:
    """The grid of a sweep directory (sweep.json) and the rows of its stats.csv (numbers as floats)."""
    try:
        grid = json.loads((sweep_dir / "sweep.json").read_text())["definition"]["grid"]
        with open(sweep_dir / "stats.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"{sweep_dir}: not a sweep directory with sweep.json and stats.csv ({exc}); give the "
                          "--out of python -m taichi_lbmdem.sweep") from None
    keys = {"point", *(key for key, _ in grid)}
    for row in rows:
        for column, text in row.items():
            if column not in keys:
                row[column] = float(text) if text else math.nan
    return grid, rows


def sweep_figure(sweep_dir: str | os.PathLike, out: str | os.PathLike | None = None, final: str | None = None) -> Path:
    """Every diagnostic of a sweep against time (the step, or the mean ``time_star`` where the
    scene reports one), the mean and its 95 % bootstrap band per parameter point (stats.csv:
    the runs that ended ok); and, for a sweep over two grid parameters, a map of the ``final``
    diagnostic's last mean over them (default: the scene's first diagnostic), annotated with
    the mean and the interval's half-width. Written as PNG, PDF or SVG by the extension of
    ``out`` (default SWEEP_DIR/sweep.png)."""
    from matplotlib.figure import Figure

    sweep_dir = Path(sweep_dir)
    out = Path(out) if out is not None else sweep_dir / "sweep.png"
    fmt = figure_format(out)
    grid, rows = _read_sweep(sweep_dir)
    if not rows:
        raise ConfigError(f"{sweep_dir}/stats.csv has no rows: no run of the sweep ended ok yet")
    diagnostics = [c[:-len("_mean")] for c in rows[0] if c.endswith("_mean")]
    axis = "time_star" if "time_star" in diagnostics else "step"
    shown = [d for d in diagnostics if d != axis]
    mapped = len(grid) == 2
    if final is not None and not mapped:
        raise ConfigError(f"--final {final}: the map needs a sweep over two grid parameters (this one has {len(grid)})")
    if mapped:
        scene_own = [d for d in shown if d not in BASE_COLUMNS and d not in TAIL_COLUMNS]
        final = final or (scene_own or shown)[0]
        if final not in diagnostics:
            raise ConfigError(f"--final {final}: not a diagnostic of the sweep; use one of {', '.join(diagnostics)}")
    points: dict[str, list[dict]] = {}
    for row in rows:
        points.setdefault(row["point"], []).append(row)
    panels = len(shown) + mapped
    columns = min(3, panels)
    rows_of_panels = -(-panels // columns)
    figure = Figure(figsize=(4.6 * columns, 3.4 * rows_of_panels + 0.4 + 0.22 * min(len(points), 12) / columns),
                    layout="constrained")
    axes = figure.subplots(rows_of_panels, columns, squeeze=False).ravel()
    for ax, name in zip(axes, shown):
        for point, series in points.items():
            x = [r["step"] if axis == "step" else r["time_star_mean"] for r in series]
            line, = ax.plot(x, [r[f"{name}_mean"] for r in series], lw=1.4, label=point)
            ax.fill_between(x, [r[f"{name}_ci_low"] for r in series], [r[f"{name}_ci_high"] for r in series],
                            color=line.get_color(), alpha=0.25, lw=0)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(axis)
        ax.grid(alpha=0.3)
    if mapped:
        _final_map(axes[len(shown)], figure, grid, points, final)
    for ax in axes[panels:]:
        ax.set_visible(False)
    handles, labels = axes[0].get_legend_handles_labels()
    figure.legend(handles, labels, loc="outside lower center", ncols=min(len(labels), 4), fontsize=8,
                  title="mean and 95 % bootstrap interval of the runs that ended ok", title_fontsize=8)
    atomic_write(out, lambda tmp: figure.savefig(tmp, format=fmt, dpi=120))
    return out


def _final_map(ax, figure, grid: list[tuple[str, list[str]]], points: dict[str, list[dict]], final: str) -> None:
    """The last mean of ``final`` per point, over the two grid parameters (rows: the first)."""
    from .sweep import point_label

    (row_key, row_values), (column_key, column_values) = grid
    means = np.full((len(row_values), len(column_values)), np.nan)
    for i, a in enumerate(row_values):
        for j, b in enumerate(column_values):
            series = points.get(point_label({row_key: a, column_key: b}))
            if not series:
                ax.text(j, i, "no ok run", ha="center", va="center", fontsize=8)
                continue
            last = series[-1]
            means[i, j] = last[f"{final}_mean"]
            half = (last[f"{final}_ci_high"] - last[f"{final}_ci_low"]) / 2
            text = f"{means[i, j]:.4g}" + ("" if math.isnan(half) else f"\n\u00b1{half:.2g}")
            ax.text(j, i, text, ha="center", va="center", fontsize=8, color="white",
                    bbox={"boxstyle": "round", "fc": "black", "alpha": 0.35, "lw": 0})
    image = ax.imshow(means, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(column_values)), column_values)
    ax.set_yticks(range(len(row_values)), row_values)
    ax.set_xlabel(column_key)
    ax.set_ylabel(row_key)
    ax.set_title(f"final {final} (mean \u00b1 95 % half-width)", fontsize=10)
    figure.colorbar(image, ax=ax)


# ---------------------------------------------------------------------------------------------
# Command line


def _int_list(text: str) -> list[int]:
    try:
        return [int(float(s)) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None


def _crop(text: str) -> Crop:
    values = _int_list(text)
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"{text!r}: give x0,x1,y0,y1")
    return tuple(values)


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m taichi_lbmdem.figures",
                                description="The paper's figures from run directories.")
    sub = p.add_subparsers(dest="figure", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--steps", type=_int_list, required=True,
                        help="comma-separated recorded steps, e.g. 1000,7000,10000 (another step: the nearest "
                             "frame, with a warning)")
    common.add_argument("--out", required=True, help="output file: .png (raster), .pdf or .svg (vector)")
    common.add_argument("--pixels-per-node", type=int, default=4,
                        help="raster resolution of the shaded field: pixels per node (at least 150 dpi)")
    common.add_argument("--backend", default="auto", choices=["auto", "ggui", "fallback"],
                        help="no effect: the sheets are drawn by matplotlib (accepted for older command lines)")
    common.add_argument("--colour-scale", default="global", metavar="global|shown|frame|fixed:VMAX[,PMAX]",
                        help="colour-scale maxima: global over the run's recorded frames (default), over the "
                             "shown frames, each frame its own, or fixed (velocity, pressure; in the colour bar's "
                             "units)")
    common.add_argument("--field", default="velocity", choices=SHEET_FIELDS,
                        help="what the panels shade: the velocity (default), the pressure, or both side by side")
    common.add_argument("--strict", action="store_true",
                        help="a requested step without a recorded frame is an error, not a warning")
    fig4 = sub.add_parser("fig4", parents=[common], help="sedimentation snapshots (paper fig. 4)")
    fig4.add_argument("run", help="run directory with frames (frames.h5 or .npz) and particle frames")
    fig4.add_argument("--columns", type=int, default=4, help="steps per row")
    fig6 = sub.add_parser("fig6", parents=[common], help="fines through porous rock, two models (paper fig. 6)")
    fig6.add_argument("run1", help="model 1 run directory")
    fig6.add_argument("run2", help="model 2 run directory")
    fig6.add_argument("--crop", type=_crop, default=None,
                      help="x0,x1,y0,y1 lattice window (default: the saved one, the paper's x = 80-185 at any scale)")
    sweep = sub.add_parser("sweep", help="a sweep's diagnostics against time, mean and 95 %% band per point, and "
                                         "for two grid parameters a map of a final diagnostic")
    sweep.add_argument("dir", help="sweep directory (the --out of python -m taichi_lbmdem.sweep)")
    sweep.add_argument("--out", default=None, help="output file, .png (default DIR/sweep.png), .pdf or .svg")
    sweep.add_argument("--final", default=None, metavar="KEY",
                       help="the diagnostic of the map (two grid parameters; default: the scene's first)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Make one figure; 0 when written, 2 on bad input (one ``error:`` line)."""
    args = make_parser().parse_args(argv)
    configure_logging()
    try:
        if args.figure == "sweep":
            out = sweep_figure(args.dir, args.out, args.final)
        else:
            options = {"pixels_per_node": args.pixels_per_node, "field": args.field, "strict": args.strict,
                       "scale": ColourScale.parse(args.colour_scale)}
            if args.figure == "fig4":
                out = figure4(args.run, args.steps, args.out, columns=args.columns, **options)
            else:
                out = figure6(args.run1, args.run2, args.steps, args.out, args.crop, **options)
    except ValueError as exc:  # ConfigError included
        log.error("%s", exc)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    # the package's module rather than this __main__ copy, whose logger would miss the package's handler
    from taichi_lbmdem.figures import main as package_main

    sys.exit(package_main())
