"""Speed against accuracy: error of the validation cases and of the two experiments against wall time.

One command regenerates everything:

    python benchmarks/speed_accuracy.py [--quick] [--threads 1] [--cases poiseuille,drag,...]

Validation cases (the test suite's, each against a stated reference):

- ``poiseuille``: pressure-driven channel (Kim & Pitsch periodic pressure drop), tau = 1, diffusive
  scaling u_max = 0.32 / H, 8 H^2 steps. Error: relative L2 of u_x against the exact parabola.
  Knob: channel width H (f32 and f64). Time unit: the viscous time H^2 / nu.
- ``drag``: fixed disc in a periodic box n = 40 R / 6 (solid fraction fixed), tau = 1, diffusive
  scaling dp = 1e-3 (40 / n)^2, 9000 (n / 40)^2 steps. Error: |F / (dp n) - 1| (momentum balance
  of the periodic cell, exact). Time unit: D^2 / nu.
- ``settling``: disc (rho_s = 2) settling midway between walls (gap 8a, box 24a tall), tau = 1,
  g = 1e-5 (5 / a)^3 (Re fixed), 8000 (a / 5)^2 steps, speed averaged over the last quarter.
  Error: |U / U_Faxen - 1| (Faxen 1946, tests/test_particles.py). Time unit: D^2 / nu.
- ``shear``: neutrally buoyant disc midway in a shear cell H = 12 R (D / H = 1/6), Re_p = 0.05
  fixed, 3000 (R / 5)^2 steps. Error: |Omega / Omega_ref - 1| with Omega_ref the Richardson
  extrapolation of the f32 resolution sweep (order fitted on the three finest resolutions); the
  unconfined -gamma/2 is ~1 % away through confinement, a physical effect of the set-up, not an
  error of the method. Time unit: D^2 / nu.
- ``dem``: dry impacts (no fluid, e = 0.5, the scenes' restitution): disc on a wall, disc on a
  fixed disc, two mobile discs (tests/test_dem.py). Error: max over the three of |e_meas / e - 1|
  (the contact law is built to give e exactly in continuous time). Knob: DEM sub-steps per fluid
  step. Time unit: the contact duration t_c.

- ``dense_array``: the doubly periodic square array of fixed cylinders at solid fraction c = 0.3
  (cell L = round(D sqrt(pi / c) / 2), benchmarks/square_array.py's set-up: tau = 1, body force
  1e-6, run to steady state), at ``positions`` = 4 seeded sub-node grain positions (seed 11).
  Error: the mean over the positions of |F/(mu U) / F_SA - 1| against Sangani & Acrivos (1982)
  (validation.square_array_drag), the smallest and largest drawn as error bars. f64 (the
  square-array benchmark's precision: Stokes flow, U ~ 1e-5). Timing: the Simulation that serves
  the positions, before its runs (its held mobile grain is reconstructed every step, so a fixed
  grain would cost at most that). Time unit: D^2 / nu.

Knobs of the coupled cases: resolution D (disc diameter in lattice units; 6 = the porous fines,
the sediment uses 7), quadrature points N, stress-circle offset delta, precision. The defaults
(the base run that the other knobs vary from): D = 6, N = 400 (SurfaceStressConfig), delta = 1,
f32, automatic sub-steps.

The coupling is a knob of the coupled cases (``--couplings``, default all four: inamuro,
inamuro_exact, bounce_back, psm): each coupling gets its own resolution curve (D from
``--diameters``, the dense array's from ``--array-diameters``; N = 400 and delta = 1 for the two
Inamuro couplings, f32 but the dense array), drawn in assets/<name>_couplings.png, one panel per
case (``--name speed_accuracy_couplings``, for a run of the coupled cases alone, writes
assets/speed_accuracy_couplings.png). The
drag case's error is the reported force against the momentum balance (a consistency check of the
force, not the drag at a flow rate: the dense array is that); the shear reference, when several
couplings ran, is the mean over the couplings of their finest runs (their spread is its
uncertainty).

The collision operator is a knob of the Poiseuille, drag and settling cases (``--operators``,
default bgk,trt,mrt): each operator other than BGK gets its own resolution curve (H, or D with
N = 400, delta = 1, f32), so the chart compares the operators' cost per unit physical time at
equal error.

Experiments (the scenes at reduced length, knobs N and precision; reference: the most expensive
run, f64 with N = 400): ``sediment`` bed_porosity after ``--sediment-steps``; ``porous``
penetration_mean after ``--porous-steps`` (in fines diameters). Time unit: D^2 / nu of the discs.

Each (case, precision) runs in its own subprocess (Taichi fixes the precision at init):
``--worker --case C --fp P --runs JSON`` (or ``--knob K --value V``) prints one ``RESULT {json}``
line per run. Timing: the steps are run in chunks, compilation (the first step) excluded; the
cost per step is the best chunk (other workers share the cores), ``wall_seconds`` = best chunk
cost x steps.

Writes benchmarks/out/speed_accuracy.csv and .json, assets/speed_accuracy_cases.png and
assets/speed_accuracy_experiments.png, and with the coupled cases assets/speed_accuracy_couplings.png (``--name`` changes the stem, so that a run of a few cases,
e.g. the operator comparison, does not replace the full run's files; the experiments chart is
drawn only when an experiment ran).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "out"
ASSETS = ROOT / "assets"
SCENES = ROOT / "scenes"

VALIDATION = ("poiseuille", "drag", "settling", "shear", "dem")
EXPERIMENTS = ("sediment", "porous")
COUPLED = ("drag", "settling", "shear", "dense_array")  # the cases with a coupling knob
COUPLINGS = ("inamuro", "inamuro_exact", "bounce_back", "psm")
ARRAY_FRACTION, ARRAY_SEED, ARRAY_TOLERANCE = 0.3, 11, 1e-5  # dense_array: c, position seed, steadiness
BASE = {  # the default settings each knob varies from
    "poiseuille": {"H": 32, "collision": "bgk"},  # scenes/poiseuille.py: ny = 33
    "drag": {"D": 6.0, "points": 400, "offset": 1.0, "collision": "bgk", "coupling": "inamuro"},
    "settling": {"D": 6.0, "points": 400, "offset": 1.0, "collision": "bgk", "coupling": "inamuro"},
    "shear": {"D": 6.0, "points": 400, "offset": 1.0, "coupling": "inamuro"},
    "dense_array": {"D": 8.0, "positions": 4, "coupling": "inamuro"},
    "dem": {"substeps": "auto"},
    "sediment": {"points": 100},  # the scenes' stress_points
    "porous": {"points": 100},
}
TIME_UNIT = {
    "poiseuille": "H^2/nu",
    "drag": "D^2/nu",
    "settling": "D^2/nu",
    "shear": "D^2/nu",
    "dense_array": "D^2/nu",
    "dem": "t_c (contact duration)",
    "sediment": "D^2/nu (D = 7)",
    "porous": "D^2/nu (D = 6, fines)",
}
ERROR_DEFINITION = {
    "poiseuille": "relative L2 of u_x vs the exact parabola G y (H - y) / (2 nu)",
    "drag": "|F / (dp ny) - 1| (momentum balance of the periodic cell)",
    "settling": "|U / U_Faxen - 1| (Faxen 1946 cylinder between plates)",
    "shear": "|Omega / Omega_ref - 1|, Omega_ref = Richardson extrapolation of the f32 resolution sweep",
    "dense_array": "mean |F/(mu U) / F_SA - 1| over 4 positions, c = 0.3 (Sangani & Acrivos 1982)",
    "dem": "max over 3 impacts of |e_measured / e - 1|, e = 0.5 the input restitution",
    "sediment": "|bed_porosity - bed_porosity_ref|, ref = f64, N = 400",
    "porous": "|penetration_mean - ref| / D_fine, ref = f64, N = 400",
}


# ------------------------------------------------------------------------------------ timing
class Clock:
    """Runs a simulation's steps in chunks and keeps each chunk's cost per step."""

    def __init__(self):
        import taichi as ti

        self.sync = ti.sync
        self.per_step: list[float] = []
        self.steps = 0
        self.seconds = 0.0

    def run(self, advance, n: int) -> None:
        if n <= 0:
            return
        self.sync()
        t0 = time.perf_counter()
        advance(n)
        self.sync()
        dt = time.perf_counter() - t0
        self.per_step.append(dt / n)
        self.steps += n
        self.seconds += dt

    def extra(self, advance, seconds: float = 0.25, batches: int = 3) -> None:
        """More timing-only batches of ~``seconds`` each (after the error has been measured: the
        validation cases are steady, so their cost per step does not depend on the state)."""
        n = max(1, int(seconds / min(self.per_step)))
        steps, total = self.steps, self.seconds
        for _ in range(batches):
            self.run(advance, n)
        self.steps, self.seconds = steps, total  # loop_seconds stays the run's own

    def chunks(self, advance, n: int, count: int = 6) -> None:
        sizes = [n // count + (1 if k < n % count else 0) for k in range(count)]
        for s in sizes:
            self.run(advance, s)

    def result(self, total_steps: int) -> dict:
        best = min(self.per_step)
        return {"seconds_per_step_best": best, "seconds_per_step_median": float(np.median(self.per_step)),
                "loop_seconds": self.seconds, "wall_seconds": best * total_steps}


def compile_first(sim) -> None:
    """The first step compiles the kernels: keep it out of the timing."""
    import taichi as ti

    sim.advance(1)
    ti.sync()


# ------------------------------------------------------------------------------------ cases
def case_poiseuille(cfg: dict) -> dict:
    from taichi_lbmdem.loader import build_scene
    from taichi_lbmdem.simulation import Simulation

    h = int(cfg["H"])
    tau, nx = 1.0, 4
    nu = (tau - 0.5) / 3.0
    u_max = 0.32 / h  # diffusive scaling, as tests/test_channel_flows.py (H = 8: 0.04)
    gradient = u_max * 8.0 * nu / h**2
    dp = gradient * nx
    steps = 8 * h * h  # 1.33 H^2/nu
    scene, _ = build_scene(str(SCENES / "poiseuille.py"),
                           [f"nx={nx}", f"ny={h + 1}", f"tau={tau}", f"dp={dp!r}", "drive=pressure",
                            f"collision={cfg['collision']}"])
    sim = Simulation(scene)
    compile_first(sim)
    clock = Clock()
    clock.chunks(sim.advance, steps - 1)
    y = np.arange(h + 1, dtype=np.float64)
    exact = gradient / (2.0 * nu) * y * (h - y)
    ux = sim.velocity()[..., 0]
    err = float(np.sqrt(((ux - exact[None, :]) ** 2).sum() / (ux.shape[0] * (exact**2).sum())))
    clock.extra(sim.advance)
    return {"measured": err, "reference": 0.0, "error": err, "steps": steps, "nodes": nx * (h + 1),
            "physical_time": steps * nu / h**2, **clock.result(steps)}


def _disc_options(cfg) -> dict:
    """add_particles' coupling and, for the Inamuro couplings, their SurfaceStressConfig."""
    from taichi_lbmdem.boundary import CouplingKind
    from taichi_lbmdem.coupling import SurfaceStressConfig

    coupling = cfg.get("coupling", "inamuro")
    stress = (SurfaceStressConfig(points=int(cfg["points"]), offset=float(cfg["offset"]))
              if CouplingKind(coupling).wall_layers else None)
    return {"coupling": coupling, "stress": stress}


