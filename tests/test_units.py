"""Physical units (taichi_lbmdem/units.py; README, "Physical units"): the converter's round trips
and known values, scenes given SI parameters against the same scenes given the lattice values,
the refusals, and the run directory's units block and dimensionless groups. Scenes are built,
not stepped, except for one 50-step sediment run."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from taichi_lbmdem import scaling
from taichi_lbmdem.cli import main
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.loader import apply_overrides, build_scene, load_scene_module
from taichi_lbmdem.units import Quantity, UnitConverter, viscosity_from_tau

from .conftest import FP

ROOT = Path(__file__).resolve().parents[1]

#: water at 20 C (nu = 1.0e-6 m^2/s, rho = 998 kg/m^3) on a 10-micrometre lattice
WATER = ("dx_m=1e-5", "fluid_viscosity_m2_s=1e-6", "fluid_density_kg_m3=998")


def scene_path(name: str) -> str:
    return str(ROOT / "scenes" / f"{name}.py")


def build(name: str, *settings: str):
    return build_scene(scene_path(name), list(settings))[0]


def settings(*pairs: str) -> list[str]:
    """key=value pairs as the command line's --set options."""
    return [item for pair in pairs for item in ("--set", pair)]


CONVERTERS = [UnitConverter(dx=1e-5, dt=3e-6, rho=998.0), UnitConverter(dx=2.5e-3, dt=0.7, rho=1.2),
              UnitConverter.from_viscosity(dx=4e-6, nu=1.5e-5, tau=0.65, rho=1.2)]


@pytest.mark.parametrize("quantity", list(Quantity), ids=[q.label for q in Quantity])
def test_round_trip_of_every_quantity(quantity):
    """to_physical(to_lattice(v)) = v and the reverse, for every quantity (also named by its
    label) and three converters; to 1e-14 relative (a division and a multiplication by the same
    factor: a few ulp)."""
    values = np.array([-3.7e2, -1.0, 1e-9, 0.5, 7.25e4])
    for units in CONVERTERS:
        for q in (quantity, quantity.label):
            np.testing.assert_allclose(units.to_physical(q, units.to_lattice(q, values)), values, rtol=1e-14)
            np.testing.assert_allclose(units.to_lattice(q, units.to_physical(q, values)), values, rtol=1e-14)
        a, b, c = quantity.exponents  # the lattice unit is dx^a dt^b rho^c
        assert units.unit(quantity) == pytest.approx(units.dx**a * units.dt**b * units.rho**c, rel=1e-15)


def test_known_values_water_on_a_10_micrometre_lattice():
    """Water (nu = 1e-6 m^2/s, rho = 1000 kg/m^3), dx = 10 um, tau = 0.8, by hand: nu_lu =
    (0.8 - 1/2)/3 = 0.1, dt = nu_lu dx^2 / nu = 0.1 x 1e-10 / 1e-6 = 1e-5 s; so one lattice
    velocity is dx/dt = 1 m/s, acceleration dx/dt^2 = 1e5 m/s^2 (g = 9.81 m/s^2 -> 9.81e-5),
    pressure rho dx^2/dt^2 = 1000 Pa (1 Pa -> 1e-3), force per depth rho dx^3/dt^2 = 1e-2 N/m,
    mass per depth rho dx^2 = 1e-7 kg/m, kinematic viscosity dx^2/dt = 1e-5 m^2/s (water -> 0.1,
    tau 0.8 back), dynamic viscosity rho dx^2/dt = 1e-2 Pa s (water's 1e-3 -> 0.1); a 70 um
    grain is 7 nodes, quartz (2650 kg/m^3) 2.65. To 1e-12 relative (round-off of (tau - 1/2)/3)."""
    water = UnitConverter.from_viscosity(dx=1e-5, nu=1e-6, tau=0.8, rho=1000.0)
    expected = {"length": 1e-5, "time": 1e-5, "velocity": 1.0, "acceleration": 1e5, "pressure": 1e3,
                "force": 1e-2, "density": 1e3, "kinematic_viscosity": 1e-5, "dynamic_viscosity": 1e-2,
                "mass": 1e-7}
    assert set(expected) == {q.label for q in Quantity}
    for label, unit in expected.items():
        assert water.unit(label) == pytest.approx(unit, rel=1e-12), label
    assert water.dt == pytest.approx(1e-5, rel=1e-12)
    assert water.to_lattice("acceleration", 9.81) == pytest.approx(9.81e-5, rel=1e-12)
    assert water.to_lattice("pressure", 1.0) == pytest.approx(1e-3, rel=1e-12)
    assert water.to_lattice("length", 70e-6) == pytest.approx(7.0, rel=1e-12)
    assert water.to_lattice("density", 2650.0) == pytest.approx(2.65, rel=1e-12)
    assert water.to_lattice("dynamic_viscosity", 1e-3) == pytest.approx(0.1, rel=1e-12)
    assert water.viscosity(0.8) == pytest.approx(1e-6, rel=1e-12)
    record = water.as_dict()
    assert (record["dx"], record["dt"], record["rho"]) == (water.dx, water.dt, 1000.0)
    assert record["lattice_unit"]["pressure"] == {"si": water.unit("pressure"), "unit": "Pa"}


