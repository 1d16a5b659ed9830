"""The paper's figures 4 and 6 from saved run directories, the field recorder that feeds them, and
the ensemble figure of a sweep directory (taichi_lbmdem.sweep).

``frames.h5`` in a run directory, appended to at every saved frame and readable while the run
goes (taichi_lbmdem.store), exported to ``frames.npz`` with the same arrays when the run ends:

- ``step`` (frames,) int64 and ``time`` (frames,) float64;
- ``velocity`` (frames, wx, wy, 2) float32: the fluid velocity on the saved window, lattice units;
- ``density`` (frames, wx, wy) float32: the fluid density rho there (pressure = rho / 3), lattice
  units; absent in files written before it was recorded;
- ``solid`` (wx, wy) bool: the solid nodes of the window;
- ``origin`` (2,) int64: the lattice node (x, y) of the window's first node (0, 0 when whole);
- ``grid`` (2,) int64: the full lattice size (nx, ny).

Command line::

    python -m taichi_lbmdem.figures fig4 RUN_DIR --steps 1000,7000,10000 --out assets/fig4.png
    python -m taichi_lbmdem.figures fig6 RUN1 RUN2 --steps 5000,17000,22000,27000 --out assets/fig6.png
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
    PAPER,
    Backend,
    Crop,
    Field,
    FrameRenderer,
    field_scale,
    field_values,
    resolve_crop,
    streamline_image,
    write_png,
)
from .store import Recorder, read_saved

log = logging.getLogger(__name__)

FRAMES_STEM, PARTICLES_STEM = "frames", "particles"
FRAMES_FILE = "frames.npz"
PARTICLES_FILE = "particles.npz"
FIG6_CROP: Crop = (80, 185, 0, 100)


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
    density: np.ndarray | None = None

    def nearest(self, step: int) -> int:
        """Index of the frame nearest to ``step``."""
        return int(np.argmin(np.abs(self.step - step)))


def load_frames(run_dir: str | os.PathLike) -> FieldFrames:
    """The saved fluid frames of a run directory: ``frames.h5`` (also while its run goes on),
    else ``frames.npz``."""
    data = read_saved(run_dir, FRAMES_STEM)
    path = Path(run_dir) / FRAMES_FILE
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


@dataclass
class _Run:
    """A run directory opened for a figure: its fields, discs and the chosen frame indices."""

    frames: FieldFrames
    particles: dict[str, np.ndarray] | None
    indices: list[int]

    @classmethod
    def open(cls, run_dir: str | os.PathLike, steps: list[int]) -> _Run:
        if not steps:
            raise ConfigError("--steps: give at least one step")
        frames = load_frames(run_dir)
        return cls(frames, load_particle_frames(run_dir), [frames.nearest(s) for s in steps])

    def window_crop(self, crop: Crop | None) -> Crop | None:
        """A lattice crop in the coordinates of the saved window."""
        if crop is None:
            return None
        ox, oy = self.frames.origin
        return (crop[0] - ox, crop[1] - ox, crop[2] - oy, crop[3] - oy)

    def vmax(self, field: Field, crop: Crop | None) -> float | None:
        """One colour scale for all chosen frames: the largest over them, within the crop."""
        x0, x1, y0, y1 = resolve_crop(*self.frames.solid.shape, crop)
        values = field_values(self.frames.velocity[self.indices, x0:x1, y0:y1], field)
        return field_scale(values, field)

    def renderer(self, field: Field, crop: Crop | None, title: str, pixels_per_node: int,
                 backend: Backend) -> FrameRenderer:
        window = self.window_crop(crop)
        return FrameRenderer(*self.frames.solid.shape, field=field, crop=window, pixels_per_node=pixels_per_node,
                             vmax=self.vmax(field, window), title=title, backend=backend)

    def scene(self, k: int) -> tuple[np.ndarray, np.ndarray, dict | None, int, float]:
        """velocity, solid, particles, step, time of chosen frame number ``k``."""
        i = self.indices[k]
        step = int(self.frames.step[i])
        return (self.frames.velocity[i], self.frames.solid, particles_at(self.particles, step, self.frames.origin),
                step, float(self.frames.time[i]))


def figure4(run_dir: str | os.PathLike, steps: list[int], out_png: str | os.PathLike, *, columns: int = 4,
            pixels_per_node: int = 4, backend: Backend = "auto") -> Path:
    """Sediment snapshots (paper fig. 4): one tile per requested step (the nearest saved frame),
    ``columns`` tiles a row, u_y shading on one colour scale, discs with rotation lines."""
    run = _Run.open(run_dir, steps)
    renderer = run.renderer("vy", None, "", pixels_per_node, backend)
    tiles = [renderer.render(*run.scene(k)) for k in range(len(steps))]
    return write_png(out_png, tile(tiles, columns))


def figure6(run_dir_model1: str | os.PathLike, run_dir_model2: str | os.PathLike, steps: list[int],
            out_png: str | os.PathLike, crop: Crop = FIG6_CROP, *, pixels_per_node: int = 4,
            backend: Backend = "auto") -> Path:
    """Fines through porous rock (paper fig. 6): one row per requested step, four columns: model 1
    particles over speed shading, model 1 streamlines, model 2 particles, model 2 streamlines.
    crop: the lattice window (x0, x1, y0, y1), half-open; each model has its own colour scale."""
    runs = [_Run.open(run_dir, steps) for run_dir in (run_dir_model1, run_dir_model2)]
    renderers = [run.renderer("speed", crop, f"model {m}", pixels_per_node, backend) for m, run in enumerate(runs, 1)]
    tiles = []
    for k in range(len(steps)):
        for m, (run, renderer) in enumerate(zip(runs, renderers), 1):
            velocity, solid, particles, step, time = run.scene(k)
            tiles.append(renderer.render(velocity, solid, particles, step, time))
            panel = streamline_image(velocity, solid, particles, renderer.crop, pixels_per_node=pixels_per_node)
            tiles.append(renderer.frame_panel(panel, step, time, f"model {m} streamlines"))
    return write_png(out_png, tile(tiles, 4))


def tile(images: list[np.ndarray], columns: int) -> np.ndarray:
    """Images in rows of ``columns``, left to right then top to bottom, each cell the size of the
    largest image (smaller ones padded with white on the right and bottom)."""
    h = max(im.shape[0] for im in images)
    w = max(im.shape[1] for im in images)
    rows = -(-len(images) // columns)
    sheet = np.full((rows * h, min(columns, len(images)) * w, 3), PAPER, np.uint8)
    for n, im in enumerate(images):
        r, c = divmod(n, columns)
        sheet[r * h:r * h + im.shape[0], c * w:c * w + im.shape[1]] = im
    return sheet


# ---------------------------------------------------------------------------------------------
# Sweeps

#: Formats the sweep figure is written in, chosen by the extension of --out.
SWEEP_FORMATS = ("png", "pdf", "svg")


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
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in SWEEP_FORMATS:
        raise ConfigError(f"--out {out}: give a file ending in {', '.join('.' + f for f in SWEEP_FORMATS)}")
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
    common.add_argument("--steps", type=_int_list, required=True, help="comma-separated steps, e.g. 1000,7000,10000")
    common.add_argument("--out", required=True, help="output PNG")
    common.add_argument("--pixels-per-node", type=int, default=4)
    common.add_argument("--backend", default="auto", choices=["auto", "ggui", "fallback"])
    fig4 = sub.add_parser("fig4", parents=[common], help="sedimentation snapshots (paper fig. 4)")
    fig4.add_argument("run", help="run directory with frames.npz and particles.npz")
    fig4.add_argument("--columns", type=int, default=4)
    fig6 = sub.add_parser("fig6", parents=[common], help="fines through porous rock, two models (paper fig. 6)")
    fig6.add_argument("run1", help="model 1 run directory")
    fig6.add_argument("run2", help="model 2 run directory")
    fig6.add_argument("--crop", type=_crop, default=FIG6_CROP, help="x0,x1,y0,y1 lattice window (default 80,185,0,100)")
    sweep = sub.add_parser("sweep", help="a sweep's diagnostics against time, mean and 95 %% band per point, and "
                                         "for two grid parameters a map of a final diagnostic")
    sweep.add_argument("dir", help="sweep directory (the --out of python -m taichi_lbmdem.sweep)")
    sweep.add_argument("--out", default=None, help="output file, .png (default DIR/sweep.png), .pdf or .svg")
    sweep.add_argument("--final", default=None, metavar="KEY",
                       help="the diagnostic of the map (two grid parameters; default: the scene's first)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Make one figure; 0 when written, 2 on bad input (one ``error:`` line)."""
    from . import runtime

    args = make_parser().parse_args(argv)
    configure_logging()
    try:
        if args.figure == "sweep":  # matplotlib alone: no Taichi
            out = sweep_figure(args.dir, args.out, args.final)
        else:
            if not runtime.is_initialised():  # GGUI needs Taichi; the precision does not matter here
                runtime.init("cpu", 32)
            if args.figure == "fig4":
                out = figure4(args.run, args.steps, args.out, columns=args.columns,
                              pixels_per_node=args.pixels_per_node, backend=args.backend)
            else:
                out = figure6(args.run1, args.run2, args.steps, args.out, args.crop,
                              pixels_per_node=args.pixels_per_node, backend=args.backend)
    except ValueError as exc:  # ConfigError included
        log.error("%s", exc)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    # the package's module rather than this __main__ copy, whose logger would miss the package's handler
    from taichi_lbmdem.figures import main as package_main

    sys.exit(package_main())
