"""Analytic and benchmark flows through the real scene path (Scene -> Simulation, and the CLI).

Each test names its reference and tolerance. Grids are small and the runs few: every new
FluidModel compiles its kernels (seconds each), so runs shared by several tests are module-scoped
fixtures. "Measured" numbers are from this machine's CPU, fp64 session unless stated.

Every flow runs with each collision operator (BGK, TRT, MRT with their default parameters; the
``kind`` parameter); where an operator's error differs from BGK's the tolerance is per operator
and names its measured value. Compilation dominates the cost (~5 s per Simulation), so the
default suite runs TRT and MRT on one channel width each, and their resolution sweeps and cavity
runs are slow tests (``-m slow``).
"""

import json
from pathlib import Path

import numpy as np
import pytest
import taichi as ti

from taichi_lbmdem import cli, equilibrium, runtime
from taichi_lbmdem.loader import build_scene
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation

from .conftest import FP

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


# ------------------------------------------------------------------------------------ Poiseuille
# Reference: plane Poiseuille flow between walls at y = 0 and y = H = ny - 1 (docs/method.md sec. 2,
# walls on the node rows), u(y) = G / (2 nu) y (H - y), nu = (tau - 1/2)/3, G = dp / nx.
# Error: relative L2 over all nodes, ||u - u_exact|| / ||u_exact|| (as the scene's l2_error).
TAU = 1.0
NU = (TAU - 0.5) / 3.0
NX = 4  # the flow is x-invariant: a short period is enough


def gradient_for(h: int, u_max: float) -> float:
    """G giving a centre-line speed u_max = G H^2 / (8 nu)."""
    return u_max * 8.0 * NU / h**2


def exact_profile(h: int, g: float) -> np.ndarray:
    y = np.arange(h + 1, dtype=np.float64)
    return g / (2.0 * NU) * y * (h - y)


def l2_error(ux: np.ndarray, exact: np.ndarray) -> float:
    return float(np.sqrt(((ux - exact[None, :]) ** 2).sum() / (ux.shape[0] * (exact**2).sum())))


def run_poiseuille(h: int, u_max: float, drive: str, steps: int, kind: str = "bgk") -> np.ndarray:
    """The scene file's channel, in-process; returns u_x (nx, ny)."""
    dp = gradient_for(h, u_max) * NX
    scene, _ = build_scene(POISEUILLE, [f"nx={NX}", f"ny={h + 1}", f"tau={TAU}", f"dp={dp!r}", f"drive={drive}",
                                        f"collision={kind}"])
    sim = Simulation(scene)
    sim.advance(steps)
    u = sim.velocity()
    # cross-stream velocity: zero for the force drive; O(dp) for the pressure drive, whose density
    # varies along x (measured max |v| = 1.5e-3 u_max at H = 8, u_max = 0.04)
    v_tol = (1e-10 if node_fp() == 64 else 1e-5) if drive == "force" else 5e-3
    assert np.abs(u[..., 1]).max() < v_tol * u_max, f"cross-stream velocity {np.abs(u[..., 1]).max():.3g}"
    return u[..., 0]


FORCE_HEIGHTS = (4, 8, 16)
FORCE_U_MAX = 0.01


@pytest.fixture(scope="module", params=sweeps(FORCE_HEIGHTS, (8,)))
def force_runs(request):
    # 20 H^2 steps = 3.3 H^2/nu: the slowest mode exp(-nu pi^2 t / H^2) has decayed to 1e-14.
    kind, heights = request.param
    return kind, {h: run_poiseuille(h, FORCE_U_MAX, "force", 20 * h * h, kind) for h in heights}


# At tau = 1 MRT with its default rates (s_e = s_eps = 1 = 1/tau, s_q = omega-(3/16)) relaxes every
# even moment at 1/tau and every odd one at omega-: it is TRT, exactly, in these channel tests.
# MRT with s_e != 1/tau: test_couette_mrt_with_its_own_bulk_rate.


def test_poiseuille_force_drive_is_exact(force_runs):
    # With the body force (Guo) and Inamuro walls on the node rows, BGK D2Q9 reproduces the
    # parabola exactly (the profile is quadratic, no compressibility: rho = 1 everywhere).
    # Tolerance: round-off, 1e-11 relative L2 in fp64 (measured: 6e-15, 8e-15,
    # 2.5e-14 for H = 4, 8, 16; wall speed < 1e-15 u_max), 2e-5 in fp32; walls at rest likewise.
    # A wall slipping at G/2 (the closure ignoring Guo's F/2) gave L2 = 0.064, 0.015, 0.0037: it
    # "converges" at second order (G/2 / u_max = 4 nu / H^2), which is why the walls are checked too.
    # TRT: exact as BGK for any Lambda (measured 2.5e-15 ... 2.1e-14); MRT likewise (2.3e-15 ...
    # 6.1e-15; see above). The same tolerance.
    kind, runs = force_runs
    tol = 1e-11 if node_fp() == 64 else 2e-5
    errors = {h: l2_error(ux, exact_profile(h, gradient_for(h, FORCE_U_MAX))) for h, ux in runs.items()}
    walls = {h: np.abs(ux[:, [0, -1]]).max() / FORCE_U_MAX for h, ux in runs.items()}
    assert max(walls.values()) < tol, f"wall speed / u_max by H: {walls}"
    assert max(errors.values()) < tol, f"{kind}: L2 error by H: {errors}"