def test_refined_converter_follows_the_diffusive_scaling():
    """The same physical values on a lattice refined s = 1.5 times (dx / s, dt / s^2) give the
    lattice values scaling.py prescribes: lengths x s, velocities / s, accelerations / s^3,
    pressures / s^2, times x s^2 (steps), the viscosity (tau) unchanged; to 1e-12 relative."""
    coarse = UnitConverter.from_viscosity(dx=1e-5, nu=1e-6, tau=0.8, rho=998.0)
    s = 1.5
    fine = coarse.refined(s)
    assert fine == UnitConverter.from_viscosity(dx=1e-5 / s, nu=1e-6, tau=0.8, rho=998.0)
    rules = {"length": lambda v: v * s, "velocity": lambda v: scaling.velocity(v, s),
             "acceleration": lambda v: scaling.acceleration(v, s), "pressure": lambda v: scaling.pressure(v, s),
             "time": lambda v: v * s**2, "kinematic_viscosity": lambda v: v}
    for label, rule in rules.items():
        assert fine.to_lattice(label, 0.37) == pytest.approx(rule(coarse.to_lattice(label, 0.37)), rel=1e-12), label


@pytest.mark.parametrize("call, words", [
    (lambda: UnitConverter(dx=0.0, dt=1.0), ["dx=0.0", "positive", "[m]"]),
    (lambda: UnitConverter(dx=1e-5, dt=-1.0), ["dt=-1.0", "[s]"]),
    (lambda: UnitConverter(dx=1e-5, dt=1.0, rho=math.inf), ["rho=inf", "kg/m^3"]),
    (lambda: UnitConverter.from_viscosity(dx=1e-5, nu=1e-6, tau=0.5), ["tau=0.5", "1/2"]),
    (lambda: UnitConverter.from_viscosity(dx=1e-5, nu=0.0, tau=0.8), ["nu=0.0", "m^2/s"]),
    (lambda: UnitConverter(dx=1e-5, dt=1.0).unit("speed"), ["'speed'", "velocity"]),
])
def test_bad_converter_input_names_the_parameter(call, words):
    with pytest.raises(ConfigError) as info:
        call()
    for w in words:
        assert w in str(info.value), (w, str(info.value))


def water_lattice(tau: float) -> UnitConverter:
    """WATER by hand at scale 1: dt = (tau - 1/2)/3 dx^2 / nu."""
    dx = 1e-5
    return UnitConverter(dx=dx, dt=(tau - 0.5) / 3.0 * dx**2 / 1e-6, rho=998.0)


def same_scene(a, b) -> None:
    """Everything a run takes from a scene, equal to 1e-12 relative (the SI values go through
    another sequence of roundings than the typed lattice values)."""
    fa, fb = a.fluid, b.fluid
    assert (fa.nx, fa.ny, fa.faces, fa.collision, fa.streaming) == (fb.nx, fb.ny, fb.faces, fb.collision, fb.streaming)
    np.testing.assert_allclose([fa.tau, fa.pressure_drop, *fa.body_force], [fb.tau, fb.pressure_drop, *fb.body_force],
                               rtol=1e-12)
    assert (a.steps, a.output_every, a.frame_every, a.frame_crop) == (b.steps, b.output_every, b.frame_every,
                                                                      b.frame_crop)
    assert a.time_step == pytest.approx(b.time_step, rel=1e-12)
    if a.particles is not None:
        pa, pb = a.particles, b.particles
        for name in ("x", "y", "diameter", "density", "vx", "vy", "omega"):
            np.testing.assert_allclose(getattr(pa, name), getattr(pb, name), rtol=1e-12, err_msg=name)
        assert (pa.fixed == pb.fixed).all()
        np.testing.assert_allclose(pa.gravity, pb.gravity, rtol=1e-12)
        for name, value in dataclasses.asdict(pa.contact).items():
            other = getattr(pb.contact, name)
            if isinstance(value, float):
                assert value == pytest.approx(other, rel=1e-12), name
            else:
                assert value == other, name
    assert _close(a.units, b.units)
    assert _close(a.derived, b.derived)


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, float):
        return a == pytest.approx(b, rel=1e-12, abs=1e-300)
    return a == b


