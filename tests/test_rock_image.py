"""Rock from an image: orientation of Scene.obstacle_from_image, the cleaning of thin features,
the pore-geometry diagnostics against known geometries, and the scene's permeability against
plane Poiseuille flow (README, "Rock from an image")."""

import json
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from taichi_lbmdem import pore_geometry as pg
from taichi_lbmdem import validation
from taichi_lbmdem.cli import main
from taichi_lbmdem.domain import Domain
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.fluid import check_solid_thickness, classify_solid, estimate_normals
from taichi_lbmdem.scene import Face, Scene

from .conftest import FP
from .test_scenes import ROOT

ROCK_SCENE = str(ROOT / "scenes" / "rock_image.py")

# An asymmetric 5-row x 7-column image (row 0 at the top): grey levels 0 (pore), 200 and 255
# (solid at the default threshold 128), no symmetry that a flip or a transpose would keep.
IMAGE = np.array([
    [255, 255, 0, 0, 0, 0, 0],
    [255, 0, 0, 0, 0, 0, 200],
    [255, 0, 0, 0, 0, 0, 0],
    [255, 0, 0, 200, 0, 0, 0],
    [0, 0, 0, 0, 0, 0, 0],
], dtype=np.uint8)


def solid_nodes(mask: np.ndarray) -> set:
    return {(int(x), int(y)) for x, y in np.argwhere(mask)}


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_obstacle_from_image_orientation(tmp_path, suffix):
    """Node by node: with origin="upper", image row 0 is the top (y = ny - 1) and column 0 is
    x = 0; with "lower", row 0 is y = 0; invert swaps the phases; the grid is (nx, ny) = (columns,
    rows). The solid pixels of IMAGE, read by hand: (row, column) = (0, 0), (0, 1), (1, 0),
    (1, 6), (2, 0), (3, 0), (3, 3)."""
    path = tmp_path / f"rock{suffix}"
    iio.imwrite(path, IMAGE, plugin="pillow")
    upper = {(0, 4), (1, 4), (0, 3), (6, 3), (0, 2), (0, 1), (3, 1)}  # (x, y) = (column, 4 - row)
    lower = {(0, 0), (1, 0), (0, 1), (6, 1), (0, 2), (0, 3), (3, 3)}  # (x, y) = (column, row)
    scene = Scene("t", 7, 5, 0.8)
    mask = scene.obstacle_from_image(path, threshold=128, origin="upper", clean=False)
    assert mask.shape == (7, 5)
    assert solid_nodes(mask) == upper
    assert solid_nodes(scene.fluid.obstacle) == upper
    assert solid_nodes(Scene("t", 7, 5, 0.8).obstacle_from_image(path, threshold=128, origin="lower",
                                                                 clean=False)) == lower
    inverted = Scene("t", 7, 5, 0.8).obstacle_from_image(path, threshold=128, invert=True, clean=False)
    assert solid_nodes(inverted) == {(x, y) for x in range(7) for y in range(5)} - upper
    # a level between the two solid greys keeps only the 255 pixels; Otsu's splits 0 from 200-255
    bright = Scene("t", 7, 5, 0.8).obstacle_from_image(path, threshold=220, clean=False)
    assert solid_nodes(bright) == upper - {(6, 3), (3, 1)}
    # two nodes per pixel: node (x, y) is node (x // 2, y // 2) of the one-node-per-pixel mask
    fine = Scene("t", 14, 10, 0.8).obstacle_from_image(path, threshold=128, clean=False, nodes_per_pixel=2)
    assert solid_nodes(fine) == {(x, y) for x in range(14) for y in range(10) if (x // 2, y // 2) in upper}
    otsu = Scene("t", 7, 5, 0.8)
    assert solid_nodes(otsu.obstacle_from_image(path, clean=False)) == upper
    assert 0 < otsu.derived["image"]["threshold"] < 200 and otsu.derived["image"]["otsu"]


def test_image_input_is_refused_in_one_line(tmp_path, monkeypatch):
    path = tmp_path / "rock.png"
    iio.imwrite(path, IMAGE)
    with pytest.raises(ConfigError, match=r"7 x 5 pixels .* use --set nx=7 --set ny=5"):
        Scene("t", 8, 5, 0.8).obstacle_from_image(path)
    with pytest.raises(ConfigError, match=r"2 node\(s\) per pixel.* use --set nx=14 --set ny=10"):
        Scene("t", 7, 5, 0.8).obstacle_from_image(path, nodes_per_pixel=2)
    with pytest.raises(ConfigError, match="origin='upper'"):
        Scene("t", 7, 5, 0.8).obstacle_from_image(path, origin="top")
    with pytest.raises(ConfigError, match="not found"):
        Scene("t", 7, 5, 0.8).obstacle_from_image(tmp_path / "missing.png")
    with pytest.raises(ConfigError, match="PNG or TIFF"):
        Scene("t", 7, 5, 0.8).obstacle_from_image(tmp_path / "rock.jpg")
    monkeypatch.setitem(sys.modules, "scipy", None)  # SciPy not installed
    with pytest.raises(ConfigError, match=r"pip install taichi_lbmdem\[image\]"):
        Scene("t", 7, 5, 0.8).obstacle_from_image(path)


def refused(mask: np.ndarray, domain: Domain) -> bool:
    """Whether the fluid refuses the mask (fluid.check_solid_thickness)."""
    types = classify_solid(mask, domain)
    try:
        check_solid_thickness(types, estimate_normals(mask, types, domain))
    except ConfigError:
        return True
    return False


def test_cleaning_of_thin_features():
    """A 40 x 30 periodic box: a plate 1 node thick across the whole period in y at x = 10 (a
    barrier between two pores), a 2 x 2 solid island, a 1-node crack through a thick solid
    block, and a thick block that stays. The fluid refuses the raw mask (the plate's wall nodes
    have fluid on both sides). Cleaned: the island is removed (4 nodes), the plate is thickened
    to 3 nodes and still closes the path along x (connected porosity 0 before and after), the
    crack is filled, the thick block is unchanged, and the fluid accepts the mask."""
    nx, ny = 40, 30
    domain = Domain(nx, ny)
    mask = np.zeros((nx, ny), bool)
    mask[10, :] = True  # the plate
    mask[20:22, 5:7] = True  # the island
    mask[26:36, 10:20] = True  # the thick block ...
    mask[31, 10:20] = False  # ... cut by a crack 1 node wide
    block = np.zeros_like(mask)
    block[26:31, 12:18] = True  # a part of the block away from the crack and its ends
    assert refused(mask, domain)
    assert pg.connected_porosity(mask, domain) == 0.0

    cleaned, report = pg.clean_thin_features(mask, domain)
    assert (report.islands_removed, report.island_nodes_removed) == (1, 4)
    assert not cleaned[20:22, 5:7].any()
    assert cleaned[9:12, :].all() and not cleaned[8, :].any() and not cleaned[12, :].any()  # plate: 3 nodes
    assert report.thin_solid_nodes_added == 2 * ny
    assert cleaned[26:36, 10:20].all()  # the crack filled
    assert report.thin_pore_nodes_filled == 10
    assert (cleaned[block] == mask[block]).all()
    assert pg.connected_porosity(cleaned, domain) == 0.0
    assert not refused(cleaned, domain)
    assert report.solid_fraction_after == pytest.approx(cleaned.mean())


def test_cleaning_counts_wall_faces_as_solid():
    """With walls on the y faces, their node rows are wall nodes: the pore row y = 1, one node
    wide between the bottom face row and a solid band (rows 2-6), is filled (H = 2 between the
    wall nodes); the wide pore above stays, and the face rows come back as given (pore)."""
    nx, ny = 30, 20
    domain = Domain.from_walls(nx, ny, walls=[Face.BOTTOM, Face.TOP])
    mask = np.zeros((nx, ny), bool)
    mask[:, 2:7] = True
    cleaned, report = pg.clean_thin_features(mask, domain)
    assert cleaned[:, 1].all() and not cleaned[:, 0].any() and not cleaned[:, 7:].any()
    assert report.thin_pore_nodes_filled == nx
    assert not refused(cleaned, domain)


def test_cleaning_makes_random_masks_acceptable():
    """Thresholded smooth noise of several correlation lengths and porosities (the kind of image
    the scene ships): after the cleaning, every solid and every pore node lies in a 3 x 3 square
    of its phase and the fluid accepts every mask (before it refuses most)."""
    from scipy import ndimage

    rng = np.random.default_rng(1)
    domain = Domain(48, 40)
    refused_before = 0
    for sigma in (0.7, 1.5, 3.0):
        for porosity in (0.4, 0.6):
            field = ndimage.gaussian_filter(rng.standard_normal((48, 40)), sigma, mode="wrap")
            mask = field > np.quantile(field, porosity)
            refused_before += refused(mask, domain)
            cleaned, _ = pg.clean_thin_features(mask, domain)
            assert not refused(cleaned, domain)
            assert (pg._opening(cleaned, (True, True), True) == cleaned).all()
            assert (pg._opening(~cleaned, (True, True), False) == ~cleaned).all()
    assert refused_before >= 4


@pytest.mark.parametrize("height", [5, 8, 13])
def test_local_thickness_of_a_channel(height):
    """Straight pore between solid rows y = 0 and y = H (periodic in y, so the solid is the rows
    H .. ny - 1 and 0): the local thickness is H, the wall-to-wall width, at every pore node
    (exact: the largest disc fits between the rows)."""
    mask = np.zeros((20, height + 4), bool)
    mask[:, 0] = True
    mask[:, height:] = True
    thickness = pg.local_thickness(mask, Domain(*mask.shape))
    np.testing.assert_array_equal(thickness[~mask], float(height))
    np.testing.assert_array_equal(thickness[mask], 0.0)


@pytest.mark.parametrize("diameter", [8, 12, 20])
def test_local_thickness_of_a_disc_pore(diameter):
    """A disc pore (the nodes closer than d/2 to a node, d/2 whole) in solid: thickness d at each
    of its nodes (exact: the solid nodes at distance d/2 on the axes bound the central disc)."""
    n = diameter + 10
    x, y = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    mask = (x - n // 2) ** 2 + (y - n // 2) ** 2 >= (diameter / 2) ** 2
    thickness = pg.local_thickness(mask, Domain(n, n))
    np.testing.assert_array_equal(thickness[~mask], float(diameter))
    psd = pg.pore_size_distribution(thickness)
    assert psd["d10"] == psd["d50"] == psd["d90"] == psd["mean"] == diameter
    assert sum(psd["fraction"]) == pytest.approx(1.0)


def test_connected_porosity_follows_the_periodicity():
    """Pore paths on a 30 x 20 grid, solid elsewhere:
    - a straight channel along x spans the period: connected porosity = porosity;
    - a U-shaped pore touching x = 0 at rows 3-5 and x = 29 at rows 12-14 touches both faces,
      but its copy one period on meets it only where the other face is solid: not connected;
    - a slanted channel that climbs one period in y over one period in x spans x only through the
      y faces: connected when y is periodic, not with walls on the y faces;
    - a closed bubble never is."""
    nx, ny = 30, 20
    periodic = Domain(nx, ny)
    walled = Domain.from_walls(nx, ny, walls=[Face.BOTTOM, Face.TOP])
    straight = np.ones((nx, ny), bool)
    straight[:, 8:12] = False
    assert pg.connected_porosity(straight, periodic) == pytest.approx(pg.porosity(straight)) == 4 / 20

    u_shape = np.ones((nx, ny), bool)
    u_shape[0:15, 3:6] = False
    u_shape[12:15, 3:15] = False
    u_shape[12:30, 12:15] = False
    assert pg.connected_porosity(u_shape, periodic) == 0.0

    slanted = np.ones((nx, ny), bool)
    for x in range(nx):
        y0 = (x * ny) // nx
        slanted[x, [(y0 + k) % ny for k in range(4)]] = False
    assert pg.connected_porosity(slanted, periodic) == pytest.approx(pg.porosity(slanted))
    assert pg.connected_porosity(slanted, walled) == 0.0

    bubble = np.ones((nx, ny), bool)
    bubble[10:15, 1:6] = False  # rows 1-5, two solid rows below the channel
    both = straight & bubble
    assert pg.connected_porosity(both, periodic) == pytest.approx(4 / 20)
    assert pg.porosity(both) == pytest.approx(4 / 20 + 25 / (nx * ny))


def band_image(path, nx: int, periods: int, solid_rows: int, pore_rows: int) -> None:
    """Horizontal bands, periodic along y: each period has solid_rows solid (255), then pore_rows
    pore (0)."""
    rows = np.tile(np.r_[np.full(solid_rows, 255), np.zeros(pore_rows)], periods).astype(np.uint8)
    iio.imwrite(path, np.repeat(rows[:, None], nx, axis=1))


@pytest.mark.slow
def test_rock_scene_with_fines_through_cli(tmp_path, capsys):
    """The scene with fines and its contact grains runs through the real command line: the run
    ends ok, the geometry and the fines are recorded, the permeability is positive and finite.
    Slow: 69 s cold (the disc kernels' compilation); the fluid-only scene runs in the default
    suite (tests/test_scenes.py)."""
    out = tmp_path / "run"
    code = main([ROCK_SCENE, "--steps", "100", "--out", str(out), "--quiet", "--no-video", "--fp", str(FP),
                 "--set", "fines=4", "--set", "output_every=50"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    derived = json.loads((out / "params.json").read_text())["derived"]
    assert summary["status"] == "ok"
    assert derived["fines"]["fines"] == 4 and derived["fines"]["contact_grains"] > 100
    assert 0.5 < derived["geometry"]["connected_porosity"] <= derived["geometry"]["porosity"] < 0.7
    assert derived["image"]["cleaning"]["thin_solid_nodes_added"] > 0
    assert 0.0 < summary["permeability"] < 100.0
    assert np.isfinite(summary["penetration_mean"])


@pytest.mark.slow
def test_permeability_of_parallel_channels(tmp_path, capsys):
    """Plane Poiseuille flow in an image: three pores of 12 fluid rows between solid bands of 4
    rows, periodic along y (period P = 16), so each channel is H = 13 wide between the solid's
    wall nodes. Darcy's k = mu <u_x> L / dp against validation.parallel_channel_permeability:
    the continuum k = H^2 / 12 per channel times the open fraction H / P = H^3 / (12 P) = 11.443,
    which the node mean of the superficial velocity misses by its quadrature error 1 / H^2
    (0.59 %; tolerance 0.7 %), and the node mean of the exact parabola (H^3 - H) / (12 P) = 11.375
    (tolerance 1e-4; measured 7.5e-7 at fp64: the lattice's channel flow is exact at the nodes).
    6,000 steps: the permeability is steady to 1e-8 by 4,000 (3.5 viscous times H^2 / nu), the
    pore speed 0.066 (the scene's dp = 1e-2; dp = 1e-3 gives the same k to 1e-6)."""
    image = tmp_path / "bands.png"
    band_image(image, 32, 3, 4, 12)
    out = tmp_path / "run"
    code = main([ROCK_SCENE, "--steps", "6000", "--out", str(out), "--quiet", "--no-video", "--fp", str(FP),
                 "--set", f"image={image}", "--set", "nx=32", "--set", "ny=48", "--set", "output_every=1000",
                 "--set", "frame_every=0"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    derived = json.loads((out / "params.json").read_text())["derived"]
    assert derived["image"]["cleaning"]["thin_solid_nodes_added"] == 0  # nothing to clean
    assert derived["geometry"]["porosity"] == 0.75
    np.testing.assert_allclose(derived["geometry"]["pore_size"]["d50"], 13.0)
    continuum = validation.parallel_channel_permeability(13.0, 16.0)
    assert continuum == pytest.approx(13.0**3 / 192.0)
    np.testing.assert_allclose(summary["permeability"], continuum, rtol=7e-3)
    on_nodes = validation.parallel_channel_permeability(13.0, 16.0, nodes=True)
    np.testing.assert_allclose(summary["permeability"], on_nodes, rtol=1e-4)