def case_drag(cfg: dict) -> dict:
    from taichi_lbmdem.scene import Scene
    from taichi_lbmdem.simulation import Simulation

    d = float(cfg["D"])
    radius = d / 2
    n = int(round(40 * radius / 6))  # the test's box n = 40 at R = 6 (solid fraction 7 %)
    tau = 1.0
    nu = (tau - 0.5) / 3.0
    dp = 1e-3 * (40.0 / n) ** 2  # diffusive scaling: Re fixed
    steps = int(round(9000 * (n / 40.0) ** 2))  # 0.94 n^2/nu
    scene = Scene("drag", n, n, tau, steps=steps, pressure_drop=dp, collision=cfg["collision"])
    scene.add_particles([n / 2], [n / 2], [d], [1.0], fixed=[True], fixed_forces=True, **_disc_options(cfg))
    sim = Simulation(scene)
    compile_first(sim)
    clock = Clock()
    clock.chunks(sim.advance, steps - 1)
    force = float(sim.particles.state.f_hydro.to_numpy()[0, 0])
    clock.extra(sim.advance)
    ref = dp * n
    return {"measured": force, "reference": ref, "error": abs(force / ref - 1.0), "steps": steps, "nodes": n * n,
            "physical_time": steps * nu / d**2, "n_box": n, **clock.result(steps)}