@pytest.mark.parametrize("scale", [1.0, 1.5])
def test_sediment_in_si_is_the_lattice_scene(scale):
    """Water on a 10 um lattice (tau = 0.8: dt = 1e-5 s), quartz grains of 70 um (2650 kg/m^3)
    under g = 9.81 m/s^2, impact speed 5 mm/s, against the lattice values by hand: D = 70e-6 /
    dx = 7, g = 9.81 dt^2 / dx, rho_s / rho_f = 2650 / 998, v = 5e-3 dt / dx; at scale 1 and
    1.5 (the SI values are converted at scale 1, then scaled as the lattice ones)."""
    hand = water_lattice(0.8)
    si = build("sediment", *WATER, "gravity_m_s2=9.81", "diameter_um=70", "particle_density_kg_m3=2650",
               "impact_speed_m_s=5e-3", f"scale={scale}")
    lattice = build("sediment", *WATER, f"gravity={9.81 * hand.dt**2 / hand.dx!r}", f"diameter={70e-6 / hand.dx!r}",
                    f"density={2650 / 998!r}", f"impact_speed={5e-3 * hand.dt / hand.dx!r}", f"scale={scale}")
    same_scene(si, lattice)
    record = si.units
    assert record["dx"] == pytest.approx(1e-5 / scale, rel=1e-12)
    assert record["dt"] == pytest.approx(1e-5 / scale**2, rel=1e-12) and si.time_step == record["dt"]
    assert record["nu"] == pytest.approx(1e-6, rel=1e-12) and record["rho"] == 998.0
    given = {"gravity": 9.81, "diameter": 70.0, "density": 2650.0, "impact_speed": 5e-3}
    for name, value in given.items():
        entry = record["parameters"][name]
        assert entry["si"] == pytest.approx(value, rel=1e-12), name
        assert entry["lattice"] == pytest.approx(si.derived["lattice"].get(name, si.particles.density[0]), rel=1e-12)
    assert record["parameters"]["diameter"]["unit"] == "um"
    module = load_scene_module(scene_path("sediment"))
    params = module.Params(dx_m=1e-5, fluid_viscosity_m2_s=1e-6, diameter_um=70.0)
    assert module.lattice(params) == dataclasses.replace(params, diameter_um=None, diameter=70.0 * 1e-6 / 1e-5)
    # an SI zero is a value, not "not given" (that is None, --set gravity_m_s2=none)
    weightless = module.Params(dx_m=1e-5, fluid_viscosity_m2_s=1e-6, gravity_m_s2=0.0)
    assert module.lattice(weightless).gravity == 0.0
    assert apply_overrides(module.Params, ["gravity_m_s2=none", "dx_m=1e-5"]).gravity_m_s2 is None


def test_porous_and_poiseuille_in_si_are_the_lattice_scenes():
    """Porous: water, dx = 10 um, tau = 0.65 (dt = 5e-6 s), dp1 = 8 Pa, fines of 60 um and grains
    of 160 um, given by the time step this time; poiseuille: dp = 0.05 Pa. Lattice values by
    hand: p = dp / rho (dt / dx)^2, D = D_um 1e-6 / dx."""
    hand = water_lattice(0.65)
    pressure = (hand.dt / hand.dx) ** 2 / 998.0
    system = ("dx_m=1e-5", f"time_step_s={hand.dt!r}", "fluid_density_kg_m3=998")
    si = build("porous", *system, "dp1_pa=8", "fine_diameter_um=60", "grain_diameter_um=160", "model=2")
    lattice = build("porous", *system, f"dp1={8 * pressure!r}", f"fine_diameter={60e-6 / hand.dx!r}",
                    f"grain_diameter={160e-6 / hand.dx!r}", "model=2")
    same_scene(si, lattice)
    assert si.fluid.pressure_drop == pytest.approx(2.5 * 8 * pressure, rel=1e-12)
    assert si.units["parameters"]["dp1"]["si"] == pytest.approx(8.0, rel=1e-12)
    assert si.units["nu"] == pytest.approx(1e-6, rel=1e-12)
    si = build("poiseuille", *WATER, "dp_pa=0.05")
    lattice = build("poiseuille", *WATER, f"dp={0.05 * (water_lattice(0.8).dt / 1e-5) ** 2 / 998.0!r}")
    same_scene(si, lattice)


