"""Unit tests of the collision operators (BGK, TRT, MRT) against NumPy reference implementations.

References: BGK, METHOD.md eq. 1; TRT, Ginzburg, Verhaeghe & d'Humieres, Commun. Comput. Phys. 3,
427 (2008) (even/odd parts of each population pair, Lambda = (1/omega+ - 1/2)(1/omega- - 1/2));
MRT, Lallemand & Luo, Phys. Rev. E 61, 6546 (2000) (moment basis and equilibrium moments); Guo
forcing, Guo, Zheng & Shi, Phys. Rev. E 65, 046308 (2002), in moment space Guo & Zheng (2008):
m* = m - S (m - m^eq) + (I - S/2) M S_Guo.

The NumPy references below use matrices (M, its inverse, M f^eq, M S_Guo) where the kernels use
written-out moments, so a wrong closed form in a kernel fails here. Tolerances are round-off:
1e-13 with fp64 nodes, 2e-6 with f32 nodes (TAICHI_LBMDEM_TEST_FP=32).
"""

import numpy as np
import pytest
import taichi as ti
import taichi.math as tm

from taichi_lbmdem import equilibrium, runtime
from taichi_lbmdem.collision import (
    BGK,
    MRT,
    MRT_MIN_Q_RATE,
    TRT,
    CollisionKind,
    CollisionParams,
    make_collision,
    mrt_matrix,
    mrt_q_rate,
    trt_odd_rate,
)
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.lattice import OPPOSITE, C, Q, W, equilibrium_numpy

OPERATORS = [k.value for k in CollisionKind]


def node_fp() -> int:
    return 64 if runtime.precision() == 64 and equilibrium.vec9.dtype == ti.f64 else 32


def roundoff() -> float:
    return 1e-13 if node_fp() == 64 else 2e-6


# ------------------------------------------------------------------------------ NumPy references
def guo_source(u: np.ndarray, force: np.ndarray) -> np.ndarray:
    """S_i = w_i [3 (c_i - u) + 9 (c_i.u) c_i].F per node, shape (n, 9) (no rate factor)."""
    c = C.astype(np.float64)
    force = np.broadcast_to(force, u.shape)
    cu = u @ c.T
    e = 3.0 * (c[None, :, :] - u[:, None, :]) + 9.0 * cu[:, :, None] * c[None, :, :]
    return W[None, :] * np.einsum("nia,na->ni", e, force)


def node_moments(f: np.ndarray, force):
    c = C.astype(np.float64)
    rho = f.sum(axis=1)
    j = f @ c + (0.5 * force if force is not None else 0.0)
    u = j / rho[:, None]
    return rho, u, equilibrium_numpy(rho, u[:, 0], u[:, 1]).T


def numpy_bgk(f, tau, force=None):
    rho, u, feq = node_moments(f, force)
    out = f - (f - feq) / tau
    if force is not None:
        out += (1.0 - 0.5 / tau) * guo_source(u, force)
    return out


def numpy_trt(f, tau, magic, force=None):
    """f* = f - w+ (f+ - feq+) - w- (f- - feq-) + (1 - w+/2) S+ + (1 - w-/2) S-, parts over (i, opp i)."""
    rho, u, feq = node_moments(f, force)
    wp = 1.0 / tau
    wm = 1.0 / (magic / (tau - 0.5) + 0.5)
    even = lambda a: 0.5 * (a + a[:, OPPOSITE])  # noqa: E731
    odd = lambda a: 0.5 * (a - a[:, OPPOSITE])  # noqa: E731
    out = f - wp * (even(f) - even(feq)) - wm * (odd(f) - odd(feq))
    if force is not None:
        s = guo_source(u, force)
        out += (1.0 - 0.5 * wp) * even(s) + (1.0 - 0.5 * wm) * odd(s)
    return out


