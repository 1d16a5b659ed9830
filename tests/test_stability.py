"""Tests at the edges of the stability maps (benchmarks/stability.py; README "Stability").

Every test either checks that a run inside the safe region stays within a stated tolerance, or
that a run outside it stops (or is refused) with a one-line message naming the check or the
parameter and the fix, with no NaN in the files written before the stop. The thresholds come from
the sweeps of benchmarks/stability.py (measured numbers quoted in each docstring) or from theory.
"""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_lbmdem.dem import ContactParams
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.particles import ParticleSystem
from taichi_lbmdem.runner import run
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import MAX_PARTICLE_SPEED, MIN_DENSITY_RATIO, Simulation

ROOT = Path(__file__).resolve().parents[1]
ALL_WALLS = ("left", "right", "bottom", "top")


def rows_of(out: Path) -> list[dict]:
    with open(out / "timeseries.csv") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def assert_files_finite(out: Path) -> list[dict]:
    """Every value of timeseries.csv and summary.json is finite: no NaN reached the files."""
    rows = rows_of(out)
    assert rows, "no timeseries rows"
    for row in rows:
        assert all(math.isfinite(v) for v in row.values()), row
    summary = json.loads((out / "summary.json").read_text())
    for key, value in summary.items():
        if isinstance(value, float):
            assert math.isfinite(value), (key, value)
    return rows


def cavity(tau: float, lid: float, steps: int, n: int = 33, collision: str = "bgk") -> Scene:
    walls = {Face.LEFT: Wall(), Face.RIGHT: Wall(), Face.BOTTOM: Wall(), Face.TOP: Wall((lid, 0.0))}
    scene = Scene("cavity", n, n, tau, steps=steps, walls=walls, output_every=100, collision=collision)
    c = n // 2
    scene.add_diagnostic("centre_u", lambda sim: float(sim.velocity()[c, c, 0]))
    return scene


# ------------------------------------------------------------------------- 1. fluid: tau vs speed
def test_cavity_inside_the_map_stays_bounded(tmp_path):
    """tau = 0.8, U = 0.1 (grid Reynolds U/nu = 1, Re = 32, Ma = 0.17): the sweep's stable region.
    Expectation: status ok; the mass stays within 0.5 % (the moving-lid corners exchange a little
    mass: measured +0.17 % after 2000 steps); the centre speed stays below the lid speed and the
    max speed at the lid speed (a bounded, physical state)."""
    out = tmp_path / "run"
    summary = run(cavity(0.8, 0.1, 2000), str(out), quiet=True)
    assert summary["status"] == "ok"
    rows = assert_files_finite(out)
    assert abs(rows[-1]["mass"] / rows[0]["mass"] - 1) < 5e-3
    assert abs(rows[-1]["centre_u"]) < 0.1
    assert rows[-1]["max_speed"] <= 0.1 * (1 + 1e-6)


def test_cavity_at_tiny_viscosity_stops_with_the_named_guard(tmp_path):
    """tau = 0.5005 (nu = 1.7e-4), U = 0.2: grid Reynolds number U/nu = 1200, far beyond the
    sweep's stable edge (stable only for U/nu below ~ 10-60 at 33^2, benchmarks/out/stability_cavity.csv).
    Expectation: status "diverged", a message naming the step and the check (NaN, negative
    density or Mach), and every row written before the stop finite (the guards run before each
    row is recorded)."""
    out = tmp_path / "run"
    summary = run(cavity(0.5005, 0.2, 3000), str(out), quiet=True)
    assert summary["status"] == "diverged", summary
    message = summary["message"]
    assert "\n" not in message and message.startswith("diverged at step")
    assert any(word in message for word in ("NaN", "negative density", "Mach")), message
    assert "raise tau" in message  # the fix
    rows = assert_files_finite(out)
    assert rows[-1]["step"] < summary["steps"] or summary["steps"] < 3000


