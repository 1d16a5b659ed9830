"""DEM contacts between rigid discs (Cundall & Strack 1979; docs/method.md section 6).

Three parts, each small:

* :class:`ContactParams`: what the user gives (restitution, friction, allowed overlap at a
  reference impact speed, or an explicit stiffness; plus the numerics of the neighbour search).
* :class:`ContactLaw`: the resolved constants (k_n, k_t, damping ratios, DEM time step) and the
  pure ``ti.func`` :meth:`ContactLaw.force` of one contact: a linear spring-dashpot in the normal
  direction with no tension, and an incremental tangential spring-dashpot capped by Coulomb
  friction (the Cundall-Strack slider).
* :class:`DEM`: the cell grid for the neighbour search, the per-disc contact slots that carry the
  tangential history, and the ``ti.func`` stages that the particle system calls in its sub-step
  loop.

Contact geometry. For disc i and a partner (disc j, fixed grain j or a wall plane) with overlap
delta > 0, n is the unit normal from i towards the partner (minimum image across periodic faces)
and t = (-n_y, n_x) the tangent. The contact point is the middle of the overlap: it sits at
distance R_i - delta/2 from the centre of i and R_j - delta/2 from the centre of j, so that the two
lever arms add up to the centre distance and a pair of contact forces exerts no net torque on the
pair (angular momentum is conserved exactly, not only to O(delta)).

Each mobile disc evaluates all of its own contacts ("gather"), so a pair is evaluated twice, once
from each side, with bit-for-bit opposite results (every operation is sign-symmetric). The price
is twice the pair work; the gain is that no disc ever writes to another disc's data, so the same
functions run serially in one thread or in parallel over discs without atomics.

Tangential history. In 2D the tangent "plane" is one line, so the history is stored as a signed
scalar xi along the current tangent t. Rotating the spring with the contact frame, as Cundall &
Strack prescribe, is then automatic: a spring stored as a vector and rotated/projected onto the
new tangent each step keeps exactly the same signed length along t. Each disc owns
``max_contacts`` slots holding (partner id, xi); partners are disc indices >= 0 or the reserved
wall ids in :data:`WALL_IDS`. A slot is carried over while the pair stays in contact and is
dropped as soon as it separates (the next contact of the pair starts with xi = 0).

Neighbour search. Mobile discs are binned by centre into a uniform grid of cells at least
``D_max(mobile) + skin`` wide, so two touching mobile discs are in the same or adjacent cells
(3 x 3 stencil, periodic where the domain is). Fixed grains never move: each one is listed once,
at set-up, in every cell that a mobile disc touching it can occupy (its box widened by the
largest mobile radius and the skin), so a mobile disc finds its fixed partners in its own cell
only, whatever the size of the grains. In the serial schedule the bins are rebuilt at the start
of every fluid step and, within one, only when some disc has moved more than skin/2 since the
last binning (Verlet criterion); in the parallel schedule they are rebuilt every sub-step.
"""

import dataclasses
import math

import numpy as np
import taichi as ti
import taichi.math as tm

from .boundary import Face
from .errors import ConfigError

#: Reserved partner ids of the four wall planes in the contact slots (disc ids are >= 0).
WALL_IDS = {Face.LEFT: -1, Face.RIGHT: -2, Face.BOTTOM: -3, Face.TOP: -4}

#: An explicit DEM step must resolve an impact: at most t_c / MIN_SUBSTEPS_PER_CONTACT. Above it
#: the scheme can be linearly stable (h < dt_critical) and still gain energy in an impact (the
#: onset falls within one sub-step): benchmarks/stability.py measured restitution 1.02-1.76 for an
#: asked 0.9 at h omega_n = 1.05-1.66 (t_c/h = 3.0-1.9), and none above 0.96 at t_c/h >= 3.8.
MIN_SUBSTEPS_PER_CONTACT = 4

#: The smallest restitution the linear dashpot without tension can produce (critical damping
#: gives e -> exp(-2) = 0.135; see :func:`restitution_no_tension`).
MIN_RESTITUTION = 0.15


# ---------------------------------------------------------------------------------- formulas
def damping_ratio_linear(restitution: float) -> float:
    """zeta = -ln e / sqrt(pi^2 + ln^2 e): the classic inverse of e = exp(-zeta pi / sqrt(1 - zeta^2)).

    Exact for a linear spring-dashpot whose contact ends when the overlap returns to zero, i.e.
    one that may pull (tension) at the end of the rebound.
    """
    if restitution >= 1.0:
        return 0.0
    ln_e = math.log(restitution)
    return -ln_e / math.sqrt(math.pi**2 + ln_e**2)


def restitution_no_tension(zeta: float) -> float:
    """e(zeta) of the linear spring-dashpot whose normal force is clamped at zero (no tension).

    With omega_n = sqrt(k/m_eff), beta = zeta omega_n and omega_d = omega_n sqrt(1 - zeta^2), the
    force k delta + c d(delta)/dt first vanishes at omega_d t* = pi - atan2(2 beta omega_d,
    omega_d^2 - beta^2); the disc then leaves with e = exp(-beta t*) (Schwager & Poeschel 2007).
    For small zeta this is exp(-zeta pi/sqrt(1-zeta^2)) (1 + O(zeta^2)); it tends to exp(-2) at
    critical damping.
    """
    if zeta <= 0.0:
        return 1.0
    s = math.sqrt(1.0 - zeta * zeta)
    phi = math.atan2(2.0 * zeta * s, 1.0 - 2.0 * zeta * zeta)
    return math.exp(-zeta / s * (math.pi - phi))


