"""Figure sheets (fig. 4, fig. 6) through matplotlib: valid PNG, PDF and SVG files, axes in the
run's units with a scale bar, the colour-scale modes, pressure beside velocity, the warning (or
error) for a step the run did not record, and the MP4 written again on the run's global scale."""

import json
import logging
import re
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.figures import (
    FieldFrames,
    FigureRun,
    RunUnits,
    fig4_sheet,
    fig6_sheet,
    figure4,
    load_frames,
    main,
    match_steps,
    pressure_of,
    scale_bar_length,
)
from taichi_lbmdem.render import FIXED_FILL, MOBILE_FILL, ColourScale, FrameRenderer

from .test_render import synthetic_run

STEPS = [0, 10, 20, 30]


def synthetic_frames(nx: int = 20, ny: int = 12, density: bool = True) -> FieldFrames:
    """Four frames whose u_y = 0.01 (k + 1) sin(2 pi x / nx) and density 1 + 0.003 (k + 1) cos(...)
    grow with the frame k: max |u_y| = 0.01 (k + 1) (up to the sampling of the sine) and
    max |p| = 0.001 (k + 1) exactly at x = 0, since p = (rho - 1) / 3."""
    x = np.arange(nx)
    velocity = np.zeros((len(STEPS), nx, ny, 2), np.float32)
    rho = np.ones((len(STEPS), nx, ny), np.float32)
    for k in range(len(STEPS)):
        velocity[k, ..., 1] = (0.01 * (k + 1) * np.sin(2 * np.pi * x / nx))[:, None]
        rho[k] += (0.003 * (k + 1) * np.cos(2 * np.pi * x / nx))[:, None]
    solid = np.zeros((nx, ny), bool)
    solid[:, [0, -1]] = True
    return FieldFrames(step=np.array(STEPS), time=np.array(STEPS, float), velocity=velocity, solid=solid,
                       origin=(0, 0), grid=(nx, ny), density=rho if density else None)


def clim(sheet, label: str) -> list[tuple[float, float]]:
    return [tuple(round(v, 6) for v in image.get_clim()) for image in sheet.images[label]]  # float32 fields


def assert_pdf_structure(pdf: bytes) -> None:
    """A PDF whose cross-reference table (startxref -> xref) gives, for every object in use, the
    byte offset where "N 0 obj" begins (PDF 32000-1, 7.5.4), with a trailer naming its /Root."""
    assert pdf.startswith(b"%PDF-") and pdf.rstrip().endswith(b"%%EOF")
    start = int(re.findall(rb"startxref\s+(\d+)", pdf)[-1])
    assert pdf[start:start + 4] == b"xref"
    first, count = (int(v) for v in pdf[start:].split(b"\n")[1].split())
    entries = pdf[start:].split(b"\n")[2:2 + count]
    used = [(first + n, int(e[:10])) for n, e in enumerate(entries) if e[17:18] == b"n"]
    assert len(used) > 5
    for number, offset in used:
        assert pdf[offset:].startswith(f"{number} 0 obj".encode()), (number, offset)
    assert b"/Root" in pdf[start:]


def test_sheets_are_valid_png_pdf_and_svg(tmp_path):
    """The --out suffix picks the format: PNG with the discs' fills, a PDF with a page tree and
    the field as an embedded image, an SVG that parses as XML under an <svg> root with vector
    paths; another suffix is a one-line ConfigError before anything is read."""
    run = synthetic_run(tmp_path / "run", 24, 24, [0, 1000, 2000, 3000])
    png = iio.imread(figure4(run, [1000, 3000, 0], tmp_path / "fig4.png", columns=2))
    assert png.ndim == 3 and png.shape[0] > 300 and png.shape[1] > 300
    for fill in (MOBILE_FILL, FIXED_FILL):
        assert np.all(png[..., :3] == np.array(fill), axis=2).sum() > 50  # disc interiors, vector-filled
    pdf = figure4(run, [1000, 3000], tmp_path / "fig4.pdf").read_bytes()
    assert_pdf_structure(pdf)
    assert len(re.findall(rb"/Type\s*/Page[^s]", pdf)) == 1  # one page
    assert b"/Type /Pages" in pdf and b"/Subtype /Image" in pdf  # a page tree and the embedded field image
    root = ET.parse(figure4(run, [1000], tmp_path / "fig4.svg")).getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert len(root.findall(".//{http://www.w3.org/2000/svg}image")) >= 1  # the field (and the colour bar)
    assert len(list(root.iter("{http://www.w3.org/2000/svg}path"))) > 20  # discs, lines, ticks: vector paths
    with pytest.raises(ConfigError, match=r"--out .*fig4\.jpg: give a file ending in \.png, \.pdf, \.svg"):
        figure4(tmp_path / "nowhere", [0], tmp_path / "fig4.jpg")
    assert main(["fig4", str(run), "--steps", "0", "--out", str(tmp_path / "fig4.eps")]) == 2


