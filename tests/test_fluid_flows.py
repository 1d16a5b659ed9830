"""Analytic and benchmark flows through the real scene path (Scene -> Simulation): Couette,
the lid-driven cavity (Ghia et al.), the Taylor-Green vortex; the channel flows are in
test_channel_flows.py.

Each test names its reference and tolerance. Grids are small and the runs few: every new
FluidModel compiles its kernels (seconds each), so runs shared by several tests are module-scoped
fixtures. "Measured" numbers are from this machine's CPU, fp64 session unless stated.

Every flow runs with each collision operator (BGK, TRT, MRT with their default parameters; the
``kind`` parameter); where an operator's error differs from BGK's the tolerance is per operator
and names its measured value. Compilation dominates the cost (~5 s per Simulation), so the
default suite runs TRT and MRT on one channel width each, and their resolution sweeps and cavity
runs are slow tests (``-m slow``).
"""

from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from taichi_lbmdem import equilibrium, runtime
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation

OPERATORS = ["bgk", "trt", "mrt"]


def sweeps(full: tuple, cheap: tuple) -> list:
    """Fixture params (kind, cases): BGK on the full set; TRT and MRT on the cheap subset in the
    default suite and on the full set as slow tests."""
    params = [pytest.param(("bgk", full), id="bgk")]
    for kind in ("trt", "mrt"):
        params.append(pytest.param((kind, cheap), id=kind))
        params.append(pytest.param((kind, full), id=f"{kind}-sweep", marks=pytest.mark.slow))
    return params

ROOT = Path(__file__).resolve().parents[1]
POISEUILLE = str(ROOT / "scenes" / "poiseuille.py")


def node_fp() -> int:
    """Bits of the per-node arithmetic: the session precision (checked by
    test_lattice.test_node_arithmetic_uses_the_session_precision)."""
    return 64 if runtime.precision() == 64 and equilibrium.vec9.dtype == ti.f64 else 32


# --------------------------------------------------------------------------------------- Couette
def couette(kind: str, params=None) -> tuple[np.ndarray, np.ndarray]:
    """Plane Couette flow (4 x 17 nodes, tau = 1, lid U = 0.1) after 6000 steps = 3.9 H^2/nu (the
    slowest mode has decayed to 1e-16): (u - U y/H) / U, and rho - 1."""
    nx, ny, tau, lid = 4, 17, 1.0, 0.1
    scene = Scene("couette", nx, ny, tau, walls={Face.BOTTOM: Wall(), Face.TOP: Wall((lid, 0.0))}, collision=kind,
                  collision_params=params)
    sim = Simulation(scene)
    sim.advance(6000)
    u = sim.velocity()
    exact = lid * np.arange(ny) / (ny - 1)
    assert np.abs(u[..., 1]).max() < (1e-10 if node_fp() == 64 else 1e-5) * lid
    return (u[..., 0] - exact[None, :]) / lid, sim.density() - 1.0


@pytest.mark.parametrize("kind", OPERATORS)
def test_couette_linear_profile(kind):
    # Reference: plane Couette flow, bottom wall at rest, top wall (Inamuro moving wall) at U:
    # u(y) = U y / H, v = 0, rho = 1. BGK with Inamuro walls is exact for it; so are TRT and MRT
    # (at tau = 1 MRT with its default rates is TRT).
    # Tolerance: max |u - U y/H| / U < 1e-10 with fp64 nodes (measured 1.6e-14 after 6000 steps,
    # with the vec9 fix; TRT 1.2e-14, MRT 5.6e-16), 1e-5 with f32 nodes (measured 1.4e-6; fp32
    # session 2.5e-6); |v| and |rho - 1| likewise.
    error, drho = couette(kind)
    tol = 1e-10 if node_fp() == 64 else 1e-5
    assert np.abs(error).max() < tol and np.abs(drho).max() < tol, kind


def test_couette_mrt_with_its_own_bulk_rate():
    # MRT with s_e = 1.4 != 1/tau (s_eps = 1.54): its energy moment e carries the u^2 variation
    # of e^eq = 3 rho u.u - 2 rho across the channel, which the wall closure (an equilibrium) does
    # not, so the profile is no longer exact: an O(Ma^2) error. Measured max |u - U y/H| = 2.0e-5 U
    # and |rho - 1| = 1.7e-5 (U = 0.1). Tolerance: both between 1e-6 and 4e-5 (the rate does act,
    # and the error stays compressibility-sized).
    from taichi_lbmdem.collision import CollisionParams

    error, drho = couette("mrt", CollisionParams(s_e=1.4, s_eps=1.54))
    assert 1e-6 < np.abs(error).max() < 4e-5 and 1e-6 < np.abs(drho).max() < 4e-5


