"""Porous geometry from a segmented image: the solid mask, its cleaning, and pore diagnostics.

Conventions (lattice units, one node per pixel):
- masks are (nx, ny) booleans indexed [x, y], True where solid; an image is (rows, columns) =
  (ny, nx), and with ``origin="upper"`` (the image viewers' convention) row 0 is the top of the
  domain, y = ny - 1, so that ``mask[x, y] = solid(image[ny - 1 - y, x])``; with
  ``origin="lower"`` row 0 is y = 0.
- a solid's outer node layer carries the no-slip condition (Inamuro wall nodes, README "Writing a
  scene"): the walls sit on the solid nodes, so a straight pore of g fluid nodes between two
  solids is H = g + 1 wide, as the channel between walls on the rows y = 0 and y = ny - 1 is
  ny - 1 wide. Widths and local thicknesses below are measured that way, between solid nodes.
- neighbours are the eight D2Q9 links; a :class:`~taichi_lbmdem.domain.Domain` says which axes
  wrap, and beyond a wall face counts as solid (as the fluid's classification does,
  fluid.classify_solid).

Needs SciPy (scipy.ndimage): ``pip install taichi_lbmdem[image]``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .domain import Domain
from .errors import ConfigError
from .fluid import NodeType, classify_solid, estimate_normals

MIN_WIDTH = 3  # nodes: the thinnest solid or pore the cleaning keeps (a 3 x 3 square fits everywhere)
ORIGINS = ("upper", "lower")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def _ndimage():
    try:
        from scipy import ndimage
    except ImportError:
        raise ConfigError("rock images need SciPy (scipy.ndimage); install it with "
                          "pip install taichi_lbmdem[image]") from None
    return ndimage


# ------------------------------------------------------------------------------ reading an image
def otsu_threshold(grey: np.ndarray) -> float:
    """Otsu's (1979) grey level: the threshold that maximises the between-class variance
    w0 w1 (m0 - m1)^2 over the 256-bin histogram of the image's range. For a two-level image,
    any level between the two; this returns the midpoint of the bin edge found."""
    values = np.asarray(grey, dtype=np.float64).ravel()
    lo, hi = float(values.min()), float(values.max())
    if hi == lo:
        return lo
    counts, edges = np.histogram(values, bins=256, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(counts)
    w1 = w0[-1] - w0
    s0 = np.cumsum(counts * centres)
    m0 = s0 / np.maximum(w0, 1)
    m1 = (s0[-1] - s0) / np.maximum(w1, 1)
    between = w0 * w1 * (m0 - m1) ** 2
    k = int(np.argmax(between[:-1]))
    return float(edges[k + 1])


def read_grey(path: str | Path) -> np.ndarray:
    """A PNG or TIFF as a 2-D float array (rows, columns): colour channels averaged, an alpha
    channel dropped."""
    p = Path(path)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise ConfigError(f"image {str(p)!r}: use a PNG or TIFF file (.png, .tif, .tiff)")
    if not p.is_file():
        raise ConfigError(f"image {str(p)!r} not found; give the path of a PNG or TIFF file")
    import imageio.v3 as iio

    try:
        image = np.asarray(iio.imread(p, plugin="pillow"))  # Pillow reads 8- and 16-bit PNG and TIFF
    except Exception as exc:  # noqa: BLE001 (any reader failure is the file's: one line naming it)
        raise ConfigError(f"image {str(p)!r} could not be read ({type(exc).__name__}: {exc}); "
                          "save it as an 8- or 16-bit PNG or TIFF") from None
    if image.ndim == 3 and image.shape[-1] in (2, 4):  # grey + alpha, RGB + alpha
        image = image[..., :-1]
    if image.ndim == 3 and image.shape[-1] in (1, 3):
        image = image.mean(axis=-1)
    if image.ndim != 2:
        raise ConfigError(f"image {str(p)!r} has shape {image.shape}; give one 2-D grey or colour image, "
                          "not a stack")
    return image.astype(np.float64)


def image_to_mask(grey: np.ndarray, nx: int, ny: int, threshold: float | None = None, invert: bool = False,
                  origin: str = "upper", nodes_per_pixel: int = 1) -> tuple[np.ndarray, float]:
    """The (nx, ny) solid mask of a grey image (rows, columns): solid where the grey level is
    above ``threshold`` (bright grains, as in X-ray tomography; ``invert``: where it is at or
    below), Otsu's threshold when None; each pixel becomes nodes_per_pixel x nodes_per_pixel
    nodes (nearest neighbour), so (nx, ny) = nodes_per_pixel (columns, rows). Returns the mask
    and the threshold used."""
    if origin not in ORIGINS:
        raise ConfigError(f"origin={origin!r} is unknown; use origin='upper' (image row 0 is the top, "
                          "y = ny - 1) or origin='lower' (row 0 is y = 0)")
    if int(nodes_per_pixel) != nodes_per_pixel or nodes_per_pixel < 1:
        raise ConfigError(f"nodes_per_pixel={nodes_per_pixel} must be a whole number >= 1; use --set nodes_per_pixel=1")
    n = int(nodes_per_pixel)
    rows, columns = grey.shape
    if (n * columns, n * rows) != (int(nx), int(ny)):
        raise ConfigError(f"the image is {columns} x {rows} pixels (columns x rows), {n} node(s) per pixel, but the "
                          f"grid is nx={nx} x ny={ny}; use --set nx={n * columns} --set ny={n * rows}")
    level = otsu_threshold(grey) if threshold is None else float(threshold)
    if not np.isfinite(level):
        raise ConfigError(f"threshold={threshold} must be a finite grey level (or None: Otsu's)")
    solid = grey > level
    if invert:
        solid = ~solid
    if origin == "upper":
        solid = solid[::-1]
    if n > 1:
        solid = np.kron(solid, np.ones((n, n), bool))
    return np.ascontiguousarray(solid.T), level


# ------------------------------------------------------------------------------ periodic helpers
def _pad(mask: np.ndarray, width: int, periodic: tuple[bool, bool], outside: bool) -> np.ndarray:
    """mask padded by ``width`` nodes: wrapped along periodic axes, ``outside`` beyond wall faces."""
    out = mask
    for axis, wrap in enumerate(periodic):
        spec = [(0, 0), (0, 0)]
        spec[axis] = (width, width)
        out = np.pad(out, spec, mode="wrap") if wrap else np.pad(out, spec, constant_values=outside)
    return out


def _crop(padded: np.ndarray, width: int) -> np.ndarray:
    return padded[width:-width, width:-width]


def _opening(phase: np.ndarray, periodic: tuple[bool, bool], outside: bool) -> np.ndarray:
    """The nodes of ``phase`` covered by a MIN_WIDTH x MIN_WIDTH square lying inside it."""
    nd = _ndimage()
    square = np.ones((MIN_WIDTH, MIN_WIDTH), bool)
    w = MIN_WIDTH
    padded = _pad(phase, w, periodic, outside)
    return _crop(nd.binary_dilation(nd.binary_erosion(padded, square), square), w) & phase


def _labels(phase: np.ndarray, domain: Domain) -> tuple[np.ndarray, int]:
    """Connected components of ``phase`` (8-neighbour), merged across periodic faces."""
    nd = _ndimage()
    labels, n = nd.label(phase, structure=np.ones((3, 3), int))
    find = _UnionFind(n + 1)
    for a, b, _ in _wrap_links(labels, domain):
        find.union(a, b, 0)
    roots = np.array([find.root(k)[0] for k in range(n + 1)])
    return roots[labels], n


def _wrap_links(labels: np.ndarray, domain: Domain):
    """(label a, label b, shift in x periods) for each 8-neighbour link across a periodic face
    between two labelled nodes: b's node lies at a's plus the link, shift periods along x on."""
    nx, ny = labels.shape
    periodic = (domain.periodic_x, domain.periodic_y)
    links = set()
    edge = np.zeros_like(labels, dtype=bool)
    edge[[0, -1], :] = True
    edge[:, [0, -1]] = True
    for x, y in np.argwhere(edge & (labels > 0)):
        for cx in (-1, 0, 1):
            for cy in (-1, 0, 1):
                tx, ty = x + cx, y + cy
                sx, sy = tx // nx, ty // ny
                if (sx == 0 and sy == 0) or (sx and not periodic[0]) or (sy and not periodic[1]):
                    continue
                wx, wy = domain.wrap_np(tx, ty)
                b = labels[int(wx), int(wy)]
                if b:
                    links.add((int(labels[x, y]), int(b), int(sx)))
    return links


class _UnionFind:
    """Components with an x offset (in periods) of each member's copy against its root's."""

    def __init__(self, n: int):
        self.parent = list(range(n))
        self.offset = [0] * n
        self.winds = [False] * n

    def root(self, a: int) -> tuple[int, int]:
        shift = 0
        while self.parent[a] != a:
            shift += self.offset[a]
            a = self.parent[a]
        return a, shift

    def union(self, a: int, b: int, shift: int) -> None:
        """b's copy lies ``shift`` periods along x from a's."""
        ra, sa = self.root(a)
        rb, sb = self.root(b)
        if ra == rb:
            if sb != sa + shift:  # a loop that gains a period: the component spans x
                self.winds[ra] = True
            return
        self.parent[rb] = ra
        self.offset[rb] = sa + shift - sb
        self.winds[ra] = self.winds[ra] or self.winds[rb]


# ------------------------------------------------------------------------------ cleaning
@dataclasses.dataclass
class CleaningReport:
    """What :func:`clean_thin_features` changed, in nodes."""

    islands_removed: int = 0  # solid islands smaller than a 3 x 3 square, removed
    island_nodes_removed: int = 0  # their nodes, now pore
    thin_solid_nodes_added: int = 0  # pore nodes added to thicken thin solid (plates, spurs) to 3 nodes
    thin_pore_nodes_filled: int = 0  # pore nodes filled: under 3 nodes wide, or by a wall node whose normal cancels
    passes: int = 0  # thicken-and-fill passes until nothing changed
    solid_fraction_before: float = 0.0
    solid_fraction_after: float = 0.0

    def line(self) -> str:
        return (f"image cleaning: removed {self.islands_removed} solid islands ({self.island_nodes_removed} nodes), "
                f"thickened thin solid by {self.thin_solid_nodes_added} nodes, filled {self.thin_pore_nodes_filled} "
                f"thin-pore nodes; solid fraction {self.solid_fraction_before:.4f} -> {self.solid_fraction_after:.4f}")


def degenerate_wall_nodes(mask: np.ndarray, domain: Domain) -> np.ndarray:
    """The wall nodes the fluid refuses (fluid.check_solid_thickness): those whose fluid
    neighbours' sum of w_i c_i cancels, so that their outward normal is undefined."""
    types = classify_solid(mask, domain)
    normal = estimate_normals(mask, types, domain)
    return (types == NodeType.BOUNDARY) & (np.linalg.norm(normal, axis=-1) < 0.5)


