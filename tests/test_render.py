"""Frames, videos and figures: discs where they are, shading that reads right, files that decode.

GGUI tests need Vulkan (on CPU-only Debian: mesa-vulkan-drivers); without it they skip with the
reason and the NumPy fallback is tested alone.
"""

import math
import subprocess
import sys

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
import pytest

from taichi_lbmdem import render
from taichi_lbmdem.figures import FieldRecorder, load_frames, main, save_field_frame
from taichi_lbmdem.output import FRAME_KEYS, ParticleRecorder
from taichi_lbmdem.render import (
    FIXED_FILL,
    MOBILE_FILL,
    OUTLINE,
    SOLID_NODE,
    FrameRenderer,
    VideoWriter,
    streamline_image,
    write_png,
)

BACKENDS = ["fallback", "ggui"]


@pytest.fixture(params=BACKENDS)
def backend(request):
    if request.param == "ggui" and (reason := render.ggui_unavailable()):
        pytest.skip(f"GGUI unavailable: {reason}")
    return request.param


def shear_state(nx: int, ny: int, speed: float = 0.01):
    """u_y = +speed left of the middle, -speed right of it; the bottom row solid."""
    velocity = np.zeros((nx, ny, 2))
    velocity[: nx // 2, :, 1] = speed
    velocity[nx // 2:, :, 1] = -speed
    solid = np.zeros((nx, ny), bool)
    solid[:, 0] = True
    return velocity, solid


def discs(x, y, diameter, angle, fixed):
    return {"x": np.array(x, float), "y": np.array(y, float), "diameter": np.array(diameter, float),
            "angle": np.array(angle, float), "fixed": np.array(fixed, bool)}


def pixel(frame: np.ndarray, renderer: FrameRenderer, x: float, y: float) -> tuple:
    """The frame's colour at lattice point (x, y) (y up, node (i, j) at (i, j))."""
    left, top = renderer.panel_origin
    x0, _, y0, y1 = renderer.crop
    p = renderer.pixels_per_node
    col = left + math.floor((x - x0 + 0.5) * p)
    row = top + (y1 - y0) * p - 1 - math.floor((y - y0 + 0.5) * p)
    return tuple(int(c) for c in frame[row, col])


def luminance(rgb) -> float:
    r, g, b = (float(c) for c in rgb)
    return 0.299 * r + 0.587 * g + 0.114 * b


@pytest.mark.parametrize("nx, ny", [(40, 24), (18, 30)])  # wide and tall: GGUI scales by the height
def test_discs_and_background_at_known_pixels(backend, nx, ny):
    velocity, solid = shear_state(nx, ny)
    cy = ny / 2
    particles = discs(x=[nx / 4, 3 * nx / 4, 3 * nx / 4], y=[cy, cy - 6, cy + 6], diameter=[7, 5, 5],
                      angle=[0.0, math.pi / 2, 0.0], fixed=[False, False, True])
    renderer = FrameRenderer(nx, ny, backend=backend, title="known")
    assert renderer.backend == backend
    frame = renderer.render(velocity, solid, particles, step=1000, time=0.5)
    assert frame.shape == renderer.frame_shape and frame.dtype == np.uint8
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0
    up, down = tuple(renderer.table[255]), tuple(renderer.table[0])
    for k, (x, y, d, a) in enumerate(zip(particles["x"], particles["y"], particles["diameter"], particles["angle"])):
        r = d / 2
        fill = FIXED_FILL if particles["fixed"][k] else MOBILE_FILL
        off_line = a + math.pi  # the half of the disc without the rotation line
        assert pixel(frame, renderer, x + 0.5 * r * math.cos(off_line), y + 0.5 * r * math.sin(off_line)) == fill
        outside = up if x < nx // 2 else down
        assert pixel(frame, renderer, x, y + r + 1.5) == outside
        assert pixel(frame, renderer, x - r - 1.5, y) == outside
        if not particles["fixed"][k]:
            for t in (0.25, 0.5, 0.85):
                assert pixel(frame, renderer, x + t * r * math.cos(a), y + t * r * math.sin(a)) == OUTLINE
        else:
            assert pixel(frame, renderer, x + 0.5 * r, y) == fill  # fixed grains: no line
    rim = 1 / renderer.pixels_per_node  # half an outline width inside the rim, opposite the line
    assert pixel(frame, renderer, particles["x"][0] - particles["diameter"][0] / 2 + rim / 2, cy) == OUTLINE
    assert pixel(frame, renderer, 1, 0) == SOLID_NODE
    assert pixel(frame, renderer, 1, ny - 1) == up and pixel(frame, renderer, nx - 1, ny - 1) == down


@pytest.mark.parametrize("nx, ny, ppn", [(81, 81, 4), (60, 20, 3), (20, 45, 2)])
def test_backends_draw_the_same_pixels(nx, ny, ppn):
    if reason := render.ggui_unavailable():
        pytest.skip(f"GGUI unavailable: {reason}")
    rng = np.random.default_rng(nx)
    n = 25
    particles = discs(rng.uniform(0, nx, n), rng.uniform(0, ny, n), rng.uniform(2, 8, n), rng.uniform(0, 7, n),
                      rng.random(n) < 0.3)
    velocity = rng.normal(0, 0.01, (nx, ny, 2))
    solid = rng.random((nx, ny)) < 0.05
    frames = {}
    for backend in BACKENDS:
        renderer = FrameRenderer(nx, ny, backend=backend, pixels_per_node=ppn, field="speed")
        frames[backend] = renderer.render(velocity, solid, particles, 5, 5.0)
    differ = np.any(frames["ggui"] != frames["fallback"], axis=2)
    assert differ.mean() < 1e-3, f"{differ.sum()} pixels differ"


def test_up_flow_lighter_than_down_flow_and_colour_bar():
    nx, ny = 30, 20
    velocity, _ = shear_state(nx, ny, speed=0.02)
    velocity[: nx // 2, :, 1] *= np.linspace(0.2, 1.0, ny)  # graded, so the scale is not just two colours
    renderer = FrameRenderer(nx, ny, backend="fallback")
    frame = renderer.render(velocity, None, None, 0, 0.0)
    assert renderer.vmax == pytest.approx(0.02)
    lum = [luminance(pixel(frame, renderer, x, y)) for x, y in ((2, ny - 1), (2, 1), (nx - 2, 10))]
    assert lum[0] > lum[1] > lum[2]  # faster up is lighter, down is darkest
    _, top = renderer.panel_origin
    bar = renderer.layout.bar_left + renderer.layout.BAR_WIDTH // 2
    height = ny * renderer.pixels_per_node
    assert luminance(frame[top + 2, bar]) > luminance(frame[top + height - 3, bar])


def test_colour_scale_fixed_by_the_first_moving_frame():
    nx, ny = 12, 10
    rest = np.zeros((nx, ny, 2))
    renderer = FrameRenderer(nx, ny, backend="fallback")
    first = renderer.render(rest, None, None, 0, 0.0)
    assert renderer.vmax is None
    velocity, _ = shear_state(nx, ny, speed=0.01)
    second = renderer.render(velocity, None, None, 1, 1.0)
    assert renderer.vmax == pytest.approx(0.01)
    renderer.render(3 * velocity, None, None, 2, 2.0)
    assert renderer.vmax == pytest.approx(0.01)
    assert first.shape == second.shape
    renderer = FrameRenderer(nx, ny, field="speed", vmax=0.5, backend="fallback")
    renderer.render(velocity, None, None, 0, 0.0)
    assert renderer.vmax == 0.5


def test_crop_shows_only_the_window(backend):
    nx, ny = 50, 20
    velocity, solid = shear_state(nx, ny)
    particles = discs([15, 40], [10, 10], [6, 6], [0, 0], [False, True])
    renderer = FrameRenderer(nx, ny, crop=(10, 30, 0, 20), backend=backend)
    frame = renderer.render(velocity, solid, particles, 0, 0.0)
    left, top = renderer.panel_origin
    assert renderer.crop == (10, 30, 0, 20)
    assert renderer.layout.panel_width == 20 * renderer.pixels_per_node
    assert pixel(frame, renderer, 15, 8) == MOBILE_FILL
    panel = frame[top:top + 20 * renderer.pixels_per_node, left:left + renderer.layout.panel_width]
    assert not np.all(panel == np.array(FIXED_FILL), axis=2).any()  # the grain at x = 40 is cropped away


GGUI_SCRIPT = """
import numpy as np
from taichi_lbmdem import runtime
runtime.init("cpu", 32)
from taichi_lbmdem.render import FrameRenderer
a, b = FrameRenderer(12, 8, backend="ggui"), FrameRenderer(8, 12, backend="ggui")
frames = [r.render(np.zeros(r.nx * r.ny * 2).reshape(r.nx, r.ny, 2)) for r in (a, b, a, b)]
assert all(np.array_equal(f, g) for f, g in zip(frames[:2], frames[2:]))
print("ok")
"""


def test_ggui_renderers_side_by_side_in_a_clean_process(tmp_path):
    """Two GGUI renderers of different sizes, alternately (Taichi 1.7 segfaults when two windows
    are destroyed, hence one shared window), leaving no imgui.ini behind."""
    if reason := render.ggui_unavailable():
        pytest.skip(f"GGUI unavailable: {reason}")
    done = subprocess.run([sys.executable, "-c", GGUI_SCRIPT], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-2000:]
    assert list(tmp_path.iterdir()) == []


def test_fallback_note_once_and_forced_ggui_error(monkeypatch, caplog):
    caplog.set_level("INFO", logger="taichi_lbmdem")
    monkeypatch.setattr(render, "_GGUI", {"reason": "no Vulkan here (test)"})
    for _ in range(2):
        renderer = FrameRenderer(8, 8)
        assert renderer.backend == "fallback"
    notes = [r.getMessage() for r in caplog.records if r.name == "taichi_lbmdem.render"]
    assert notes == ["note: Vulkan not available (no Vulkan here (test)); rendering with the NumPy fallback"]
    with pytest.raises(RuntimeError, match="no Vulkan here"):
        FrameRenderer(8, 8, backend="ggui")


def test_video_decodes_with_the_frame_count_and_padded_size(tmp_path):
    path = tmp_path / "video" / "run.mp4"
    colours = [np.full((50, 70, 3), 40 * k, np.uint8) for k in range(7)]
    with pytest.raises(KeyboardInterrupt), VideoWriter(path, fps=10) as video:
        for frame in colours:
            video.append(frame)
        raise KeyboardInterrupt  # the file must still be finished
    assert video.frames == 7 and video.size == (64, 80)
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    assert meta["size"] == (80, 64)
    decoded = [np.frombuffer(raw, np.uint8).reshape(64, 80, 3) for raw in reader]
    assert len(decoded) == 7 == imageio_ffmpeg.count_frames_and_secs(str(path))[0]
    for d, frame in zip(decoded, colours):
        assert abs(float(d[:50, :70].mean()) - float(frame.mean())) < 4
    assert np.all(decoded[0][56:, :, :] > 240)  # the padding is white


def test_video_rejects_a_frame_of_another_size(tmp_path):
    with VideoWriter(tmp_path / "v.mp4") as video:
        video.append(np.zeros((32, 32, 3), np.uint8))
        with pytest.raises(ValueError, match="the video is 32 x 32"):
            video.append(np.zeros((48, 32, 3), np.uint8))


def test_write_png_round_trip(tmp_path):
    image = np.random.default_rng(0).integers(0, 256, (20, 30, 3)).astype(np.uint8)
    path = write_png(tmp_path / "a" / "b.png", image)
    np.testing.assert_array_equal(iio.imread(path), image)
    assert sorted(p.name for p in path.parent.iterdir()) == ["b.png"]


def test_streamline_image_matches_the_panel():
    nx, ny = 40, 20
    velocity = np.zeros((nx, ny, 2))
    velocity[..., 0] = 0.01
    solid = np.zeros((nx, ny), bool)
    solid[:, 0] = solid[:, -1] = True
    particles = discs([20], [10], [6], [0], [True])
    image = streamline_image(velocity, solid, particles, (5, 35, 0, 20), pixels_per_node=3)
    assert image.shape == (60, 90, 3) and image.dtype == np.uint8
    assert tuple(image[30, 45]) == FIXED_FILL  # the grain at (20, 10)
    assert tuple(image[-1, 10]) == SOLID_NODE  # the bottom wall
    assert (image.min(axis=2) < 60).mean() > 0.01  # streamlines drawn


# ---------------------------------------------------------------------------------------------
# Run directories and figures


def synthetic_run(run_dir, nx, ny, steps, crop=None):
    """frames.npz and particles.npz as the runner writes them: discs sinking, fluid rising."""
    solid = np.zeros((nx, ny), bool)
    solid[:, [0, -1]] = True
    fields = FieldRecorder(run_dir, solid, crop)
    n = 4
    particles = ParticleRecorder(run_dir, diameter=np.full(n, 4.0), density=np.full(n, 2.0),
                                 fixed=np.arange(n) == 0)
    for k, step in enumerate(steps):
        velocity = np.zeros((nx, ny, 2))
        velocity[..., 1] = 0.01 * np.sin(np.linspace(0, 2 * np.pi, nx))[:, None] * (k + 1)
        velocity[..., 0] = 0.005
        fields.add(step, velocity, time=0.1 * step)
        snapshot = {key: np.zeros(n) for key in FRAME_KEYS}
        snapshot["x"] = np.linspace(0.3, 0.7, n) * nx
        snapshot["y"] = np.full(n, ny * (0.7 - 0.1 * k))
        snapshot["angle"] = np.full(n, 0.3 * k)
        particles.add(step, snapshot)
    return run_dir


def test_field_recorder_window_and_resume(tmp_path):
    synthetic_run(tmp_path, 30, 12, [0, 100], crop=(5, 25, 0, 12))
    save_field_frame(tmp_path, 200, np.ones((30, 12, 2)), time=20.0)
    frames = load_frames(tmp_path)
    assert frames.step.tolist() == [0, 100, 200] and frames.time.tolist() == [0.0, 10.0, 20.0]
    assert frames.velocity.shape == (3, 20, 12, 2) and frames.velocity.dtype == np.float32
    assert frames.solid.shape == (20, 12) and frames.origin == (5, 0) and frames.grid == (30, 12)
    assert frames.nearest(140) == 1 and frames.nearest(160) == 2
    save_field_frame(tmp_path / "new", 7, np.zeros((6, 5, 2)))
    assert load_frames(tmp_path / "new").solid.shape == (6, 5)


def test_cli_writes_figures_and_reports_bad_input(tmp_path, capsys):
    run = synthetic_run(tmp_path / "run", 20, 20, [0, 1000])
    out = tmp_path / "assets" / "fig4.png"
    assert main(["fig4", str(run), "--steps", "1000,0", "--out", str(out), "--backend", "fallback"]) == 0
    assert out.exists()
    assert main(["fig6", str(run), str(run), "--steps", "1000", "--out", str(tmp_path / "f6.png"),
                 "--crop", "2,18,0,20", "--backend", "fallback"]) == 0
    capsys.readouterr()
    assert main(["fig4", str(tmp_path / "missing"), "--steps", "1000", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "frames.npz" in err[0]


def test_disc_crossing_a_periodic_edge_is_drawn_on_both_sides(backend):
    """Along a periodic axis a disc leaving on one side is drawn entering on the other: its
    image at x - nx carries the same fill (pixel checks); without periodicity it is clipped.
    lattice_point inverts the drawing: the pixel of a lattice point maps back to it."""
    nx, ny = 40, 20
    velocity, solid = shear_state(nx, ny)
    particles = discs(x=[38.5], y=[10.0], diameter=[8.0], angle=[math.pi / 2], fixed=[False])
    wrapped = FrameRenderer(nx, ny, backend=backend, periodic=(True, False)).render(velocity, solid, particles)
    renderer = FrameRenderer(nx, ny, backend=backend)
    clipped = renderer.render(velocity, solid, particles)
    image_side = (1.0, 9.0)  # inside the image at x = -1.5, below the rotation line
    assert pixel(wrapped, renderer, *image_side) == MOBILE_FILL
    assert pixel(clipped, renderer, *image_side) != MOBILE_FILL
    assert pixel(wrapped, renderer, 37.0, 9.0) == MOBILE_FILL == pixel(clipped, renderer, 37.0, 9.0)
    left, top = renderer.panel_origin
    p = renderer.pixels_per_node
    x, y = renderer.lattice_point(left + (12.0 + 0.5) * p, top + ny * p - (7.0 + 0.5) * p)
    assert x == pytest.approx(12.0) and y == pytest.approx(7.0)
