"""Fluid-particle coupling: moving Inamuro walls on disc surfaces, surface-stress forces.

Per coupled step (METHOD.md section 7):

1. :meth:`Coupling.reconstruct`: node types from the current discs, over each mobile disc's
   bounding box only. A node with |x - x_p| <= R_p is inside; the inside nodes with a fluid
   8-neighbour are BOUNDARY (wall) nodes, the rest SOLID. Fixed grains are part of the static
   geometry, classified once by :class:`~taichi_lbmdem.fluid.FluidModel`.
2. The fluid step, with the particle's BOUNDARY nodes closed by the Inamuro condition at the
   local rigid velocity u_sl = u_p + Omega x (x - x_p) (METHOD.md eq. 8).
3. The force scheme, :class:`SurfaceStress` (Inamuro, Maeba & Ogino 2000): force and torque on
   each mobile disc (and on fixed grains whose drag a scene asks for).

Refill rule. Moving discs cover and uncover nodes only through the wall layer: a fluid node
that a disc reaches becomes a wall node first (it keeps its populations and mass, and its
unknown directions are closed at u_sl), and a wall node left behind becomes fluid with the
populations it already carries, which are consistent with the wall velocity there. No node
jumps from SOLID to FLUID while the disc moves less than one node per step, which the Mach
guard ensures (|u| < 0.3). A node passing from SOLID to BOUNDARY (uncovered at the disc's
rear) carries the solid interior's empty state, stored as zero deviations (the rest state);
:meth:`Coupling.refill` replaces that by the equilibrium at rho = 1 and the local wall velocity
u_sl before the fluid step, because its neighbours pull from it in that step: rest populations
there would feed zero momentum into the fluid behind every moving disc (measured: a disc carried
by a uniform stream then ran 0.2-0.8 % ahead of it; with the refill it moves with the stream to
round-off). Mass is lost or gained only where wall nodes turn SOLID or the reverse; the drift this
leaves is measured in the tests.
"""

import dataclasses
import enum
import math

import numpy as np
import taichi as ti
import taichi.math as tm

from . import runtime
from .boundary import NodeType
from .errors import ConfigError
from .equilibrium import equilibrium_deviation
from .lattice import CX, CY, Q

# A disc covers the nodes within R + 1/2 of its centre. Its wall nodes, the outer layer of those,
# then lie between about R - 1/2 and R + 1/2, centred on the true surface; with the nodes
# within R alone the no-slip surface sits about half a node inside the disc (measured: the
# settling speed of a confined disc 16% above Faxen's at R = 5, against 3% with the offset).
WALL_LAYER_OFFSET = 0.5


class CouplingKind(str, enum.Enum):
    SURFACE_STRESS = "surface_stress"


@dataclasses.dataclass
class SurfaceStressConfig:
    """Inamuro, Maeba & Ogino (2000) surface-stress integration (METHOD.md section 4).

    points: quadrature points N on the circle (the paper: 400).
    offset: delta, the circle's distance outside the disc surface [lattice units]. The
    bilinear stencil of a point reaches up to about 1.4 nodes inward, and the disc's SOLID
    interior (which carries no fluid) lies below about R - 0.5 (the wall layer spans about
    R - 0.9 .. R + 0.5, see WALL_LAYER_OFFSET), so delta >= 1 keeps the stencil on fluid and wall
    nodes.
    """

    points: int = 400
    offset: float = 1.0

    def validate(self) -> None:
        if self.points < 8:
            raise ConfigError(f"stress_points={self.points} is too few; use at least 8 (the paper uses 400)")
        if not self.offset >= 1.0:
            raise ConfigError(f"stress offset={self.offset} must be >= 1 lattice unit so that the stencil stays out of the disc")


@ti.data_oriented
class IndexList:
    """A list of disc indices in a Taichi field, with room for ``spare`` more appended between
    steps; kernels loop over ``range(count[None])``."""

    def __init__(self, ids, spare: int = 0):
        ids = np.asarray(ids, dtype=np.int32)
        self.ids = ti.field(ti.i32, shape=max(len(ids) + spare, 1))
        self.count = ti.field(ti.i32, shape=())
        padded = np.zeros(self.ids.shape[0], np.int32)
        padded[: len(ids)] = ids
        self.ids.from_numpy(padded)
        self.count[None] = len(ids)
        self.size = len(ids)

    def append(self, i: int) -> None:
        if self.size >= self.ids.shape[0]:
            raise ConfigError("no spare slot left in the coupling's disc lists")
        self.ids[self.size] = i
        self.size += 1
        self.count[None] = self.size