def clean_thin_features(mask: np.ndarray, domain: Domain, max_passes: int = 50) -> tuple[np.ndarray, CleaningReport]:
    """A solid mask whose every solid node and every pore node lies in a 3 x 3 square of its own
    phase, and whose every wall node has fluid on one side only (its normal, the sum of w_i c_i
    over its fluid neighbours, does not cancel: fluid.check_solid_thickness passes).

    Steps (periodic axes wrap; the node rows on wall faces, the domain's wall nodes, count as solid
    and are returned as given):
    1. solid islands (8-connected) of fewer than 9 nodes, which no 3 x 3 square fits, are
       removed: they block no path;
    2. then, until nothing changes: solid nodes in no 3 x 3 solid square (plates and spurs 1-2
       nodes thick) are thickened, their 3 x 3 neighbourhood made solid; pore nodes in no 3 x 3
       pore square (throats and cracks 1-2 nodes wide) are filled, and so are the fluid
       neighbours of a wall node whose normal still cancels (two pores meeting at the corners
       of one solid node).
    Thin solid is thickened rather than removed because removing a thin wall opens a path the
    image closes, and such a path can carry more flow than the rest of the sample; a filled
    throat of g <= 2 fluid nodes (width H = g + 1 <= 3 between the wall nodes) carried a flux
    ~ H^3, 1-2 % of a 12-node pore's, and the lattice does not resolve it anyway.
    """
    nd = _ndimage()
    periodic = (domain.periodic_x, domain.periodic_y)
    given = np.asarray(mask, dtype=bool)
    faces = face_rows(domain)
    solid = given | faces
    report = CleaningReport(solid_fraction_before=float(given.mean()))
    labels, n = _labels(solid, domain)
    if n:
        sizes = np.bincount(labels.ravel())
        small = (sizes < MIN_WIDTH * MIN_WIDTH) & (np.arange(len(sizes)) > 0)
        speck = small[labels]
        report.islands_removed = int(np.count_nonzero(small & (sizes > 0)))
        report.island_nodes_removed = int(speck.sum())
        solid &= ~speck
    square = np.ones((3, 3), bool)
    for _ in range(max_passes):
        thin_solid = solid & ~_opening(solid, periodic, outside=True)
        grown = _crop(nd.binary_dilation(_pad(thin_solid, 1, periodic, False), square), 1) & ~solid
        solid |= grown
        thin_pore = ~solid & ~_opening(~solid, periodic, outside=False)
        solid |= thin_pore
        if not thin_pore.any() and not grown.any():
            corner = degenerate_wall_nodes(solid, domain)
            thin_pore = ~solid & _crop(nd.binary_dilation(_pad(corner, 1, periodic, False), square), 1)
            solid |= thin_pore
        report.thin_solid_nodes_added += int(grown.sum())
        report.thin_pore_nodes_filled += int(thin_pore.sum())
        report.passes += 1
        if not grown.any() and not thin_pore.any():
            break
    else:
        raise ConfigError(f"image cleaning did not settle in {max_passes} passes; "
                          "segment the image with fewer features under 3 pixels")
    solid = np.where(faces, given, solid)
    report.solid_fraction_after = float(solid.mean())
    return solid, report