def test_a_step_without_a_frame_warns_or_fails_with_strict(tmp_path, caplog):
    """A step is recorded only when it is one exactly: 2900 of frames 0..3000 every 1000 shows
    3000 with a warning naming both (exit 0), and is an error with --strict (exit 2)."""
    run = synthetic_run(tmp_path / "run", 20, 20, [0, 1000, 2000, 3000])
    with caplog.at_level(logging.WARNING, logger="taichi_lbmdem"):
        assert main(["fig4", str(run), "--steps", "1000,2900", "--out", str(tmp_path / "a.png")]) == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1, warnings
    assert "no frame at step 2900" in warnings[0] and "showing step 3000" in warnings[0]
    assert "every 1000" in warnings[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="taichi_lbmdem"):
        assert main(["fig4", str(run), "--steps", "1000,2900", "--out", str(tmp_path / "b.png"), "--strict"]) == 2
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert len(errors) == 1 and errors[0].startswith("--steps 2900:") and "--strict" in errors[0]
    assert not (tmp_path / "b.png").exists()
    caplog.clear()
    assert match_steps(np.array(STEPS), [30, 0], True, "frames") == [3, 0]  # recorded: no warning
    assert not caplog.records


def test_colour_scale_modes_give_the_stated_maxima():
    """global: the largest |u_y| over every recorded frame (0.04 at frame 3, not only the shown
    ones); shown: the largest over the shown frames; frame: each shown frame its own; fixed:
    the given value; bad text: ConfigError."""
    frames = synthetic_frames()
    peak = np.abs(frames.velocity[..., 1]).max(axis=(1, 2))  # 0.01 (k + 1) sin(2 pi 5 / 20) = 0.01 (k + 1)
    np.testing.assert_allclose(peak, [0.01, 0.02, 0.03, 0.04], rtol=1e-6)
    run = FigureRun.of(frames, None, [10, 20])
    label = "u_y [lattice]"
    assert clim(fig4_sheet(run), label) == [(-0.04, 0.04)] * 2
    assert clim(fig4_sheet(run, scale=ColourScale.parse("frame")), label) == [(-0.02, 0.02), (-0.03, 0.03)]
    assert clim(fig4_sheet(run, scale=ColourScale.parse("shown")), label) == [(-0.03, 0.03)] * 2
    assert clim(fig4_sheet(run, scale=ColourScale.parse("fixed:0.05")), label) == [(-0.05, 0.05)] * 2
    one = FigureRun.of(frames, None, [10])
    speed = fig6_sheet([one, one])  # |u| from 0: the speed scale is one-sided
    assert clim(speed, "model 1 |u| [lattice]") == [(0.0, 0.04)]
    for bad in ("fixed:", "fixed:-1", "fixed:1,2,3", "sheet", "global:1"):
        with pytest.raises(ConfigError, match="--colour-scale"):
            ColourScale.parse(bad)
    with pytest.raises(ConfigError, match="fixed:VMAX,PMAX"):
        fig4_sheet(run, field="both", scale=ColourScale.parse("fixed:0.05"))


