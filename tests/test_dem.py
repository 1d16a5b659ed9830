"""Discs and DEM contacts without fluid: analytic impacts, rolling, conservation, neighbour search, guards.

Every test names its reference and tolerance. Tolerances that are round-off bounds depend on the
session precision (TAICHI_LBMDEM_TEST_FP, conftest.py); discretisation tolerances do not.
"""

import dataclasses

import numpy as np
import pytest
import taichi as ti

from taichi_lbmdem.dem import ContactParams, all_pairs, damping_ratio_no_tension, restitution_no_tension
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.particles import ParticleSystem

from .conftest import FP

ROUNDOFF = 1e-10 if FP == 64 else 2e-4
ALL_WALLS = ("left", "right", "bottom", "top")


# ------------------------------------------------------------------ 1. normal restitution
@pytest.mark.parametrize("e", [0.9, 0.5])
def test_normal_restitution_and_contact_time(e):
    """Reference: the input restitution e, and t_c = pi / sqrt(k/m_eff - (c/2m_eff)^2).

    Three head-on impacts at once, no gravity, no fluid: disc 0 on the bottom wall, disc 1 on a
    fixed disc (2), discs 3 and 4 on each other (m_eff = m/2). Tolerances: 2 % on e (measured
    |v_n after| / |v_n before|), 5 % on the overlap duration; the overlap start is exact from the
    free flight before, the end from extrapolating the free flight after back to zero overlap.
    """
    v = 0.01
    R = 2.0
    x = [10.0, 20.0, 24.3, 10.0, 14.3]
    y = [2.3, 20.0, 20.0, 30.0, 30.0]
    vx = [0.0, v, 0.0, v, -v]
    vy = [-v, 0.0, 0.0, 0.0, 0.0]
    fixed = [False, False, True, False, False]
    contact = ContactParams(restitution=e, friction=0.3, max_overlap=0.05, impact_speed=v)
    ps = ParticleSystem(x, y, [2 * R] * 5, [2.0] * 5, fixed, vx, vy, nx=40, ny=40, walls=ALL_WALLS, contact=contact)
    law = ps.dem.law
    assert ps.n_substeps * law.contact_time(law.m_eff_min) >= 20 * 0.999  # the sub-cycling rule
    steps = 150
    for _ in range(steps):
        ps.advance()
    s = ps.snapshot()
    t_end = float(steps)
    m = ps.props.mass_np[0]
    cases = {
        # name: (v_in, v_out, gap at t_end, gap at t=0, m_eff)
        "wall": (v, s["vy"][0], s["y"][0] - R, y[0] - R, m),
        "fixed disc": (v, -s["vx"][1], (x[2] - s["x"][1]) - 2 * R, x[2] - x[1] - 2 * R, m),
        "mobile pair": (2 * v, s["vx"][4] - s["vx"][3], (s["x"][4] - s["x"][3]) - 2 * R, x[4] - x[3] - 2 * R, m / 2),
    }
    for name, (v_in, v_out, gap_end, gap0, m_eff) in cases.items():
        assert v_out > 0 and gap_end > 0, f"{name}: no rebound"
        e_meas = v_out / v_in
        t_in = gap0 / v_in
        t_out = t_end - gap_end / v_out
        duration = t_out - t_in
        t_c = law.contact_time(m_eff)
        print(f"e={e} {name}: e_meas={e_meas:.5f} ({e_meas / e - 1:+.2%}), duration={duration:.3f} vs t_c={t_c:.3f} "
              f"({duration / t_c - 1:+.2%}), substeps per contact={t_c * ps.n_substeps:.1f}")
        assert abs(e_meas - e) <= 0.02 * e, name
        assert abs(duration - t_c) <= 0.05 * t_c, name
    # the damping the law chose gives e in the no-tension spring-dashpot, integrated independently
    assert restitution_by_integration(law.zeta_n) == pytest.approx(e, abs=1e-8)