def face_rows(domain: Domain) -> np.ndarray:
    """The nodes on the domain's wall faces (its outermost rows and columns along walled axes)."""
    rows = np.zeros((domain.nx, domain.ny), bool)
    if not domain.periodic_x:
        rows[[0, -1], :] = True
    if not domain.periodic_y:
        rows[:, [0, -1]] = True
    return rows


# ------------------------------------------------------------------------------ diagnostics
def porosity(mask: np.ndarray) -> float:
    """Pore nodes / all nodes."""
    return float(1.0 - np.asarray(mask, dtype=bool).mean())


def spanning_pore(mask: np.ndarray, domain: Domain) -> np.ndarray:
    """The pore nodes connected from inlet to outlet along x: with x periodic, the pore
    components that wind around the period (a path from a node to its own copy one period on),
    across the y faces too where y is periodic; without, those touching both x = 0 and x = nx-1."""
    nd = _ndimage()
    periodic = (domain.periodic_x, domain.periodic_y)
    pore = ~np.asarray(mask, dtype=bool)
    labels, n = nd.label(pore, structure=np.ones((3, 3), int))
    if n == 0:
        return np.zeros_like(pore)
    find = _UnionFind(n + 1)
    for a, b, shift in _wrap_links(labels, domain):
        find.union(a, b, shift)
    roots = np.array([find.root(k)[0] for k in range(n + 1)])
    if periodic[0]:
        spans = np.array([find.winds[r] for r in roots])
    else:
        first, last = set(roots[labels[0]]) - {roots[0]}, set(roots[labels[-1]]) - {roots[0]}
        spans = np.isin(roots, list(first & last))
    spans[0] = False
    return spans[labels]