@pytest.mark.parametrize("collision, status", [("bgk", "diverged"), ("mrt", "ok")])
def test_cavity_near_tau_one_half_needs_mrt(tmp_path, collision, status):
    """tau = 0.505, U = 0.1 (grid Reynolds number 60, Re = 1920 on 33^2): the issue's goal for
    the best operator. The sweep (benchmarks/out/stability_cavity.csv) finds BGK stopped by a
    guard within 100 steps at every tau <= 0.538, and MRT with its default rates stable at
    tau = 0.505 for U up to 0.1 (stable 3000 steps; 5000 in the rate scan, README "Collision
    operators"). Expectation: BGK diverged with a named guard, MRT ok with its lid nodes at U
    and every speed bounded by the lid's (max_speed <= U (1 + 1e-6), as for tau = 0.8)."""
    out = tmp_path / "run"
    summary = run(cavity(0.505, 0.1, 3000, collision=collision), str(out), quiet=True)
    assert summary["status"] == status, summary
    rows = assert_files_finite(out)
    if status == "ok":
        assert rows[-1]["max_speed"] <= 0.1 * (1 + 1e-6)
        assert abs(rows[-1]["mass"] / rows[0]["mass"] - 1) < 0.02
    else:
        assert any(word in summary["message"] for word in ("NaN", "negative density", "Mach")), summary["message"]


def test_lid_faster_than_the_mach_guard_stops_at_the_first_check(tmp_path):
    """U = 0.35 > 0.5 c_s = 0.289 (the default max_mach = 0.5 and the lid nodes move at U):
    theory says the Mach guard must fire at the first check (step GUARD_EVERY = 25, the cheap
    guards between the rows) whatever tau."""
    from taichi_lbmdem.guards import GUARD_EVERY

    out = tmp_path / "run"
    summary = run(cavity(0.8, 0.35, 1000), str(out), quiet=True)
    assert summary["status"] == "diverged" and summary["steps"] == GUARD_EVERY
    assert "Mach number" in summary["message"] and "max_mach 0.5" in summary["message"]
    assert_files_finite(out)


@pytest.mark.slow
def test_porous_scene_overdriven_stops_with_a_named_guard(tmp_path):
    """scenes/porous.py with tau = 0.503 and dp1 = 0.1 (12 times the paper's model 1): the sweep
    finds it guard-stopped. Expectation: status diverged with a named check, files finite."""
    from taichi_lbmdem.loader import build_scene

    scene, params = build_scene(str(ROOT / "scenes" / "porous.py"),
                                ["tau=0.503", "dp1=0.1", "fines=8", "output_every=100", "frame_every=0",
                                 "stress_points=50"])
    out = tmp_path / "run"
    summary = run(scene, str(out), steps=1500, quiet=True, params=params)
    assert summary["status"] == "diverged", summary
    assert any(word in summary["message"] for word in ("NaN", "negative density", "Mach", "particle speed"))
    assert_files_finite(out)


# ------------------------------------------------------------------------- 2. DEM: stiffness vs step
def one_disc(stiffness: float, restitution: float, substeps=None) -> ParticleSystem:
    contact = ContactParams(restitution=restitution, friction=0.0, stiffness=stiffness, substeps=substeps)
    return ParticleSystem([10.0], [10.0], [4.0], [2.0], nx=20, ny=20, walls=ALL_WALLS, contact=contact)


@pytest.mark.parametrize("stiffness", [100.0, 1e3, 1e5])
def test_explicit_substeps_just_below_the_safe_limit_is_refused(stiffness):
    """An explicit ContactParams.substeps one below the minimum that the refusal names must be
    refused with a one-line ConfigError naming `substeps` and the safe range, and the minimum
    itself accepted. The limit (dem.ContactLaw) is the smaller of the scheme's linear stability
    limit and t_c/4: the sweep (benchmarks/out/stability_dem.csv) measured restitution > 1
    (energy growth) for accepted steps up to h omega_n = 1.66 under the old linear limit alone."""
    with pytest.raises(ConfigError) as info:
        one_disc(stiffness, 0.9, substeps=1)
    message = str(info.value)
    assert "\n" not in message and "contact substeps=1" in message and "use substeps >= " in message
    minimum = int(message.split("use substeps >= ")[1].split()[0])
    if minimum > 2:
        with pytest.raises(ConfigError, match=rf"contact substeps={minimum - 1} is unstable"):
            one_disc(stiffness, 0.9, substeps=minimum - 1)
    ps = one_disc(stiffness, 0.9, substeps=minimum)
    law = ps.dem.law
    if stiffness == 1e3:  # at the edge the impact is bounded: no energy gain (sweep: within 7 % of e)
        e = drop_on_wall(ps)
        assert e < 1.0 and e == pytest.approx(0.9, rel=0.1), e
    assert 1.0 / minimum <= law.dt_critical and 1.0 / minimum <= law.t_contact / 4 * (1 + 1e-12)
    assert law.dt_safe == pytest.approx(min(law.dt_critical, law.t_contact / 4))