def test_poiseuille_force_drive_curvature(force_runs):
    # The viscous balance nu u'' = -G: u - u_exact must be uniform across the channel (the
    # parabola's curvature is exact; a wall slip of F/(2 rho) would show as a uniform offset).
    # Tolerance: max |(u - u_exact) - mean| < 1e-10 u_max in fp64 (measured 2e-14 with the vec9
    # fix), 1e-5 in fp32 (measured 2.6e-7 with f32 node arithmetic); likewise TRT and MRT.
    kind, runs = force_runs
    tol = 1e-10 if node_fp() == 64 else 1e-5
    for h, ux in runs.items():
        exact = exact_profile(h, gradient_for(h, FORCE_U_MAX))
        diff = ux - exact[None, :]
        spread = np.abs(diff - diff.mean()).max()
        assert spread < tol * FORCE_U_MAX, f"{kind} H={h}: profile not uniform ({spread / FORCE_U_MAX:.3g} u_max)"


# Pressure drive (the periodic pressure jump, fluid.FluidModel.update_node): the density varies by
# 3 dp along the period and the mass flux rho u is the same at every x, so the velocity varies by
# 3 dp / rho along the channel: the incompressible parabola is met only up to a compressibility error
# O(dp) ~ O(Ma^2). Diffusive scaling (tau fixed, u_max ~ 1/H, so Re is fixed and Ma ~ 1/H) makes it
# shrink as 1/H^2.
PRESSURE_CASES = {8: 0.04, 16: 0.02, 32: 0.01}  # H: u_max


@pytest.fixture(scope="module", params=sweeps(tuple(PRESSURE_CASES), (8,)))
def pressure_errors(request, tmp_path_factory):
    # 8 H^2 steps = 1.3 H^2/nu: the start-up transient is below 1e-5 of the profile (measured:
    # doubling the run changes the error by < 0.5 %).
    kind, heights = request.param
    errors = {}
    for h in heights:
        u_max = PRESSURE_CASES[h]
        steps = 8 * h * h
        if h == 16 or len(heights) == 1:  # one case through the real command line (summary.json: l2_error)
            out = tmp_path_factory.mktemp("poiseuille_cli")
            dp = gradient_for(h, u_max) * NX
            sets = [f"nx={NX}", f"ny={h + 1}", f"tau={TAU}", f"dp={dp!r}", "drive=pressure", f"output_every={steps}",
                    f"collision={kind}"]
            argv = [POISEUILLE, "--fp", str(FP), "--quiet", "--no-video", "--out", str(out), "--steps", str(steps)]
            assert cli.main(argv + [a for s in sets for a in ("--set", s)]) == 0
            summary = json.loads((out / "summary.json").read_text())
            assert summary["status"] == "ok" and summary["steps"] == steps and summary["grid"] == [NX, h + 1]
            assert summary["fp"] == FP
            params = json.loads((out / "params.json").read_text())["params"]
            assert params["collision"] == kind
            np.testing.assert_allclose(summary["u_max_exact"], u_max, rtol=1e-12)
            errors[h] = summary["l2_error"]
        else:
            ux = run_poiseuille(h, u_max, "pressure", steps, kind)
            errors[h] = l2_error(ux, exact_profile(h, gradient_for(h, u_max)))
    # the same channel as H = 8 at half the pressure drop (same grid, same steps)
    ux = run_poiseuille(8, PRESSURE_CASES[8] / 2, "pressure", 8 * 8 * 8, kind)
    errors["8_half_dp"] = l2_error(ux, exact_profile(8, gradient_for(8, PRESSURE_CASES[8] / 2)))
    return kind, errors


# Measured relative L2 errors of the pressure drive at H = 8, 16, 32 (fp64), per operator.
PRESSURE_MEASURED = {"bgk": [2.80e-3, 3.50e-4, 4.37e-5], "trt": [2.80e-3, 3.50e-4, 4.37e-5],
                     "mrt": [2.80e-3, 3.50e-4, 4.37e-5]}


def test_poiseuille_pressure_drive_second_order(pressure_errors):
    # Reference: u(y) = G/(2 nu) y (H - y) with G = dp/nx. Diffusive scaling H = 8, 16, 32.
    # Measured (BGK): L2 = 2.80e-3, 3.50e-4, 4.37e-5 -> fitted order 3.0: the error is the
    # compressibility error, linear in dp, and dp = G nx ~ u_max/H^2 ~ 1/H^3 here; the walls add
    # none (the Kim & Pitsch ghosts this replaced gave 6.82e-3, 1.649e-3, 4.10e-4, order 2.03).
    # TRT and MRT: PRESSURE_MEASURED. Tolerance: order >= 1.8 and each error below 1.5x its
    # measured value (so a constant offset or an O(1/H) error fails).
    # With one width (TRT, MRT in the default suite) only the bound is checked.
    kind, errors = pressure_errors
    heights = [h for h in PRESSURE_CASES if h in errors]
    e = np.array([errors[h] for h in heights])
    measured = np.array([PRESSURE_MEASURED[kind][list(PRESSURE_CASES).index(h)] for h in heights])
    assert np.all(e < 1.5 * measured), f"{kind}: errors {e} at H = {heights}"
    if len(heights) >= 3:
        order = -np.polyfit(np.log(np.array(heights, dtype=np.float64)), np.log(e), 1)[0]
        assert order >= 1.8, f"{kind}: convergence order {order:.2f} (errors {e})"


