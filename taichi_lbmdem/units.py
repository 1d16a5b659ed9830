"""Physical and lattice units (lattice: dx = dt = 1, fluid density 1, c_s^2 = 1/3).

A :class:`UnitConverter` holds what one lattice unit of length, time and density stands for:
the node spacing dx [m], the time step dt [s] and the fluid density rho [kg/m^3]. Every other
quantity's lattice unit follows from its dimensions, dx^a dt^b rho^c (:class:`Quantity`); in 2D
masses and forces are per unit depth (a disc is a cylinder of unit length along z):

=====================  ============  ============  =========================================
quantity               SI unit       lattice unit  note
=====================  ============  ============  =========================================
length                 m             dx
time                   s             dt
velocity               m/s           dx/dt
acceleration           m/s^2         dx/dt^2
pressure               Pa            rho dx^2/dt^2  differences (or gauge pressures): the
                                                    lattice's p = rho_lu / 3 is an equation of
                                                    state, not the absolute pressure
force (per depth)      N/m           rho dx^3/dt^2
density                kg/m^3        rho            a particle's lattice density is rho_s / rho
kinematic viscosity    m^2/s         dx^2/dt        nu_lu = (tau - 1/2)/3
dynamic viscosity      Pa s          rho dx^2/dt
mass (per depth)       kg/m          rho dx^2
=====================  ============  ============  =========================================

Construction: ``UnitConverter(dx, dt, rho)``, or :meth:`UnitConverter.from_viscosity` (dx, the
physical kinematic viscosity nu and the lattice tau: dt = nu_lu dx^2 / nu). Dimensionless
groups (Re, Ga, St, Ma) are the same in either system (taichi_lbmdem/scaling.py computes them).

Scenes with a physical system (README, "Physical units"): their Params carry ``dx_m``,
``fluid_viscosity_m2_s`` or ``time_step_s``, and ``fluid_density_kg_m3`` (read by
:func:`physical_system`), and SI alternatives of lattice parameters (a table of
:class:`SIParameter`, converted by :func:`lattice_params`, recorded by :func:`record`).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Collection, Mapping

from .errors import ConfigError

CS = 1.0 / math.sqrt(3.0)


def viscosity_from_tau(tau: float) -> float:
    """nu = (tau - 1/2) / 3 (BGK, docs/method.md section 1)."""
    return (tau - 0.5) / 3.0


def mach(u_lattice: float) -> float:
    """Ma = |u| / c_s with c_s = 1/sqrt(3)."""
    return abs(u_lattice) / CS


class Quantity(enum.Enum):
    """A physical quantity by its dimensions: exponents of dx, dt and rho in its lattice unit,
    and its SI unit."""

    LENGTH = ("length", 1, 0, 0, "m")
    TIME = ("time", 0, 1, 0, "s")
    VELOCITY = ("velocity", 1, -1, 0, "m/s")
    ACCELERATION = ("acceleration", 1, -2, 0, "m/s^2")
    PRESSURE = ("pressure", 2, -2, 1, "Pa")
    FORCE = ("force", 3, -2, 1, "N/m")  # per unit depth
    DENSITY = ("density", 0, 0, 1, "kg/m^3")
    KINEMATIC_VISCOSITY = ("kinematic_viscosity", 2, -1, 0, "m^2/s")
    DYNAMIC_VISCOSITY = ("dynamic_viscosity", 2, -1, 1, "Pa s")
    MASS = ("mass", 2, 0, 1, "kg/m")  # per unit depth

    def __init__(self, label: str, length: int, time: int, density: int, unit: str):
        self.label, self.unit = label, unit
        self.exponents = (length, time, density)


def _quantity(quantity: Quantity | str) -> Quantity:
    if isinstance(quantity, Quantity):
        return quantity
    for q in Quantity:
        if q.label == quantity:
            return q
    raise ConfigError(f"quantity {quantity!r} is unknown; use one of: {', '.join(q.label for q in Quantity)}")


def _positive(name: str, value: float, unit: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{name}={value} must be a positive number [{unit}]")
    return value


@dataclasses.dataclass(frozen=True)
class UnitConverter:
    """What one lattice unit stands for. dx: node spacing [m]; dt: time step [s]; rho: the fluid
    density [kg/m^3], the lattice's reference density 1."""

    dx: float
    dt: float
    rho: float = 1000.0

    def __post_init__(self):
        for name, unit in (("dx", "m"), ("dt", "s"), ("rho", "kg/m^3")):
            object.__setattr__(self, name, _positive(name, getattr(self, name), unit))

    @classmethod
    def from_viscosity(cls, dx: float, nu: float, tau: float, rho: float = 1000.0) -> UnitConverter:
        """The time step at which a fluid of kinematic viscosity ``nu`` [m^2/s] runs at the lattice
        relaxation time ``tau`` on a lattice of spacing ``dx`` [m]: dt = nu_lu dx^2 / nu with
        nu_lu = (tau - 1/2)/3."""
        nu = _positive("nu", nu, "m^2/s")
        if not (math.isfinite(tau) and tau > 0.5):
            raise ConfigError(f"tau={tau} must exceed 1/2 (nu = (tau - 1/2)/3 > 0)")
        return cls(dx=dx, dt=viscosity_from_tau(tau) * _positive("dx", dx, "m") ** 2 / nu, rho=rho)

    def unit(self, quantity: Quantity | str) -> float:
        """The SI value of one lattice unit of ``quantity``: dx^a dt^b rho^c."""
        a, b, c = _quantity(quantity).exponents
        return self.dx**a * self.dt**b * self.rho**c

    def to_lattice(self, quantity: Quantity | str, value: float) -> float:
        """``value`` in SI units (Quantity.unit) as lattice units."""
        return value / self.unit(quantity)

    def to_physical(self, quantity: Quantity | str, value: float) -> float:
        """``value`` in lattice units as SI units (Quantity.unit)."""
        return value * self.unit(quantity)

    def viscosity(self, tau: float) -> float:
        """The physical kinematic viscosity [m^2/s] of a fluid run at ``tau``."""
        return self.to_physical(Quantity.KINEMATIC_VISCOSITY, viscosity_from_tau(tau))

    def refined(self, scale: float) -> UnitConverter:
        """The same physical system on a lattice with ``scale`` times the nodes per length, under
        the diffusive scaling of taichi_lbmdem/scaling.py (tau fixed): dx / s, dt / s^2."""
        return UnitConverter(dx=self.dx / scale, dt=self.dt / scale**2, rho=self.rho)

    def as_dict(self) -> dict:
        """For the run directory: dx [m], dt [s], rho [kg/m^3] and ``lattice_unit``, the SI value
        and unit of one lattice unit of every :class:`Quantity`."""
        return {"dx": self.dx, "dt": self.dt, "rho": self.rho,
                "lattice_unit": {q.label: {"si": self.unit(q), "unit": q.unit} for q in Quantity}}


