"""Frames of a run: the fluid shaded as a background, the discs drawn over it, MP4 and PNG output.

A frame is an RGB ``uint8`` array (height, width, 3), row 0 at the top. It holds a header line
("title  step N  t = T"), the *panel* (the lattice window, ``pixels_per_node`` pixels per node,
lattice y up) and a colour bar with its label. Lattice node (i, j) sits at lattice position
(i, j) and covers the square [i - 1/2, i + 1/2] x [j - 1/2, j + 1/2] of the panel, so a lattice
point (x, y) lands at panel pixel coordinates ``((x - x0 + 1/2) p, (y - y0 + 1/2) p)`` counted
from the bottom-left corner (p pixels per node, (x0, y0) the first node of the crop).

The panel is drawn by one of two back ends that produce the same pixels: Taichi GGUI offscreen
(``ti.ui.Window(show_window=False)``, needs Vulkan; on a CPU-only Debian machine the
``mesa-vulkan-drivers`` software driver serves) or a NumPy rasteriser used when GGUI cannot
start. Both fill a pixel when its centre lies inside a disc or a line's rectangle, without
anti-aliasing, so they agree pixel for pixel up to rounding on the edges. The header and the
colour bar are composed with NumPy and matplotlib's FreeType text, whatever the back end.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from .errors import ConfigError
from .output import atomic_write

log = logging.getLogger(__name__)

Crop = tuple[int, int, int, int]
Field = Literal["vy", "speed"]
Backend = Literal["auto", "ggui", "fallback"]

MOBILE_FILL = (250, 246, 232)  # mobile discs: near white
FIXED_FILL = (125, 82, 45)  # fixed grains (rock matrix): brown
OUTLINE = (20, 20, 20)  # disc outlines, rotation lines, text
SOLID_NODE = (48, 62, 96)  # solid lattice nodes (walls): slate blue
PAPER = (255, 255, 255)  # frame background around the panel

FIELD_LABELS = {"vy": "u_y [lattice]", "speed": "|u| [lattice]"}
FRAME_BLOCK = 16  # frame sizes are multiples of this (H.264 macro blocks)


def colour_table(field: Field) -> np.ndarray:
    """256 RGB entries, lowest value first: a grey ramp for u_y (light = up, dark = down; kept
    away from white so that the light discs stand out) and viridis for the speed."""
    if field == "vy":
        grey = np.linspace(18, 205, 256).round().astype(np.uint8)
        return np.repeat(grey[:, None], 3, axis=1)
    from matplotlib import colormaps

    return (colormaps["viridis"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).round().astype(np.uint8)


def resolve_crop(nx: int, ny: int, crop: Crop | None) -> Crop:
    """The lattice window (x0, x1, y0, y1), half-open like Python slices, clipped to the grid.

    ``None`` is the whole grid; ``(80, 185, 0, 100)`` is the paper's fig. 6 window.
    """
    if crop is None:
        return (0, nx, 0, ny)
    x0, x1, y0, y1 = (int(c) for c in crop)
    x0, x1, y0, y1 = max(x0, 0), min(x1, nx), max(y0, 0), min(y1, ny)
    if x1 <= x0 or y1 <= y0:
        raise ValueError(f"crop {tuple(crop)} does not overlap the {nx} x {ny} lattice")
    return (x0, x1, y0, y1)


def field_values(velocity: np.ndarray, field: Field) -> np.ndarray:
    """The shaded scalar of a (nx, ny, 2) velocity array: u_y or |u|."""
    if field == "vy":
        return velocity[..., 1]
    return np.hypot(velocity[..., 0], velocity[..., 1])


def field_scale(values: np.ndarray, field: Field | None = None) -> float | None:
    """The colour-scale maximum of a field: max |u_y| (symmetric scale) or max |u|; None when the
    fluid is at rest, since no scale can be read from it."""
    peak = float(np.max(np.abs(values))) if values.size else 0.0
    return peak if np.isfinite(peak) and peak > 0.0 else None


ScaleMode = Literal["global", "shown", "frame", "fixed"]


@dataclass(frozen=True)
class ColourScale:
    """How the maximum of a colour scale is chosen (the option ``--colour-scale``).

    ``global``: the largest value over every recorded frame of the run, one scale for a whole
    sheet or video (the default); ``shown``: the largest over the frames a sheet shows;
    ``frame``: each frame its own largest value; ``fixed``: the given maxima, one per shaded
    field (velocity, then pressure), in the units of the colour bar.
    The maximum of a field is max |u_y| (symmetric scale), max |u| or max |p| (symmetric).
    """

    mode: ScaleMode = "global"
    fixed: tuple[float, ...] = ()

    @classmethod
    def parse(cls, text: str, option: str = "--colour-scale") -> ColourScale:
        """``global``, ``shown``, ``frame``, ``fixed:VMAX`` or ``fixed:VMAX,PMAX`` (velocity, pressure)."""
        mode, _, rest = str(text).partition(":")
        if mode in ("global", "shown", "frame") and not rest:
            return cls(mode)
        if mode == "fixed":
            try:
                values = tuple(float(v) for v in rest.split(","))
            except ValueError:
                values = ()
            if values and len(values) <= 2 and all(np.isfinite(v) and v > 0 for v in values):
                return cls("fixed", values)
        raise ConfigError(f"{option} {text}: use global, shown, frame, fixed:VMAX or fixed:VMAX,PMAX (positive maxima)")

    def limits(self, values: np.ndarray, shown: list[int], field: int = 0) -> list[float | None]:
        """The maximum for each shown frame. values: the field over every recorded frame
        (frames, ...); shown: the indices of the frames drawn; field: 0 velocity, 1 pressure (the
        fixed maximum it takes). None where the field is zero everywhere it is read."""
        if self.mode == "fixed":
            if field >= len(self.fixed):
                raise ConfigError(f"--colour-scale fixed:{','.join(f'{v:g}' for v in self.fixed)}: give the "
                                  "pressure maximum too, fixed:VMAX,PMAX")
            return [self.fixed[field]] * len(shown)
        if self.mode == "frame":
            return [field_scale(values[i]) for i in shown]
        if self.mode == "shown":
            return [field_scale(values[shown])] * len(shown)
        return [field_scale(values)] * len(shown)


#: The default colour scale: global over the run.
GLOBAL_SCALE = ColourScale()


# ---------------------------------------------------------------------------------------------
# Shapes: what is drawn over the background, in panel pixel coordinates (x right, y up)


@dataclass(frozen=True)
class Circles:
    """Filled circles, drawn in order."""

    centres: np.ndarray  # (n, 2) float
    radii: np.ndarray  # (n,) float, pixels
    colours: np.ndarray  # (n, 3) uint8


@dataclass(frozen=True)
class Segments:
    """Straight lines of one width and colour: filled rectangles from start to end."""

    starts: np.ndarray  # (n, 2) float
    ends: np.ndarray  # (n, 2) float
    width: float  # pixels
    colour: tuple[int, int, int]


Shape = Circles | Segments


def disc_shapes(particles: dict | None, crop: Crop, pixels_per_node: int) -> list[Shape]:
    """Outlines, then fills, then rotation lines: the layers that draw the discs.

    ``particles`` holds arrays ``x, y, diameter, angle, fixed`` in lattice units (angle in
    radians, counter-clockwise). Mobile discs get a light fill and a line from the centre to the
    rim along their angle; fixed grains a brown fill and no line.
    """
    if particles is None or len(particles["x"]) == 0:
        return []
    x0, _, y0, _ = crop
    p = float(pixels_per_node)
    centres = np.stack([(np.asarray(particles["x"], float) - x0 + 0.5) * p,
                        (np.asarray(particles["y"], float) - y0 + 0.5) * p], axis=1)
    radii = 0.5 * np.asarray(particles["diameter"], float) * p
    fixed = np.asarray(particles["fixed"], bool)
    angle = np.asarray(particles["angle"], float)
    outline = max(1.0, 0.25 * p)
    n = len(radii)
    fills = np.where(fixed[:, None], np.array(FIXED_FILL, np.uint8), np.array(MOBILE_FILL, np.uint8))
    mobile = ~fixed
    rim = centres[mobile] + radii[mobile, None] * np.stack([np.cos(angle[mobile]), np.sin(angle[mobile])], axis=1)
    return [
        Circles(centres, radii, np.broadcast_to(np.array(OUTLINE, np.uint8), (n, 3))),
        Circles(centres, np.maximum(radii - outline, 0.0), fills),
        Segments(centres[mobile], rim, max(1.0, 0.5 * p), OUTLINE),
    ]


def periodic_images(particles: dict | None, nx: int, ny: int, periodic: tuple[bool, bool]) -> dict | None:
    """The discs plus, along periodic axes, the image of every disc that crosses the period's
    edge (shifted by -+ the period), so that a disc leaving on one side is drawn entering on the
    other."""
    if particles is None or not any(periodic) or len(particles["x"]) == 0:
        return particles
    out = {k: np.asarray(particles[k]) for k in ("x", "y", "diameter", "angle", "fixed")}
    for key, length, wraps in (("x", nx, periodic[0]), ("y", ny, periodic[1])):
        if not wraps:
            continue
        coord, radius = out[key].astype(float), 0.5 * out["diameter"].astype(float)
        # the panel spans -1/2 .. n - 1/2 (node centres at the pixel centres)
        shift = np.where(coord - radius < -0.5, length, np.where(coord + radius > length - 0.5, -length, 0.0))
        crossing = shift != 0.0
        images = {k: v[crossing] for k, v in out.items()}
        images[key] = coord[crossing] + shift[crossing]
        out = {k: np.concatenate([out[k], images[k]]) for k in out}
    return out


# ---------------------------------------------------------------------------------------------
# Back ends: background (H, W, 3) uint8, top row first, plus shapes -> panel of the same shape


class NumpyCanvas:
    """The fallback back end: rasterises the shapes with NumPy, pixel centres inside."""

    name = "fallback"

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height

    def draw(self, background: np.ndarray, shapes: list[Shape]) -> np.ndarray:
        image = background.copy()
        for shape in shapes:
            if isinstance(shape, Circles):
                for centre, radius, colour in zip(shape.centres, shape.radii, shape.colours):
                    px, py, region = self._box(image, centre - radius, centre + radius)
                    region[(px - centre[0]) ** 2 + (py - centre[1]) ** 2 < radius * radius] = colour
            else:
                for start, end in zip(shape.starts, shape.ends):
                    px, py, region = self._box(image, np.minimum(start, end) - shape.width,
                                               np.maximum(start, end) + shape.width)
                    region[_in_segment(px, py, start, end, shape.width)] = shape.colour
        return image

    def _box(self, image: np.ndarray, low: np.ndarray, high: np.ndarray):
        """The pixels of the box [low, high] (pixel coordinates, y up), clipped to the image: their
        centres' x (1, n) and y (m, 1), top row first, and the image region they cover."""
        i0, i1 = max(int(np.floor(low[0])), 0), min(int(np.ceil(high[0])) + 1, self.width)
        j0, j1 = max(int(np.floor(low[1])), 0), min(int(np.ceil(high[1])) + 1, self.height)
        i1, j1 = max(i1, i0), max(j1, j0)
        px = np.arange(i0, i1)[None, :] + 0.5
        py = np.arange(j1 - 1, j0 - 1, -1)[:, None] + 0.5
        return px, py, image[self.height - j1:self.height - j0, i0:i1]