def mrt_rates(tau, params: CollisionParams) -> np.ndarray:
    """diag(S) over (rho, e, eps, jx, qx, jy, qy, pxx, pxy); the conserved ones at 1 (they drop out)."""
    s_q = mrt_q_rate(tau, params)
    return np.array([1.0, params.s_e, params.s_eps, 1.0, s_q, 1.0, s_q, 1.0 / tau, 1.0 / tau])


def numpy_mrt(f, tau, params, force=None):
    """m* = m - S (m - M f^eq) + (I - S/2) M S_Guo, f* = M^-1 m* (matrices, no closed forms)."""
    m_matrix = mrt_matrix()
    rho, u, feq = node_moments(f, force)
    s = mrt_rates(tau, params)
    m = f @ m_matrix.T
    meq = feq @ m_matrix.T
    post = m - s * (m - meq)
    if force is not None:
        post += (1.0 - 0.5 * s) * (guo_source(u, force) @ m_matrix.T)
    return np.linalg.solve(m_matrix, post.T).T


PARAMS = CollisionParams(magic=0.21, s_e=1.3, s_eps=1.1, s_q=1.7)  # off the defaults: each rate distinct


def numpy_collide(kind: str, f, tau, force=None):
    if kind == "bgk":
        return numpy_bgk(f, tau, force)
    if kind == "trt":
        return numpy_trt(f, tau, PARAMS.magic, force)
    return numpy_mrt(f, tau, PARAMS, force)


# ------------------------------------------------------------------------------ Taichi probes
@ti.data_oriented
class CollideProbe:
    """Runs collision.collide(g, F) node by node, and collide_lanes on lane vectors of 4 nodes."""

    lanes = 4

    def __init__(self, collision, n: int):
        assert n % self.lanes == 0
        self.collision = collision
        self.n = n
        self.g = ti.Vector.field(Q, float, shape=n)
        self.force = ti.Vector.field(2, float, shape=())
        self.out = ti.Vector.field(Q, float, shape=n)
        self.drho = ti.field(float, shape=n)
        self.u = ti.Vector.field(2, float, shape=n)
        self.out_lanes = ti.Vector.field(Q, float, shape=n)

    @ti.kernel
    def run(self):
        for k in self.g:
            out, drho, u = self.collision.collide(self.g[k], tm.vec2(self.force[None]))
            self.out[k] = out
            self.drho[k] = drho
            self.u[k] = u
        for b in range(self.n // self.lanes):
            lanes = ti.static(self.lanes)
            g = [ti.Vector([self.g[b * lanes + lane][i] for lane in ti.static(range(lanes))])
                 for i in ti.static(range(Q))]
            res = self.collision.collide_lanes(g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8],
                                               tm.vec2(self.force[None]))
            for i in ti.static(range(Q)):
                for lane in ti.static(range(lanes)):
                    self.out_lanes[b * lanes + lane][i] = res[i][lane]


def random_populations(rng, n):
    """Non-equilibrium populations near rest: an equilibrium plus a random perturbation."""
    rho = 1.0 + 0.05 * rng.standard_normal(n)
    u = 0.08 * rng.standard_normal((n, 2))
    return equilibrium_numpy(rho, u[:, 0], u[:, 1]).T + 0.01 * W[None, :] * rng.standard_normal((n, Q))


def collide(kind: str, f: np.ndarray, tau: float, force=None, params: CollisionParams = PARAMS):
    """The Taichi operator on populations f (n, 9): (node outputs, lane outputs, rho - 1, u)."""
    op = make_collision(kind, tau, with_force=force is not None, params=params)
    probe = CollideProbe(op, len(f))
    probe.g.from_numpy(f - W[None, :])
    probe.force[None] = (0.0, 0.0) if force is None else tuple(force)
    probe.run()
    w = W[None, :]
    return (probe.out.to_numpy().astype(np.float64) + w, probe.out_lanes.to_numpy().astype(np.float64) + w,
            probe.drho.to_numpy().astype(np.float64), probe.u.to_numpy().astype(np.float64))