# ---------------------------------------------------------------------- lid-driven cavity (Ghia)
# Ghia, Ghia & Shin, J. Comput. Phys. 48, 387-411 (1982), Re = 100, 129x129 multigrid solution.
# Table I: u on the vertical centre line x = 0.5; Table II: v on the horizontal centre line y = 0.5.
GHIA_Y = [1.0, 0.9766, 0.9688, 0.9609, 0.9531, 0.8516, 0.7344, 0.6172, 0.5, 0.4531, 0.2813, 0.1719, 0.1016,
          0.0703, 0.0625, 0.0547, 0.0]
GHIA_U = [1.0, 0.84123, 0.78871, 0.73722, 0.68717, 0.23151, 0.00332, -0.13641, -0.20581, -0.21090, -0.15662,
          -0.10150, -0.06434, -0.04775, -0.04192, -0.03717, 0.0]
GHIA_X = [1.0, 0.9688, 0.9609, 0.9531, 0.9453, 0.9063, 0.8594, 0.8047, 0.5, 0.2344, 0.2266, 0.1563, 0.0938,
          0.0781, 0.0703, 0.0625, 0.0]
GHIA_V = [0.0, -0.05906, -0.07391, -0.08864, -0.10313, -0.16914, -0.22445, -0.24533, 0.05454, 0.17527, 0.17507,
          0.16077, 0.12317, 0.10890, 0.10091, 0.09233, 0.0]


CAVITY_N, CAVITY_LID, CAVITY_RE = 65, 0.1, 100.0


@pytest.fixture(scope="module", params=["bgk", pytest.param("trt", marks=pytest.mark.slow),
                                        pytest.param("mrt", marks=pytest.mark.slow)])
def cavity(request):
    # 65x65 nodes, walls on the outer rows (side length L = 64), lid U = 0.1 (Ma = 0.17),
    # Re = U L / nu = 100 -> tau = 0.692. Returns the centre lines (u/U at Ghia's y, v/U at
    # Ghia's x, sampled linearly) after 12001 and 14001 steps, and the final velocity field.
    n, lid = CAVITY_N, CAVITY_LID
    tau = 0.5 + 3.0 * lid * (n - 1) / CAVITY_RE
    walls = {Face.LEFT: Wall(), Face.RIGHT: Wall(), Face.BOTTOM: Wall(), Face.TOP: Wall((lid, 0.0))}
    sim = Simulation(Scene("cavity", n, n, tau, walls=walls, collision=request.param))
    s = np.arange(n) / (n - 1)
    c = n // 2

    def centre_lines():
        u = sim.velocity()
        return np.interp(GHIA_Y, s, u[c, :, 0]) / lid, np.interp(GHIA_X, s, u[:, c, 1]) / lid

    # odd step counts, so that a short-period oscillation at the lid corners (seen while the
    # closure clamped the slip at 0.3) could not hide between checkpoints 2000 steps apart
    sim.advance(12001)
    first = centre_lines()
    sim.advance(2000)
    return first, centre_lines(), sim.velocity(), request.param


def test_lid_driven_cavity_re100_matches_ghia(cavity):
    # Reference: Ghia, Ghia & Shin (1982), Re = 100, tables above.
    # Measured: max |u - u_Ghia| / U = 0.0062, max |v - v_Ghia| / U = 0.0084 (0.0063 / 0.0085
    # with the slip-clamp fix; converged to 1e-5 by 12000 steps). Tolerance 0.015 (~1.8x).
    # TRT and MRT (slow tests): measured u 0.0062 U, v 0.0091 U for both; the same tolerance.
    (u1, v1), (u2, v2), _, kind = cavity
    change = max(np.abs(u2 - u1).max(), np.abs(v2 - v1).max())
    assert change < 1e-4, f"{kind} not converged: centre lines changed by {change:.2e} U over 2000 steps"
    err_u = np.abs(u2 - np.array(GHIA_U)).max()
    err_v = np.abs(v2 - np.array(GHIA_V)).max()
    print(f"{kind}: max error vs Ghia u {err_u:.4f} U, v {err_v:.4f} U")
    assert err_u < 0.015 and err_v < 0.015, f"{kind}: max error vs Ghia: u {err_u:.4f} U, v {err_v:.4f} U"