@ti.func
def minimum_image(dx: float, period: float, periodic: ti.template()) -> float:
    if ti.static(periodic):
        dx -= period * ti.round(dx / period)
    return dx


@ti.data_oriented
class Coupling:
    """Mobile discs as moving walls in the fluid, and the hydrodynamic forces on them."""

    def __init__(self, fluid, particles, mobile: np.ndarray, measured: np.ndarray, stress: SurfaceStressConfig):
        """mobile: indices of the discs that move (reconstructed each step); measured: indices of
        the discs whose hydrodynamic force is integrated (the mobile ones, plus fixed grains where
        a scene asks for their drag)."""
        self.fluid = fluid
        self.particles = particles
        spare = particles.capacity - particles.n  # discs added later are mobile and measured
        self.mobile = IndexList(mobile, spare)
        self.measured = IndexList(measured, spare)
        radii = particles.radius.to_numpy()[mobile] if len(mobile) else np.zeros(1)
        # half-widths of the box of a disc's nodes (its covered radius) and of the box they can
        # have occupied at the last step (plus one node of motion: the Mach guard keeps |u| < 1)
        self.half_cover = int(math.ceil(float(radii.max()) + WALL_LAYER_OFFSET))
        self.half_box = self.half_cover + 1
        self.nx, self.ny = fluid.nx, fluid.ny
        self.periodic_x, self.periodic_y = fluid.periodic_x, fluid.periodic_y
        self.static_type = ti.field(ti.u8, shape=(self.nx, self.ny))
        self.static_owner = ti.field(ti.i32, shape=(self.nx, self.ny))
        self.static_type.from_numpy(fluid.static_types)
        self.static_owner.from_numpy(fluid.static_owner)
        # Per-disc loops are short: on a CPU one thread avoids a thread-pool barrier per loop
        # (the same rule as the DEM's schedule); on a GPU they run in parallel.
        self.serial = particles.serial
        self.forces = make_force_scheme(self, stress)
        # The serial DEM advance runs as the coupled kernel's last loop: one launch per step
        # (a launch costs as much as the DEM itself on a CPU).
        self.fused_dem = particles.serial and particles.n_mobile > 0

    # ---------------------------------------------------------------- box geometry
    @ti.func
    def box_node(self, p: int, a: int, b: int, half: ti.template()):
        """Node (a, b) of a box of half-width ``half`` around disc p, wrapped across periodic
        faces; valid=False if outside."""
        centre = self.particles.pos[p]
        x = int(ti.floor(centre[0])) - half + a
        y = int(ti.floor(centre[1])) - half + b
        valid = True
        if ti.static(self.periodic_x):
            x = x % self.nx
        else:
            valid = valid and 0 < x < self.nx - 1  # wall faces own the edge rows
        if ti.static(self.periodic_y):
            y = y % self.ny
        else:
            valid = valid and 0 < y < self.ny - 1
        return x, y, valid

    @ti.func
    def offset_from(self, p: int, x: float, y: float) -> tm.vec2:
        centre = self.particles.pos[p]
        return tm.vec2(minimum_image(x - centre[0], self.nx, self.periodic_x),
                       minimum_image(y - centre[1], self.ny, self.periodic_y))

    # ---------------------------------------------------------------- reconstruction
    @ti.func
    def forget(self, x: int, y: int):
        """Back to the static geometry's node type and owner."""
        self.fluid.node_type[x, y] = self.static_type[x, y]
        self.fluid.owner[x, y] = self.static_owner[x, y]

    @ti.func
    def cover_if_inside(self, p: int, x: int, y: int):
        """Mark node (x, y) SOLID of disc p if it lies within R_p + 1/2 (and is not static solid)."""
        if self.static_type[x, y] == NodeType.FLUID:
            r = self.offset_from(p, x, y)
            if r.dot(r) <= (self.particles.radius[p] + WALL_LAYER_OFFSET) ** 2:
                self.fluid.node_type[x, y] = ti.cast(NodeType.SOLID, ti.u8)
                self.fluid.owner[x, y] = p

    @ti.func
    def reconstruct(self):
        """Node types around every mobile disc from its current position."""
        box, cover = ti.static(2 * self.half_box + 1, 2 * self.half_cover + 1)
        if ti.static(self.serial):
            # one thread, discs in turn: each forgets its own last nodes and covers its new ones
            # in one pass (a node another disc covered this step keeps that disc as its owner)
            ti.loop_config(serialize=True)
            for m, a, b in ti.ndrange(self.mobile.count[None], box, box):
                p = self.mobile.ids[m]
                x, y, valid = self.box_node(p, a, b, self.half_box)
                if valid:
                    if self.fluid.owner[x, y] == p:
                        self.forget(x, y)
                    self.cover_if_inside(p, x, y)
        else:  # in parallel: every disc forgets its last step's box, then every disc covers
            for m, a, b in ti.ndrange(self.mobile.count[None], box, box):
                x, y, valid = self.box_node(self.mobile.ids[m], a, b, self.half_box)
                if valid:
                    self.forget(x, y)
            for m, a, b in ti.ndrange(self.mobile.count[None], cover, cover):
                p = self.mobile.ids[m]
                x, y, valid = self.box_node(p, a, b, self.half_cover)
                if valid:
                    self.cover_if_inside(p, x, y)
        self.fluid.n_surface[None] = 0
        ti.loop_config(serialize=self.serial)
        for m, a, b in ti.ndrange(self.mobile.count[None], cover, cover):  # the surface layer, listed
            p = self.mobile.ids[m]
            x, y, valid = self.box_node(p, a, b, self.half_cover)
            if valid and self.fluid.owner[x, y] == p and self.fluid.node_type[x, y] == NodeType.SOLID:
                exposed = False
                for i in ti.static(range(1, Q)):
                    nx_, ny_ = self.wrap(x + CX[i], y + CY[i])
                    if self.fluid.node_type[nx_, ny_] == NodeType.FLUID:
                        exposed = True
                if exposed:
                    self.fluid.node_type[x, y] = ti.cast(NodeType.BOUNDARY, ti.u8)
                    slot = ti.atomic_add(self.fluid.n_surface[None], 1)
                    if slot < self.fluid.surface_capacity:
                        self.fluid.surface_nodes[slot] = ti.Vector([x, y])

    @ti.func
    def wrap(self, x: int, y: int):
        if ti.static(self.periodic_x):
            x = (x + self.nx) % self.nx
        if ti.static(self.periodic_y):
            y = (y + self.ny) % self.ny
        return x, y

    # ---------------------------------------------------------------- the coupled step
    @ti.kernel
    def _fluid_step(self, f: ti.template(), parity: int, drho: ti.template(), vel: ti.template(), pi: ti.template()):
        self.reconstruct()  # 1. node types from the discs' positions, and their wall-node list
        self.fluid.n_surface[None] = ti.min(self.fluid.n_surface[None], self.fluid.surface_capacity)
        self.refill(f, parity)  # wall nodes the discs uncovered: equilibrium at u_sl
        self.forces.request_moments(1)  # the moments the force scheme reads, recorded by 2.
        self.fluid.fluid_stages(f, parity, drho, vel, pi)  # 2. LBM, discs' wall nodes at u_sl
        self.forces.apply(drho, vel, pi)  # 3. hydrodynamic force and torque
        self.forces.request_moments(0)
        if ti.static(self.fused_dem):  # 4.-5. contacts, gravity and buoyancy, Newton-Euler
            substeps = ti.static(self.particles.n_substeps)
            self.particles.dem_stage(substeps, ti.static(1.0 / substeps))

    @ti.func
    def refill(self, f: ti.template(), parity: int):
        """Wall nodes that were SOLID at the last step (their stored deviations are all zero: a
        solid carries no fluid) get the equilibrium at rho = 1 and the local wall velocity.
        A fluid node exactly at rest that turns into a wall node looks the same and gets the
        same treatment, which is also consistent with the wall it now belongs to."""
        ti.loop_config(serialize=self.serial)  # a few hundred nodes: cheaper than a thread barrier
        for k in range(self.fluid.n_surface[None]):
            node = self.fluid.surface_nodes[k]
            x, y = node[0], node[1]
            empty = True
            for i in ti.static(range(Q)):
                if self.fluid.get(f, parity, i, x, y) != 0.0:
                    empty = False
            if empty:
                g = equilibrium_deviation(0.0, self.particles.velocity_at(self.fluid.owner[x, y], tm.vec2(x, y)))
                for i in ti.static(range(Q)):
                    self.fluid.put(f, parity, i, x, y, g[i])

    # one launcher per stage, for timing (benchmarks/coupled_stages.py); step() fuses them
    @ti.kernel
    def reconstruct_stage(self):
        self.reconstruct()

    @ti.kernel
    def stress_stage(self, drho: ti.template(), vel: ti.template(), pi: ti.template()):
        self.forces.apply(drho, vel, pi)

    @ti.kernel
    def request_moments_stage(self, value: ti.u8):
        self.forces.request_moments(value)

    def track(self, i: int) -> None:
        """Disc i was added to the particles (a mobile copy): move it and measure its force."""
        self.mobile.append(i)
        self.measured.append(i)

    def step(self, state) -> None:
        """One coupled step: fluid with moving walls, stress integration, then DEM (sub-cycled)."""
        self._fluid_step(state.f, state.parity, state.drho, state.velocity, state.pi)
        state.swap()
        state.steps_done += 1
        self.particles.advance(ran_in_kernel=self.fused_dem)