TAU = 0.57  # low: the operators differ most near tau = 1/2
FORCE = np.array([1.3e-3, -0.7e-3])


# ------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("kind", OPERATORS)
@pytest.mark.parametrize("forced", [False, True], ids=["free", "forced"])
def test_collide_matches_numpy_reference(kind, forced):
    """Each operator against its NumPy reference (above), with and without a Guo force, on 40
    random non-equilibrium nodes; the lane-vector path (collide_lanes on 4-node vectors) must give
    the same numbers. Also the returned moments: rho - 1 and u = (sum f c + F/2)/rho. Round-off."""
    rng = np.random.default_rng(11)
    f = random_populations(rng, 40)
    force = FORCE if forced else None
    out, out_lanes, drho, u = collide(kind, f, TAU, force)
    ref = numpy_collide(kind, f, TAU, force)
    np.testing.assert_allclose(out, ref, rtol=0, atol=roundoff())
    np.testing.assert_allclose(out_lanes, out, rtol=0, atol=roundoff())
    rho, u_ref, _ = node_moments(f, force)
    np.testing.assert_allclose(1.0 + drho, rho, rtol=0, atol=roundoff())
    np.testing.assert_allclose(u, u_ref, rtol=0, atol=roundoff())
    assert np.abs(out - f).max() > 1e-4  # it did collide


@pytest.mark.parametrize("kind", OPERATORS)
def test_collision_conserves_mass_and_momentum(kind):
    """Invariants: sum f* = sum f; sum f* c = sum f c without a force and sum f c + F with one
    (the force acts over one full step, Guo 2002), for every operator. Round-off."""
    rng = np.random.default_rng(12)
    f = random_populations(rng, 40)
    c = C.astype(np.float64)
    for force in (None, FORCE):
        out, _, _, _ = collide(kind, f, TAU, force)
        gain = 0.0 if force is None else force
        np.testing.assert_allclose(out.sum(axis=1), f.sum(axis=1), rtol=0, atol=roundoff())
        np.testing.assert_allclose(out @ c, f @ c + gain, rtol=0, atol=roundoff())


def test_trt_relaxes_even_and_odd_parts_at_their_rates():
    """TRT: the even non-equilibrium part shrinks by exactly (1 - omega+), omega+ = 1/tau, the odd
    one by (1 - omega-) with omega- from Lambda = (tau - 1/2)(1/omega- - 1/2) (Ginzburg 2008); at
    Lambda = (tau - 1/2)^2 both rates are 1/tau and TRT is BGK. Round-off."""
    rng = np.random.default_rng(13)
    f = random_populations(rng, 40)
    out, _, _, _ = collide("trt", f, TAU)
    _, _, feq = node_moments(f, None)
    wm = trt_odd_rate(TAU, PARAMS.magic)
    assert wm == pytest.approx(1.0 / (PARAMS.magic / (TAU - 0.5) + 0.5))
    assert (TAU - 0.5) * (1.0 / wm - 0.5) == pytest.approx(PARAMS.magic)
    neq, post = f - feq, out - feq
    even = lambda a: 0.5 * (a + a[:, OPPOSITE])  # noqa: E731
    odd = lambda a: 0.5 * (a - a[:, OPPOSITE])  # noqa: E731
    np.testing.assert_allclose(even(post), (1 - 1 / TAU) * even(neq), rtol=0, atol=roundoff())
    np.testing.assert_allclose(odd(post), (1 - wm) * odd(neq), rtol=0, atol=roundoff())
    as_bgk, _, _, _ = collide("trt", f, TAU, params=CollisionParams(magic=(TAU - 0.5) ** 2))
    np.testing.assert_allclose(as_bgk, numpy_bgk(f, TAU), rtol=0, atol=roundoff())