def damping_ratio_no_tension(restitution: float) -> float:
    """The zeta for which :func:`restitution_no_tension` returns ``restitution`` (bisection).

    This is the damping ratio actually used: because the normal force is never attractive, the
    classic :func:`damping_ratio_linear` would give a restitution higher than asked (by about
    2 zeta^2 relative: 0.2 % at e = 0.9, 9 % at e = 0.5).
    """
    if restitution >= 1.0:
        return 0.0
    lo, hi = 0.0, 0.999
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if restitution_no_tension(mid) > restitution:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def contact_time(k: float, c: float, m_eff: float) -> float:
    """t_c = pi / sqrt(k/m_eff - (c/(2 m_eff))^2): the duration of the overlap in a binary impact.

    (Also, to third order in the damping angle, the overlap duration of the no-tension model.)
    """
    w2 = k / m_eff - (c / (2.0 * m_eff)) ** 2
    return math.pi / math.sqrt(w2) if w2 > 0.0 else math.inf


def _spectral_radius(h: float, zeta: float) -> float:
    """Largest |eigenvalue| of one sub-step of the scheme on x'' = -x - 2 zeta x'_sync (omega_n = 1).

    State (x_n, v_n, a_{n-1}): a_n = -x_n - 2 zeta (v_n + h/2 a_{n-1}); v_{n+1} = v_n + h a_n;
    x_{n+1} = x_n + h v_{n+1}.
    """
    c = 2.0 * zeta
    acc = np.array([-1.0, -c, -c * h / 2.0])
    vel = np.array([0.0, 1.0, 0.0]) + h * acc
    pos = np.array([1.0, 0.0, 0.0]) + h * vel
    return float(np.abs(np.linalg.eigvals(np.stack([pos, vel, acc]))).max())


def critical_step(omega_n: float, zeta: float) -> float:
    """Largest stable sub-step for one linear contact of natural frequency omega_n and damping ratio zeta.

    The scheme is semi-implicit Euler with the dashpot fed the synchronised velocity
    v + h/2 a_prev (see :mod:`taichi_lbmdem.particles`); its stability limit h omega_n is found
    numerically from :func:`_spectral_radius`: 2 without damping, 1.4 at zeta = 0.2, 0.9 at 0.5
    (plain symplectic Euler: 2 (sqrt(1 + zeta^2) - zeta)).
    """
    grid = np.linspace(1e-3, 2.0, 400)
    unstable = [h for h in grid if _spectral_radius(h, zeta) > 1.0 + 1e-12]
    if not unstable:
        return 2.0 / omega_n
    hi = unstable[0]
    lo = max(h for h in grid if h < hi) if hi > grid[0] else 0.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _spectral_radius(mid, zeta) > 1.0 + 1e-12:
            hi = mid
        else:
            lo = mid
    return lo / omega_n