def case_settling(cfg: dict) -> dict:
    from taichi_lbmdem.scene import Face, Scene, Wall
    from taichi_lbmdem.simulation import Simulation
    from taichi_lbmdem.validation import faxen_drag_coefficient

    d = float(cfg["D"])
    a = d / 2
    s = a / 5.0  # the test's disc: a = 5, gap 40, box 121 tall
    gap = int(round(8 * a))
    nx, ny = gap + 1, int(round(24 * a)) + 1
    tau, rho_s = 1.0, 2.0
    nu = (tau - 0.5) / 3.0
    g = 1e-5 / s**3  # U ~ g a^2 / nu ~ 1 / a: Re = U D / nu fixed (0.013)
    scene = Scene("settle", nx, ny, tau, walls={face: Wall() for face in Face}, collision=cfg["collision"])
    scene.add_particles([gap / 2], [0.75 * (ny - 1)], [d], [rho_s], gravity=(0.0, -g), **_disc_options(cfg))
    sim = Simulation(scene)
    compile_first(sim)
    clock = Clock()
    warm = int(round(6000 * s * s))
    sample = int(round(500 * s * s))
    clock.chunks(sim.advance, warm - 1, count=4)
    # the last quarter: the speed every ~1/25 of a sample (the staircase surface makes it oscillate
    # as the disc crosses nodes, by up to 7 % at D = 6), averaged; not timed (read-outs)
    every = max(1, sample // 25)
    speeds = []
    while sim.step_count < warm + 4 * sample:
        sim.advance(min(every, warm + 4 * sample - sim.step_count))
        speeds.append(-float(sim.particles.state.vel.to_numpy()[0, 1]))
    steps = warm + 4 * sample
    clock.extra(sim.advance)
    faxen = (rho_s - 1.0) * g * math.pi * a**2 / (faxen_drag_coefficient(a, gap / 2) * nu)
    u = float(np.mean(speeds))
    return {"measured": u, "reference": faxen, "error": abs(u / faxen - 1.0), "steps": steps, "nodes": nx * ny,
            "physical_time": steps * nu / d**2, "unsteadiness": float((max(speeds) - min(speeds)) / faxen),
            **clock.result(steps)}


def case_shear(cfg: dict) -> dict:
    from taichi_lbmdem.scene import Face, Scene, Wall
    from taichi_lbmdem.simulation import Simulation

    d = float(cfg["D"])
    radius = d / 2
    s = radius / 5.0  # the test's disc: R = 5, H = 60, wall speed 0.01, 3000 steps
    height = int(round(12 * radius))
    velocity = 0.01 / s  # Re_p = gamma R^2 / nu = 0.05 fixed
    nx, ny = height, height + 1
    tau = 1.0
    nu = (tau - 0.5) / 3.0
    scene = Scene("shear", nx, ny, tau, walls={Face.BOTTOM: Wall((-velocity, 0.0)), Face.TOP: Wall((velocity, 0.0))})
    y = np.arange(ny)
    u = np.zeros((nx, ny, 2))
    u[:, :, 0] = (-velocity + 2 * velocity * y / height)[None, :]
    scene.set_initial(1.0, u)
    scene.add_particles([nx / 2], [height / 2], [d], [1.0], **_disc_options(cfg))
    sim = Simulation(scene)
    compile_first(sim)
    clock = Clock()
    steps = int(round(3000 * s * s))
    clock.chunks(sim.advance, steps - 1)
    gamma = 2 * velocity / height
    ratio = float(sim.particles.state.omega.to_numpy()[0]) / (-gamma / 2)
    clock.extra(sim.advance)
    # error against the Richardson reference is filled in by the parent; against gamma/2 here
    return {"measured": ratio, "reference": None, "error": None, "error_vs_half_gamma": abs(ratio - 1.0),
            "steps": steps, "nodes": nx * ny, "physical_time": steps * nu / d**2, **clock.result(steps)}


def case_dense_array(cfg: dict) -> dict:
    """The square array at c = ARRAY_FRACTION (benchmarks/square_array.py's cell), each seeded grain
    position run to steady state by validation.square_array_drags; the cost per step timed on its
    Simulation before the runs (the held mobile grain is reconstructed every step: a fixed grain
    would cost at most that)."""
    from taichi_lbmdem import validation
    from taichi_lbmdem.errors import ConfigError

    d, coupling, c, tau = float(cfg["D"]), cfg["coupling"], ARRAY_FRACTION, 1.0
    nu = validation.viscosity(tau)
    cell = validation.square_array_cell(c, d)
    shifts = np.random.default_rng(ARRAY_SEED).uniform(-0.5, 0.5, (int(cfg["positions"]), 2))
    clock = None

    def timed(sim):
        nonlocal clock
        if clock is None:  # the first Simulation
            compile_first(sim)
            clock = Clock()
            clock.chunks(sim.advance, 1000, count=4)
            clock.extra(sim.advance, seconds=0.2, batches=2)

    try:
        runs = validation.square_array_drags(coupling, c, cell, shifts, tau, tolerance=ARRAY_TOLERANCE,
                                             on_built=timed)
    except ConfigError:  # a period too short for the held mobile grain: one fixed grain per position
        runs = validation.square_array_drags(coupling, c, cell, shifts, tau, tolerance=ARRAY_TOLERANCE, held=False,
                                             on_built=timed)
    reference = validation.square_array_drag(c)
    signed = [drag / reference - 1.0 for drag, _, _ in runs]
    errors = [abs(e) for e in signed]
    steps = int(round(np.mean([n for _, _, n in runs])))
    return {"measured": float(np.mean([drag for drag, _, _ in runs])), "reference": reference,
            "error": float(np.mean(errors)), "error_min": min(errors), "error_max": max(errors),
            "signed_errors": signed, "shifts": shifts.tolist(), "cell": cell,
            "diameter": validation.array_diameter(c, cell), "steps": steps, "nodes": cell * cell,
            "physical_time": steps * nu / d**2, **clock.result(steps)}


DEM_E, DEM_V, DEM_R = 0.5, 0.01, 2.0


def _dem_contact(substeps=None):
    from taichi_lbmdem.dem import ContactParams

    # max_overlap = 0.01 (the ContactParams default): t_c = 4.6 fluid steps, 5 automatic sub-steps. (The
    # test's and the scenes' 0.05 give t_c ~ 20 fluid steps and 1 automatic sub-step: no room below it.)
    return ContactParams(restitution=DEM_E, friction=0.3, max_overlap=0.01, impact_speed=DEM_V, substeps=substeps)


def dem_substep_limits() -> tuple[int, int]:
    """(automatic sub-steps, the stability minimum) of the dry-impact set-up."""
    from taichi_lbmdem.dem import ContactLaw

    mass = np.full(5, 2.0 * math.pi * DEM_R**2)
    law = ContactLaw(_dem_contact(), mass, np.full(5, DEM_R), np.array([False, False, True, False, False]), True)
    return law.n_substeps, math.ceil(1.0 / law.dt_critical + 1e-9)


def case_dem(cfg: dict) -> dict:
    """The three head-on impacts of tests/test_dem.py (e = 0.5), without fluid."""
    import taichi as ti

    from taichi_lbmdem.particles import ParticleSystem

    auto, minimum = dem_substep_limits()
    sub = cfg["substeps"]
    if sub == "auto":
        substeps = None
    elif sub == "min":
        substeps = minimum
    else:
        substeps = max(minimum, int(round(float(sub))))
    v, r = DEM_V, DEM_R
    x = [10.0, 20.0, 24.3, 10.0, 14.3]
    y = [2.3, 20.0, 20.0, 30.0, 30.0]
    vx = [0.0, v, 0.0, v, -v]
    vy = [-v, 0.0, 0.0, 0.0, 0.0]
    fixed = [False, False, True, False, False]
    ps = ParticleSystem(x, y, [2 * r] * 5, [2.0] * 5, fixed, vx, vy, nx=40, ny=40,
                        walls=("left", "right", "bottom", "top"), contact=_dem_contact(substeps))
    ps.advance()
    ti.sync()
    clock = Clock()
    steps = 150
    clock.chunks(lambda n: [ps.advance() for _ in range(n)], steps - 1)
    snap = ps.snapshot()
    e_meas = [snap["vy"][0] / v, -snap["vx"][1] / v, (snap["vx"][4] - snap["vx"][3]) / (2 * v)]
    errors = [abs(e / DEM_E - 1.0) for e in e_meas]
    clock.extra(lambda n: [ps.advance() for _ in range(n)], seconds=0.1)
    t_c = ps.dem.law.t_contact
    return {"measured": max(errors), "reference": DEM_E, "error": max(errors), "value": ps.n_substeps,
            "substeps_auto": auto, "substeps_min": minimum, "substeps_per_contact": t_c * ps.n_substeps,
            "e_measured": e_meas, "steps": steps, "nodes": 0, "physical_time": steps / t_c, **clock.result(steps)}


def case_experiment(scene_name: str, cfg: dict) -> dict:
    from taichi_lbmdem.loader import build_scene
    from taichi_lbmdem.simulation import Simulation

    steps = int(cfg["steps"])
    scene, params = build_scene(str(SCENES / f"{scene_name}.py"), [f"stress_points={int(cfg['points'])}"])
    sim = Simulation(scene)
    diag = dict(scene.diagnostics)

    def record():  # as the runner does every output_every steps (porous tracks fines across the period)
        return {name: float(fn(sim)) for name, fn in scene.diagnostics}

    row = record()
    compile_first(sim)
    clock = Clock()
    every = scene.output_every
    while sim.step_count < steps:
        clock.run(sim.advance, min(every - sim.step_count % every, steps - sim.step_count))
        if sim.step_count % every == 0 or sim.step_count == steps:
            row = record()
    del diag
    if scene_name == "sediment":
        d, nu = params["diameter"], (params["tau"] - 0.5) / 3.0
        stat = row["bed_porosity"]
    else:
        d, nu = params["fine_diameter"], (params["tau"] - 0.5) / 3.0
        stat = row["penetration_mean"] / d
    return {"measured": stat, "reference": None, "error": None, "diagnostics": row, "steps": steps,
            "nodes": sim.nx * sim.ny, "physical_time": steps * nu / d**2, **clock.result(steps)}


CASES = {
    "poiseuille": case_poiseuille,
    "drag": case_drag,
    "settling": case_settling,
    "shear": case_shear,
    "dense_array": case_dense_array,
    "dem": case_dem,
    "sediment": lambda cfg: case_experiment("sediment", cfg),
    "porous": lambda cfg: case_experiment("porous", cfg),
}


def run_config(case: str, run: dict) -> dict:
    """One run: run = {"knob": ..., "value": ..., plus overrides of BASE[case]}."""
    cfg = dict(BASE[case])
    cfg.update({k: v for k, v in run.items() if k not in ("knob", "value")})
    knob = run.get("knob", "default")
    if knob in cfg and "value" in run:
        cfg[knob] = run["value"]
    elif knob == "resolution":
        cfg["H" if case == "poiseuille" else "D"] = run["value"]
    t0 = time.perf_counter()
    result = CASES[case](cfg)
    result.setdefault("value", run.get("value", cfg.get(knob)))
    result.update(case=case, knob=knob, config=cfg, total_seconds_with_compile=time.perf_counter() - t0)
    return result


def worker(args) -> int:
    from taichi_lbmdem import runtime

    runtime.init("cpu", args.fp, threads=args.threads)
    runs = json.loads(args.runs) if args.runs else [{"knob": args.knob, "value": _number(args.value)}]
    status = 0
    for run in runs:
        try:
            result = run_config(args.case, run)
        except Exception as exc:  # noqa: BLE001 (one failing configuration must not lose the others)
            result = {"case": args.case, "knob": run.get("knob"), "value": run.get("value"),
                      "failed": f"{type(exc).__name__}: {exc}"}
            status = 1
        result["fp"] = args.fp
        result["threads"] = args.threads
        print("RESULT " + json.dumps(result), flush=True)
    return status


def _number(text):
    if text is None:
        return None
    try:
        f = float(text)
    except ValueError:
        return text
    return int(f) if f.is_integer() else f


# ------------------------------------------------------------------------------------ the plan
QUICK_STEPS_DIVISOR = 10


def plan(quick: bool, args) -> list[tuple[str, int, list[dict]]]:
    """(case, fp, runs) per subprocess."""
    jobs = []
    if quick:
        res_d, points, offsets, hs = [6.0, 12.0], [25], [], [8, 16]
        substeps, array_d = [1, 20], [8.0, 12.0]
    else:
        res_d, points, offsets, hs = [6.0, 9.0, 12.0, 18.0, 24.0], [25, 50, 100, 200], [2.0, 3.0], \
            [4, 8, 16, 32, 64, 128]
        substeps, array_d = [1, 2, 3, 10, 20, 40], [8.0, 12.0, 16.0, 24.0]
    res_d = args.diameters or res_d
    array_d = args.array_diameters or array_d
    cases = args.cases.split(",")
    couplings = args.couplings.split(",")
    others = [op for op in args.operators.split(",") if op and op != "bgk"]
    if "poiseuille" in cases:
        for fp in (32, 64):
            jobs.append(("poiseuille", fp, [{"knob": "resolution", "value": h} for h in hs]))
        for op in others:  # the operator's resolution curve, f32
            jobs.append(("poiseuille", 32, [{"knob": "resolution", "value": h, "collision": op} for h in hs]))
    for case in ("drag", "settling", "shear"):
        if case not in cases:
            continue
        runs = [{"knob": "default"}] if "bgk" in args.operators.split(",") or case == "shear" else []
        if runs:
            runs += [{"knob": "resolution", "value": d} for d in res_d if d != BASE[case]["D"]
                     and not (case == "settling" and d > 18)]  # settling at D = 24: ~1 min alone
            runs += [{"knob": "points", "value": n} for n in points]
            runs += [{"knob": "offset", "value": o} for o in offsets]
        if case != "shear":
            runs += [{"knob": "resolution", "value": d, "collision": op} for op in others for d in res_d
                     if not (case == "settling" and d > 18)]
        # the other couplings' resolution curves (BGK, f32; the Inamuro curve is the one above)
        runs += [{"knob": "resolution", "value": d, "coupling": cp} for cp in couplings if cp != "inamuro"
                 for d in res_d if not (case == "settling" and d > 18)]
        jobs.append((case, 32, runs))
        if not quick:
            jobs.append((case, 64, [{"knob": "fp", "value": 64}]))
    if "dense_array" in cases:
        for cp in couplings:  # f64, one subprocess per coupling
            jobs.append(("dense_array", 64, [{"knob": "resolution", "value": d, "coupling": cp} for d in array_d]))
    if "dem" in cases:
        auto_runs = [{"knob": "default"}] + [{"knob": "substeps", "value": s} for s in substeps]
        jobs.append(("dem", 32, auto_runs))
        jobs.append(("dem", 64, [{"knob": "fp", "value": 64}]))
    for case, steps, pts in (("sediment", args.sediment_steps, [25, 50, 200, 400] if not quick else [25]),
                             ("porous", args.porous_steps, [25, 50, 200, 400] if not quick else [])):
        if case not in cases:
            continue
        if quick:
            steps = steps // QUICK_STEPS_DIVISOR
        jobs.append((case, 32, [{"knob": "default", "steps": steps}] +
                     [{"knob": "points", "value": n, "steps": steps} for n in pts]))
        fp64 = [{"knob": "fp", "value": 64, "steps": steps}] if not quick else []
        jobs.append((case, 64, fp64 + [{"knob": "reference", "value": 400, "points": 400, "steps": steps}]))
    return jobs


def run_job(case: str, fp: int, runs: list[dict], threads: int) -> list[dict]:
    from taichi_lbmdem.runtime import worker_env

    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--case", case, "--fp", str(fp),
           "--threads", str(threads), "--runs", json.dumps(runs)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=worker_env(threads))
    rows = [json.loads(line[7:]) for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    print(f"  {case} f{fp}: {len(rows)}/{len(runs)} runs in {time.perf_counter() - t0:.0f} s", flush=True)
    if proc.returncode != 0 or len(rows) != len(runs):
        print(proc.stderr[-3000:], file=sys.stderr)
    return rows


def fp_cost_ratio(threads: int, repeats: int = 3) -> dict:
    """f64 / f32 cost per step, measured with the two precisions interleaved (f32, f64, f32, ...) on
    the same configuration, best of ``repeats`` each: the load of the shared cores drifts over the
    minutes that separate the sweep's f32 and f64 runs."""
    ratios = {}
    for case, run in (("drag", {"knob": "default"}), ("sediment", {"knob": "default", "steps": 2000})):
        best = {32: float("inf"), 64: float("inf")}
        for _ in range(repeats):
            for fp in (32, 64):
                rows = run_job(case, fp, [run], threads)
                if rows and "failed" not in rows[0]:
                    best[fp] = min(best[fp], rows[0]["seconds_per_step_best"])
        ratios[case] = {"f32_seconds_per_step": best[32], "f64_seconds_per_step": best[64],
                        "f64_over_f32": best[64] / best[32]}
    return ratios


# ------------------------------------------------------------------------------------ analysis
def richardson(h: list[float], m: list[float], with_status: bool = False):
    """(extrapolated value, order) from m = m_inf + C h^p: p from the three finest points (bisection on
    (m1 - m2)/(m2 - m3) = (h1^p - h2^p)/(h2^p - h3^p)), p = 1 when that has no root in [0.3, 5]
    (fewer than three points, or non-monotone), m_inf from the two finest. with_status: also return
    whether the order was fitted."""
    order = sorted(zip(h, m), reverse=True)  # coarse to fine
    h = [a for a, _ in order]
    m = [b for _, b in order]
    p, fitted = 1.0, False
    if len(h) >= 3:
        h1, h2, h3 = h[-3:]
        m1, m2, m3 = m[-3:]
        if (m2 - m3) != 0 and (m1 - m2) / (m2 - m3) > 0:
            target = (m1 - m2) / (m2 - m3)

            def f(q):
                return (h1**q - h2**q) / (h2**q - h3**q) - target

            lo, hi = 0.3, 5.0
            if f(lo) * f(hi) < 0:
                for _ in range(100):
                    mid = 0.5 * (lo + hi)
                    if f(lo) * f(mid) <= 0:
                        hi = mid
                    else:
                        lo = mid
                p, fitted = 0.5 * (lo + hi), True
    h2, h3 = h[-2], h[-1]
    m2, m3 = m[-2], m[-1]
    value = m3 + (m3 - m2) / ((h2 / h3) ** p - 1.0)
    return (value, p, fitted) if with_status else (value, p)


def finish_errors(rows: list[dict]) -> dict:
    """Fill in the errors that need a reference from other runs; returns the references used."""
    refs = {}
    shear = [r for r in rows if r["case"] == "shear" and "failed" not in r]
    res_all = [r for r in shear if r["fp"] == 32 and r["knob"] in ("resolution", "default")
               and r["config"]["points"] == BASE["shear"]["points"]
               and r["config"]["offset"] == BASE["shear"]["offset"]]
    res = [r for r in res_all if coupling_of(r) == "inamuro"]
    by_coupling = {}
    for r in res_all:
        by_coupling.setdefault(coupling_of(r), []).append(r)
    if len(by_coupling) > 1:  # the set-up's converged Omega: the mean of every coupling's finest run
        finest = {cp: max(rs, key=lambda r: r["config"]["D"]) for cp, rs in by_coupling.items()}
        values = [r["measured"] for r in finest.values()]
        value = float(np.mean(values))
        ERROR_DEFINITION["shear"] = ("|Omega / Omega_ref - 1|, Omega_ref = the mean over the couplings of "
                                     "their finest runs")
        refs["shear"] = {"omega_over_half_gamma": value, "order": None,
                         "what": "the mean over the couplings of their finest f32 runs (N = 400, delta = 1)",
                         "finest": {cp: {"D": r["config"]["D"], "omega_over_half_gamma": r["measured"]}
                                    for cp, r in finest.items()},
                         "spread_of_couplings": max(values) - min(values)}
        for r in shear:
            r["reference"] = value
            r["error"] = abs(r["measured"] / value - 1.0)
        res = []  # no second reference
    if len(res) >= 2:
        value, p, fitted = richardson([1.0 / r["config"]["D"] for r in res], [r["measured"] for r in res],
                                      with_status=True)
        finest = max(res, key=lambda r: r["config"]["D"])
        spread = [r["measured"] for r in sorted(res, key=lambda r: r["config"]["D"])[-3:]]
        if fitted:
            what = "Richardson extrapolation (D -> inf) of Omega / (gamma/2), f32, N = 400, delta = 1"
        else:  # non-monotone convergence (staircase surface): no order to extrapolate with
            value = finest["measured"]
            finest["is_reference"] = True
            what = (f"the finest run (D = {finest['config']['D']:g}, f32, N = 400, delta = 1): the resolution "
                    "sweep is not monotone, so Richardson extrapolation has no order to use")
        refs["shear"] = {"omega_over_half_gamma": value, "order": p if fitted else None, "what": what,
                         "from_D": sorted(r["config"]["D"] for r in res),
                         "spread_of_three_finest": max(spread) - min(spread)}
        for r in shear:
            if not fitted and r is not finest:
                r.pop("is_reference", None)
            r["reference"] = value
            r["error"] = abs(r["measured"] / value - 1.0)
    for case in EXPERIMENTS:
        ref = [r for r in rows if r["case"] == case and r["knob"] == "reference" and "failed" not in r]
        if ref:
            value = ref[0]["measured"]
            refs[case] = {"value": value, "what": "f64, N = 400 (the most expensive run)",
                          "statistic": "bed_porosity" if case == "sediment" else "penetration_mean / D_fine"}
            for r in rows:
                if r["case"] == case and "failed" not in r:
                    r["reference"] = value
                    r["error"] = abs(r["measured"] - value)
    for r in rows:
        if "failed" in r or r.get("physical_time") is None:
            continue
        r["wall_per_physical_time"] = r["wall_seconds"] / r["physical_time"]
    return refs


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the non-dominated points (lower cost and lower error are better), by cost."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float("inf")
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def coupling_of(r: dict) -> str:
    return r.get("config", {}).get("coupling", "inamuro")


def curve_key(r: dict) -> str:
    op = r.get("config", {}).get("collision", "bgk")
    if r["knob"] == "resolution" and op != "bgk":
        return f"resolution {op.upper()}"
    if r["knob"] == "resolution" and r["case"] == "poiseuille":
        return f"resolution H (f{r['fp']})"
    return r["knob"]


KNOB_LABEL = {"resolution": "resolution D (BGK)", "points": "quadrature points N", "offset": "offset delta",
              "fp": "precision f32 -> f64", "substeps": "DEM sub-steps",
              "resolution H (f32)": "resolution H (f32, BGK)", "resolution H (f64)": "resolution H (f64, BGK)", "resolution TRT": "resolution, TRT (f32)",
              "resolution MRT": "resolution, MRT (f32)"}
MARKERS = {"resolution": "o", "points": "s", "offset": "^", "fp": "D", "substeps": "v",
           "resolution H (f32)": "o", "resolution H (f64)": "s", "resolution TRT": "<", "resolution MRT": ">"}


def value_label(r: dict) -> str:
    knob = r["knob"]
    if knob in ("default", "fp", "reference"):
        return ""
    v = r["value"]
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def is_ref(r: dict) -> bool:
    return r["knob"] == "reference" or bool(r.get("is_reference"))


def panel(ax, case: str, rows: list[dict]) -> list[dict]:
    good = [r for r in rows if r["case"] == case and "failed" not in r and r.get("error") is not None]
    if not good:
        ax.set_title(f"{case}: no runs")
        return []
    base = [r for r in good if r["knob"] == "default" or (case == "poiseuille" and r["fp"] == 32
                                                          and r["value"] == BASE["poiseuille"]["H"]
                                                          and r["config"].get("collision", "bgk") == "bgk")]
    keys = []
    for r in good:
        k = curve_key(r)
        if k not in keys and k not in ("default", "reference"):
            keys.append(k)
    for k in keys:
        members = [r for r in good if curve_key(r) == k and not is_ref(r)]
        if k not in ("resolution H (f32)", "resolution H (f64)", "resolution TRT", "resolution MRT"):
            members += base
        members.sort(key=lambda r: r["wall_per_physical_time"])
        xs = [r["wall_per_physical_time"] for r in members]
        ys = [max(r["error"], 1e-16) for r in members]
        ax.loglog(xs, ys, marker=MARKERS.get(k, "o"), linestyle="-", linewidth=0.8, markersize=5,
                  label=KNOB_LABEL.get(k, k))
        for r, x, y in zip(members, xs, ys):
            lab = value_label(r)
            if lab and r not in base:
                ax.annotate(lab, (x, y), textcoords="offset points", xytext=(3, 3), fontsize=6)
    for r in good:
        if is_ref(r):
            ax.axvline(r["wall_per_physical_time"], color="grey", linestyle=":", linewidth=0.8,
                       label=f"reference run ({describe(r)})")
    cand = [r for r in good if not is_ref(r)]
    pts = [(r["wall_per_physical_time"], max(r["error"], 1e-16)) for r in cand]
    front = [cand[i] for i in pareto(pts)]
    fx = [r["wall_per_physical_time"] for r in front]
    fy = [max(r["error"], 1e-16) for r in front]
    ax.step(fx, fy, where="post", color="k", linestyle="--", linewidth=0.8, alpha=0.6, label="Pareto front")
    ax.scatter(fx, fy, s=80, facecolors="none", edgecolors="k", linewidths=0.8)
    for r in base:
        ax.scatter([r["wall_per_physical_time"]], [max(r["error"], 1e-16)], marker="*", s=220, color="gold",
                   edgecolors="k", zorder=5, label="default")
    if case in ("drag", "settling", "shear"):
        scene_n = [r for r in good if r["knob"] == "points" and r["value"] == 100]
        for r in scene_n:
            ax.scatter([r["wall_per_physical_time"]], [r["error"]], marker="P", s=120, color="tab:green",
                       edgecolors="k", zorder=5, label="scenes' N = 100")
    ax.set_xlabel(f"wall seconds per {TIME_UNIT[case]}")
    ax.set_ylabel("error: " + {"poiseuille": "L2 relative", "drag": "relative", "settling": "relative",
                                "shear": "relative", "dem": "relative (restitution)",
                                "sediment": "absolute (porosity)", "porous": "absolute [D_fine]"}[case])
    ax.set_title(f"{case}: {ERROR_DEFINITION[case]}", fontsize=7)
    ax.grid(True, which="both", alpha=0.25)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lo, hi = ax.get_xlim()
    if hi / lo < 100:  # less than two decades: label the 2 and 5 multiples too
        ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0) if hi / lo > 10 else (2.0, 3.0, 4.0, 5.0, 7.0)))
        ax.xaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        ax.tick_params(axis="x", which="minor", labelsize=7)
    else:
        ax.xaxis.set_minor_formatter(NullFormatter())
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), fontsize=6, loc="best")
    return front