def restitution_by_integration(zeta: float) -> float:
    """The restitution of the no-tension linear spring-dashpot, from its equation of motion
    rather than from dem.restitution_no_tension's closed form: x'' + 2 zeta x' + x = 0 (overlap x,
    time in 1/omega_n), x(0) = 0, x'(0) = 1, until the contact force x + 2 zeta x' falls to zero;
    e = -x' then. scipy's DOP853 with an event, tolerances 1e-13."""
    from scipy.integrate import solve_ivp

    def release(t, state):
        return state[0] + 2.0 * zeta * state[1]

    release.terminal, release.direction = True, -1
    sol = solve_ivp(lambda t, s: [s[1], -s[0] - 2.0 * zeta * s[1]], (0.0, 10.0), [0.0, 1.0], method="DOP853",
                    events=release, rtol=1e-13, atol=1e-13)
    return -float(sol.y_events[0][0][1])


@pytest.mark.parametrize("e", [0.95, 0.7, 0.5, 0.3, 0.15])
def test_no_tension_damping_gives_the_asked_restitution(e):
    """Reference: the equation of motion of the contact integrated numerically (above), at the
    damping ratio the contact law uses for e (dem.damping_ratio_no_tension); tolerance 1e-8. The
    closed form of restitution_no_tension agrees with it too; the classic linear formula, whose
    contact also pulls until the overlap closes, gives a lower e at this damping (the reason for
    the no-tension damping ratio)."""
    zeta = damping_ratio_no_tension(e)
    assert restitution_by_integration(zeta) == pytest.approx(e, abs=1e-8)
    assert restitution_no_tension(zeta) == pytest.approx(restitution_by_integration(zeta), abs=1e-9)
    linear = np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    assert linear < e


# ------------------------------------------------------------------ 2. friction: sliding to rolling
def test_sliding_disc_ends_rolling_at_two_thirds():
    """Reference: a disc sliding with v0 and no spin on a wall, pressed by gravity, decelerates at
    mu g' (g' = (1 - rho_f/rho_s) g) and ends rolling at v = v0 / (1 + I/(M R^2)) = 2/3 v0, with
    -Omega R = v. Tolerances: 2 % on the rolling speed and on Omega R = v, 2 % on the sliding
    deceleration.
    """
    R, rho_s, rho_f, g, mu, v0 = 2.0, 3.0, 1.0, 1e-4, 0.3, 0.01
    contact = ContactParams(restitution=0.7, friction=mu, max_overlap=0.01, impact_speed=0.01)
    ps = ParticleSystem([10.0], [R], [2 * R], [rho_s], nx=40, ny=20, walls=ALL_WALLS,
                        fluid_density=rho_f, gravity=(0.0, -g), contact=contact)
    for _ in range(300):  # settle onto the wall (the normal oscillation decays)
        ps.advance()
    assert abs(ps.snapshot()["vy"][0]) < (1e-9 if FP == 64 else 1e-7)
    ps.set_state(vx=[v0], vy=[0.0], omega=[0.0])
    g_eff = (1.0 - rho_f / rho_s) * g
    for _ in range(50):
        ps.advance()
    decel = (v0 - ps.snapshot()["vx"][0]) / 50.0
    for _ in range(750):
        ps.advance()
    s = ps.snapshot()
    v_roll = 2.0 / 3.0 * v0
    print(f"sliding deceleration {decel:.4e} vs mu g' {mu * g_eff:.4e} ({decel / (mu * g_eff) - 1:+.3%}); "
          f"rolling v={s['vx'][0]:.6e} vs {v_roll:.6e} ({s['vx'][0] / v_roll - 1:+.3%}); "
          f"-Omega R / v = {-s['omega'][0] * R / s['vx'][0]:.5f}")
    assert abs(decel - mu * g_eff) <= 0.02 * mu * g_eff
    assert abs(s["vx"][0] - v_roll) <= 0.02 * v_roll
    assert abs(-s["omega"][0] * R - s["vx"][0]) <= 0.02 * s["vx"][0]