def connected_porosity(mask: np.ndarray, domain: Domain) -> float:
    """Pore nodes connected from inlet to outlet along x (:func:`spanning_pore`) / all nodes."""
    return float(spanning_pore(mask, domain).mean())


def local_thickness(mask: np.ndarray, domain: Domain) -> np.ndarray:
    """Local thickness of the pore (Hildebrand & Ruegsegger, J. Microsc. 185, 67, 1997): at each
    pore node, the diameter of the largest disc that contains it and holds no solid node inside.

    Discs are centred on nodes and half-way between them (a 2x finer grid); a disc's radius is
    its centre's distance to the nearest point of the solid, the solid nodes and the segments
    joining 8-neighbour solid nodes (the wall surface; periodic images and wall faces included),
    and it contains the nodes closer than that. So a straight pore between solid rows y = 0 and
    y = H has thickness H at each of its nodes (the wall-to-wall width, module docstring), and a
    disc pore (nodes within d/2 of a node, d/2 whole) thickness d. 0 at solid nodes."""
    nd = _ndimage()
    periodic = (domain.periodic_x, domain.periodic_y)
    solid = np.asarray(mask, dtype=bool)
    nx, ny = solid.shape
    margin = (nx if periodic[0] else 1, ny if periodic[1] else 1)
    fine = np.zeros((2 * nx, 2 * ny), bool)
    fine[::2, ::2] = solid
    right = np.roll(solid, -1, axis=0)  # the segments to the solid neighbours at +x, +y, +x+y, +x-y
    up = np.roll(solid, -1, axis=1)
    fine[1::2, ::2] = solid & right
    fine[::2, 1::2] = solid & up
    fine[1::2, 1::2] = (solid & np.roll(right, -1, axis=1)) | (right & up)
    if not periodic[0]:  # no segment across a wall face
        fine[-1, :] = False
    if not periodic[1]:
        fine[:, -1] = False
    spec = [(2 * m, 2 * m) for m in margin]
    padded = fine
    for axis, wrap in enumerate(periodic):
        one = [(0, 0), (0, 0)]
        one[axis] = spec[axis]
        padded = np.pad(padded, one, mode="wrap") if wrap else np.pad(padded, one, constant_values=True)
    if not padded.any():
        raise ConfigError("local thickness of an image without solid is unbounded; give an image with solid")
    radius = nd.distance_transform_edt(~padded)[spec[0][0]:spec[0][0] + 2 * nx,
                                                 spec[1][0]:spec[1][0] + 2 * ny]  # [half nodes]
    # a disc inside a neighbour's disc (R(c') >= R(c) + |c' - c|) adds nothing: keep the others
    ring = _pad(radius, 1, periodic, outside=0.0)
    kept = radius > 1.0  # a radius <= 1/2 node holds no node
    for cx, cy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
        neighbour = ring[1 + cx:1 + cx + 2 * nx, 1 + cy:1 + cy + 2 * ny]
        kept &= neighbour < radius + np.hypot(cx, cy) - 1e-9
    thickness = np.zeros((nx, ny))
    centres = np.argwhere(kept)
    r = radius[kept]  # [half nodes]: the diameter in nodes
    for px in (0, 1):  # the nodes within r of a centre, by the parity of its fine coordinates
        for py in (0, 1):
            group = (centres[:, 0] % 2 == px) & (centres[:, 1] % 2 == py)
            if not group.any():
                continue
            c, rc = centres[group] // 2, r[group]
            reach = int(np.ceil(rc.max() / 2.0)) + 1
            d = np.arange(-reach, reach + 1)
            di, dj = (a.ravel() for a in np.meshgrid(d, d, indexing="ij"))
            far = np.hypot(2 * di - px, 2 * dj - py)  # [half nodes] from the centre to node c + (di, dj)
            for start in range(0, len(c), 4096):
                block = slice(start, start + 4096)
                inside = far[None, :] < rc[block, None]
                k, o = np.nonzero(inside)
                wx, wy = domain.wrap_np(c[block][k, 0] + di[o], c[block][k, 1] + dj[o])
                ti, tj = wx.astype(np.int64), wy.astype(np.int64)
                valid = (wx >= 0) & (wx < nx) & (wy >= 0) & (wy < ny)  # beyond a wall face: no node
                np.maximum.at(thickness, (ti[valid], tj[valid]), rc[block][k[valid]])
    return thickness