def test_mrt_relaxes_each_moment_at_its_rate():
    """MRT: in the Lallemand-Luo basis each non-conserved moment's departure from equilibrium
    shrinks by (1 - s_k): e at s_e, eps at s_eps, q_x, q_y at s_q, p_xx, p_xy at 1/tau; with
    all rates 1/tau MRT is BGK. The basis is orthogonal (M M^T diagonal). Round-off."""
    m_matrix = mrt_matrix()
    gram = m_matrix @ m_matrix.T
    np.testing.assert_array_equal(gram, np.diag(np.diag(gram)))
    rng = np.random.default_rng(14)
    f = random_populations(rng, 40)
    out, _, _, _ = collide("mrt", f, TAU)
    _, _, feq = node_moments(f, None)
    neq = (f - feq) @ m_matrix.T
    post = (out - feq) @ m_matrix.T
    rates = {1: PARAMS.s_e, 2: PARAMS.s_eps, 4: PARAMS.s_q, 6: PARAMS.s_q, 7: 1 / TAU, 8: 1 / TAU}
    for k, s in rates.items():
        np.testing.assert_allclose(post[:, k], (1 - s) * neq[:, k], rtol=0, atol=roundoff())
    assert np.abs(neq[:, [1, 2, 4, 6, 7, 8]]).min(axis=0).max() > 0  # every moment was off equilibrium
    bgk_rates = CollisionParams(s_e=1 / TAU, s_eps=1 / TAU, s_q=1 / TAU)
    as_bgk, _, _, _ = collide("mrt", f, TAU, params=bgk_rates)
    np.testing.assert_allclose(as_bgk, numpy_bgk(f, TAU), rtol=0, atol=roundoff())


@pytest.mark.parametrize("kind", OPERATORS)
def test_guo_source_moments(kind):
    """What the force adds (the forced minus the force-free update at the same u, i.e. the
    source): zero mass, momentum (1 - s_j/2) F + the equilibrium shift, and second moment
    (1 - s_nu/2)(u F + F u) with s_nu = 1/tau for every operator (so the stress carries Guo's
    second-order correction); for MRT each moment k of the source is (1 - s_k/2) Psi_k with
    Psi = (0, 6 u.F, -6 u.F, F_x, -F_x, F_y, -F_y, 2 (u_x F_x - u_y F_y), u_x F_y + u_y F_x)
    (Guo & Zheng 2008). Round-off."""
    rng = np.random.default_rng(15)
    f = random_populations(rng, 40)
    out, _, _, u = collide(kind, f, TAU, FORCE)
    # the same update without the source: the force-free operator applied at the forced u
    _, _, feq = node_moments(f, FORCE)
    c = C.astype(np.float64)
    if kind == "bgk":
        no_source = f - (f - feq) / TAU
    elif kind == "trt":
        wm = trt_odd_rate(TAU, PARAMS.magic)
        even = lambda a: 0.5 * (a + a[:, OPPOSITE])  # noqa: E731
        odd = lambda a: 0.5 * (a - a[:, OPPOSITE])  # noqa: E731
        no_source = f - (even(f) - even(feq)) / TAU - wm * (odd(f) - odd(feq))
    else:
        m_matrix = mrt_matrix()
        s = mrt_rates(TAU, PARAMS)
        m = f @ m_matrix.T
        no_source = np.linalg.solve(m_matrix, (m - s * (m - feq @ m_matrix.T)).T).T
    source = out - no_source
    np.testing.assert_allclose(source.sum(axis=1), 0.0, atol=roundoff())
    def deviatoric(t):
        return t - 0.5 * np.trace(t, axis1=1, axis2=2)[:, None, None] * np.eye(2)

    uf = np.einsum("na,b->nab", u, FORCE)
    np.testing.assert_allclose(deviatoric(np.einsum("ni,ia,ib->nab", source, c, c)),
                               (1 - 0.5 / TAU) * deviatoric(uf + uf.transpose(0, 2, 1)), atol=roundoff())
    if kind == "mrt":
        psi = np.stack([0 * u[:, 0], 6 * u @ FORCE, -6 * u @ FORCE, 0 * u[:, 0] + FORCE[0], 0 * u[:, 0] - FORCE[0],
                        0 * u[:, 0] + FORCE[1], 0 * u[:, 0] - FORCE[1], 2 * (u[:, 0] * FORCE[0] - u[:, 1] * FORCE[1]),
                        u[:, 0] * FORCE[1] + u[:, 1] * FORCE[0]], axis=1)
        np.testing.assert_allclose(guo_source(u, FORCE) @ mrt_matrix().T, psi,
                                   atol=1e-15)
        s = mrt_rates(TAU, PARAMS)
        moments = source @ mrt_matrix().T
        for k in (1, 2, 4, 6, 7, 8):
            np.testing.assert_allclose(moments[:, k], (1 - s[k] / 2) * psi[:, k], atol=roundoff())