# ---------------------------------------------------------------------------------- params
@dataclasses.dataclass
class ContactParams:
    """Contact law and DEM numerics. All quantities in lattice units (dx = dt_fluid = 1) and per unit depth.

    Physics
    -------
    The normal stiffness comes from an energy balance: a pair with effective mass
    m_eff = m_i m_j / (m_i + m_j) meeting at ``impact_speed`` v_ref stores its kinetic energy
    m_eff v_ref^2 / 2 in the spring k_n delta_max^2 / 2, so k_n = m_eff v_ref^2 / delta_max^2 with
    delta_max = ``max_overlap`` * min(R_i, R_j). One k_n serves all contacts: the largest over the
    kinds of pair the system can form (mobile-mobile, mobile-fixed, mobile-wall), so that no pair
    exceeds ``max_overlap`` at v_ref. ``stiffness`` overrides this derivation.

    Damping per contact: c_n = 2 zeta_n sqrt(m_eff k_n). zeta_n follows from ``restitution``; the
    classic zeta = -ln e / sqrt(pi^2 + ln^2 e) is corrected for the no-tension clamp (see
    :func:`damping_ratio_no_tension`) so that a binary impact really comes out with e.

    Shear: k_t = ``shear_ratio`` k_n; c_t = 2 zeta_t sqrt(m_t k_t) with the tangential effective
    mass m_t = m_eff / 3 (1/m_t = sum over the two bodies of 1/m + R^2/I, and R^2/I = 2/m for a disc),
    so zeta_t is the damping ratio of the sticking contact's tangential oscillation.
    """

    restitution: float = 0.7
    """Normal coefficient of restitution e = |v_n after| / |v_n before| of a binary impact [-], 0.15 <= e <= 1."""
    friction: float = 0.3
    """Coulomb friction coefficient mu: |F_t| <= mu F_n [-], >= 0."""
    max_overlap: float = 0.01
    """Largest overlap at ``impact_speed``, as a fraction of the smaller radius of the pair [-], in (0, 0.5]."""
    impact_speed: float = 0.01
    """Reference normal impact speed for ``max_overlap`` [dx/dt]."""
    stiffness: float | None = None
    """Explicit normal stiffness k_n [force per unit depth / dx]; overrides max_overlap and impact_speed."""
    shear_ratio: float = 2.0 / 7.0
    """k_t / k_n [-], > 0."""
    shear_damping: float | None = None
    """Tangential damping ratio zeta_t [-]; None: equal to the normal damping ratio zeta_n."""

    # numerics
    substeps: int | None = None
    """DEM sub-steps per fluid step; None derives ceil(1/dt_dem) from ``contact_resolution``.
    An explicit value whose step exceeds min(stability limit, t_c/4) is refused."""
    contact_resolution: int = 20
    """Sub-steps per contact duration: dt_dem <= t_c / contact_resolution (t_c of the lightest pair)."""
    skin: float = 0.25
    """Neighbour-grid skin [dx]: cells are D_max(mobile) + skin wide; the grid is re-binned when a
    disc has moved skin/2 since the last binning."""
    max_contacts: int = 12
    """Contact slots (tangential histories) per disc; :meth:`ParticleSystem.check` reports overflow."""
    cell_capacity: int | None = None
    """Mobile discs per grid cell; None: derived from the smallest mobile diameter."""

    def validate(self) -> None:
        e = float(self.restitution)
        if not (MIN_RESTITUTION <= e <= 1.0):
            raise ConfigError(
                f"contact restitution={e} is out of range; use {MIN_RESTITUTION} <= restitution <= 1 "
                "(a linear dashpot without tension cannot dissipate more)"
            )
        if not float(self.friction) >= 0.0:
            raise ConfigError(f"contact friction={self.friction} must be >= 0")
        if self.stiffness is None:
            if not (0.0 < float(self.max_overlap) <= 0.5):
                raise ConfigError(
                    f"contact max_overlap={self.max_overlap} must be in (0, 0.5] (a fraction of the radius)"
                )
            if not float(self.impact_speed) > 0.0:
                raise ConfigError(f"contact impact_speed={self.impact_speed} must be > 0 (lattice units)")
        elif not float(self.stiffness) > 0.0:
            raise ConfigError(f"contact stiffness={self.stiffness} must be > 0, or None to derive it from max_overlap")
        if not float(self.shear_ratio) > 0.0:
            raise ConfigError(
                f"contact shear_ratio={self.shear_ratio} must be > 0 (use friction=0 for frictionless contacts)"
            )
        if self.shear_damping is not None and not (0.0 <= float(self.shear_damping) < 1.0):
            raise ConfigError(f"contact shear_damping={self.shear_damping} must be in [0, 1), or None")
        if self.substeps is not None and (int(self.substeps) != self.substeps or int(self.substeps) < 1):
            raise ConfigError(f"contact substeps={self.substeps} must be a positive integer, or None to derive it")
        if int(self.contact_resolution) < 1:
            raise ConfigError(f"contact contact_resolution={self.contact_resolution} must be >= 1 (20 is usual)")
        if not float(self.skin) >= 0.0:
            raise ConfigError(f"contact skin={self.skin} must be >= 0")
        if int(self.max_contacts) < 1:
            raise ConfigError(f"contact max_contacts={self.max_contacts} must be >= 1")
        if self.cell_capacity is not None and int(self.cell_capacity) < 1:
            raise ConfigError(f"contact cell_capacity={self.cell_capacity} must be >= 1, or None")


# ---------------------------------------------------------------------------------- law
def _pair_extremes(mass, radius, fixed, has_walls: bool, alpha: float):
    """max over possible pairs of m_eff / (alpha r_small)^2, and the smallest m_eff of any pair."""
    mobile = ~fixed
    if not mobile.any():  # only fixed grains: no contact can form; any consistent value
        r_min = float(radius.min())
        return float((mass / (alpha * radius) ** 2).max()), float(mass[radius == r_min].min())
    species, counts = np.unique(np.stack([mass[mobile], radius[mobile]], axis=1), axis=0, return_counts=True)
    ms, rs = species[:, 0], species[:, 1]
    worst = 0.0
    m_eff_min = math.inf
    if mobile.sum() >= 2:
        for start in range(0, len(ms), 1024):
            a = slice(start, start + 1024)
            m_eff = ms[a, None] * ms[None, :] / (ms[a, None] + ms[None, :])
            r_small = np.minimum(rs[a, None], rs[None, :])
            possible = np.ones_like(m_eff, dtype=bool)
            idx = np.arange(start, min(start + 1024, len(ms)))
            possible[idx - start, idx] = counts[idx] >= 2  # a species meets itself only if it has two discs
            if possible.any():
                worst = max(worst, float((m_eff / (alpha * r_small) ** 2)[possible].max()))
                m_eff_min = min(m_eff_min, float(m_eff[possible].min()))
    if has_walls:
        worst = max(worst, float((ms / (alpha * rs) ** 2).max()))
        m_eff_min = min(m_eff_min, float(ms.min()))
    if fixed.any():
        r_fixed = float(radius[fixed].min())
        worst = max(worst, float((ms / (alpha * np.minimum(rs, r_fixed)) ** 2).max()))
        m_eff_min = min(m_eff_min, float(ms.min()))
    if worst == 0.0:  # a lone disc that can touch nothing: any consistent value
        worst = float((ms / (alpha * rs) ** 2).max())
        m_eff_min = float(ms.min())
    return worst, m_eff_min