def test_cavity_corners_follow_the_side_walls(cavity):
    # The corner nodes belong to the left/right walls (fluid.face_wall_velocity): at rest.
    # Tolerance: 1e-6 U (the closure imposes zero momentum there; measured 1.6e-16 with fp64
    # nodes, 2e-8 with f32 nodes).
    u = cavity[2]
    assert np.abs(u[[0, 0, -1, -1], [0, -1, 0, -1]]).max() < 1e-6 * CAVITY_LID, cavity[3]


def test_cavity_lid_nodes_move_with_the_lid(cavity):
    # Inamuro condition (docs/method.md sec. 2): every wall node's velocity is the wall velocity,
    # exactly. Tolerance: 1e-5 relative on every lid node x = 1 .. N-2.
    u = cavity[2]
    np.testing.assert_allclose(u[1:-1, -1, 0], CAVITY_LID, rtol=1e-5)
    assert np.abs(u[1:-1, -1, 1]).max() < 1e-5 * CAVITY_LID


# ---------------------------------------------------------------------------- Taylor-Green vortex
@pytest.mark.parametrize("kind", OPERATORS)
def test_taylor_green_decay_rate(kind):
    # Reference: the 2D Taylor-Green vortex, an exact Navier-Stokes solution in a periodic box:
    # u = -U cos(kx) sin(ky) e^{-2 nu k^2 t}, v = U sin(kx) cos(ky) e^{-2 nu k^2 t},
    # p = p0 - rho U^2/4 (cos 2kx + cos 2ky) e^{-4 nu k^2 t}, k = 2 pi / N.
    # N = 64, tau = 0.8, U = 0.01. The amplitude (projection on the initial mode) is fitted from
    # step 100 (after the start-up transient of an equilibrium initialisation) to 1/(2 nu k^2) steps.
    # Measured: relative rate error 2.65e-4 (fp64 and fp32); TRT -4.83e-5, MRT -4.85e-5. Tolerance:
    # 1 % for every operator. The residual after projection on the mode (measured 9e-5 of the
    # amplitude) must stay below 1e-3.
    n, tau, amp = 64, 0.8, 0.01
    nu = (tau - 0.5) / 3.0
    k = 2.0 * np.pi / n
    x = np.arange(n, dtype=np.float64)[:, None]
    y = np.arange(n, dtype=np.float64)[None, :]
    ux = -amp * np.cos(k * x) * np.sin(k * y)
    uy = amp * np.sin(k * x) * np.cos(k * y)
    rho = 1.0 - 3.0 * amp**2 / 4.0 * (np.cos(2 * k * x) + np.cos(2 * k * y))  # p = rho/3
    scene = Scene("taylor_green", n, n, tau, collision=kind)
    scene.set_initial(rho, np.stack([ux, uy], axis=-1))
    sim = Simulation(scene)

    def amplitude():
        u = sim.velocity()
        return float((u[..., 0] * ux + u[..., 1] * uy).sum() / (ux**2 + uy**2).sum())

    rate = 2.0 * nu * k * k
    t1, t2 = 100, round(1.0 / rate)
    sim.advance(t1)
    a1 = amplitude()
    sim.advance(t2 - t1)
    a2 = amplitude()
    measured = np.log(a1 / a2) / (t2 - t1)
    print(f"{kind}: decay rate error {measured / rate - 1.0:+.3e}")
    assert abs(measured / rate - 1.0) < 0.01, f"{kind}: decay rate {measured:.5g} vs 2 nu k^2 = {rate:.5g}"
    # the field stays the Taylor-Green mode (no other mode grows): residual after projection
    u = sim.velocity()
    resid = np.sqrt(((u[..., 0] - a2 * ux) ** 2 + (u[..., 1] - a2 * uy) ** 2).mean()) / (a2 * amp)
    assert resid < 1e-3, f"velocity field departs from the Taylor-Green mode by {resid:.2e}"