def _in_segment(px: np.ndarray, py: np.ndarray, a: np.ndarray, b: np.ndarray, width: float) -> np.ndarray:
    """Points within width/2 of the line through a and b, between a and b along it."""
    d = b - a
    length = float(np.hypot(d[0], d[1]))
    if length == 0.0:
        return np.zeros(np.broadcast_shapes(px.shape, py.shape), bool)
    t = ((px - a[0]) * d[0] + (py - a[1]) * d[1]) / length
    n = ((px - a[0]) * d[1] - (py - a[1]) * d[0]) / length
    return (t >= 0.0) & (t <= length) & (np.abs(n) <= 0.5 * width)


class GGUICanvas:
    """The Taichi GGUI back end: draws in the process's offscreen window (see :func:`_window`);
    positions, radii and widths are given to GGUI as fractions of the window (radii and widths
    of its height).

    Its staging fields are the process's, shared by every canvas: new fields for every run would
    each take one of a process's 512 Taichi SNode trees and half a second of compilation at the
    run's first frame."""

    name = "ggui"

    def __init__(self, width: int, height: int):
        import taichi as ti

        self._ti = ti
        self.width, self.height = width, height
        _window(width, height)  # fail here, not at the first frame, if GGUI cannot start
        self.image = self._field(("image",), (width, height), 3, ti.u8)

    def _field(self, key: tuple, shape: tuple, length: int = 0, dtype=None):
        """The process's Taichi field under ``key``, of this shape: vectors of ``length`` (0:
        scalars), float32 unless ``dtype`` says otherwise; a new one when the shape changes."""
        ti = self._ti
        dtype = dtype or ti.f32
        field = _CANVAS_FIELDS.get(key)
        if field is None or field.shape != shape:
            field = ti.Vector.field(length, dtype, shape) if length else ti.field(dtype, shape)
            _CANVAS_FIELDS[key] = field
        return field

    def _filled(self, key: tuple, values: np.ndarray):
        """:meth:`_field` holding ``values`` (float32; a last axis of 2 or 3 makes vectors)."""
        values = np.ascontiguousarray(values, np.float32)
        field = self._field(key, values.shape[:1], values.shape[1] if values.ndim == 2 else 0)
        field.from_numpy(values)
        return field

    def draw(self, background: np.ndarray, shapes: list[Shape]) -> np.ndarray:
        size = np.array([self.width, self.height], np.float32)
        window = _window(self.width, self.height)
        canvas = window.get_canvas()
        with _quiet_taichi():
            self.image.from_numpy(np.ascontiguousarray(background[::-1].transpose(1, 0, 2)))
            canvas.set_image(self.image)
            for k, shape in enumerate(shapes):
                if isinstance(shape, Circles) and len(shape.radii):
                    canvas.circles(self._filled((k, "centres"), shape.centres / size), radius=0.0,
                                   per_vertex_radius=self._filled((k, "radii"), shape.radii / self.height),
                                   per_vertex_color=self._filled((k, "colours"), shape.colours / 255.0))
                elif isinstance(shape, Segments) and len(shape.starts):
                    ends = np.stack([shape.starts, shape.ends], axis=1).reshape(-1, 2)
                    canvas.lines(self._filled((k, "vertices"), ends / size), width=shape.width / self.height,
                                 color=tuple(c / 255.0 for c in shape.colour))
            buffer = window.get_image_buffer_as_numpy()  # (W, H, 4) float, y up
        return np.rint(buffer[:, ::-1, :3].transpose(1, 0, 2) * 255.0).astype(np.uint8)