def test_poiseuille_pressure_error_scales_with_dp(pressure_errors):
    # At a fixed grid the error of the pressure drive is the compressibility error, which
    # vanishes with dp: the velocity varies by 3 dp / rho along the channel (constant mass flux),
    # a relative error linear in dp. A wrong pressure jump (a jump of another size than 3 dp per
    # period) would leave a dp-independent relative error instead. Measured ratio
    # e(dp)/e(dp/2) = 2.005 (H = 8, BGK). Tolerance: ratio >= 1.8, every operator: the jump is
    # operator-independent (domain.py).
    kind, errors = pressure_errors
    ratio = errors[8] / errors["8_half_dp"]
    assert ratio >= 1.8, f"{kind}: halving dp reduced the error only by {ratio:.2f}"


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


# ------------------------------------------------------------------ channel inflow and outflow
def test_parabolic_inflow_and_outflow_develop_poiseuille_flow():
    # Reference: plane Poiseuille flow, u(y) = U 4 y (H - y) / H^2. A channel 24 x 17 (H = 16)
    # whose left and right faces are Inamuro walls moving along their normal with the parabolic
    # profile (WallProfile.PARABOLIC, peak U = 0.01), tau = 0.8, started at rest: the flow in
    # between develops into the profile, and the box keeps its mass (the two faces' fluxes
    # cancel, Domain.flux_balanced, so the closure's mass correction holds it). The Inamuro
    # closure sets the inflow nodes' unknown populations to an equilibrium, which misses the
    # non-equilibrium part of the shear stress du/dy along the face: a first-order layer at each
    # end. Measured in fp64 after 6000 steps (6.6 H^2/nu; the same relative errors at U = 0.05
    # and 0.005): max |u - u_exact| / U = 0.99 % next to the faces (0.50 % at H = 32), 0.32 %
    # midway; |v| / U likewise; mass exact (2e-16). Tolerances 1.5 %, 0.5 % and 1e-12 (f32
    # nodes: 1e-5).
    from taichi_lbmdem.scene import WallProfile

    nx, ny, tau, peak = 24, 17, 0.8, 0.01
    face = Wall((peak, 0.0), profile=WallProfile.PARABOLIC)
    scene = Scene("channel", nx, ny, tau, walls={Face.LEFT: face, Face.RIGHT: face, Face.BOTTOM: Wall(),
                                                  Face.TOP: Wall()})
    assert scene.fluid.domain().flux_balanced()
    sim = Simulation(scene)
    mass0 = sim.mass()
    sim.advance(6000)
    u = sim.velocity()
    height = ny - 1
    exact = peak * 4.0 * np.arange(ny) * (height - np.arange(ny)) / height**2
    error = np.abs(u[..., 0] - exact[None, :]).max(axis=1) / peak
    assert error.max() < 1.5e-2 and error[nx // 2] < 5e-3
    assert np.abs(u[..., 1]).max() / peak < 1.5e-2
    assert abs(sim.mass() / mass0 - 1.0) < (1e-12 if node_fp() == 64 else 1e-5)


def test_wall_profiles_are_checked():
    # A parabolic profile vanishes at the two perpendicular walls: without them it is refused,
    # and so is an unknown profile, each in one line naming the fix.
    from taichi_lbmdem.domain import Domain
    from taichi_lbmdem.errors import ConfigError
    from taichi_lbmdem.scene import WallProfile

    with pytest.raises(ConfigError, match="profile='cubic' is unknown; use one of: uniform, parabolic"):
        Wall((0.1, 0.0), profile="cubic")
    with pytest.raises(ConfigError, match="parabolic profile on left needs walls on bottom and top"):
        Domain(10, 10, {Face.LEFT: Wall((0.1, 0.0), profile="parabolic"), Face.RIGHT: Wall()})
    inflow = Wall((0.1, 0.0), profile=WallProfile.PARABOLIC)
    channel = Domain(10, 11, {Face.LEFT: inflow, Face.RIGHT: inflow, Face.BOTTOM: Wall(), Face.TOP: Wall()})
    # sum of 4 s (10 - s) / 100 over s = 0..10 is 6.6: the discrete flux of the profile
    assert channel.inflow(Face.LEFT) == pytest.approx(0.66) and channel.inflow(Face.RIGHT) == pytest.approx(-0.66)
    assert channel.flux_balanced()
    assert not Domain(10, 11, {Face.LEFT: inflow, Face.RIGHT: Wall(), Face.BOTTOM: Wall(),
                               Face.TOP: Wall()}).flux_balanced()