@ti.data_oriented
class ContactLaw:
    """The resolved contact constants and the contact force of one contact.

    Attributes (lattice units, per unit depth): kn, kt [force/dx]; zeta_n, zeta_t [-]; mu [-];
    m_eff_min: the lightest pair's effective mass; dt_max: t_c(m_eff_min) / contact_resolution
    (the smaller of the normal and tangential contact times); dt_critical: the stability limit of
    the integration scheme for that pair (:func:`critical_step`, normal and tangential);
    n_substeps = ceil(1/dt_max), or the explicit count; dt = 1/n_substeps.
    """

    def __init__(self, params: ContactParams, mass: np.ndarray, radius: np.ndarray, fixed: np.ndarray, has_walls: bool):
        params.validate()
        self.params = params
        alpha = float(params.max_overlap)
        worst, m_eff_min = _pair_extremes(mass, radius, fixed, has_walls, alpha)
        if params.stiffness is not None:
            self.kn = float(params.stiffness)
        else:
            self.kn = worst * float(params.impact_speed) ** 2
        self.kt = float(params.shear_ratio) * self.kn
        self.zeta_n = damping_ratio_no_tension(float(params.restitution))
        self.zeta_t = self.zeta_n if params.shear_damping is None else float(params.shear_damping)
        self.mu = float(params.friction)
        # c_n = cn_coef sqrt(m_eff); c_t = ct_coef sqrt(m_t) with m_t = m_eff / 3
        self.cn_coef = 2.0 * self.zeta_n * math.sqrt(self.kn)
        self.ct_coef = 2.0 * self.zeta_t * math.sqrt(self.kt)
        self.m_eff_min = m_eff_min

        omega_n = math.sqrt(self.kn / m_eff_min)
        omega_t = math.sqrt(3.0 * self.kt / m_eff_min)
        t_c = math.pi / (omega_n * math.sqrt(1.0 - self.zeta_n**2))
        t_t = math.pi / (omega_t * math.sqrt(1.0 - self.zeta_t**2))
        self.t_contact = t_c
        self.dt_max = min(t_c, t_t) / int(params.contact_resolution)
        self.dt_critical = min(critical_step(omega_n, self.zeta_n), critical_step(omega_t, self.zeta_t))
        auto = max(1, math.ceil(1.0 / self.dt_max - 1e-9))
        # the largest safe step: linearly stable and resolving the impact (MIN_SUBSTEPS_PER_CONTACT)
        self.dt_safe = min(self.dt_critical, min(t_c, t_t) / MIN_SUBSTEPS_PER_CONTACT)
        if params.substeps is None:
            if 1.0 / auto > self.dt_safe:
                raise ConfigError(
                    f"contact contact_resolution={params.contact_resolution} gives an unstable DEM step "
                    f"(1/{auto} > {self.dt_safe:.4g}); use contact_resolution >= 20"
                )
            self.n_substeps = auto
        else:
            s = int(params.substeps)
            if 1.0 / s > self.dt_safe:
                minimum = math.ceil(1.0 / self.dt_safe - 1e-9)
                minimum += 1.0 / minimum > self.dt_safe
                raise ConfigError(
                    f"contact substeps={s} is unstable: dt_dem = 1/{s} exceeds the safe step {self.dt_safe:.4g} "
                    f"(stability limit {self.dt_critical:.4g}, t_c/{MIN_SUBSTEPS_PER_CONTACT} = "
                    f"{min(t_c, t_t) / MIN_SUBSTEPS_PER_CONTACT:.4g}) of the stiffest contact (k_n={self.kn:.4g}, "
                    f"m_eff={m_eff_min:.4g}); use substeps >= {minimum} (or leave it unset: {auto} from contact_resolution)"
                )
            self.n_substeps = s
        self.dt = 1.0 / self.n_substeps

    def damping(self, m_eff: float) -> tuple[float, float]:
        """(c_n, c_t) for a pair of effective mass m_eff."""
        return self.cn_coef * math.sqrt(m_eff), self.ct_coef * math.sqrt(m_eff / 3.0)

    def contact_time(self, m_eff: float) -> float:
        """Overlap duration pi / sqrt(k_n/m_eff - (c_n/(2 m_eff))^2) of a normal binary impact."""
        return contact_time(self.kn, self.damping(m_eff)[0], m_eff)

    def restitution_linear(self) -> float:
        """exp(-zeta pi / sqrt(1 - zeta^2)) for the zeta in use (the with-tension formula)."""
        return math.exp(-self.zeta_n * math.pi / math.sqrt(1.0 - self.zeta_n**2))

    @ti.func
    def force(self, delta: float, rate: float, vt: float, vt_sync: float, xi: float, m_eff: float, h: float, new: int):
        """One contact over one sub-step of length h: returns (F_n >= 0, F_t, new history xi).

        delta: overlap; rate: its rate of change (approach > 0) from the synchronised velocities;
        vt, vt_sync: the tangential slip velocity (contact point of i relative to the partner,
        along t) from the stored and from the synchronised velocities; xi: the tangential spring
        length; new: 1 if the pair was not in contact at the previous sub-step.

        F_n = max(k_n delta + c_n rate, 0) (no tension), c_n = 2 zeta_n sqrt(m_eff k_n).
        Shear, incremental: xi += vt h (the slip of the last drift), F_t = -k_t xi - c_t vt_sync,
        c_t = 2 zeta_t sqrt(m_t k_t), m_t = m_eff/3; if |F_t| > mu F_n the contact slides:
        F_t = mu F_n sign(F_t) and the spring is rescaled to carry it, xi = -F_t / k_t.

        Onset: the first kick of a contact stands for the interval [t - h/2, t + h/2] (leapfrog
        reading of the scheme), and the overlap began at t - delta/v inside the last sub-step, so
        the dashpot impulse owed is c_n (v h/2 + delta): rate = v/2 + delta/h. Without it the
        restitution depends on where in a sub-step the impact falls (+-5 % at e = 0.5, t_c/20).
        """
        sm = ti.sqrt(m_eff)
        r = rate
        if new != 0:
            r = 0.5 * rate + delta / h
        fn = ti.max(self.kn * delta + self.cn_coef * sm * r, 0.0)
        xi_new = xi + vt * h
        ft = -self.kt * xi_new - self.ct_coef * ti.static(1.0 / math.sqrt(3.0)) * sm * vt_sync
        limit = self.mu * fn
        if ti.abs(ft) > limit:
            ft = ti.select(ft > 0.0, limit, -limit)
            xi_new = -ft / self.kt
        return fn, ft, xi_new