def test_pressure_beside_velocity():
    """--field both: per step a u_y panel and a p panel, p = (rho - 1) / 3 on its own symmetric
    scale, max |p| = 0.003 x 4 / 3 = 0.004 (global); without density frames, one ConfigError
    naming the missing pressure and the fix."""
    frames = synthetic_frames()
    np.testing.assert_allclose(pressure_of(frames.density).max(), 0.004, atol=1e-7)  # float32 rho - 1
    run = FigureRun.of(frames, None, [0, 30])
    sheet = fig4_sheet(run, field="both", columns=2)
    assert sheet.axes.shape == (1, 4)
    assert clim(sheet, "u_y [lattice]") == [(-0.04, 0.04)] * 2
    assert clim(sheet, "p [lattice]") == [(-0.004, 0.004)] * 2
    assert [image.axes for image in sheet.images["p [lattice]"]] == [sheet.axes[0, 1], sheet.axes[0, 3]]
    frame_scale = fig4_sheet(run, field="pressure", scale=ColourScale.parse("frame"))
    assert clim(frame_scale, "p [lattice]") == [(-0.001, 0.001), (-0.004, 0.004)]
    one = FigureRun.of(frames, None, [30])
    assert fig6_sheet([one, one], field="both").axes.shape == (1, 6)  # per model: speed, pressure, streamlines
    without = FigureRun.of(synthetic_frames(density=False), None, [0])
    with pytest.raises(ConfigError, match="no pressure recorded in this run.*rerun"):
        fig4_sheet(without, field="pressure")


def test_axes_in_physical_units(tmp_path):
    """With params.json units dx = 0.1 mm per node and dt = 0.1 ms per step: x, y in mm
    (node i at i dx, so 24 nodes span -0.05..2.35 mm), a 0.2 mm scale bar (the round length
    below a fifth of 2.4 mm), u_y in mm/s (1 lattice speed = dx/dt = 1 m/s) and t = step x dt;
    without units, or with null ones, lattice units. The pressure: with rho = 1000 kg/m^3,
    p = 0.004 lattice is 0.004 x 1000 x (1 m/s)^2 = 4 Pa; without rho, p/rho_0 in m^2/s^2;
    without dt, lattice units."""
    run_dir = synthetic_run(tmp_path / "run", 24, 24, [0, 1000])
    (run_dir / "params.json").write_text(json.dumps({"units": {"dx": 1e-4, "dt": 1e-4}}))
    run = FigureRun.open(run_dir, [1000])
    sheet = fig4_sheet(run)
    ax = sheet.axes[0, 0]
    assert ax.get_xlabel() == "x [mm]" and ax.get_ylabel() == "y [mm]"
    np.testing.assert_allclose(ax.get_xlim(), (-0.05, 2.35), atol=1e-12)
    assert ax.get_title() == "step 1000, t = 100 ms"
    bar = [a for a in ax.artists if type(a).__name__ == "AnchoredSizeBar"]
    assert len(bar) == 1 and bar[0].txt_label.get_text() == "0.2 mm"
    velocity = np.abs(load_frames(run_dir).velocity[..., 1]).max() * 1e3  # lattice -> mm/s
    np.testing.assert_allclose(clim(sheet, "u_y [mm/s]")[0][1], velocity, rtol=1e-6)
    assert scale_bar_length(2.4) == 0.2 and scale_bar_length(105) == 20 and scale_bar_length(5) == 1
    for params in ({}, {"units": None}, {"units": {"dx": None, "dt": None}}):
        (run_dir / "params.json").write_text(json.dumps(params))
        assert RunUnits.of(run_dir) == RunUnits()
        ax = fig4_sheet(FigureRun.open(run_dir, [1000])).axes[0, 0]
        assert ax.get_xlabel() == "x [nodes]" and ax.get_title() == "step 1000, t = 100"
    (run_dir / "params.json").unlink()
    assert RunUnits.of(run_dir) == RunUnits()
    # pressure: p [Pa] = p_lattice rho (dx/dt)^2 with the block's rho, p/rho_0 [m^2/s^2] without it
    frames = synthetic_frames()  # max |p| = 0.004 lattice
    for units, label, peak in ((RunUnits(1e-4, 1e-4, 1000.0), "p [Pa]", 4.0),
                               (RunUnits(1e-4, 1e-4), "p/\u03c1\u2080 [m\u00b2/s\u00b2]", 0.004),
                               (RunUnits(1e-4), "p [lattice]", 0.004)):
        sheet = fig4_sheet(FigureRun.of(frames, None, [30], units=units), field="pressure")
        np.testing.assert_allclose(sheet.images[label][0].get_clim(), (-peak, peak), rtol=1e-5)  # float32 rho - 1