def pore_size_distribution(thickness: np.ndarray, bins: int = 12) -> dict:
    """The pore nodes' local thickness [lattice units] as a distribution: its mean and the 10th,
    50th and 90th percentiles, and a histogram (edges, fraction of the pore nodes per bin)."""
    values = thickness[thickness > 0]
    if values.size == 0:
        return {"mean": 0.0, "d10": 0.0, "d50": 0.0, "d90": 0.0, "edges": [], "fraction": []}
    counts, edges = np.histogram(values, bins=bins)
    d10, d50, d90 = np.percentile(values, [10, 50, 90])
    return {"mean": float(values.mean()), "d10": float(d10), "d50": float(d50), "d90": float(d90),
            "edges": [float(e) for e in edges], "fraction": [float(c) / values.size for c in counts]}


def geometry_summary(mask: np.ndarray, domain: Domain) -> dict:
    """porosity, connected_porosity and the pore-size distribution (local thickness) of a mask."""
    return {"porosity": porosity(mask), "connected_porosity": connected_porosity(mask, domain),
            "pore_size": pore_size_distribution(local_thickness(mask, domain))}


def darcy_permeability(mean_ux: float, nu: float, length: float, dp: float) -> float:
    """Darcy's k = mu <u_x> L / dp [lattice units^2]: <u_x> the superficial velocity (the mean of
    u_x over all nodes, solids counting zero) under a pressure drop dp over a length L, mu = rho nu
    with rho = 1."""
    return float(nu * mean_ux * length / dp)