# ---------------------------------------------------------------------------------- pairs
def all_pairs(x, y, radius, fixed, domain=None, gap: float = 0.0):
    """Reference all-pairs search in NumPy: (i, j, overlap) for every pair i < j, not both fixed,
    whose centres are closer than r_i + r_j + gap (minimum image across the periodic axes of
    ``domain``, a :class:`~taichi_lbmdem.domain.Domain`; None: no periodic axis).

    overlap = r_i + r_j - distance (negative for a near pair within the gap).
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    r = np.asarray(radius, dtype=np.float64)
    fixed = np.asarray(fixed, dtype=bool)
    n = len(x)
    out_i, out_j, out_d = [], [], []
    for start in range(0, n, 256):
        a = np.arange(start, min(start + 256, n))
        dx = x[None, :] - x[a, None]
        dy = y[None, :] - y[a, None]
        if domain is not None:
            dx, dy = domain.min_image_np(dx, dy)
        dist = np.sqrt(dx * dx + dy * dy)
        reach = r[a, None] + r[None, :]
        near = dist < reach + gap
        near &= np.arange(n)[None, :] > a[:, None]
        near &= ~(fixed[a, None] & fixed[None, :])
        ii, jj = np.nonzero(near)
        out_i.append(a[ii])
        out_j.append(jj)
        out_d.append((reach - dist)[ii, jj])
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_d)


def _axis_grid(extent: float, min_width: float) -> tuple[int, float]:
    n = max(1, math.floor(extent / min_width))
    return n, extent / n


def _stencil(n_cells: int, periodic: bool) -> tuple[int, int]:
    """(first offset, count) of the cells to visit along an axis: -1, 0, 1, except that a periodic
    axis with 1 or 2 cells must not visit a cell twice."""
    if periodic and n_cells <= 2:
        return (0, n_cells)
    return (-1, 3)


# ---------------------------------------------------------------------------------- DEM
@ti.data_oriented
class DEM:
    """Contact detection and contact forces between discs, walls and fixed grains.

    Given the discs' properties and state explicitly (:class:`~taichi_lbmdem.particles.DiscProperties`,
    :class:`~taichi_lbmdem.particles.DiscState`), the domain, the contact parameters and the
    discs' initial positions (which place the fixed grains in the grid). Reads the state's pos,
    vel, omega, accelerations and contact history and the properties' radius and inv_mass; writes
    the state's f_contact, t_contact and contact history (``partner``/``history``, n_contacts).
    Its own fields: ``cell_count``/``cell_items``, the bins of mobile discs, with ``pos_binned``
    and ``rebuild`` (re-bin once a disc moved skin/2) and the next history ``new_partner``/
    ``new_history``, all rebuilt within a step; ``fixed_start``/``fixed_items``: the static
    per-cell lists of fixed grains (CSR); ``overflow``: bit 1 = a cell was full, bit 2 = a disc
    had more than max_contacts contacts.
    """

    MODE_CONTACT = 0
    MODE_RECORD = 1

    def __init__(self, props, state, domain, params: ContactParams, positions: np.ndarray):
        self.props = props
        self.state = state
        self.domain = domain
        self.params = params
        mass = props.mass_np
        radius = 0.5 * props.diameter_np
        fixed = props.fixed_np
        spare = props.capacity - props.n
        like = props.spare_template() if spare > 0 else None
        if like is not None:  # the copies that spare slots will hold meet each other and the template
            law_mass, law_radius, law_fixed = (np.append(a, a[like]) for a in (mass, radius, fixed))
        else:
            law_mass, law_radius, law_fixed = mass, radius, fixed
        self.law = ContactLaw(params, law_mass, law_radius, law_fixed, has_walls=bool(domain.walls))
        self.n_substeps = self.law.n_substeps
        self.dt = self.law.dt
        self.skin = float(params.skin)
        self.max_contacts = int(params.max_contacts)

        # wall planes: (id, axis, plane coordinate, sign); the normal from a disc to the wall is sign * e_axis
        planes = {
            Face.LEFT: (0, 0.0, -1.0),
            Face.RIGHT: (0, domain.nx - 1.0, 1.0),
            Face.BOTTOM: (1, 0.0, -1.0),
            Face.TOP: (1, domain.ny - 1.0, 1.0),
        }
        self.walls = tuple((WALL_IDS[w], *planes[w]) for w in Face if w in domain.walls)
        self.n_walls = len(self.walls)

        # grid
        mobile = ~fixed
        d_mob = float(props.diameter_np[mobile].max()) if mobile.any() else float(props.diameter_np.max())
        r_mob = 0.5 * d_mob
        self.cell_min = d_mob + self.skin
        ext_x = domain.nx if domain.periodic_x else domain.nx - 1.0
        ext_y = domain.ny if domain.periodic_y else domain.ny - 1.0
        self.ncx, self.wx = _axis_grid(ext_x, self.cell_min)
        self.ncy, self.wy = _axis_grid(ext_y, self.cell_min)
        self.n_cells = self.ncx * self.ncy
        self.stencil_x = _stencil(self.ncx, domain.periodic_x)
        self.stencil_y = _stencil(self.ncy, domain.periodic_y)
        if params.cell_capacity is not None:
            self.cell_capacity = int(params.cell_capacity)
        else:
            d_min = float(props.diameter_np[mobile].min()) if mobile.any() else d_mob
            # hexagonal packing of the cell widened by one diameter, 50 % slack for overlaps
            dense = (self.wx / d_min + 1.0) * (self.wy / d_min + 1.0) * 2.0 / math.sqrt(3.0)
            self.cell_capacity = min(math.ceil(1.5 * dense) + 2, max(int(mobile.sum()) + spare, 1))
        start, items = self._fixed_lists(positions, radius, fixed, r_mob + self.skin)

        n, k = props.capacity, self.max_contacts
        self.cell_count = ti.field(ti.i32, shape=self.n_cells)
        self.cell_items = ti.field(ti.i32, shape=(self.n_cells, self.cell_capacity))
        self.fixed_start = ti.field(ti.i32, shape=self.n_cells + 1)
        self.fixed_items = ti.field(ti.i32, shape=max(len(items), 1))
        self.new_partner = ti.field(ti.i32, shape=(n, k))
        self.new_history = ti.field(float, shape=(n, k))
        self.pos_binned = ti.Vector.field(2, float, shape=n)
        self.rebuild = ti.field(ti.i32, shape=())
        self.overflow = ti.field(ti.i32, shape=())
        self.pair_capacity = 16 * max(int(mobile.sum()) + spare, 1)
        self.pair_list = ti.Vector.field(2, ti.i32, shape=self.pair_capacity)
        self.pair_count = ti.field(ti.i32, shape=())

        self._load(start, items if len(items) else np.zeros(1, np.int32))  # fields start zeroed

    @ti.kernel
    def _load(self, start: ti.types.ndarray(), items: ti.types.ndarray()):
        for c in range(start.shape[0]):
            self.fixed_start[c] = start[c]
        for k in range(items.shape[0]):
            self.fixed_items[k] = items[k]
        self.rebuild[None] = 1

    def clear(self) -> None:
        """Back to a new DEM's scratch: empty bins and pair list, no overflow, re-bin at the next
        sub-step (the fixed grains' cell lists are static and kept)."""
        for field in (self.cell_count, self.cell_items, self.new_partner, self.new_history, self.pos_binned,
                      self.overflow, self.pair_list, self.pair_count):
            field.fill(0)
        self.rebuild[None] = 1

    # ------------------------------------------------------------------ set-up (NumPy)
    def _fixed_lists(self, pos: np.ndarray, radius: np.ndarray, fixed: np.ndarray, widen: float):
        """CSR lists of the fixed grains that a mobile disc binned in each cell can touch."""
        per_cell = [[] for _ in range(self.n_cells)]

        def cells(lo: float, hi: float, width: float, nc: int, periodic: bool):
            a, b = math.floor(lo / width), math.floor(hi / width)
            if periodic:
                return range(nc) if b - a + 1 >= nc else sorted({k % nc for k in range(a, b + 1)})
            return range(min(max(a, 0), nc - 1), min(max(b, 0), nc - 1) + 1)

        for j in np.flatnonzero(fixed):
            reach = radius[j] + widen
            cx = cells(pos[j, 0] - reach, pos[j, 0] + reach, self.wx, self.ncx, self.domain.periodic_x)
            cy = cells(pos[j, 1] - reach, pos[j, 1] + reach, self.wy, self.ncy, self.domain.periodic_y)
            for a in cx:
                for b in cy:
                    per_cell[a * self.ncy + b].append(j)
        counts = np.array([len(c) for c in per_cell], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        items = np.array([j for c in per_cell for j in c], dtype=np.int32)
        return start, items

    # ------------------------------------------------------------------ grid
    @ti.func
    def cell_coords(self, p: tm.vec2) -> tm.ivec2:
        cx = ti.cast(ti.floor(p[0] * (1.0 / self.wx)), ti.i32)
        cy = ti.cast(ti.floor(p[1] * (1.0 / self.wy)), ti.i32)
        return tm.ivec2(ti.min(ti.max(cx, 0), self.ncx - 1), ti.min(ti.max(cy, 0), self.ncy - 1))

    @ti.func
    def clear_cells(self):
        for c in range(self.n_cells):
            self.cell_count[c] = 0

    @ti.func
    def bin_mobile(self):
        """Bin every mobile disc by its centre and remember where it was binned."""
        for k in range(self.props.mobile_count[None]):
            i = self.props.mobile_ids[k]
            cc = self.cell_coords(self.state.pos[i])
            c = cc[0] * self.ncy + cc[1]
            slot = ti.atomic_add(self.cell_count[c], 1)
            if slot < self.cell_capacity:
                self.cell_items[c, slot] = i
            else:
                ti.atomic_or(self.overflow[None], 1)
            self.pos_binned[i] = self.state.pos[i]

    @ti.func
    def note_moved(self, i: int):
        """Serial schedule: ask for re-binning once a disc has moved skin/2 since it was binned."""
        d = self.domain.min_image(self.state.pos[i] - self.pos_binned[i])
        if d.norm_sqr() > ti.static((0.5 * self.skin) ** 2):
            self.rebuild[None] = 1

    # ------------------------------------------------------------------ contacts
    @ti.func
    def old_history(self, i: int, pid: int):
        """(xi, found): the tangential history of the pair (i, pid), and whether the pair was in contact."""
        xi = 0.0
        found = 0
        for k in range(self.state.n_contacts[i]):
            if self.state.partner[i, k] == pid:
                xi = self.state.history[i, k]
                found = 1
        return xi, found

    @ti.func
    def point_velocities(self, p: int, lever_perp: tm.vec2, h: float):
        """Velocity of a point of disc p, u + Omega lever_perp (lever_perp = z x r), both as stored
        and synchronised with the positions: (u + h/2 a_prev) + (Omega + h/2 alpha_prev) lever_perp.

        The stored velocity is the one the last drift used (a half step behind the positions in
        the leapfrog reading); the synchronised one is a second-order estimate at the positions'
        time and feeds the dashpots.
        """
        st = self.state
        v = st.vel[p] + st.omega[p] * lever_perp
        omega_sync = st.omega[p] + 0.5 * h * st.alpha_prev[p]
        v_sync = (st.vel[p] + 0.5 * h * st.acc_prev[p]) + omega_sync * lever_perp
        return v, v_sync

    @ti.func
    def touch(self, i: int, pid: int, j: int, n: tm.vec2, delta: float, h: float, count: int):
        """One contact of disc i with partner id pid (disc j >= 0, or j = -1 for a wall); returns
        (force on i, torque on i, slot count + 1).

        The contact point lies at R_i - delta/2 from the centre of i and R_j - delta/2 from that of
        j. Velocities there are taken twice: as stored (for the tangential slip) and synchronised,
        v + h/2 a_prev (for the dashpots; :meth:`point_velocities`).
        """
        t = tm.vec2(-n[1], n[0])
        arm = self.props.radius[i] - 0.5 * delta
        v_i, v_i_sync = self.point_velocities(i, arm * t, h)
        v_j = tm.vec2(0.0)
        v_j_sync = tm.vec2(0.0)
        inv_m_j = 0.0
        if j >= 0:
            v_j, v_j_sync = self.point_velocities(j, -(self.props.radius[j] - 0.5 * delta) * t, h)
            inv_m_j = self.props.inv_mass[j]
        v_rel = v_i - v_j
        v_sync = v_i_sync - v_j_sync
        m_eff = 1.0 / (self.props.inv_mass[i] + inv_m_j)
        xi_old, found = self.old_history(i, pid)
        fn, ft, xi = self.law.force(delta, v_sync.dot(n), v_rel.dot(t), v_sync.dot(t), xi_old, m_eff, h, 1 - found)
        if count < self.max_contacts:
            self.new_partner[i, count] = pid
            self.new_history[i, count] = xi
        else:
            ti.atomic_or(self.overflow[None], 2)
        return -fn * n + ft * t, arm * ft, count + 1

    @ti.func
    def gather(self, i: int, gap: float, h: float, mode: ti.template()):
        """Visit every partner of mobile disc i.

        mode MODE_CONTACT: evaluate all contacts (walls, discs, fixed grains) and store the force,
        torque and new contact slots of i. MODE_RECORD: append the pairs (i, j) closer than
        r_i + r_j + gap to ``pair_list`` (each pair once, walls excluded).
        """
        x_i = self.state.pos[i]
        ri = self.props.radius[i]
        force = tm.vec2(0.0)
        torque = 0.0
        count = 0
        # Loops below are dynamic, not unrolled, so that touch() is inlined only three times
        # (compile time).
        if ti.static(mode == self.MODE_CONTACT and self.walls):
            for w in range(self.n_walls):
                pid, axis, plane, sign = 0, 0, 0.0, 0.0
                for q in ti.static(range(self.n_walls)):
                    if w == q:
                        pid, axis, plane, sign = self.walls[q][0], self.walls[q][1], self.walls[q][2], self.walls[q][3]
                delta = ri - sign * (plane - ti.select(axis == 0, x_i[0], x_i[1]))
                if delta > 0.0:
                    n = ti.select(axis == 0, tm.vec2(sign, 0.0), tm.vec2(0.0, sign))
                    f, tq, count = self.touch(i, pid, -1, n, delta, h, count)
                    force += f
                    torque += tq
        home = self.cell_coords(self.pos_binned[i])
        for a in range(self.stencil_x[1]):
            cx = home[0] + self.stencil_x[0] + a
            if ti.static(self.domain.periodic_x):
                cx = (cx + self.ncx) % self.ncx
            for b in range(self.stencil_y[1]):
                cy = home[1] + self.stencil_y[0] + b
                if ti.static(self.domain.periodic_y):
                    cy = (cy + self.ncy) % self.ncy
                if 0 <= cx < self.ncx and 0 <= cy < self.ncy:
                    c = cx * self.ncy + cy
                    for k in range(ti.min(self.cell_count[c], self.cell_capacity)):
                        j = self.cell_items[c, k]
                        if j != i:
                            f, tq, count = self.visit(i, j, x_i, ri, gap, h, count, i < j, mode)
                            force += f
                            torque += tq
        c_home = home[0] * self.ncy + home[1]
        for k in range(self.fixed_start[c_home], self.fixed_start[c_home + 1]):
            f, tq, count = self.visit(i, self.fixed_items[k], x_i, ri, gap, h, count, True, mode)
            force += f
            torque += tq
        if ti.static(mode == self.MODE_CONTACT):
            self.state.f_contact[i] = force
            self.state.t_contact[i] = torque
            kept = ti.min(count, self.max_contacts)
            for k in range(kept):
                self.state.partner[i, k] = self.new_partner[i, k]
                self.state.history[i, k] = self.new_history[i, k]
            self.state.n_contacts[i] = kept

    @ti.func
    def visit(self, i: int, j: int, x_i: tm.vec2, ri: float, gap: float, h: float, count: int, listed: bool,
              mode: ti.template()):
        """One partner disc j (mobile or fixed) of mobile disc i.

        MODE_CONTACT: the contact force and torque on i if they overlap (zero otherwise) and the
        updated slot count. MODE_RECORD: the pair (min, max) is appended when closer than
        r_i + r_j + gap and ``listed`` (so that each pair of mobile discs is listed once).
        """
        d = self.domain.min_image(self.state.pos[j] - x_i)
        dist2 = d.norm_sqr()
        reach = ri + self.props.radius[j]
        f = tm.vec2(0.0)
        tq = 0.0
        if ti.static(mode == self.MODE_CONTACT):
            if dist2 < reach * reach:
                dist = ti.sqrt(dist2)
                f, tq, count = self.touch(i, j, j, d / dist, reach - dist, h, count)
        elif listed and dist2 < (reach + gap) * (reach + gap):
            self.record(ti.min(i, j), ti.max(i, j))
        return f, tq, count

    @ti.func
    def record(self, i: int, j: int):
        slot = ti.atomic_add(self.pair_count[None], 1)
        if slot < self.pair_capacity:
            self.pair_list[slot] = tm.ivec2(i, j)

    @ti.func
    def contact_forces(self, i: int, h: float):
        """Contact force and torque on mobile disc i over a sub-step of length h."""
        self.gather(i, 0.0, h, self.MODE_CONTACT)

    # ------------------------------------------------------------------ pair export
    @ti.kernel
    def _find_pairs(self, gap: float):
        self.clear_cells()
        self.bin_mobile()
        self.pair_count[None] = 0
        for k in range(self.props.mobile_count[None]):
            self.gather(self.props.mobile_ids[k], gap, 0.0, self.MODE_RECORD)

    def pairs_grid(self, gap: float = 0.0) -> set[tuple[int, int]]:
        """Pairs (i < j, not both fixed) closer than r_i + r_j + gap, found with the cell grid.

        Re-bins the grid at the current positions (as the next sub-step would). gap <= skin.
        """
        if gap > self.skin + 1e-12:
            raise ConfigError(
                f"pairs_grid gap={gap} exceeds the grid skin={self.skin}; use a larger ContactParams.skin"
            )
        if self.props.n_mobile == 0:
            return set()
        self._find_pairs(gap)
        count = int(self.pair_count[None])
        if count > self.pair_capacity:
            raise RuntimeError(
                f"pairs_grid found {count} pairs, more than the capacity {self.pair_capacity}; use a smaller gap"
            )
        pairs = self.pair_list.to_numpy()[:count]
        return {(int(a), int(b)) for a, b in pairs}

    def pairs_all(self, gap: float = 0.0) -> set[tuple[int, int]]:
        """The same pair set by brute force in NumPy (:func:`all_pairs`), from the current positions."""
        n = self.props.n
        pos = self.state.pos.to_numpy().astype(np.float64)[:n]
        i, j, _ = all_pairs(pos[:, 0], pos[:, 1], 0.5 * self.props.diameter_np, self.props.fixed_np, self.domain, gap)
        return {(int(a), int(b)) for a, b in zip(i, j)}

    def contacts(self) -> set[tuple[int, int]]:
        """The contacts held in the slots after the last sub-step, as (disc, partner) pairs;
        partner < 0 is a wall (:data:`WALL_IDS`)."""
        counts = self.state.n_contacts.to_numpy()
        partner = self.state.partner.to_numpy()
        return {(int(i), int(partner[i, k])) for i in range(len(counts)) for k in range(counts[i])}