_WINDOW: dict = {}
#: GGUICanvas's staging fields, by the key it names them with.
_CANVAS_FIELDS: dict = {}


def _window(width: int, height: int):
    """The process's one offscreen GGUI window, of this size.

    Taichi 1.7 crashes (segfault) when two GGUI windows have been open at once and both are
    destroyed, so only one is ever open: a request for another size closes it and opens a new one.
    """
    import taichi as ti

    if _WINDOW.get("size") != (width, height):
        _close_window()
        with _quiet_taichi():
            _WINDOW["window"] = ti.ui.Window("taichi_lbmdem", (width, height), show_window=False)
        _WINDOW["size"] = (width, height)
        if not _WINDOW.get("atexit"):
            atexit.register(_close_window)
            _WINDOW["atexit"] = True
    return _WINDOW["window"]


def _close_window() -> None:
    """Destroy the open GGUI window, if any. ImGui, inside GGUI, then saves ``imgui.ini`` into the
    working directory (also when the process exits with the window open): let it do so in a
    temporary directory, so that no stray file is left."""
    window = _WINDOW.pop("window", None)
    _WINDOW.pop("size", None)
    if window is not None:
        destroy_window(window)


def destroy_window(window) -> None:
    """Destroy a GGUI window in a temporary working directory, where ImGui saves its imgui.ini."""
    previous = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="taichi_lbmdem-ggui-") as scratch:
        os.chdir(scratch)
        try:
            window.destroy()
        finally:
            os.chdir(previous)