def drop_on_wall(ps: ParticleSystem, v: float = 0.01) -> float:
    """Restitution of one normal impact on the bottom wall (no gravity, no fluid)."""
    radius = 2.0
    ps.set_state(x=[10.0], y=[radius + 0.5 * v], vx=[0.0], vy=[-v], omega=[0.0])
    for _ in range(100000):
        ps.advance()
        s = ps.snapshot()
        if s["y"][0] > radius and s["vy"][0] > 0:
            return float(s["vy"][0]) / v
        assert math.isfinite(s["vy"][0])
    raise AssertionError("the disc never left the wall")


@pytest.mark.parametrize("restitution", [0.9, 0.3])
def test_automatic_subcycling_gives_the_asked_restitution_across_stiffnesses(restitution):
    """With substeps left to the automatic rule (t_c/20), one impact on a wall comes out with the
    asked restitution over five decades of stiffness (k_n = 10 ... 1e5, omega_n h = 0.13-0.18).
    Measured in the sweep: e = 0.897-0.902 for 0.9, 0.292-0.298 for 0.3. Tolerance 3 %."""
    for stiffness in (10.0, 1e3, 1e5):
        ps = one_disc(stiffness, restitution)
        e = drop_on_wall(ps)
        assert e == pytest.approx(restitution, rel=0.03), (stiffness, e)


# ------------------------------------------------------------------------- 3a. density ratio
def settling(ratio: float, steps: int) -> float:
    scene = Scene("density", 41, 81, 1.0, walls={f: Wall() for f in Face})
    scene.add_particles([20.0], [55.0], [10.0], [ratio], gravity=(0.0, -1e-5))
    sim = Simulation(scene)
    sim.advance(steps)
    return float(sim.particles.state.vel.to_numpy()[0, 1])


def test_heavy_disc_at_ratio_10_settles_as_stokes_predicts():
    """Heavy side of the density map: a D = 10 disc at rho_s/rho_f = 10 (g = 1e-5, tau = 1,
    closed 41 x 81 box) stays bounded and settles at a speed proportional to the excess weight.
    Measured in the sweep: |v|/(ratio - 1) at 10 within a few % of its value at 2 after 3000 steps
    (benchmarks/out/stability_density.csv). Expectation here after 1500 steps: finite, downward,
    and |v|/9 within 10 % of Stokes' terminal value with Faxen's wall correction (a = 5 between
    walls 40 apart; measured 0.958 of it at step 1500, not fully terminal yet)."""
    vy = settling(10.0, 1500)
    print(f"ratio 10: v_y = {vy:.4g}")
    assert math.isfinite(vy) and vy < 0
    radius, half_gap, nu, g = 5.0, 20.0, 0.5 / 3, 1e-5
    k = radius / half_gap
    lam = 4 * math.pi / (math.log(1 / k) - 0.9157 + 1.7244 * k**2 - 1.7302 * k**4 + 2.4056 * k**6 - 4.5913 * k**8)
    stokes = g * math.pi * radius**2 / (lam * nu)
    print(f"|v|/9 / U_Faxen = {abs(vy) / 9.0 / stokes:.4f}")
    assert abs(vy) / 9.0 == pytest.approx(stokes, rel=0.10)


def test_density_ratio_just_below_the_limit_is_refused():
    """rho_s/rho_f = 0.29 < MIN_DENSITY_RATIO = 0.3 is refused with one line naming the ratio and
    the fix. The sweep (lifting the refusal) finds ratio 0.1 and 0.2 blow up within 3000 steps."""
    scene = Scene("light", 41, 41, 1.0, walls={face: Wall() for face in Face})
    scene.add_particles([20.0], [20.0], [10.0], [MIN_DENSITY_RATIO - 0.01], gravity=(0.0, -1e-5))
    with pytest.raises(ConfigError) as info:
        Simulation(scene)
    message = str(info.value)
    assert "\n" not in message and "density ratio" in message and "density >= 0.3" in message