class AcceleratingChannel:
    """What FrameOutput reads of a Simulation, without kernels: a 24 x 13 channel whose speed
    profile u_x = U(t) (1 - (2 y / (ny - 1) - 1)^2) grows, U(t) = 0.002 t / 20, density 1 (no
    discs)."""

    nx, ny, particles = 24, 13, None

    def __init__(self):
        self.step_count = 0
        self.model = SimpleNamespace(static_types=np.zeros((self.nx, self.ny), np.int32), periodic_x=True,
                                     periodic_y=False)

    def velocity(self) -> np.ndarray:
        y = np.linspace(-1.0, 1.0, self.ny)
        velocity = np.zeros((self.nx, self.ny, 2))
        velocity[..., 0] = 0.002 * self.step_count / 20 * (1.0 - y * y)[None, :]
        return velocity

    def density(self) -> np.ndarray:
        return np.ones((self.nx, self.ny))


@pytest.mark.parametrize("mode", ["global", "frame", "fixed:0.005"])
def test_video_on_the_run_global_colour_scale(tmp_path, mode):
    """A channel accelerating from rest: the first moving frame's speed is a tenth of the last
    one's. With video_scale "global" the MP4 is written again at the end on the run's largest
    speed: its frame 1 matches that frame rendered on the global scale (mean |difference| under
    3 of 255 after H.264; 0.75-1.1 measured) and not (over 6; 7.8-18 measured) on the first
    frame's own scale (what the video used to show, saturating later) or on 0.005; with "frame"
    every frame is on its own scale, with "fixed:0.005" on 0.005."""
    from taichi_lbmdem.output import RunDirectory
    from taichi_lbmdem.runner import FrameOutput
    from taichi_lbmdem.scene import Scene

    scene = Scene("channel", 24, 13, 0.8, steps=200)
    scene.frame_every, scene.frame_field, scene.video_scale = 20, "speed", mode
    sim = AcceleratingChannel()
    rundir = RunDirectory(tmp_path / "run", [])
    output = FrameOutput(scene, sim, rundir.path, rundir)
    for step in range(0, 220, 20):
        sim.step_count = step
        output.add()
    output.fields.close()  # as the run closes its outputs (runner._Loop.close_outputs): the store first
    output.close()
    rundir.close()
    assert (rundir.path / "frames.h5").exists() and (rundir.path / "frames.npz").exists()
    frames = load_frames(rundir.path)
    speed = np.hypot(frames.velocity[..., 0], frames.velocity[..., 1]).max(axis=(1, 2))
    np.testing.assert_allclose(speed[1] / speed[-1], 0.1, rtol=1e-6)
    reader = imageio_ffmpeg.read_frames(str(rundir.path / "animation.mp4"))
    meta = next(reader)
    decoded = [np.frombuffer(f, np.uint8) for f in reader]
    assert len(decoded) == len(frames.step) == 11

    def rendered(vmax: float) -> np.ndarray:
        renderer = FrameRenderer(24, 13, field="speed", vmax=vmax, title="channel", backend="fallback")
        return renderer.render(frames.velocity[1].astype(float), frames.solid, None, int(frames.step[1]),
                               float(frames.time[1]))

    video = decoded[1].reshape(rendered(1.0).shape).astype(float)
    assert meta["size"] == (video.shape[1], video.shape[0])
    scales = {"frame": float(speed[1]), "global": float(speed.max()), "fixed:0.005": 0.005}  # 0.002, 0.02, 0.005
    differences = {m: np.abs(video - rendered(vmax)).mean() for m, vmax in scales.items()}
    assert differences[mode] < 3.0, differences
    assert all(d > 6.0 for m, d in differences.items() if m != mode), differences  # measured 7.8 to 18
    assert not list(rundir.path.glob("*.tmp*"))