@contextlib.contextmanager
def _quiet_taichi():
    """Silence Taichi warnings for a moment: with default_fp=f64, Taichi's own GGUI staging
    kernels warn "Assign may lose precision: f32 <- f64" when they compile."""
    import taichi as ti
    from taichi import _logging  # no public getter for the current level

    current = next(level for level in _logging.supported_log_levels if _logging.is_logging_effective(level))
    ti.set_logging_level(ti.ERROR)
    try:
        yield
    finally:
        ti.set_logging_level(current)


@contextlib.contextmanager
def _stderr_to_devnull():
    """Send what native code writes to file descriptor 2 to /dev/null for a moment."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_GGUI: dict[str, str | None] = {}


def ggui_unavailable() -> str | None:
    """None when GGUI renders offscreen in this process, otherwise why not (probed once, after
    Taichi is initialised)."""
    from . import runtime

    if not runtime.is_initialised():
        return "Taichi is not initialised; call taichi_lbmdem.runtime.init first"
    if "reason" not in _GGUI:
        try:
            with _stderr_to_devnull():  # Taichi's RHI prints "Can not create Vulkan instance" itself
                GGUICanvas(16, 16).draw(np.zeros((16, 16, 3), np.uint8), [])
            _GGUI["reason"] = None
        except Exception as exc:  # noqa: BLE001 (GGUI raises RuntimeError; any failure means: do not use it)
            _GGUI["reason"] = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return _GGUI["reason"]


def _make_canvas(backend: Backend, width: int, height: int) -> GGUICanvas | NumpyCanvas:
    if backend not in ("auto", "ggui", "fallback"):
        raise ValueError(f"backend={backend!r}: use 'auto', 'ggui' or 'fallback'")
    if backend == "fallback":
        return NumpyCanvas(width, height)
    reason = ggui_unavailable()
    if reason is None:
        return GGUICanvas(width, height)
    if backend == "ggui":
        raise RuntimeError(f"GGUI cannot render here: {reason}")
    if not _GGUI.get("noted"):
        log.info("note: Vulkan not available (%s); rendering with the NumPy fallback", reason)
        _GGUI["noted"] = "yes"
    return NumpyCanvas(width, height)


# ---------------------------------------------------------------------------------------------
# Text and frame layout


class TextRenderer:
    """One line of text as an alpha bitmap, with matplotlib's FreeType wrapper (no figure)."""

    def __init__(self, size_px: int = 13):
        from matplotlib import font_manager
        from matplotlib.ft2font import FT2Font

        self.font = FT2Font(font_manager.findfont(font_manager.FontProperties(family="DejaVu Sans")))
        self.font.set_size(size_px, 72)  # 72 dpi: one point is one pixel
        scale = size_px / self.font.units_per_EM
        self.ascent = int(np.ceil(self.font.ascender * scale))
        self.height = self.ascent + int(np.ceil(-self.font.descender * scale))

    def bitmap(self, text: str) -> np.ndarray:
        """(self.height, width) uint8 coverage, the baseline ``self.ascent`` rows from the top."""
        self.font.set_text(text, 0.0)
        self.font.draw_glyphs_to_bitmap(antialiased=True)
        glyphs = np.asarray(self.font.get_image())
        out = np.zeros((self.height, glyphs.shape[1]), np.uint8)
        top = self.ascent - (glyphs.shape[0] - self.font.get_descent() // 64)
        rows = slice(max(top, 0), min(top + glyphs.shape[0], self.height))
        out[rows] = glyphs[rows.start - top: rows.stop - top]
        return out

    def width(self, text: str) -> int:
        return self.bitmap(text).shape[1]


def blit(image: np.ndarray, alpha: np.ndarray, left: int, top: int, colour=OUTLINE) -> None:
    """Blend ``colour`` into ``image`` with coverage ``alpha`` at (left, top), clipped."""
    h, w = alpha.shape
    r0, c0 = max(top, 0), max(left, 0)
    r1, c1 = min(top + h, image.shape[0]), min(left + w, image.shape[1])
    if r1 <= r0 or c1 <= c0:
        return
    a = alpha[r0 - top:r1 - top, c0 - left:c1 - left, None] / 255.0
    region = image[r0:r1, c0:c1]
    region[:] = (region * (1.0 - a) + np.asarray(colour) * a).round().astype(np.uint8)


class FrameLayout:
    """Places a header line, the panel and an optional colour bar in a frame whose sides are
    multiples of 16 pixels. bar_label: the colour bar's label, written along it."""

    MARGIN = 8
    BAR_GAP, BAR_WIDTH, TICK = 10, 12, 4
    WIDEST_TICK = "-8.8e-05"

    def __init__(self, panel_width: int, panel_height: int, bar_label: str, text: TextRenderer):
        self.text = text
        self.bar_label = bar_label
        self.panel_width, self.panel_height = panel_width, panel_height
        self.panel_left, self.panel_top = self.MARGIN, self.MARGIN + text.height + 4
        self.bar_left = self.panel_left + panel_width + self.BAR_GAP
        self.tick_label_left = self.bar_left + self.BAR_WIDTH + self.TICK + 3
        self.label_left = self.tick_label_left + text.width(self.WIDEST_TICK) + 6
        self.bar_block_height = max(panel_height, text.width(bar_label))  # the label fits beside short panels
        width = self.label_left + text.height + self.MARGIN
        height = self.panel_top + self.bar_block_height + self.MARGIN
        self.shape = (_round_up(height, FRAME_BLOCK), _round_up(width, FRAME_BLOCK), 3)
        self._blank = np.full(self.shape, PAPER, np.uint8)

    def compose(self, panel: np.ndarray, header: str, colour_bar: np.ndarray | None) -> np.ndarray:
        """The frame: header text, the panel and (if given) a colour bar block from :meth:`colour_bar`."""
        if panel.shape[:2] != (self.panel_height, self.panel_width):
            raise ValueError(f"panel is {panel.shape[1]} x {panel.shape[0]} px, the layout wants "
                             f"{self.panel_width} x {self.panel_height}")
        frame = self._blank.copy()
        blit(frame, self.text.bitmap(header), self.MARGIN, self.MARGIN)
        rows = slice(self.panel_top, self.panel_top + self.panel_height)
        frame[rows, self.panel_left:self.panel_left + self.panel_width] = panel
        if colour_bar is not None:
            frame[self.panel_top:self.panel_top + self.bar_block_height, self.bar_left:] = colour_bar
        return frame

    def colour_bar(self, table: np.ndarray, field: Field, vmax: float | None) -> np.ndarray:
        """The block right of the panel: a gradient bar as tall as the panel, its ticks (none
        before the scale is known) and the rotated label."""
        h = self.panel_height
        block = np.full((self.bar_block_height, self.shape[1] - self.bar_left, 3), PAPER, np.uint8)
        fraction = 1.0 - (np.arange(h) + 0.5) / h  # top row: highest value
        block[:h, :self.BAR_WIDTH] = table[np.clip((fraction * 256).astype(int), 0, 255)][:, None, :]
        block[[0, h - 1], :self.BAR_WIDTH] = OUTLINE
        block[:h, [0, self.BAR_WIDTH - 1]] = OUTLINE
        if vmax is not None:
            low = -vmax if field == "vy" else 0.0
            for row, value in ((0, vmax), (h // 2, 0.5 * (low + vmax)), (h - 1, low)):
                block[row, self.BAR_WIDTH:self.BAR_WIDTH + self.TICK] = OUTLINE
                label = self.text.bitmap(f"{value:.2g}")
                top = min(max(row - label.shape[0] // 2, 0), len(block) - label.shape[0])  # inside the block
                blit(block, label, self.tick_label_left - self.bar_left, top)
        label = np.rot90(self.text.bitmap(self.bar_label))  # reads bottom to top
        blit(block, label, self.label_left - self.bar_left, max((h - label.shape[0]) // 2, 0))
        return block


def _round_up(n: int, block: int) -> int:
    return -(-n // block) * block


def stamp(step: int, time: float, title: str = "") -> str:
    """The header line: "title  step N  t = T"."""
    text = f"step {int(step)}  t = {time:.6g}"
    return f"{title}  {text}" if title else text


# ---------------------------------------------------------------------------------------------


class FrameRenderer:
    """Renders frames of one lattice window with a fixed layout and colour scale.

    nx, ny: the lattice size of the velocity arrays passed to :meth:`render`. field: "vy" shades
    the vertical velocity (grey, light = up), "speed" the speed |u| (viridis). crop: the window
    (x0, x1, y0, y1) in lattice nodes, half-open, default the whole grid. vmax: the colour-scale
    maximum (lattice units); None takes it from the first frame with moving fluid (max |u_y|,
    symmetric, or max |u|) and keeps it for all later frames, so frames are comparable.
    backend: "auto" (GGUI if it starts, else the NumPy fallback, with one note on stderr),
    "ggui" (error if unavailable) or "fallback". The ``backend`` attribute says which one runs.
    periodic: (along x, along y): discs crossing a periodic edge are also drawn at their image.
    """

    def __init__(self, nx: int, ny: int, *, field: Field = "vy", crop: Crop | None = None,
                 pixels_per_node: int = 4, vmax: float | None = None, title: str = "",
                 backend: Backend = "auto", periodic: tuple[bool, bool] = (False, False)):
        if field not in FIELD_LABELS:
            raise ValueError(f"field={field!r}: use 'vy' or 'speed'")
        if int(pixels_per_node) < 1:
            raise ValueError(f"pixels_per_node={pixels_per_node} must be >= 1")
        self.nx, self.ny, self.field, self.title = int(nx), int(ny), field, title
        self.crop = resolve_crop(self.nx, self.ny, crop)
        self.periodic = (bool(periodic[0]), bool(periodic[1]))
        self.pixels_per_node = int(pixels_per_node)
        self.vmax = float(vmax) if vmax is not None else None
        x0, x1, y0, y1 = self.crop
        width, height = (x1 - x0) * self.pixels_per_node, (y1 - y0) * self.pixels_per_node
        self.table = colour_table(field)
        self.layout = FrameLayout(width, height, FIELD_LABELS[field], TextRenderer())
        self._canvas = _make_canvas(backend, width, height)
        self.backend: str = self._canvas.name
        self._bar: tuple[float | None, np.ndarray] | None = None

    @property
    def frame_shape(self) -> tuple[int, int, int]:
        """(height, width, 3) of every frame."""
        return self.layout.shape

    @property
    def panel_origin(self) -> tuple[int, int]:
        """(left, top) pixel of the panel inside the frame."""
        return self.layout.panel_left, self.layout.panel_top

    def lattice_point(self, column: float, row: float) -> tuple[float, float]:
        """The lattice position (x, y) drawn at a frame pixel (column from the left, row from the
        top); the inverse of where discs are drawn."""
        x0, _, y0, _ = self.crop
        p = self.pixels_per_node
        left, top = self.panel_origin
        height = self.layout.panel_height
        return x0 + (column - left) / p - 0.5, y0 + (height - (row - top)) / p - 0.5

    def render(self, velocity: np.ndarray, solid: np.ndarray | None = None, particles: dict | None = None,
               step: int = 0, time: float = 0.0) -> np.ndarray:
        """One frame (H, W, 3) uint8 of the velocity (nx, ny, 2), the solid nodes (nx, ny) bool and
        the discs (arrays x, y, diameter, angle, fixed; lattice units)."""
        velocity = np.asarray(velocity)
        if velocity.shape != (self.nx, self.ny, 2):
            raise ValueError(f"velocity has shape {velocity.shape}, expected ({self.nx}, {self.ny}, 2)")
        x0, x1, y0, y1 = self.crop
        values = field_values(velocity[x0:x1, y0:y1], self.field)
        if self.vmax is None:
            self.vmax = field_scale(values, self.field)
        colours = self.table[self._table_index(values)]
        if solid is not None:
            colours[np.asarray(solid, bool)[x0:x1, y0:y1]] = SOLID_NODE
        p = self.pixels_per_node
        background = np.repeat(np.repeat(colours.transpose(1, 0, 2)[::-1], p, axis=0), p, axis=1)
        particles = periodic_images(particles, self.nx, self.ny, self.periodic)
        panel = self._canvas.draw(background, disc_shapes(particles, self.crop, p))
        return self.layout.compose(panel, stamp(step, time, self.title), self._colour_bar())

    def frame_panel(self, panel: np.ndarray, step: int, time: float, title: str = "") -> np.ndarray:
        """A frame of this layout around a panel drawn elsewhere (e.g. :func:`streamline_image`
        of the same crop), without a colour bar."""
        return self.layout.compose(panel, stamp(step, time, title), None)

    def _table_index(self, values: np.ndarray) -> np.ndarray:
        scale = self.vmax or 1.0  # at rest, every value is 0 and the scale does not matter
        fraction = 0.5 * (values / scale + 1.0) if self.field == "vy" else values / scale
        return np.clip(np.nan_to_num(fraction * 256.0, nan=128.0), 0, 255).astype(np.intp)

    def _colour_bar(self) -> np.ndarray:
        if self._bar is None or self._bar[0] != self.vmax:
            self._bar = (self.vmax, self.layout.colour_bar(self.table, self.field, self.vmax))
        return self._bar[1]


def streamline_image(velocity: np.ndarray, solid: np.ndarray | None, particles: dict | None,
                     crop: Crop | None = None, *, pixels_per_node: int = 4, density: float = 1.5,
                     linewidth: float = 0.7) -> np.ndarray:
    """Streamlines of the velocity (nx, ny, 2) over the crop, as an RGB uint8 panel of the same
    pixels as :class:`FrameRenderer`'s panel (matplotlib ``streamplot``, Agg): solid nodes shaded,
    discs drawn as in the frames but without rotation lines, streamlines stop at solid nodes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import PatchCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    velocity = np.asarray(velocity)
    nx, ny = velocity.shape[:2]
    x0, x1, y0, y1 = resolve_crop(nx, ny, crop)
    p = int(pixels_per_node)
    dpi = 100
    fig = Figure(figsize=((x1 - x0) * p / dpi, (y1 - y0) * p / dpi), dpi=dpi, facecolor=np.array(PAPER) / 255)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_axis_off()
    extent = (x0 - 0.5, x1 - 0.5, y0 - 0.5, y1 - 0.5)
    window = (slice(x0, x1), slice(y0, y1))
    u, v = velocity[window + (0,)].T, velocity[window + (1,)].T  # (rows = y, columns = x)
    if solid is not None:
        mask = np.asarray(solid, bool)[window].T
        u, v = np.ma.array(u, mask=mask), np.ma.array(v, mask=mask)
        ax.imshow(np.ma.array(np.ones(mask.shape), mask=~mask), origin="lower", extent=extent,
                  cmap=_single_colour_map(SOLID_NODE), interpolation="nearest", vmin=0, vmax=1)
    ax.streamplot(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float), u, v,
                  density=density, linewidth=linewidth, color="black", arrowsize=0.6)
    if particles is not None and len(particles["x"]):
        fixed = np.asarray(particles["fixed"], bool)
        discs = [Circle((x, y), 0.5 * d) for x, y, d in zip(particles["x"], particles["y"], particles["diameter"])]
        face = np.where(fixed[:, None], np.array(FIXED_FILL), np.array(MOBILE_FILL)) / 255.0
        ax.add_collection(PatchCollection(discs, facecolors=face, edgecolors=np.array(OUTLINE) / 255.0,
                                          linewidths=max(0.5, 0.18 * p), zorder=3))
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def _single_colour_map(colour: tuple[int, int, int]):
    from matplotlib.colors import ListedColormap

    return ListedColormap([np.array(colour) / 255.0])


# ---------------------------------------------------------------------------------------------
# Files


class VideoWriter:
    """MP4 (H.264, yuv420p) through imageio-ffmpeg; frames are padded with white to multiples of
    16 pixels. Call :meth:`close` in a ``finally`` (or use ``with``): ffmpeg then finishes the file,
    also after Ctrl-C (imageio-ffmpeg keeps SIGINT away from ffmpeg). No frame, no file."""

    def __init__(self, path: str | os.PathLike, fps: int = 20, quality: float = 8.0):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.frames = 0
        self.size: tuple[int, int] | None = None  # (height, width) of the video
        self._writer = imageio.get_writer(self.path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                          quality=quality, macro_block_size=1, ffmpeg_log_level="error")

    def append(self, frame: np.ndarray) -> None:
        """Add one RGB uint8 frame; all frames must have the same size."""
        if self._writer is None:
            raise RuntimeError(f"{self.path}: the video is closed")
        frame = pad_to_block(np.asarray(frame, np.uint8), FRAME_BLOCK)
        if self.size is None:
            self.size = frame.shape[:2]
        elif frame.shape[:2] != self.size:
            raise ValueError(f"frame is {frame.shape[1]} x {frame.shape[0]}, "
                             f"the video is {self.size[1]} x {self.size[0]}")
        self._writer.append_data(frame)
        self.frames += 1

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()

    def __enter__(self) -> VideoWriter:  # noqa: PYI034 (typing.Self needs Python 3.11)
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def pad_to_block(frame: np.ndarray, block: int) -> np.ndarray:
    """The frame padded with white on the right and bottom to multiples of ``block`` pixels."""
    h, w = frame.shape[:2]
    extra = ((0, _round_up(h, block) - h), (0, _round_up(w, block) - w), (0, 0))
    return np.pad(frame, extra, constant_values=255) if any(e[1] for e in extra) else frame


def write_png(path: str | os.PathLike, frame: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG, atomically (temporary file, then rename)."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: iio.imwrite(tmp, np.asarray(frame, np.uint8), extension=".png"))
    return path