# ------------------------------------------------------------------ 3. momentum conservation
def test_oblique_collision_conserves_momentum():
    """Reference: exact conservation of total linear momentum and of angular momentum about the
    origin (sum M x cross v + I Omega) through an oblique, frictional, spinning two-disc collision
    in a periodic box. Tolerance: 1e-10 relative in fp64 (round-off), 2e-4 in fp32.
    """
    x, y = [20.0, 26.0], [30.0, 31.5]
    ps = ParticleSystem(x, y, [4.0, 6.0], [2.0, 1.5], None, [0.02, -0.01], [0.004, 0.0], [0.003, -0.001],
                        nx=60, ny=60, walls=(), contact=ContactParams(restitution=0.6, friction=0.5))
    p0, l0 = ps.momentum()
    s0 = ps.snapshot()
    m = ps.props.mass_np
    p_scale = np.sum(m * np.hypot(s0["vx"], s0["vy"]))
    l_scale = np.sum(m * np.abs(s0["x"] * s0["vy"] - s0["y"] * s0["vx"])) + np.sum(m * 4.0 / 8 * np.abs(s0["omega"]))
    worst_p = worst_l = 0.0
    for _ in range(120):
        ps.advance()
        p, ang = ps.momentum()
        worst_p = max(worst_p, np.abs(p - p0).max() / p_scale)
        worst_l = max(worst_l, abs(ang - l0) / l_scale)
    s = ps.snapshot()
    print(f"max relative drift: momentum {worst_p:.2e}, angular momentum {worst_l:.2e}")
    assert abs(s["vx"][0] - s0["vx"][0]) > 0.3 * abs(s0["vx"][0])  # they did collide
    assert abs(s["omega"][0] - s0["omega"][0]) > 1e-4  # friction acted
    assert worst_p <= ROUNDOFF
    assert worst_l <= ROUNDOFF


# ------------------------------------------------------------------ 4. neighbour search
def _random_packing(rng, n_mobile, n_fixed, nx, ny):
    """Non-overlapping discs by rejection, periodic in x, walls at y = 0 and y = ny - 1."""
    xs, ys, ds, fixed = [], [], [], []

    def free(x, y, r):
        for xj, yj, dj in zip(xs, ys, ds):
            dx = (x - xj + nx / 2) % nx - nx / 2
            if dx * dx + (y - yj) ** 2 < (r + dj / 2) ** 2:
                return False
        return True

    for count, lo, hi, is_fixed in ((n_fixed, 6.0, 10.0, True), (n_mobile, 1.5, 3.0, False)):
        placed = 0
        while placed < count:
            d = rng.uniform(lo, hi)
            x, y = rng.uniform(0, nx), rng.uniform(d / 2, ny - 1 - d / 2)
            if free(x, y, d / 2):
                xs.append(x), ys.append(y), ds.append(d), fixed.append(is_fixed)
                placed += 1
    return np.array(xs), np.array(ys), np.array(ds), np.array(fixed)


def test_cell_grid_finds_the_all_pairs_set():
    """Reference: brute-force all-pairs search (NumPy, minimum image). The cell grid must find
    exactly the same set of near pairs (gap <= skin) for 200 random discs and 6 fixed grains,
    periodic in x; again after the discs have moved and wrapped. Tolerance: exact set equality.
    """
    rng = np.random.default_rng(7)
    nx, ny = 80, 40
    x, y, d, fixed = _random_packing(rng, 200, 6, nx, ny)
    vx = np.where(fixed, 0.0, rng.normal(0.0, 0.05, len(x)))
    vy = np.where(fixed, 0.0, rng.normal(0.0, 0.01, len(x)))
    ps = ParticleSystem(x, y, d, np.full(len(x), 2.0), fixed, vx, vy, nx=nx, ny=ny, walls=("bottom", "top"),
                        contact=ContactParams(skin=1.0, impact_speed=0.05))
    for round_ in range(2):
        for gap in (1.0, 0.3):
            grid, brute = ps.dem.pairs_grid(gap), ps.dem.pairs_all(gap)
            assert len(brute) > 20
            assert grid == brute, f"round {round_}, gap {gap}: missing {brute - grid}, extra {grid - brute}"
        xs = ps.snapshot()["x"]
        across = [(i, j) for i, j in brute if abs(xs[i] - xs[j]) > nx / 2]
        assert across, "no pair across the periodic boundary was tested"
        assert any(fixed[i] or fixed[j] for i, j in brute)
        for _ in range(20):
            ps.advance()
    ps.check()