def test_mrt_default_q_rate_follows_the_magic_parameter_with_a_floor():
    """CollisionParams.s_q = None: s_q = max(omega-(Lambda), MRT_MIN_Q_RATE), the TRT odd rate
    (Lambda = 3/16: 8 (2 - s_nu)/(8 - s_nu), Ginzburg's exact mid-link wall) down to the floor
    0.5 that the porous scene needs near tau = 1/2 (the floor acts below tau = 0.625). Exact
    arithmetic (1e-15)."""
    default = CollisionParams()
    assert mrt_q_rate(0.625, default) == pytest.approx(MRT_MIN_Q_RATE, rel=1e-12)
    for tau in (0.63, 0.8, 1.0, 2.0):
        s_nu = 1.0 / tau
        assert mrt_q_rate(tau, default) == pytest.approx(8 * (2 - s_nu) / (8 - s_nu), rel=1e-15)
    assert mrt_q_rate(0.505, default) == MRT_MIN_Q_RATE == 0.5
    assert mrt_q_rate(0.505, CollisionParams(s_q=1.9)) == 1.9
    assert make_collision("mrt", 0.8, False).s_q == pytest.approx(trt_odd_rate(0.8, 3 / 16))


def test_operator_properties_used_by_the_stress():
    """The surface stress reads shear_rate (1/tau for every operator: nu = (tau - 1/2)/3 keeps its
    meaning) and bulk_rate (1/tau, except MRT: s_e)."""
    for kind in OPERATORS:
        op = make_collision(kind, 0.6, False, PARAMS)
        assert op.shear_rate == pytest.approx(1 / 0.6)
        assert op.bulk_rate == pytest.approx(PARAMS.s_e if kind == "mrt" else 1 / 0.6)
    assert isinstance(make_collision("trt", 0.6, False), TRT) and isinstance(make_collision("mrt", 0.6, False), MRT)
    assert type(make_collision("bgk", 0.6, False)) is BGK


@pytest.mark.parametrize("params, words", [
    (dict(magic=0.0), ["magic", "Lambda", "> 0"]),
    (dict(magic=-0.1), ["magic", "> 0"]),
    (dict(s_e=2.0), ["s_e", "(0, 2)"]),
    (dict(s_q=0.0), ["s_q", "(0, 2)"]),
    (dict(s_eps=-1.0), ["s_eps", "(0, 2)"]),
])
def test_bad_collision_parameters_are_refused(params, words):
    """Lambda <= 0 and MRT rates outside (0, 2) are refused with one line naming the parameter."""
    from taichi_lbmdem.scene import Scene

    with pytest.raises(ConfigError) as err:
        Scene("bad", 8, 8, 0.8, collision="mrt", collision_params=CollisionParams(**params))
    message = str(err.value)
    assert "\n" not in message and all(w in message for w in words), message


def test_unknown_operator_is_refused():
    """An unknown operator name gives a one-line ConfigError naming `collision` and the choices."""
    from taichi_lbmdem.scene import Scene

    with pytest.raises(ConfigError) as err:
        Scene("bad", 8, 8, 0.8, collision="lbgk")
    message = str(err.value)
    assert "\n" not in message and "collision='lbgk'" in message and "bgk, trt, mrt" in message