def test_psm_refuses_light_discs_it_cannot_carry():
    """PSM's floor is rho_s/rho_f = 1 (MIN_DENSITY_RATIO_BY_COUPLING): the same D = 10 disc in the
    same box with the refusal lifted reached negative density or the Mach guard within 25-150
    steps at 0.1-0.8 and was stable over 3000 steps at 0.9, 1, 2 and 10 (benchmarks/stability.py,
    "density", --couplings psm). 0.8 is refused in one line naming the coupling and both fixes."""
    def light(coupling):
        scene = Scene("light", 41, 41, 1.0, walls={face: Wall() for face in Face})
        scene.add_particles([20.0], [20.0], [10.0], [0.8], gravity=(0.0, -1e-5), coupling=coupling)
        return scene

    with pytest.raises(ConfigError) as info:
        Simulation(light("psm"))
    message = str(info.value)
    assert "\n" not in message and "(psm)" in message and "density >= 1" in message
    assert "another coupling (>= 0.3)" in message


# ------------------------------------------------------------------------- 3b. particle speed
def test_initial_particle_speed_above_the_limit_is_refused():
    """MAX_PARTICLE_SPEED = 0.25 lattice units per step (measured: a D = 8 disc pushed through
    fluid at rest stays bounded up to 0.25; at 0.3 the fluid beside it overshoots to 0.5 and at
    0.45 it is NaN within 20 steps). An initial |u| + |Omega| R above it is refused, one line."""
    scene = Scene("fast", 80, 41, 0.8, walls={Face.BOTTOM: Wall(), Face.TOP: Wall()})
    scene.add_particles([20.0], [20.0], [8.0], [10.0], vx=[0.2], omega=[0.02])  # 0.2 + 0.02 * 4 = 0.28
    with pytest.raises(ConfigError) as info:
        Simulation(scene)
    message = str(info.value)
    assert "\n" not in message and "particle 0" in message and "MAX_PARTICLE_SPEED = 0.25" in message
    assert "start slower" in message


def test_particle_accelerated_past_the_limit_is_stopped_by_the_guard(tmp_path):
    """A heavy disc (ratio 10, D = 8) falling under g = 2e-3 between walls 40 apart (periodic
    vertically) would reach a terminal speed ~0.5 (Faxen): the runtime guard must stop it as soon
    as |u| + |Omega| R > MAX_PARTICLE_SPEED, naming "particle speed" and the fix, before the Mach
    guard or a NaN; the rows written before are finite and below the limit."""
    scene = Scene("falling", 41, 49, 0.8, steps=3000, walls={Face.LEFT: Wall(), Face.RIGHT: Wall()}, output_every=10)
    scene.add_particles([20.0], [24.0], [8.0], [10.0], gravity=(0.0, -2e-3))
    scene.add_diagnostic("disc_speed", lambda sim: sim.max_particle_speed()[0])
    out = tmp_path / "run"
    summary = run(scene, str(out), quiet=True)
    assert summary["status"] == "diverged", summary
    assert "particle speed" in summary["message"] and "particle 0" in summary["message"], summary["message"]
    assert "lower the driving" in summary["message"]
    rows = assert_files_finite(out)
    print(summary["message"], max(r["disc_speed"] for r in rows))
    assert max(r["disc_speed"] for r in rows) <= MAX_PARTICLE_SPEED
    assert max(r["disc_speed"] for r in rows) > 0.2  # it really got close


# ------------------------------------------------------------------------- 3c. gap below one node
def test_disc_driven_onto_a_wall_stays_bounded_and_rebounds():
    """A D = 10 disc driven at 0.004 (rho_s = 1000, tau = 0.8) onto a wall. Measured in the sweep
    (benchmarks/out/stability_gap.csv): the surface-stress force follows the lubrication trend down
    to a gap of ~0.5 and then saturates at ~0.13 (the stress circle at R + 1 samples the wall:
    lubrication is unresolved below one node, theory diverges as h^-1.5); the DEM contact takes
    over at zero gap and the disc rebounds. Expectation: no NaN, the force below the gap of 1
    stays within 3x its value at gap 1 (no spike; measured 1.5x in this 31 x 41 box), and the disc
    leaves the wall."""
    radius = 5.0
    scene = Scene("gap", 31, 41, 0.8, walls={f: Wall() for f in Face})
    scene.add_particles([15.0], [radius + 2.0], [2 * radius], [1000.0], vy=[-0.004])
    sim = Simulation(scene)
    at_one, peak, rebounded = None, 0.0, False
    for _ in range(1500):
        sim.advance(1)
        y = float(sim.particles.state.pos.to_numpy()[0, 1])
        vy = float(sim.particles.state.vel.to_numpy()[0, 1])
        fy = float(sim.particles.state.f_hydro.to_numpy()[0, 1])
        assert math.isfinite(fy) and math.isfinite(y)
        gap = y - radius
        if at_one is None and gap < 1.0:
            at_one = fy
        if at_one is not None and vy < 0 and gap > 0:
            peak = max(peak, fy)
        if vy > 0 and gap > 0.2:
            rebounded = True
            break
    print(f"force at gap 1: {at_one:.4g}, peak below: {peak:.4g}")
    assert at_one is not None and at_one > 0
    assert peak < 3 * at_one, (peak, at_one)
    assert rebounded
    assert np.isfinite(sim.velocity()).all() and sim.min_density() > 0.9