def test_poiseuille_centre_speed_in_si_is_the_analytic_one():
    """Plane Poiseuille flow, u_max = G H^2 / (8 rho nu) with G = dp / L (White, Viscous Fluid
    Flow, eq. 3-40): water (nu = 1e-6 m^2/s, rho = 998 kg/m^3) between walls H = 32 dx = 320 um
    apart, dp = 0.05 Pa over L = 64 dx = 640 um: 0.05 / 6.4e-4 x 1.024e-7 / (8 x 998e-6) = 1.0020
    mm/s. The scene's own analytic profile (lattice units) times dx / dt must give it to 1e-12
    relative; no step is run."""
    module = load_scene_module(scene_path("poiseuille"))
    p = module.Params(dx_m=1e-5, fluid_viscosity_m2_s=1e-6, fluid_density_kg_m3=998.0, dp_pa=0.05)
    expected = 0.05 / (64 * 1e-5) * (32 * 1e-5) ** 2 / (8 * 998.0 * 1e-6)
    scene = module.build(p)
    speed = scene.finishers[0](None)["u_max_exact_m_s"]
    assert speed == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(1.0020e-3, rel=1e-4)


def test_lattice_runs_have_no_units():
    """Without dx_m the scenes are lattice-only: no units block, lattice time (their
    fingerprints against the stored ones: tests/test_scaling.py)."""
    for name in ("sediment", "porous", "poiseuille"):
        scene = build(name)
        assert scene.units is None and scene.time_step == 1.0


@pytest.mark.parametrize("scene, given, words", [
    ("sediment", ["gravity=1e-3", "gravity_m_s2=9.81"], ["gravity=0.001", "gravity_m_s2=9.81", "give one"]),
    ("sediment", ["gravity=5e-4", "gravity_m_s2=9.81"], ["gravity=0.0005", "gravity_m_s2=9.81"]),  # the default
    ("porous", ["fine_diameter_um=60", "fine_diameter=6"], ["fine_diameter=6.0", "fine_diameter_um=60.0"]),
    ("porous", ["dp1_pa=8"], ["dp1_pa=8.0", "dx_m"]),
    ("sediment", ["dx_m=1e-5"], ["dx_m=1e-05", "fluid_viscosity_m2_s", "time_step_s"]),
    ("poiseuille", ["dx_m=1e-5", "fluid_viscosity_m2_s=1e-6", "time_step_s=1e-5"],
     ["fluid_viscosity_m2_s=1e-06", "time_step_s=1e-05", "give one"]),
    ("sediment", ["time_step_s=1e-5"], ["time_step_s=1e-05", "dx_m"]),
    ("sediment", ["dx_m=-1e-5"], ["dx_m=-1e-05", "> 0"]),
    ("sediment", ["dx_m=0", "fluid_viscosity_m2_s=1e-6"], ["dx_m=0.0", "> 0"]),
    ("porous", ["dx_m=1e-5", "time_step_s=1e-5", "fluid_density_kg_m3=0"], ["fluid_density_kg_m3=0.0", "kg/m^3"]),
])
def test_conflicting_or_incomplete_units_are_one_line_exit_2(scene, given, words, tmp_path, capsys):
    """Through the command line: exit 2, one line naming the parameters, and no run directory."""
    out = tmp_path / "run"
    code = main([scene_path(scene), "--out", str(out), "--quiet", "--fp", str(FP), *settings(*given)])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.strip().splitlines() if not line.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


