"""Channel flows through the real scene path (Scene -> Simulation, and the CLI): plane
Poiseuille flow driven by a body force and by the periodic pressure drop, and a channel's
parabolic inflow and outflow faces.

As in test_fluid_flows.py (the shear, decay and cavity flows): each test names its reference and
tolerance; runs shared by several tests are module-scoped fixtures; the default suite runs TRT
and MRT on one channel width each, their resolution sweeps under ``-m slow``.
"""

import json

import numpy as np
import pytest

from taichi_lbmdem import cli
from taichi_lbmdem.loader import build_scene
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation

from .conftest import FP
from .test_fluid_flows import POISEUILLE, node_fp, sweeps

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