COUPLING_STYLE = {"inamuro": ("tab:blue", "o"), "inamuro_exact": ("tab:orange", "s"),
                  "bounce_back": ("tab:green", "^"), "psm": ("tab:red", "D")}


def coupling_curve(case: str, rows: list[dict], coupling: str) -> list[dict]:
    """The coupling's resolution curve of a case: its runs at the base settings but D (BGK; N = 400,
    delta = 1; f32, the dense array f64), by D."""
    base = BASE[case]
    out = [r for r in rows if r["case"] == case and "failed" not in r and r.get("error") is not None
           and coupling_of(r) == coupling and r["knob"] in ("resolution", "default")
           and r["config"].get("collision", "bgk") == "bgk"
           and all(r["config"].get(k) == base[k] for k in ("points", "offset") if k in base)
           and r["fp"] == (64 if case == "dense_array" else 32)]
    return sorted(out, key=lambda r: r["config"]["D"])


def coupling_panel(ax, case: str, rows: list[dict]) -> None:
    """One curve per coupling: wall seconds per D^2/nu against the error, each point labelled by D;
    the dense array with error bars from the smallest to the largest error over the positions."""
    drawn = False
    for coupling in dict.fromkeys(coupling_of(r) for r in rows if r["case"] == case):
        members = coupling_curve(case, rows, coupling)
        if not members:
            continue
        colour, marker = COUPLING_STYLE.get(coupling, ("k", "o"))
        xs = [r["wall_per_physical_time"] for r in members]
        ys = [max(r["error"], 1e-16) for r in members]
        if case == "dense_array":
            lower = [y - max(r["error_min"], 1e-16) for r, y in zip(members, ys)]
            upper = [r["error_max"] - y for r, y in zip(members, ys)]
            ax.errorbar(xs, ys, yerr=[lower, upper], color=colour, marker=marker, linewidth=0.8, markersize=5,
                        capsize=3, label=coupling)
        else:
            ax.plot(xs, ys, color=colour, marker=marker, linewidth=0.8, markersize=5, label=coupling)
        for r, x, y in zip(members, xs, ys):
            ax.annotate(f"{r['config']['D']:g}", (x, y), textcoords="offset points", xytext=(3, 3), fontsize=6)
        drawn = True
    failed = sorted({f"{coupling_of(r)} D = {r.get('value')}" for r in rows if r["case"] == case and "failed" in r})
    if failed:
        ax.text(0.02, 0.02, "failed: " + "; ".join(failed), transform=ax.transAxes, fontsize=6, va="bottom")
    if not drawn:
        ax.set_title(f"{case}: no runs")
        return
    from matplotlib.ticker import NullFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(f"wall seconds per {TIME_UNIT[case]}")
    ax.set_ylabel("error: relative" + (" (bars: min - max over the positions)" if case == "dense_array" else ""))
    ax.set_title(f"{case}: {ERROR_DEFINITION[case]}", fontsize=7)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="best", title="coupling (labels: D)", title_fontsize=7)