# ------------------------------------------------------------------------- 3d. resolution
def test_small_fixed_disc_drag_error_is_bounded():
    """A fixed disc of D = 4 (below MIN_RESOLVED_DIAMETER = 6) in a periodic 40^2 box: the drag
    against the momentum balance F = dp n, and its resistance F/(mu U) against Drummond & Tahir
    (1984) for a square array. Measured in the sweep (40^2, stability_resolution.csv) and here
    (24^2, D = 3): balance +4.4 %, resistance +13.7 % (at 40^2: balance within 2.2 % for every D
    from 2 to 12). Bounds: 1.5x the measured values, 7 % and 20 %."""
    from taichi_lbmdem.coupling import SurfaceStressConfig

    n, dp, d, nu = 24, 1e-3, 3.0, 0.5 / 3
    scene = Scene("drag", n, n, 1.0, pressure_drop=dp)
    scene.add_particles([n / 2], [n / 2], [d], [1.0], fixed=[True], fixed_forces=True,
                        stress=SurfaceStressConfig(points=400))
    sim = Simulation(scene)
    sim.advance(5000)
    force = float(sim.particles.state.f_hydro.to_numpy()[0, 0])
    balance = force / (dp * n) - 1
    c = math.pi * (d / 2) ** 2 / n**2
    reference = 4 * math.pi / (-0.5 * math.log(c) - 0.738 + c - 0.887 * c**2 + 2.038 * c**3)
    resistance = force / (nu * float(sim.velocity()[..., 0].mean())) / reference - 1
    print(f"D = {d}: balance error {balance:+.4f}, resistance error {resistance:+.4f}")
    assert abs(balance) < 0.07
    assert abs(resistance) < 0.2


@pytest.mark.slow
def test_settling_disc_at_particle_reynolds_50_reaches_terminal_speed_with_mrt():
    """The issue's settling goal: a disc of D = 20 (rho_s / rho_f = 2) settling from rest in a
    closed channel 10 D wide at Galilei number 55, tau = 0.51 (nu = 0.0033). Measured in the
    sweep (benchmarks/out/stability_settling.csv, f32): MRT and TRT stable to terminal speed,
    Re_p = U D / nu = 52.3 (TRT 52.5) after 8.6 D of fall (25,900 steps); BGK stopped by the Mach
    guard at step 200 (and at tau = 0.55 at step 1400). Expectation (f64 here): no guard fires
    every 1000 steps for 34,000 steps, the speed changed by less than 1 % over the last diameter
    of fall, and Re_p within 10 % of 52.3."""
    from taichi_lbmdem.runner import check_state

    d, ratio, tau, ga = 20.0, 2.0, 0.51, 55.0
    nu = (tau - 0.5) / 3
    g = ga**2 * nu**2 / ((ratio - 1.0) * d**3)
    nx, ny = 201, 401
    scene = Scene("settling", nx, ny, tau, walls={f: Wall() for f in Face}, collision="mrt")
    scene.add_particles([100.0], [ny - 1 - 1.5 * d], [d], [ratio], gravity=(0.0, -g))
    sim = Simulation(scene)
    track = []
    for _ in range(34):
        sim.advance(1000)
        check_state(sim, 0.5)
        discs = sim.particles.state
        track.append((float(discs.pos.to_numpy()[0, 1]), -float(discs.vel.to_numpy()[0, 1])))
    y, v = track[-1]
    higher = [vv for yy, vv in track if yy >= y + d][-1]
    assert abs(v - higher) < 0.01 * v, track
    assert v * d / nu == pytest.approx(52.3, rel=0.1)