# ------------------------------------------------------------------ 5. guards
def test_bad_input_is_refused_with_a_named_parameter():
    """Reference: the one-line ConfigError messages name the parameter (no kernel is compiled)."""
    with pytest.raises(ConfigError, match=r"particles 0 and 1 overlap by 0\.5"):
        ParticleSystem([10.0, 13.5], [10.0, 10.0], [4.0, 4.0], [1.0, 1.0], nx=40, ny=40, walls=ALL_WALLS)
    with pytest.raises(ConfigError, match=r"particle 1: y=1 with radius 2 crosses the bottom wall"):
        ParticleSystem([10.0, 20.0], [10.0, 1.0], [4.0, 4.0], [1.0, 1.0], nx=40, ny=40, walls=ALL_WALLS)
    with pytest.raises(ConfigError, match=r"crosses the right wall at x=39"):
        ParticleSystem([38.0], [10.0], [4.0], [1.0], nx=40, ny=40, walls=ALL_WALLS)
    with pytest.raises(ConfigError, match=r"diameter\[0\] = 0.0 must be > 0"):
        ParticleSystem([10.0], [10.0], [0.0], [1.0], nx=40, ny=40, walls=ALL_WALLS)
    with pytest.raises(ConfigError, match=r"density\[0\] = -1.0 must be > 0"):
        ParticleSystem([10.0], [10.0], [2.0], [-1.0], nx=40, ny=40, walls=ALL_WALLS)
    with pytest.raises(ConfigError, match=r"faces bottom and top must both be walls"):
        ParticleSystem([10.0], [10.0], [2.0], [1.0], nx=40, ny=40, walls=("left", "right", "bottom"))
    # an explicit sub-step count above the stability limit; the minimum it names is accepted
    stiff = ContactParams(max_overlap=0.001, impact_speed=0.05)

    def two_discs(substeps):
        return ParticleSystem([10.0, 20.0], [10.0, 10.0], [2.0, 2.0], [1.0, 1.0], nx=40, ny=40, walls=("bottom", "top"),
                              contact=dataclasses.replace(stiff, substeps=substeps))

    with pytest.raises(ConfigError, match=r"contact substeps=2 is unstable.*use substeps >= (\d+)") as info:
        two_discs(2)
    minimum = int(info.value.args[0].split("use substeps >= ")[1].split()[0])
    assert minimum > 2
    two_discs(minimum)
    with pytest.raises(ConfigError, match="unstable"):
        two_discs(minimum - 1)
    with pytest.raises(ConfigError, match="restitution=0.05 is out of range"):
        ContactParams(restitution=0.05).validate()


# ------------------------------------------------------------------ 6. gravity and buoyancy
def test_free_fall_with_buoyancy_and_neutral_disc():
    """Reference: a = (1 - rho_f/rho_s) g for a heavy disc in free fall (tolerance 1e-6 relative in
    fp64; 1e-4 in fp32, where the velocity sums ~1000 sub-step increments);
    a neutrally buoyant disc does not move (exactly); the body force is compiled out when no mobile
    disc feels it.
    """
    g, rho_f = 2e-4, 1.0
    ps = ParticleSystem([10.0, 30.0], [30.0, 30.0], [4.0, 4.0], [3.0, rho_f], nx=40, ny=40, walls=ALL_WALLS,
                        fluid_density=rho_f, gravity=(0.0, -g))
    assert ps.has_body_force
    steps = 100
    for _ in range(steps):
        ps.advance()
    s = ps.snapshot()
    a = -s["vy"][0] / steps
    expected = (1.0 - rho_f / 3.0) * g
    print(f"free-fall acceleration {a:.10e} vs {expected:.10e} ({a / expected - 1:+.2e})")
    assert abs(a - expected) <= (1e-6 if FP == 64 else 1e-4) * expected
    assert s["vx"][0] == 0.0
    assert s["x"][1] == 30.0 and s["y"][1] == 30.0 and s["vy"][1] == 0.0

    neutral = ParticleSystem([10.0], [30.0], [4.0], [rho_f], nx=40, ny=40, walls=ALL_WALLS, fluid_density=rho_f,
                             gravity=(0.0, -g))
    assert not neutral.has_body_force
    for _ in range(10):
        neutral.advance()
    s = neutral.snapshot()
    assert s["y"][0] == 30.0 and s["vy"][0] == 0.0


# ------------------------------------------------------------------ rigid velocity for the fluid
@ti.kernel
def _probe_kernel(ps: ti.template(), p: int, px: float, py: float, out: ti.template()):
    out[None] = ps.velocity_at(p, ti.Vector([px, py]))