@ti.data_oriented
class SurfaceStress:
    """Fluid force and torque by surface-stress integration (Inamuro, Maeba & Ogino 2000).

    The force scheme's interface, which other schemes (momentum exchange, partially saturated
    cells) will share: built from the coupling and a config, a ``ti.func request_moments(value)``
    that marks (1) or unmarks (0) the lattice blocks whose pre-collision moments it reads, and a
    ``ti.func apply(drho, vel, pi)`` that writes ``particles.f_hydro`` and ``t_hydro`` of the
    measured discs from those recorded moments.

    The stress with any collision operator: a moment relaxed at rate s leaves the viscous stress
    -(1 - s/2) times its pre-collision non-equilibrium part (Chapman-Enskog: the post-collision
    part is (1 - s) of it, and the stress is the average over the step). So
    sigma = -p I - (1 - s_nu/2) dev(Pi^neq) - (1 - s_b/2) tr(Pi^neq) I / 2, Pi^neq = Pi - p I - rho u u,
    with s_nu = collision.shear_rate = 1/tau for every operator and s_b = collision.bulk_rate:
    for BGK and TRT (whose even part carries all of Pi) it is the paper's eq. (5); MRT relaxes the
    trace at s_e, which adds -((s_nu - s_e)/2) tr(Pi^neq)/2 n to the traction.
    """

    kind = CouplingKind.SURFACE_STRESS

    def __init__(self, geometry, config: SurfaceStressConfig):
        config.validate()
        self.geometry = geometry
        self.config = config
        self.particles = geometry.particles
        self.nx, self.ny = geometry.nx, geometry.ny
        self.measured = geometry.measured
        self.serial = geometry.serial
        # Eq. (5) with the operator's rates (collision.py): the deviatoric stress relaxes at
        # shear_rate = 1/tau for every operator, its trace at bulk_rate (s_e for MRT)
        collision = geometry.fluid.collision
        self.omega_visc = 1.0 - 0.5 * collision.shear_rate  # (tau - 1/2)/tau in eq. (5)
        self.inv_2tau = 0.5 * collision.shear_rate
        self.bulk_excess = 0.5 * (collision.shear_rate - collision.bulk_rate)  # (1 - s_e/2) - (1 - s_nu/2)
        # unit normals of the quadrature points, midpoint rule: theta_k = 2 pi (k + 1/2) / N
        theta = 2.0 * np.pi * (np.arange(config.points) + 0.5) / config.points
        self.normals = ti.Vector.field(2, float, shape=config.points)
        self.normals.from_numpy(np.stack([np.cos(theta), np.sin(theta)], axis=1).astype(runtime.numpy_float()))
        measured_radii = geometry.particles.radius.to_numpy()[geometry.measured.ids.to_numpy()[: self.measured.size]]
        # the bilinear stencils of the circle R + delta lie within floor(centre) -+ stencil_half_width
        self.stencil_half_width = int(math.ceil(float(measured_radii.max(initial=0.0)) + config.offset)) + 1
        self.lanes = geometry.fluid.lanes

    @ti.func
    def request_moments(self, value: ti.u8):
        """Mark the lane blocks of every measured disc's stencil box: one node per lane-length
        step along y (and the box's last row) reaches every block the box overlaps."""
        half = ti.static(self.stencil_half_width)
        rows = ti.static((2 * half + self.lanes - 1) // self.lanes + 1)
        ti.loop_config(serialize=self.serial)
        for m, a, k in ti.ndrange(self.measured.count[None], 2 * half + 1, rows):
            centre = self.particles.pos[self.measured.ids[m]]
            x = int(ti.floor(centre[0])) - half + a
            y = int(ti.floor(centre[1])) - half + ti.min(k * self.lanes, 2 * half)
            self.geometry.fluid.request_moments(x, y, value)

    @ti.func
    def sample(self, drho: ti.template(), vel: ti.template(), pi: ti.template(), point: tm.vec2):
        """Bilinear interpolation of rho, rho u and Pi (linear in f_i, so the same as interpolating f_i)."""
        x0 = int(ti.floor(point[0]))
        y0 = int(ti.floor(point[1]))
        tx = point[0] - x0
        ty = point[1] - y0
        rho = 0.0
        j = tm.vec2(0.0)
        p2 = tm.vec3(0.0)
        for corner in ti.static(range(4)):
            ox, oy = corner % 2, corner // 2
            w = (tx if ox else 1.0 - tx) * (ty if oy else 1.0 - ty)
            x, y = self.geometry.wrap(x0 + ox, y0 + oy)
            x = ti.min(ti.max(x, 0), self.nx - 1)
            y = ti.min(ti.max(y, 0), self.ny - 1)
            r = 1.0 + drho[x, y]
            rho += w * r
            j += w * r * vel[x, y]
            p2 += w * pi[x, y]
        return rho, j, p2

    @ti.func
    def apply(self, drho: ti.template(), vel: ti.template(), pi: ti.template()):
        """F = sum_k {sigma.n - rho u [(u - u_p).n]} dS and its moment T (METHOD.md eqs. 5-7)."""
        n_points = ti.static(self.config.points)
        ti.loop_config(serialize=self.serial)
        for m in range(self.measured.count[None]):
            p = self.measured.ids[m]
            radius = self.particles.radius[p] + ti.static(self.config.offset)
            centre = self.particles.pos[p]
            u_p = self.particles.vel[p]
            d_s = 2.0 * math.pi * radius / n_points
            force = tm.vec2(0.0)
            torque = 0.0
            for k in range(n_points):
                n = self.normals[k]
                rho, j, p2 = self.sample(drho, vel, pi, centre + radius * n)
                u = j / rho
                # S = sum_i f_i (c_i - u)(c_i - u) = Pi - rho u u
                sxx = p2[0] - rho * u[0] * u[0]
                sxy = p2[1] - rho * u[0] * u[1]
                syy = p2[2] - rho * u[1] * u[1]
                pressure = rho / 3.0
                a = ti.static(self.inv_2tau)
                c = ti.static(self.omega_visc)
                sigma_n = tm.vec2(-(a * pressure + c * sxx) * n[0] - c * sxy * n[1],
                                  -c * sxy * n[0] - (a * pressure + c * syy) * n[1])
                if ti.static(self.bulk_excess != 0.0):  # the trace of Pi^neq = S - p I at its own rate
                    sigma_n -= ti.static(self.bulk_excess) * 0.5 * (sxx + syy - 2.0 * pressure) * n
                traction = sigma_n - rho * u * (u - u_p).dot(n)
                force += traction * d_s
                torque += radius * (n[0] * traction[1] - n[1] * traction[0]) * d_s
            self.particles.f_hydro[p] = force
            self.particles.t_hydro[p] = torque


def make_force_scheme(geometry, config):
    """The force scheme for a config; each scheme's config class names its kind."""
    if isinstance(config, SurfaceStressConfig):
        return SurfaceStress(geometry, config)
    raise ConfigError(f"unknown fluid-force scheme config {config!r}; use SurfaceStressConfig")