def plot_couplings(rows: list[dict], name: str, threads: int, load: float, fast: bool) -> bool:
    """assets/<name>_couplings.png (assets/<name>.png for a name that ends in _couplings: a run of the
    coupled cases alone): one panel per coupled case that ran, one curve per coupling."""
    import matplotlib.pyplot as plt

    shown = [case for case in COUPLED if any(r["case"] == case for r in rows)]
    if not shown or len({coupling_of(r) for r in rows if r["case"] in shown}) < 2:
        return False
    fig, axes = plt.subplots(1, len(shown), figsize=(5.2 * len(shown), 4.6), squeeze=False)
    for ax, case in zip(axes[0], shown):
        coupling_panel(ax, case, rows)
    fig.suptitle(f"speed against accuracy per coupling (resolution D; BGK, N = 400, delta = 1; f32, the dense array "
                 f"f64; cost = best chunk, compilation excluded; {threads} thread(s), load {load:.1f} before"
                 + ("; kernels built without optimisation, TAICHI_LBMDEM_FAST_COMPILE=1)" if fast else ")"),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(ASSETS / (f"{name}.png" if name.endswith("_couplings") else f"{name}_couplings.png"), dpi=100)
    return True


def describe(r: dict) -> str:
    c = r.get("config", {})
    if r["case"] == "poiseuille":
        op = "" if c.get("collision", "bgk") == "bgk" else f" {c['collision'].upper()}"
        return f"H={c.get('H')} f{r['fp']}{op}"
    if r["case"] == "dem":
        return f"substeps={r['value']} f{r['fp']}"
    if r["case"] in EXPERIMENTS:
        return f"N={c.get('points')} f{r['fp']}"
    if r["case"] == "dense_array":
        return f"D={c.get('D'):g} {coupling_of(r)} f{r['fp']}"
    op = "" if c.get("collision", "bgk") == "bgk" else f" {c['collision'].upper()}"
    cp = "" if coupling_of(r) == "inamuro" else f" {coupling_of(r)}"
    return f"D={c.get('D'):g} N={c.get('points')} delta={c.get('offset'):g} f{r['fp']}{op}{cp}"


def fast_compile_requested() -> bool:
    from taichi_lbmdem.runtime import fast_compile_requested as requested

    return requested()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: fewer values, shorter experiments")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads per run (default 1)")
    parser.add_argument("--cases", default=",".join(VALIDATION + ("dense_array",) + EXPERIMENTS))
    parser.add_argument("--name", default="speed_accuracy",
                        help="stem of the output files in benchmarks/out and assets (default speed_accuracy)")
    parser.add_argument("--operators", default="bgk,trt,mrt",
                        help="collision operators of the poiseuille, drag and settling cases (default bgk,trt,mrt)")
    parser.add_argument("--couplings", default=",".join(COUPLINGS),
                        help="couplings of the drag, settling, shear and dense_array cases, one resolution curve "
                             "each (default all: " + ",".join(COUPLINGS) + ")")
    parser.add_argument("--diameters", type=lambda t: [float(v) for v in t.split(",")],
                        help="resolutions D of the drag, settling and shear cases (default 6,9,12,18,24; "
                             "quick 6,12; settling stops at 18)")
    parser.add_argument("--array-diameters", type=lambda t: [float(v) for v in t.split(",")],
                        help="resolutions D of the dense_array case (default 8,12,16,24; quick 8,12)")
    parser.add_argument("--sediment-steps", type=int, default=10000, help="sediment run length (quick: / 10)")
    parser.add_argument("--porous-steps", type=int, default=10000, help="porous run length (quick: / 10)")
    parser.add_argument("--replot", metavar="JSON", help="redo the analysis, CSV and plots from a speed_accuracy.json")
    parser.add_argument("--fp-ratio", action="store_true",
                        help="only the interleaved f64/f32 cost comparison (writes speed_accuracy_fp_ratio.json)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--case")
    parser.add_argument("--fp", type=int, default=32)
    parser.add_argument("--runs", help="worker: JSON list of runs")
    parser.add_argument("--knob", default="default")
    parser.add_argument("--value")
    args = parser.parse_args()
    if args.worker:
        return worker(args)
    bad = [cp for cp in args.couplings.split(",") if cp not in COUPLINGS]
    if bad:
        parser.error(f"--couplings: unknown {','.join(bad)}; use some of {','.join(COUPLINGS)}")
    bad = [case for case in args.cases.split(",") if case not in CASES]
    if bad:
        parser.error(f"--cases: unknown {','.join(bad)}; use some of {','.join(CASES)}")

    t_start = time.perf_counter()
    load_before = os.getloadavg()
    rows = []
    fp_ratio = None
    fast = fast_compile_requested()
    if args.replot:  # re-analyse and re-plot a finished run without running anything
        old = json.loads(Path(args.replot).read_text())
        rows = [r for r in old["rows"]]
        load_before = old["meta"]["load_before"]
        t_start -= old["meta"]["total_seconds"]
        args.quick, args.threads = old["meta"]["quick"], old["meta"]["threads"]
        fp_ratio = old["meta"].get("fp_cost_ratio")
        fast = old["meta"].get("fast_compile", False)
    elif args.fp_ratio:
        ratios = fp_cost_ratio(args.threads)
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / "speed_accuracy_fp_ratio.json").write_text(json.dumps(
            {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "threads": args.threads, "load_before": load_before,
             "load_after": os.getloadavg(), "ratios": ratios}, indent=2))
        print(json.dumps(ratios, indent=2))
        return 0
    else:
        for case, fp, runs in plan(args.quick, args):
            rows += run_job(case, fp, runs, args.threads)
        if {"drag", "sediment"} <= set(args.cases.split(",")):  # the interleaved f64/f32 comparison
            fp_ratio = fp_cost_ratio(args.threads, repeats=1 if args.quick else 3)
    refs = finish_errors(rows)
    if "shear" in refs and refs["shear"]["order"] is None and "spread_of_couplings" not in refs["shear"]:
        ERROR_DEFINITION["shear"] = ("|Omega / Omega_ref - 1|, Omega_ref = the finest f32 run "
                                     "(sweep not monotone: no Richardson order)")
    OUT.mkdir(parents=True, exist_ok=True)
    fields = ["case", "knob", "value", "collision", "fp", "error", "wall_seconds", "physical_time",
              "wall_per_physical_time",
              "steps", "nodes", "measured", "reference", "seconds_per_step_best", "seconds_per_step_median",
              "loop_seconds", "default", "coupling", "error_min", "error_max"]
    fronts = {}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [case for case in VALIDATION if any(r["case"] == case for r in rows)]
    fig, axes = plt.subplots(2, 3, figsize=(16, 9.5))
    for ax in axes.flat[len(shown):-1]:
        ax.axis("off")
    for ax, case in zip(axes.flat, shown):  # the default coupling's knobs (the others: the couplings chart)
        fronts[case] = panel(ax, case, [r for r in rows if coupling_of(r) == "inamuro"])
    axes.flat[-1].axis("off")
    axes.flat[-1].text(0.0, 0.95, "\n".join(
        [f"{args.threads} thread(s), load {load_before[0]:.1f} before", "", "defaults (gold star):",
         "  D = 6, N = 400, delta = 1, f32, auto sub-steps", "  Poiseuille: H = 32 (scene default)",
         "green cross: the scenes' N = 100", "circled / dashed: Pareto front", "",
         "time units: viscous time L^2/nu of the case", "(L = H or the disc diameter D);",
         "DEM: the contact duration t_c"]), va="top", fontsize=9, family="monospace")
    fig.suptitle("speed against accuracy: validation cases (cost = best chunk, compilation excluded)")
    fig.tight_layout()
    ASSETS.mkdir(exist_ok=True)
    fig.savefig(ASSETS / f"{args.name}_cases.png", dpi=100)
    plot_couplings(rows, args.name, args.threads, load_before[0], fast)
    if any(r["case"] in EXPERIMENTS for r in rows):
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
        for ax, case in zip(axes, EXPERIMENTS):
            fronts[case] = panel(ax, case, rows)
        divisor = QUICK_STEPS_DIVISOR if args.quick else 1
        fig.suptitle(f"speed against accuracy: experiments ({args.sediment_steps // divisor} / "
                     f"{args.porous_steps // divisor} steps; reference = f64, N = 400, dotted)")
        fig.tight_layout()
        fig.savefig(ASSETS / f"{args.name}_experiments.png", dpi=100)

    for r in rows:
        r["default"] = r.get("knob") == "default" or (r["case"] == "poiseuille" and r.get("fp") == 32
                                                     and r.get("value") == BASE["poiseuille"]["H"]
                                                     and r.get("config", {}).get("collision", "bgk") == "bgk")
    with open(OUT / f"{args.name}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, r.get("config", {}).get(k)) for k in fields})
    front_table = {case: [{"run": describe(r), "error": r["error"], "wall_per_physical_time": r["wall_per_physical_time"]}
                          for r in front] for case, front in fronts.items()}
    meta = {"time": time.strftime("%Y-%m-%d %H:%M:%S"), "quick": args.quick, "threads": args.threads,
            "load_before": load_before, "load_after": os.getloadavg(),
            "total_seconds": time.perf_counter() - t_start, "base": BASE, "time_unit": TIME_UNIT,
            "error_definition": ERROR_DEFINITION, "references": refs, "pareto": front_table,
            "fp_cost_ratio": fp_ratio, "fast_compile": fast,
            "failed": [r for r in rows if "failed" in r]}
    (OUT / f"{args.name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2, default=str))
    for case, front in front_table.items():
        print(case, "Pareto front:")
        for f in front:
            print(f"   {f['run']:<34} error {f['error']:.3g}  {f['wall_per_physical_time']:.3g} s/unit")
    print(f"total {meta['total_seconds']:.0f} s; failed runs: {len(meta['failed'])}")
    return 1 if meta["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