def _probe(ps, p, px, py):
    out = ti.Vector.field(2, float, shape=())
    _probe_kernel(ps, p, px, py, out)
    return out[None]


def test_velocity_at_uses_minimum_image():
    """Reference: docs/method.md eq. 8, u + Omega x r with r the minimum image across the periodic x
    boundary; zero for fixed grains and for p < 0. Tolerance: round-off.
    """
    ps = ParticleSystem([1.0, 20.0], [10.0, 10.0], [2.0, 4.0], [1.0, 1.0], [False, True], [0.01, 0.0], [0.002, 0.0],
                        [0.003, 0.0], nx=40, ny=20, walls=("bottom", "top"))
    r = np.array([-1.5, 0.5])  # the point (39.5, 10.5) seen from the disc at (1, 10)
    expected = np.array([0.01 - 0.003 * r[1], 0.002 + 0.003 * r[0]])
    np.testing.assert_allclose(_probe(ps, 0, 39.5, 10.5).to_numpy(), expected, rtol=0, atol=ROUNDOFF * 0.01)
    assert np.all(_probe(ps, 1, 21.0, 10.0).to_numpy() == 0.0)
    assert np.all(_probe(ps, -1, 21.0, 10.0).to_numpy() == 0.0)


# ------------------------------------------------------------------ schedules and the neighbour skin
def _pile(schedule):
    rng = np.random.default_rng(3)
    nx, ny = 30, 40
    xs, ys = np.meshgrid(np.arange(4.0, 27.0, 3.2), np.arange(12.0, 37.0, 3.2))
    x = np.concatenate([xs.ravel() + rng.uniform(-0.3, 0.3, xs.size), [8.0, 22.0]])
    y = np.concatenate([ys.ravel() + rng.uniform(-0.3, 0.3, xs.size), [5.0, 5.0]])
    n = len(x)
    d = np.concatenate([rng.uniform(2.0, 2.6, n - 2), [6.0, 6.0]])
    fixed = np.arange(n) >= n - 2
    vx = np.where(fixed, 0.0, rng.normal(0, 0.01, n))
    contact = ContactParams(restitution=0.5, friction=0.4, max_overlap=0.05, impact_speed=0.3)
    return ParticleSystem(x, y, d, np.full(n, 2.0), fixed, vx, nx=nx, ny=ny, walls=ALL_WALLS, gravity=(0.0, -2e-3),
                          contact=contact, schedule=schedule)


def test_serial_and_parallel_schedules_agree_on_a_falling_pile():
    """Reference: the parallel schedule (re-binning every sub-step) against the serial one
    (re-binning only when a disc has moved skin/2): a pile of 66 discs falls ~10 lattice units onto
    two fixed grains and the floor. Tolerances: positions agree to 1e-8 (fp64; only the summation
    order of contact forces differs), no contact-slot or cell overflow, overlaps stay below 10 %
    of the smaller radius.
    """
    serial, parallel = _pile("serial"), _pile("parallel")
    assert serial.serial and not parallel.serial
    for _ in range(300):
        serial.advance()
        parallel.advance()
    a, b = serial.snapshot(), parallel.snapshot()
    tol = 1e-8 if FP == 64 else 1e-2
    dx, dy = np.abs(a["x"] - b["x"]).max(), np.abs(a["y"] - b["y"]).max()
    print(f"serial vs parallel: max |dx| = {dx:.2e}, max |dy| = {dy:.2e}")
    np.testing.assert_allclose(a["x"], b["x"], rtol=0, atol=tol)
    np.testing.assert_allclose(a["y"], b["y"], rtol=0, atol=tol)
    assert a["y"][:-2].min() < 3.0  # the pile reached the floor
    print(f"contacts held: {len(serial.dem.contacts())}, substeps {serial.n_substeps}")
    assert len(serial.dem.contacts()) > 40
    serial.check()
    parallel.check()
    r = 0.5 * a["diameter"]
    i, j, overlap = all_pairs(a["x"], a["y"], r, a["fixed"])
    assert overlap.max() < 0.1 * np.minimum(r[i], r[j])[np.argmax(overlap)]