# -- physical systems of scenes ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SIParameter:
    """A scene parameter that may be given in SI units instead of lattice units.

    lattice: the Params field it replaces (a lattice value at scale 1); quantity: its
    :class:`Quantity`; unit: the unit of the SI field, ``factor`` that unit in SI base units
    (1e-6 for micrometres, 1 for m/s^2)."""

    lattice: str
    quantity: Quantity
    unit: str
    factor: float = 1.0


def physical_system(p) -> UnitConverter | None:
    """The converter a scene's Params declare at scale 1, or None (lattice units only) where
    ``p.dx_m`` is None. Fields read: dx_m [m], exactly one of fluid_viscosity_m2_s [m^2/s] (dt
    from ``p.tau``) and time_step_s [s], fluid_density_kg_m3 [kg/m^3]; None: not given."""
    dx, nu, dt = p.dx_m, p.fluid_viscosity_m2_s, p.time_step_s
    for name, value in (("dx_m", dx), ("fluid_viscosity_m2_s", nu), ("time_step_s", dt)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ConfigError(f"{name}={value} must be > 0 (or none: not given); use e.g. --set {name}=1e-5")
    if dx is None:
        for name, value in (("fluid_viscosity_m2_s", nu), ("time_step_s", dt)):
            if value is not None:
                raise ConfigError(f"{name}={value} needs the node spacing: add --set dx_m=... [m]")
        return None
    if nu is not None and dt is not None:
        raise ConfigError(f"fluid_viscosity_m2_s={nu} and time_step_s={dt} both set the time step (with tau); "
                          "give one of them")
    if nu is None and dt is None:
        raise ConfigError(f"dx_m={dx} needs the time scale: add --set fluid_viscosity_m2_s=... [m^2/s] "
                          "(dt from tau) or --set time_step_s=... [s]")
    rho = _positive("fluid_density_kg_m3", p.fluid_density_kg_m3, "kg/m^3")
    if nu is not None:
        return UnitConverter.from_viscosity(dx, nu, p.tau, rho)
    return UnitConverter(dx=dx, dt=dt, rho=rho)


def check_si_fields(p, table: Mapping[str, SIParameter], given: Collection[str] = ()) -> None:
    """ConfigError (one line, naming both) where an SI field of ``table`` is set (not None) and so
    is its lattice field: named in ``given`` (the keys a user gave) or differing from its default."""
    defaults = {f.name: f.default for f in dataclasses.fields(p)}
    for name, si in table.items():
        value, lattice = getattr(p, name), getattr(p, si.lattice)
        if value is not None and (si.lattice in given or lattice != defaults[si.lattice]):
            raise ConfigError(f"{si.lattice}={lattice} [lattice units] and {name}={value} [{si.unit}] both set "
                              f"the {si.lattice}; give one of them (--set {name}=... or {si.lattice}=...)")


def lattice_params(p, table: Mapping[str, SIParameter]):
    """``p`` with every SI field of ``table`` that is set (not None) converted, at scale 1, into
    its lattice field, and reset to None: the lattice Params the scene runs (itself where none is
    set). Refused (ConfigError) where a lattice field is given too (:func:`check_si_fields`) or
    an SI field is given without a physical system."""
    check_si_fields(p, table)
    system = physical_system(p)
    changes = {}
    for name, si in table.items():
        value = getattr(p, name)
        if value is None:
            continue
        if system is None:
            raise ConfigError(f"{name}={value} [{si.unit}] needs the physical system: add --set dx_m=... [m] "
                              "and fluid_viscosity_m2_s=... [m^2/s] (or time_step_s=... [s])")
        changes[si.lattice] = system.to_lattice(si.quantity, value * si.factor)
        changes[name] = None
    return dataclasses.replace(p, **changes) if changes else p


def record(system: UnitConverter, tau: float, table: Mapping[str, SIParameter], lattice: Mapping[str, float]) -> dict:
    """params.json's ``units`` block of a run on ``system`` (the converter at the run's scale):
    :meth:`UnitConverter.as_dict`, the fluid's kinematic viscosity ``nu`` [m^2/s] at ``tau``,
    and under ``parameters`` each SI-capable parameter's value as run (``lattice``, at the run's
    scale, from ``lattice`` keyed by the lattice field) beside its SI value in the SI field's
    unit (``si``, ``unit``, ``si_field``)."""
    parameters = {}
    for name, si in table.items():
        value = lattice[si.lattice]
        parameters[si.lattice] = {"lattice": value, "si": system.to_physical(si.quantity, value) / si.factor,
                                  "unit": si.unit, "si_field": name}
    return {**system.as_dict(), "nu": system.viscosity(tau), "tau": tau, "parameters": parameters}