def check_run_groups(out: Path) -> dict:
    """summary.json's ``groups`` against their definitions (scaling.dimensionless_groups) from the
    run's own numbers: the peak of the scene's speed over the timeseries rows (sediment:
    mean_settling_speed; porous: the flow_path rates' sum over the throats' node rows), D and g
    from params.json's ``derived``, nu = (tau - 1/2)/3: Re = U D / nu, Ga = sqrt(|rho_s/rho_f - 1|
    g D^3) / nu, St = (rho_s/rho_f) Re / 9, Ma = U sqrt(3). To 1e-12 relative (the CSV and JSON
    hold every digit)."""
    summary = json.loads((out / "summary.json").read_text())
    params = json.loads((out / "params.json").read_text())
    rows = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    groups, derived, p = summary["groups"], params["derived"]["lattice"], params["params"]
    nu = viscosity_from_tau(p["tau"])
    if summary["scene"] == "sediment":
        speed, diameter, ratio, g = rows["mean_settling_speed"].max(), derived["diameter"], p["density"], \
            derived["gravity"]
        if params["units"]:  # the density ratio as run
            ratio = params["units"]["parameters"]["density"]["lattice"]
    else:
        width = sum(b - a + 1 for a, b in summary["throat_rows"])
        flow = rows["flow_path1"] + rows["flow_path2"] + rows["flow_path3"]
        speed, diameter, ratio, g = flow.max() / width, derived["fine_diameter"], 1.0, 0.0
    assert speed > 0
    expected = {"velocity": speed, "diameter": diameter, "reynolds": speed * diameter / nu,
                "galileo": math.sqrt(abs(ratio - 1.0) * g * diameter**3) / nu, "density_ratio": ratio,
                "stokes": ratio * speed * diameter / nu / 9.0, "mach": speed * math.sqrt(3.0)}
    for key, value in expected.items():
        assert groups[key] == pytest.approx(value, rel=1e-12, abs=1e-300), key
    assert groups["velocity_source"].startswith("peak ")
    return summary


def si_sediment_run(out: Path, steps: int, capsys) -> tuple[dict, dict, np.ndarray]:
    """The sediment box given in SI (water on a 10 um lattice, 70 um quartz grains, g = 9.81
    m/s^2) through the command line: params.json, summary.json, timeseries.csv."""
    code = main([scene_path("sediment"), "--steps", str(steps), "--out", str(out), "--quiet", "--no-video",
                 "--fp", str(FP), *settings(*WATER, "gravity_m_s2=9.81", "diameter_um=70",
                                            "particle_density_kg_m3=2650", "output_every=25")])
    assert code == 0, capsys.readouterr().err
    rows = np.atleast_1d(np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True))
    return json.loads((out / "params.json").read_text()), json.loads((out / "summary.json").read_text()), rows


def test_si_run_records_units(tmp_path, capsys):
    """A run of 0 steps (the Simulation is built, nothing compiled for stepping): params.json's
    ``units`` (dx, dt = (0.8 - 1/2)/3 dx^2 / nu, rho; the SI value beside each lattice one, the
    lattice one as run) and summary.json's Galileo number, which a dimensionless group keeps in SI:
    Ga = sqrt((rho_s/rho_f - 1) g D^3) / nu from the values given, 2.36, to 1e-12 relative."""
    params, summary, rows = si_sediment_run(tmp_path / "run", 0, capsys)
    units = params["units"]
    dt = (0.8 - 0.5) / 3.0 * 1e-10 / 1e-6
    assert units["dx"] == 1e-5 and units["dt"] == pytest.approx(dt, rel=1e-12) and units["rho"] == 998.0
    assert units["nu"] == pytest.approx(1e-6, rel=1e-12)
    gravity = units["parameters"]["gravity"]
    assert gravity["si"] == pytest.approx(9.81, rel=1e-12) and gravity["unit"] == "m/s^2"
    assert gravity["lattice"] == params["derived"]["lattice"]["gravity"] == pytest.approx(9.81 * dt**2 / 1e-5)
    assert units["parameters"]["density"]["lattice"] == pytest.approx(2650 / 998, rel=1e-12)
    assert list(rows["step"]) == [0] and list(rows["time"]) == [0.0]
    galileo = math.sqrt((2650.0 / 998.0 - 1.0) * 9.81 * (70e-6) ** 3) / 1e-6
    assert summary["groups"]["galileo"] == pytest.approx(galileo, rel=1e-12)
    assert galileo == pytest.approx(2.36, abs=0.005)


@pytest.mark.slow
def test_si_run_time_column_and_groups(tmp_path, capsys):
    """50 steps of the same run: the ``time`` column in seconds (step x dt) and summary.json's
    groups from the run's own numbers (check_run_groups)."""
    params, _, rows = si_sediment_run(tmp_path / "run", 50, capsys)
    assert list(rows["step"]) == [0, 25, 50]
    np.testing.assert_allclose(rows["time"], rows["step"] * params["units"]["dt"], rtol=1e-12)
    check_run_groups(tmp_path / "run")
