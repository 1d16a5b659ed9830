"""Stability maps: where the fluid, the DEM and the coupling stay bounded, and what stops them.

Each section sweeps a few parameters on small grids and classifies every point:

- ``stable``: ran to the end, bounded (the runner's guards never fired);
- ``guard:<check>``: stopped by a guard of runner.check_state (NaN, negative density, Mach,
  particle speed) with status "diverged";
- ``refused:<parameter>``: refused before the run (ConfigError);
- ``nan_escaped``: a non-finite value reached timeseries.csv (must never happen).

Sections (``--only`` picks some; default all):

- ``cavity``: lid-driven cavity (33^2), tau - 1/2 from 5e-4 to 1 against the lid speed U, per
  collision operator (``--operators bgk,trt,mrt``);
- ``porous``: scenes/porous.py (fewer fines, 1500 steps), tau against the pressure drop dp1, per
  operator;
- ``settling``: a disc of D = 20 settling in a closed channel 10 D wide, tau against the Galilei
  number, per operator; each run stops at terminal speed, near the bottom, or at a guard;
- ``dem``: one disc hitting a wall, no fluid: contact stiffness k_n against the DEM step h, for
  two restitutions; measured restitution against the asked one, and what the constructor does
  with substeps = 1/h;
- ``density``: a D = 10 disc rising or settling in a closed box, density ratio 0.1 ... 10;
- ``speed``: a heavy D = 8 disc pushed through fluid at rest at 0.01 ... 0.5 nodes per step;
- ``gap``: a disc driven at constant speed onto a wall and onto a fixed disc: hydrodynamic force
  against the gap, with the lubrication theory;
- ``resolution``: a fixed disc of D = 2 ... 12 in a periodic box: drag against the momentum balance.

    python benchmarks/stability.py [--only cavity,dem] [--threads 1] [--fp 64]
    python benchmarks/stability.py --only settling --operators mrt --taus 0.51 --drives 50 --merge

The tau maps are long (the settling map most): ``--taus`` and ``--drives`` run a subset of a
map, and ``--merge`` adds it to the points already in benchmarks/out before the chart is redrawn.

    python benchmarks/stability.py --only gap,speed,density --couplings inamuro,inamuro_exact,bounce_back,psm

``--couplings`` runs the particle maps (settling, density, speed, gap) once per coupling and
writes stability_<map>_couplings.* with one panel per coupling (density and speed on coarser
axes); the outcomes are classified as above (the gap runs by the runner's check_state every 25
steps).

Writes benchmarks/out/stability_<section>.csv and .json, and assets/stability_<section>.png.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from records import write_table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "benchmarks" / "out"
ASSETS = ROOT / "assets"
CS = 1.0 / math.sqrt(3.0)
MACH_LIMIT = 0.5  # the scenes' default max_mach


# ------------------------------------------------------------------------------ common
def read_timeseries(path: Path) -> list[dict]:
    with open(path) as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def guard_kind(message: str) -> str:
    for key, name in (("NaN in the particle", "particle_nan"), ("NaN", "nan"), ("negative density", "density"),
                      ("Mach", "mach"), ("particle speed", "particle_speed")):
        if key in message:
            return name
    return "other"


def run_classified(scene, steps: int) -> dict:
    """Run a scene through the real runner (guards on) in a scratch directory and classify it."""
    from taichi_lbmdem.errors import ConfigError
    from taichi_lbmdem.runner import run

    tmp = Path(tempfile.mkdtemp(prefix="stab_"))
    try:
        try:
            summary = run(scene, str(tmp / "run"), steps=steps, quiet=True)
        except ConfigError as exc:
            return {"cls": "refused", "message": str(exc), "steps": 0}
        rows = read_timeseries(tmp / "run" / "timeseries.csv")
        finite = all(math.isfinite(v) for row in rows for v in row.values())
        last = rows[-1] if rows else {}
        out = {"steps": summary.get("steps", 0), "message": summary.get("message", ""), "rows": len(rows),
               "rows_finite": finite, "max_speed": last.get("max_speed", float("nan")),
               "mass_change": (last["mass"] / rows[0]["mass"] - 1) if rows else float("nan"),
               "peak_speed": max((r["max_speed"] for r in rows), default=float("nan")), "last_row": last}
        if not finite:
            out["cls"] = "nan_escaped"
        elif summary["status"] == "ok":
            out["cls"] = "stable"
        else:
            out["cls"] = "guard:" + guard_kind(summary.get("message", ""))
        return out
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write(name: str, rows: list[dict], meta: dict) -> None:
    write_table(OUT / f"stability_{name}", rows, {**meta, "rows": rows})


STYLE = {
    "stable": dict(marker="o", color="tab:green", label="stable (bounded to the end)"),
    "guard:nan": dict(marker="X", color="tab:red", label="guard: NaN in the populations"),
    "guard:density": dict(marker="v", color="tab:purple", label="guard: negative density"),
    "guard:mach": dict(marker="^", color="tab:orange", label="guard: Mach > max_mach"),
    "guard:particle_speed": dict(marker="s", color="tab:brown", label="guard: particle speed"),
    "guard:particle_nan": dict(marker="P", color="tab:red", label="guard: NaN in the particles"),
    "refused": dict(marker="D", color="tab:gray", label="refused at construction (ConfigError)"),
    "nan_escaped": dict(marker="*", color="black", label="NaN escaped into the files (bug)"),
}


def plt_module():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def scatter_classes(ax, xs, ys, classes):
    for cls, style in STYLE.items():
        sel = [i for i, c in enumerate(classes) if c == cls]
        if sel:
            ax.scatter([xs[i] for i in sel], [ys[i] for i in sel], s=60, marker=style["marker"], color=style["color"],
                       label=style["label"], zorder=3, edgecolors="k", linewidths=0.4)


def _worker_init(fp: int, threads: int) -> None:
    from taichi_lbmdem import runtime

    runtime.init("cpu", fp, threads=threads)


def in_workers(fn, points, args) -> list:
    """fn over points in a fresh worker process every 15 points: one process building more than
    ~70 Simulations segfaulted inside Taichi (twice, in libc), so long sweeps are split."""
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(1, initializer=_worker_init, initargs=(args.fp, args.threads),
                                      maxtasksperchild=15) as pool:
        return pool.map(fn, points, chunksize=1)


# ------------------------------------------------------------------------------ 1. tau maps per operator
OPERATORS = ("bgk", "trt", "mrt")
OPERATOR_COLOUR = {"bgk": "tab:blue", "trt": "tab:orange", "mrt": "tab:green"}


def tau_sweep(name: str, point_fn, taus, drives, edges: dict, steps: int, drive_key: str, args) -> list[dict]:
    """Every (operator, tau, drive) of the coarse grid plus each operator's edge refinement, run in
    workers; one row per point. ``--taus`` / ``--drives`` replace the grid and drop the refinement
    (a subset run, merged into the earlier rows with ``--merge``)."""
    if args.taus or args.drives:
        taus = args.taus or taus
        drives = args.drives or drives
        edges = {}
    points = [(op, tau, drive) for op in args.operators for tau in taus for drive in drives]
    points += [(op, tau, drive) for op in args.operators for tau, drive in edges.get(op, [])]
    results = in_workers(point_fn, [(op, tau, drive, steps) for op, tau, drive in points], args)
    rows = []
    for (op, tau, drive), res in zip(points, results):
        rows.append({"collision": op, "tau": tau, "nu": (tau - 0.5) / 3, drive_key: drive, **res})
        print(f"{name} {op} tau={tau:.5f} {drive_key}={drive}: {res['cls']} at step {res['steps']} "
              f"peak u {res.get('peak_speed', float('nan')):.3g} {res['message'][:80]}", flush=True)
    return rows


def merged(name: str, rows: list[dict], keys: tuple, args, defaults: dict | None = None) -> list[dict]:
    """With --merge: the rows of benchmarks/out/stability_<name>.json, those at the same keys
    replaced by the new ones; without: the new rows. ``defaults`` fills keys that older rows lack
    (rows written before the operator axis are BGK's)."""
    path = OUT / f"stability_{name}.json"
    if not args.merge or not path.exists():
        return rows
    defaults = {"collision": "bgk", **(defaults or {})}
    old = json.loads(path.read_text())["rows"]
    for r in old:
        for k, v in defaults.items():
            r.setdefault(k, v)
    new = {tuple(r[k] for k in keys) for r in rows}
    return [r for r in old if tuple(r[k] for k in keys) not in new] + rows


COUPLINGS = ("inamuro", "inamuro_exact", "bounce_back", "psm")


def coupling_mode(args) -> bool:
    """Whether the particle maps run other couplings than the default: they then write
    stability_<map>_couplings.* with one panel per coupling (the default maps stay as they are)."""
    return list(args.couplings) != ["inamuro"]


def map_name(name: str, args) -> str:
    return f"{name}_couplings" if coupling_mode(args) else name


def present_couplings(rows) -> list[str]:
    return list(dict.fromkeys(r.get("coupling", "inamuro") for r in rows))


def coupling_panels(plt, couplings, width: float = 4.6, height: float = 4.6, sharey: bool = True):
    fig, axes = plt.subplots(1, len(couplings), figsize=(width * len(couplings) + 3.0, height), sharey=sharey,
                             squeeze=False)
    return fig, dict(zip(couplings, axes[0]))


def operator_panels(plt, operators):
    fig, axes = plt.subplots(1, len(operators), figsize=(4.6 * len(operators) + 3.0, 5.2), sharey=True, squeeze=False)
    return fig, dict(zip(operators, axes[0]))


def present_operators(rows) -> list[str]:
    return [op for op in OPERATORS if any(r.get("collision", "bgk") == op for r in rows)]


def smallest_stable(rows, drive_key: str) -> dict:
    """{drive: smallest stable tau - 1/2} over the stable rows."""
    edge = {}
    for r in rows:
        if r["cls"] == "stable":
            edge[r[drive_key]] = min(edge.get(r[drive_key], 9.0), r["tau"] - 0.5)
    return edge


# ------------------------------------------------------------------------------ 1a. cavity
CAVITY_N = 33
CAVITY_TAUS = [0.5 + d for d in np.geomspace(5e-4, 1.0, 8)]
CAVITY_U = [0.02, 0.05, 0.1, 0.2, 0.28, 0.35]
# refinement around each operator's edge found by its coarse sweep (BGK: unstable at
# tau = 0.538, stable at 0.614; TRT and MRT: unstable at 0.5044, stable at 0.5129)
CAVITY_EDGE = {
    "bgk": [(tau, lid) for tau in (0.55, 0.565, 0.58, 0.595) for lid in (0.02, 0.1, 0.2)],
    "trt": [(tau, lid) for tau in (0.505, 0.51) for lid in (0.02, 0.05, 0.1, 0.2)],
    "mrt": [(tau, lid) for tau in (0.502, 0.505, 0.51) for lid in (0.02, 0.05, 0.1, 0.2)],
}


def cavity_scene(tau: float, lid: float, n: int = CAVITY_N, steps: int = 3000, collision: str = "bgk"):
    from taichi_lbmdem.scene import Face, Scene, Wall

    walls = {Face.LEFT: Wall(), Face.RIGHT: Wall(), Face.BOTTOM: Wall(), Face.TOP: Wall((lid, 0.0))}
    scene = Scene("cavity", n, n, tau, steps=steps, walls=walls, output_every=100, collision=collision)
    c = n // 2
    scene.add_diagnostic("centre_u", lambda sim: float(sim.velocity()[c, c, 0]))
    return scene


def classified_point(build, steps: int) -> dict:
    """Build a scene, run it through the guarded runner, classify it, and time it."""
    t0 = time.perf_counter()
    res = run_classified(build(), steps)
    res.pop("last_row", None)
    res["seconds"] = time.perf_counter() - t0
    return res


def _cavity_point(point) -> dict:
    op, tau, lid, steps = point
    return classified_point(lambda: cavity_scene(tau, lid, steps=steps, collision=op), steps)


def section_cavity(args) -> None:
    steps = 3000
    rows = tau_sweep("cavity", _cavity_point, CAVITY_TAUS, CAVITY_U, CAVITY_EDGE, steps, "lid_speed", args)
    for row in rows:
        row["grid_reynolds"] = row["lid_speed"] / row["nu"]
        row["reynolds"] = row["lid_speed"] * (CAVITY_N - 1) / row["nu"]
    rows = merged("cavity", rows, ("collision", "tau", "lid_speed"), args)
    write("cavity", rows, {"n": CAVITY_N, "steps": steps, "max_mach": MACH_LIMIT, "fp": args.fp})
    plot_cavity(rows, steps)


def plot_cavity(rows, steps) -> None:
    plt = plt_module()
    operators = present_operators(rows)
    fig, axes = operator_panels(plt, operators)
    nus = np.geomspace(3e-4, 1.2, 50)
    for op, ax in axes.items():
        mine = [r for r in rows if r.get("collision", "bgk") == op]
        scatter_classes(ax, [r["tau"] - 0.5 for r in mine], [r["lid_speed"] for r in mine], [r["cls"] for r in mine])
        ax.axhline(MACH_LIMIT * CS, color="tab:orange", ls="--",
                   label=f"Mach guard: U = {MACH_LIMIT} c_s = {MACH_LIMIT * CS:.3f}")
        for re_g, ls in ((1.0, ":"), (10.0, "-.")):
            ax.plot(nus, re_g * nus / 3, ls=ls, color="k", lw=1, label=f"grid Reynolds U dx / nu = {re_g:g}")
        edge = smallest_stable(mine, "lid_speed")
        if edge:  # the measured edge: the smallest tau - 1/2 that was stable at each U
            us = sorted(edge)
            ax.plot([edge[u] for u in us], us, color="tab:green", lw=2, alpha=0.5,
                    label="measured edge (smallest stable tau)")
            ys = [0.01] + us + [MACH_LIMIT * CS]
            xs = [edge[us[0]]] + [edge[u] for u in us] + [edge[us[-1]]]
            ax.fill_betweenx(ys, xs, 1.5, color="tab:green", alpha=0.08, label="safe region (measured)")
        ax.set_xlim(3e-4, 1.5)
        ax.set_ylim(0.01, 0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(op.upper())
        ax.set_xlabel("tau - 1/2  (nu = (tau - 1/2)/3)")
    save_panels(fig, axes, "lid speed U [lattice units per step]",
                f"lid-driven cavity {CAVITY_N}^2, {steps} steps: stability map per collision operator", "cavity")


def save_panels(fig, axes: dict, ylabel: str, title: str, name: str) -> None:
    """The shared y label, one legend beside the last panel, the title, assets/stability_<name>.png."""
    first = next(iter(axes.values()))
    first.set_ylabel(ylabel)
    handles, labels = {}, []
    for ax in axes.values():
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            if lb not in handles:
                handles[lb] = hd
                labels.append(lb)
    list(axes.values())[-1].legend([handles[lb] for lb in labels], labels, fontsize=7, loc="upper left",
                                   bbox_to_anchor=(1.02, 1.0))
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(ASSETS / f"stability_{name}.png", dpi=110)


def save_map(fig, ax, xlabel: str, ylabel: str, title: str, name: str, log_x: bool = True,
             legend_beside: bool = True) -> None:
    """Log axes (y always, x unless log_x=False), labels, the legend (beside the map or inside),
    and assets/stability_<name>.png."""
    if log_x:
        ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if legend_beside:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    else:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ASSETS / f"stability_{name}.png", dpi=110)


# ------------------------------------------------------------------------------ 1b. porous
POROUS_TAUS = [0.5 + d for d in (0.003, 0.02, 0.15, 1.0)]
POROUS_DP = [2e-3, 8e-3, 3e-2, 1e-1]
# refinement around each operator's edge found by its coarse sweep (BGK: unstable at tau = 0.52,
# stable at 0.65)
POROUS_EDGE = {
    "bgk": [(tau, dp) for tau in (0.55, 0.6) for dp in (8e-3, 3e-2)],
    "trt": [(tau, dp) for tau in (0.51,) for dp in (8e-3, 2e-2, 3e-2)],
    "mrt": [(tau, dp) for tau in (0.51,) for dp in (8e-3, 2e-2, 3e-2)],
}


def porous_scene(tau: float, dp1: float, steps: int, collision: str = "bgk"):
    from taichi_lbmdem.loader import build_scene

    scene, _ = build_scene(str(ROOT / "scenes" / "porous.py"),
                           [f"tau={tau!r}", f"dp1={dp1!r}", "fines=8", f"steps={steps}", "output_every=100",
                            "frame_every=0", "stress_points=50", f"collision={collision}"])
    return scene


def _porous_point(point) -> dict:
    op, tau, dp, steps = point
    return classified_point(lambda: porous_scene(tau, dp, steps, op), steps)


def section_porous(args) -> None:
    steps = args.porous_steps
    rows = tau_sweep("porous", _porous_point, POROUS_TAUS, POROUS_DP, POROUS_EDGE, steps, "dp1", args)
    for row in rows:
        row["run_steps"] = steps
    rows = merged("porous", rows, ("collision", "tau", "dp1", "run_steps"), args, {"run_steps": 1500})
    write("porous", rows, {"steps": steps, "fines": 8, "max_mach": MACH_LIMIT, "fp": args.fp})
    plot_porous(rows, steps)


def plot_porous(rows, steps) -> None:
    plt = plt_module()
    operators = present_operators(rows)
    fig, axes = operator_panels(plt, operators)
    # Mach line: in Stokes flow u_max = C dp / nu; C fitted on the stable points
    fits = [r["peak_speed"] * r["nu"] / r["dp1"] for r in rows if r["cls"] == "stable" and r["peak_speed"] > 0]
    steps = min(r.get("run_steps", steps) for r in rows)  # the sweep's length; longer runs are labelled
    for op, ax in axes.items():
        mine = [r for r in rows if r.get("collision", "bgk") == op]
        longer = [r for r in mine if r.get("run_steps", steps) > steps]
        longest = {}  # the edge follows each point's longest run
        for r in mine:
            key = (r["tau"], r["dp1"])
            if r.get("run_steps", steps) >= longest.get(key, {}).get("run_steps", 0):
                longest[key] = r
        sweep = [r for r in mine if r.get("run_steps", steps) == steps]
        scatter_classes(ax, [r["tau"] - 0.5 for r in sweep], [r["dp1"] for r in sweep], [r["cls"] for r in sweep])
        for ok in (True, False):  # the longer runs as rings around the sweep's markers
            sel = [r for r in longer if (r["cls"] == "stable") == ok]
            if sel:
                n = max(r["run_steps"] for r in sel)
                ax.scatter([r["tau"] - 0.5 for r in sel], [r["dp1"] for r in sel], s=260, facecolors="none",
                           edgecolors="tab:green" if ok else "tab:red", linewidths=1.8, zorder=2,
                           label=f"ring: {'stable' if ok else 'stopped by a guard'} in a {n}-step run")
        if fits:
            c = float(np.median(fits))
            nus = np.geomspace(5e-4, 1.0, 50) / 3
            ax.plot(nus * 3, MACH_LIMIT * CS * nus / c, "--", color="tab:orange",
                    label=f"Mach guard if u_max = C dp/nu (C = {c:.3g} fitted on stable points)")
        ax.axhline(8e-3 * 2.5, color="tab:gray", ls=":", label="model 2: dp = 2.5 x 8e-3")
        edge = smallest_stable(list(longest.values()), "dp1")
        if edge:  # the smallest stable tau - 1/2 at each pressure drop
            dps = sorted(edge)
            ax.plot([edge[d] for d in dps], dps, color="tab:green", lw=2, alpha=0.5,
                    label="measured edge (smallest stable tau)")
            ax.fill_betweenx(dps, [edge[d] for d in dps], 1.5, color="tab:green", alpha=0.08,
                             label="safe region (measured)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(op.upper())
        ax.set_xlabel("tau - 1/2")
    save_panels(fig, axes, "pressure drop dp1 per period [lattice pressure]",
                f"porous scene (350 x 100, 8 fines), {steps} steps (rings: longer runs): stability map per "
                "collision operator", "porous")


# ------------------------------------------------------------------------------ 1c. settling
# A disc of D = 20 settling from rest down the middle of a closed channel 10 D wide and
# SETTLING_HEIGHT D tall, rho_s / rho_f = 2, at a Galilei number Ga = sqrt((rho_s/rho_f - 1) g D^3) / nu.
SETTLING_D = 20.0
SETTLING_HEIGHT = 20  # channel height in diameters
SETTLING_RATIO = 2.0
SETTLING_TAUS = [0.51, 0.52, 0.55, 0.6, 0.7]
SETTLING_GA = [10.0, 30.0, 55.0, 80.0]
SETTLING_EDGE: dict = {}
TERMINAL_CHANGE = 0.01  # terminal: the speed changed by less than 1 % over the last diameter travelled


def settling_gravity(tau: float, ga: float, d: float = SETTLING_D, ratio: float = SETTLING_RATIO) -> float:
    """g from Ga = sqrt((rho_s/rho_f - 1) g D^3) / nu, nu = (tau - 1/2)/3."""
    nu = (tau - 0.5) / 3.0
    return ga * ga * nu * nu / ((ratio - 1.0) * d**3)


def settling_scene(tau: float, ga: float, collision: str = "bgk", d: float = SETTLING_D,
                   height: int = SETTLING_HEIGHT, coupling: str = "inamuro"):
    from taichi_lbmdem.scene import Face, Scene, Wall

    nx, ny = int(10 * d) + 1, int(height * d) + 1
    scene = Scene("settling", nx, ny, tau, walls={f: Wall() for f in Face}, output_every=100, collision=collision)
    scene.add_particles([(nx - 1) / 2], [ny - 1 - 1.5 * d], [d], [SETTLING_RATIO],
                        gravity=(0.0, -settling_gravity(tau, ga, d)), coupling=coupling)
    return scene


def settling_run(point) -> dict:
    """Run until terminal speed (TERMINAL_CHANGE over one diameter, after 4 D of travel), the disc
    3 D above the bottom, or a guard; the guards of runner.check_state every 100 steps."""
    from taichi_lbmdem.errors import DivergenceError
    from taichi_lbmdem.runner import check_state
    from taichi_lbmdem.simulation import Simulation

    op, tau, ga, max_steps, coupling = point
    t0 = time.perf_counter()
    scene = settling_scene(tau, ga, op, coupling=coupling)
    sim = Simulation(scene)
    nu = (tau - 0.5) / 3.0
    y0 = float(sim.particles.state.pos.to_numpy()[0, 1])
    track, cls, message, terminal = [], "stable", "", False
    while sim.step_count < max_steps:
        sim.advance(100)
        try:
            check_state(sim, MACH_LIMIT)
        except DivergenceError as exc:
            cls, message = "guard:" + guard_kind(str(exc)), str(exc)
            break
        y = float(sim.particles.state.pos.to_numpy()[0, 1])
        v = -float(sim.particles.state.vel.to_numpy()[0, 1])
        track.append((y, v))
        back = [vv for yy, vv in track if yy >= y + SETTLING_D]  # the speed one diameter higher up
        if y0 - y > 4 * SETTLING_D and back and abs(v - back[-1]) < TERMINAL_CHANGE * v:
            terminal = True
            break
        if y < 3.5 * SETTLING_D:
            break
    speed = track[-1][1] if track else float("nan")
    return {"cls": cls, "message": message, "steps": sim.step_count, "terminal": terminal,
            "settling_speed": speed, "particle_reynolds": speed * SETTLING_D / nu,
            "travelled_D": (y0 - track[-1][0]) / SETTLING_D if track else 0.0,
            "max_speed": sim.max_speed() if cls == "stable" else float("nan"), "gravity": settling_gravity(tau, ga),
            "seconds": time.perf_counter() - t0}


def section_settling(args) -> None:
    taus = args.taus or SETTLING_TAUS
    gas = args.drives or SETTLING_GA
    points = [(op, tau, ga, cp) for cp in args.couplings for op in args.operators for tau in taus for ga in gas]
    if not (args.taus or args.drives):
        points += [(op, tau, ga, cp) for cp in args.couplings for op in args.operators
                   for tau, ga in SETTLING_EDGE.get(op, [])]
    results = in_workers(settling_run, [(op, tau, ga, args.settling_steps, cp) for op, tau, ga, cp in points], args)
    rows = []
    for (op, tau, ga, cp), res in zip(points, results):
        rows.append({"collision": op, "coupling": cp, "tau": tau, "nu": (tau - 0.5) / 3, "galilei": ga, "fp": args.fp,
                     **res})
        print(f"settling {cp} {op} tau={tau} Ga={ga}: {res['cls']} at step {res['steps']}, terminal {res['terminal']}, "
              f"Re_p {res['particle_reynolds']:.3g}, travelled {res['travelled_D']:.1f} D {res['message'][:70]}",
              flush=True)
    name = map_name("settling", args)
    rows = merged(name, rows, ("coupling", "collision", "tau", "galilei"), args, {"coupling": "inamuro"})
    meta = {"D": SETTLING_D, "width_D": 10, "height_D": SETTLING_HEIGHT, "density_ratio": SETTLING_RATIO,
            "max_steps": args.settling_steps, "terminal_change": TERMINAL_CHANGE, "fp": args.fp}
    write(name, rows, meta)
    plot_settling(rows, name)


def plot_settling(rows, name: str = "settling") -> None:
    """One panel per collision operator, or, for the couplings map, per (coupling, operator)."""
    plt = plt_module()
    panels = [(cp, op) for cp in present_couplings(rows) for op in present_operators(rows)
              if any(r.get("coupling", "inamuro") == cp and r["collision"] == op for r in rows)]
    by_coupling = name.endswith("_couplings")
    if by_coupling:
        fig, axes = coupling_panels(plt, panels)
    else:
        fig, axes = operator_panels(plt, [op for _, op in panels])
        axes = {(cp, op): axes[op] for cp, op in panels}
    for (cp, op), ax in axes.items():
        mine = [r for r in rows if r["collision"] == op and r.get("coupling", "inamuro") == cp]
        scatter_classes(ax, [r["tau"] - 0.5 for r in mine], [r["galilei"] for r in mine], [r["cls"] for r in mine])
        for r in mine:
            if r["cls"] == "stable":
                label = f"Re {r['particle_reynolds']:.0f}" + ("" if r["terminal"] else " (not terminal)")
                ax.annotate(label, (r["tau"] - 0.5, r["galilei"]), fontsize=6, xytext=(5, 4),
                            textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(3e-3, 0.5)
        ax.set_ylim(5, 150)
        ax.set_title(f"{cp}, {op.upper()}" if by_coupling else op.upper())
        ax.set_xlabel("tau - 1/2")
    save_panels(fig, axes, "Galilei number Ga = sqrt((rho_s/rho_f - 1) g D^3) / nu",
                f"D = {SETTLING_D:g} disc settling in a closed channel 10 D wide (rho_s/rho_f = {SETTLING_RATIO:g}); "
                "each run ends at terminal speed or at a guard; labels: particle Reynolds number U D / nu at the end",
                name)


# ------------------------------------------------------------------------------ 2. DEM
DEM_STIFFNESS = [1.0, 10.0, 100.0, 1e3, 1e4, 1e5]
DEM_SUBSTEPS = [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 256, 512]
DEM_RESTITUTIONS = [0.9, 0.3]


def impact_restitution(ps, h: float, v: float, radius: float, t_c: float) -> tuple[float, float]:
    """Drop the disc on the bottom wall with sub-step h (the real kernel, any h); returns
    (measured restitution, largest overlap / R). nan if it never left the wall within 10 t_c."""
    y0 = radius + 0.5 * v

    def reset():  # a clean start: no contact history, no remembered acceleration
        for field in (ps.state.acc_prev, ps.state.alpha_prev, ps.state.f_contact, ps.state.t_contact):
            field.fill(0.0)
        ps.set_state(x=[10.0], y=[10.0], vx=[0.0], vy=[0.0], omega=[0.0])
        ps._advance(2, 0.01)  # out of contact: the wall's slot is dropped
        for field in (ps.state.acc_prev, ps.state.alpha_prev, ps.state.f_contact, ps.state.t_contact):
            field.fill(0.0)

    reset()
    ps.set_state(x=[10.0], y=[y0], vx=[0.0], vy=[-v], omega=[0.0])
    per_chunk = max(1, int(math.ceil(0.25 * t_c / h)))
    t, t_end = 0.0, 0.5 / v + 10 * t_c
    deepest = 0.0
    while t < t_end:
        ps._advance(per_chunk, h)
        t += per_chunk * h
        s = ps.snapshot()
        y, vy = float(s["y"][0]), float(s["vy"][0])
        if not (math.isfinite(y) and math.isfinite(vy)):
            return float("inf"), float("inf")
        deepest = max(deepest, (radius - y) / radius)
        if y > radius and vy > 0:
            return vy / v, deepest
        if deepest > 1.0:
            return float("inf"), deepest
    return float("nan"), deepest


def section_dem(args) -> None:
    from taichi_lbmdem.dem import ContactParams
    from taichi_lbmdem.errors import ConfigError
    from taichi_lbmdem.particles import ParticleSystem

    R, rho, v = 2.0, 2.0, 0.01
    rows = []
    for e in DEM_RESTITUTIONS:
        for k in DEM_STIFFNESS:
            contact = ContactParams(restitution=e, friction=0.0, stiffness=k)
            ps = ParticleSystem([10.0], [R + 1.0], [2 * R], [rho], nx=20, ny=20, walls=("left", "right", "bottom", "top"),
                                contact=contact)
            law = ps.dem.law
            m = float(ps.props.mass_np[0])
            t_c = law.contact_time(m)
            omega_n = math.sqrt(k / m)
            # the constructor's answer at the edge: substeps just below the safe minimum is refused
            s_min = math.ceil(1.0 / law.dt_safe - 1e-9)
            s_min += 1.0 / s_min > law.dt_safe
            refusal = ""
            if s_min > 1:
                try:
                    ParticleSystem([10.0], [R + 1.0], [2 * R], [rho], nx=20, ny=20,
                                   walls=("left", "right", "bottom", "top"),
                                   contact=ContactParams(restitution=e, friction=0.0, stiffness=k, substeps=s_min - 1))
                    refusal = "ACCEPTED (bug)"
                except ConfigError as exc:
                    refusal = str(exc)
            for s in [n for n in DEM_SUBSTEPS if n != law.n_substeps] + [law.n_substeps]:
                h = 1.0 / s
                refused = h > law.dt_safe  # the rule of ContactLaw (checked at the edge above)
                e_meas, overlap = impact_restitution(ps, h, v, R, t_c)
                if not math.isfinite(e_meas) and not math.isnan(e_meas):
                    outcome = "unstable"
                elif math.isnan(e_meas):
                    outcome = "stuck"
                elif e_meas > 1.0 + 1e-6:
                    outcome = "energy_growth"
                elif abs(e_meas / e - 1) <= 0.03:
                    outcome = "accurate"
                else:
                    outcome = "inaccurate"
                rows.append({"restitution": e, "stiffness": k, "mass": m, "omega_n": omega_n, "t_contact": t_c,
                             "substeps": s, "h": h, "h_omega": h * omega_n, "h_per_tc": h / t_c,
                             "dt_critical": law.dt_critical, "dt_safe": law.dt_safe, "auto_substeps": law.n_substeps, "auto": s == law.n_substeps,
                             "refused": refused, "refusal": refusal, "e_measured": e_meas, "max_overlap_over_R": overlap,
                             "outcome": outcome})
            print(f"dem e={e} k={k:g}: auto substeps {law.n_substeps}, dt_crit {law.dt_critical:.4g}, "
                  f"auto e={rows[-1]['e_measured']:.4f}", flush=True)
    write("dem", rows, {"radius": R, "density": rho, "impact_speed": v})
    plt = plt_module()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), sharey=True)
    colours = {"accurate": "tab:green", "inaccurate": "gold", "energy_growth": "tab:red", "unstable": "black",
               "stuck": "tab:blue"}
    names = {"accurate": "|e_meas/e - 1| <= 3 %", "inaccurate": "bounded, e off by > 3 %",
             "energy_growth": "e_meas > 1 (energy grows)", "unstable": "blow-up", "stuck": "never left the wall"}
    for ax, e in zip(axes, DEM_RESTITUTIONS):
        sel = [r for r in rows if r["restitution"] == e and not r["auto"]]
        for outcome, col in colours.items():
            for refused in (False, True):
                pts = [r for r in sel if r["outcome"] == outcome and r["refused"] == refused]
                if pts:
                    ax.scatter([r["stiffness"] for r in pts], [r["h"] for r in pts], color=col,
                               marker="x" if refused else "o", s=50 if refused else 40, zorder=3,
                               label=f"{names[outcome]}{' (refused if asked)' if refused else ''}")
        auto = [r for r in rows if r["restitution"] == e and r["auto"]]
        ks = [r["stiffness"] for r in auto]
        ax.plot(ks, [r["dt_critical"] for r in auto], "r:", label="linear stability limit h_crit (dem.critical_step)")
        ax.plot(ks, [r["dt_safe"] for r in auto], "r-", lw=2,
                label="refusal: h > min(h_crit, t_c/4) (ConfigError naming substeps)")
        ax.plot(ks, [r["h"] for r in auto], "g-", marker="*", ms=10,
                label="automatic sub-step t_c / 20 (e measured " +
                      ", ".join(f"{r['e_measured']:.3f}" for r in auto) + ")")
        ax.axhline(1.0, color="gray", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("normal stiffness k_n [lattice force per unit depth / dx]")
        ax.set_title(f"asked restitution e = {e}")
    axes[0].set_ylabel("DEM sub-step h = 1 / substeps [fluid steps]")
    handles, labels = [], []
    for ax in axes:
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            key = lb.split(" (e measured")[0]
            if key not in [known.split(" (e measured")[0] for known in labels]:
                handles.append(hd)
                labels.append(lb if "e measured" not in lb else key + " (e measured in the CSV: within 3 %)")
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=3)
    fig.suptitle("DEM: one disc (D = 4, rho_s = 2) hitting a wall at 0.01; x: refused if asked as substeps")
    fig.tight_layout(rect=(0, 0.14, 1, 1))
    fig.savefig(ASSETS / "stability_dem.png", dpi=110)


# ------------------------------------------------------------------------------ 3a. density ratio
DENSITY_RATIOS = [0.1, 0.2, 0.3, 0.5, 0.7, 0.9, 1.0, 2.0, 5.0, 10.0]
DENSITY_RATIOS_COARSE = [0.1, 0.2, 0.3, 0.5, 2.0, 10.0]  # the couplings map (2.0: the Stokes reference)


def density_scene(ratio: float, steps: int, g: float = 1e-5, coupling: str = "inamuro"):
    from taichi_lbmdem.scene import Face, Scene, Wall

    nx, ny = 41, 81
    scene = Scene("density", nx, ny, 1.0, steps=steps, walls={f: Wall() for f in Face}, output_every=100)
    y0 = 25.0 if ratio < 1 else 55.0
    scene.add_particles([20.0], [y0], [10.0], [ratio], gravity=(0.0, -g), coupling=coupling)
    scene.add_diagnostic("disc_vy", lambda sim: float(sim.particles.state.vel.to_numpy()[0, 1]))
    scene.add_diagnostic("disc_y", lambda sim: float(sim.particles.state.pos.to_numpy()[0, 1]))
    return scene


def section_density(args) -> None:
    from taichi_lbmdem import simulation
    from taichi_lbmdem.boundary import CouplingKind

    rows = []
    steps = 3000
    saved = simulation.MIN_DENSITY_RATIO
    saved_by_coupling = dict(simulation.MIN_DENSITY_RATIO_BY_COUPLING)
    ratios = DENSITY_RATIOS_COARSE if coupling_mode(args) else DENSITY_RATIOS
    for coupling in args.couplings:
        mine = []
        floor = max(saved, saved_by_coupling.get(CouplingKind(coupling), 0.0))
        for ratio in ratios:
            # the real refusal first; then the same run with the refusal lifted, to see what it prevents
            refused = ratio < floor
            if refused:
                simulation.MIN_DENSITY_RATIO = 0.0
                simulation.MIN_DENSITY_RATIO_BY_COUPLING.clear()
            try:
                res = run_classified(density_scene(ratio, steps, coupling=coupling), steps)
            finally:
                simulation.MIN_DENSITY_RATIO = saved
                simulation.MIN_DENSITY_RATIO_BY_COUPLING.update(saved_by_coupling)
            last = res.pop("last_row", {})
            vy = last.get("disc_vy", float("nan")) if res["cls"] == "stable" else float("nan")
            mine.append({"coupling": coupling, "density_ratio": ratio, "refused_by_default": refused, **res,
                         "terminal_vy": vy, "speed_per_excess": vy / (ratio - 1.0) if ratio != 1.0 else float("nan")})
            print(f"density {coupling} {ratio}: {res['cls']} vy {vy:.3g} {res['message'][:80]}", flush=True)
        ref = next((r["speed_per_excess"] for r in mine if r["density_ratio"] == 2.0), float("nan"))
        for r in mine:
            r["drift_vs_linear"] = r["speed_per_excess"] / ref - 1.0
        rows += mine
    name = map_name("density", args)
    write(name, rows, {"steps": steps, "g": 1e-5, "tau": 1.0, "D": 10, "box": [41, 81], "min_density_ratio": saved})
    plot_density(rows, steps, saved, name)


def plot_density(rows, steps, saved, name: str = "density") -> None:
    """One chart, or for the couplings map one panel per coupling (each against its own ratio-2 speed)."""
    plt = plt_module()
    couplings = present_couplings(rows)
    if name.endswith("_couplings"):
        fig, axes = coupling_panels(plt, couplings)
    else:
        fig, ax = plt.subplots(figsize=(8, 5))
        axes = {couplings[0]: ax}
    for coupling, ax in axes.items():
        draw_density(ax, [r for r in rows if r.get("coupling", "inamuro") == coupling], steps, saved)
        if len(axes) > 1:
            ax.set_title(f"{coupling}: D = 10 disc, 41 x 81 box, g = 1e-5, tau = 1", fontsize=9)
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(ASSETS / f"stability_{name}.png", dpi=110)


def draw_density(ax, rows, steps, saved) -> None:
    ref = next((r["speed_per_excess"] for r in rows if r["density_ratio"] == 2.0), float("nan"))
    x = [r["density_ratio"] for r in rows if r["density_ratio"] != 1.0]
    fill = abs(ref) * 0.5 if math.isfinite(ref) else 1e-4  # where a run without a speed is drawn
    y = [abs(r["speed_per_excess"]) if math.isfinite(r["speed_per_excess"]) else fill
         for r in rows if r["density_ratio"] != 1.0]
    classes = [("refused" if r["refused_by_default"] and r["cls"] == "stable" else r["cls"])
               for r in rows if r["density_ratio"] != 1.0]
    scatter_classes(ax, x, y, classes)
    for xx, yy, r in zip(x, y, [r for r in rows if r["density_ratio"] != 1.0]):
        if r["refused_by_default"]:
            ax.annotate(f"refused; lifted: {r['cls']}", (xx, yy), fontsize=7, xytext=(4, -10), textcoords="offset points")
    ax.axhline(abs(ref), color="k", ls=":", lw=1, label="Stokes drag: |v| / |rho_s/rho_f - 1| constant (value at 2)")
    ax.axvline(saved, color="tab:gray", ls="--", label=f"MIN_DENSITY_RATIO = {saved}: refused below")
    ax.axvspan(saved, 10.5, color="tab:green", alpha=0.05)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("density ratio rho_s / rho_f")
    ax.set_ylabel(f"|v_y| / |rho_s/rho_f - 1| at step {steps} [lattice units]")
    ax.set_title("D = 10 disc, closed 41 x 81 box, g = 1e-5, tau = 1 (ratio 1: no force, not plotted)", fontsize=10)
    ax.legend(fontsize=7)


# ------------------------------------------------------------------------------ 3b. particle speed
SPEEDS = [0.01, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]
SPEEDS_COARSE = [0.05, 0.15, 0.25, 0.3, 0.4, 0.5]  # the couplings map


def speed_scene(speed: float, max_mach: float = MACH_LIMIT, ratio: float = 100.0, coupling: str = "inamuro"):
    from taichi_lbmdem.scene import Face, Scene, Wall

    scene = Scene("speed", 80, 41, 0.8, steps=200, walls={Face.BOTTOM: Wall(), Face.TOP: Wall()}, output_every=20,
                  max_mach=max_mach)
    scene.add_particles([20.0], [20.0], [8.0], [ratio], vx=[speed], coupling=coupling)
    return scene


def section_speed(args) -> None:
    from taichi_lbmdem import simulation
    from taichi_lbmdem.simulation import Simulation

    rows = []
    saved = simulation.MAX_PARTICLE_SPEED
    points = [(cp, u) for cp in args.couplings for u in (SPEEDS_COARSE if coupling_mode(args) else SPEEDS)]
    for coupling, u in points:
        # unguarded: what happens to the fluid (construction check lifted, Mach guard off)
        simulation.MAX_PARTICLE_SPEED = 10.0
        try:
            sim = Simulation(speed_scene(u, max_mach=100.0, coupling=coupling))
        finally:
            simulation.MAX_PARTICLE_SPEED = saved
        worst_ratio, rho_min, blew = 0.0, 1.0, False
        for _ in range(10):
            sim.advance(20)
            vx = float(sim.particles.state.vel.to_numpy()[0, 0])
            umax = sim.max_speed()
            if not (math.isfinite(vx) and math.isfinite(umax)):
                blew = True
                break
            worst_ratio = max(worst_ratio, umax / max(abs(vx), 1e-12))
            rho_min = min(rho_min, sim.min_density())
        outcome = "blow_up" if blew or rho_min <= 0 else ("overshoot" if worst_ratio > 1.3 else "bounded")
        # guarded: the real runner and construction check
        res = run_classified(speed_scene(u, coupling=coupling), 200)
        res.pop("last_row", None)
        rows.append({"coupling": coupling, "speed": u, "unguarded_outcome": outcome,
                     "fluid_over_disc_speed": worst_ratio, "min_density": rho_min, **res})
        print(f"speed {coupling} {u}: unguarded {outcome} (u_max/U {worst_ratio:.3g}, rho_min {rho_min:.3g}); guarded {res['cls']} "
              f"{res['message'][:90]}", flush=True)
    name = map_name("speed", args)
    write(name, rows, {"D": 8, "density": 100, "tau": 0.8, "grid": [80, 41], "max_particle_speed": saved})
    plt = plt_module()
    couplings = present_couplings(rows)
    if coupling_mode(args):
        fig, axes = coupling_panels(plt, couplings)
    else:
        fig, ax = plt.subplots(figsize=(8, 5))
        axes = {couplings[0]: ax}
    for coupling, ax in axes.items():
        draw_speed(ax, [r for r in rows if r.get("coupling", "inamuro") == coupling], saved)
        if len(axes) > 1:
            ax.set_title(coupling)
    fig.tight_layout()
    fig.savefig(ASSETS / f"stability_{name}.png", dpi=110)


def draw_speed(ax, rows, saved) -> None:
    x = [r["speed"] for r in rows]
    y = [r["fluid_over_disc_speed"] if r["unguarded_outcome"] != "blow_up" else 5.0 for r in rows]
    ax.plot(x, y, "k-", lw=0.8)
    scatter_classes(ax, x, y, [r["cls"] for r in rows])
    blown = [(r["speed"], yy) for r, yy in zip(rows, y) if r["unguarded_outcome"] == "blow_up"]
    if blown:
        ax.annotate("NaN within 20 steps without guards", blown[0], fontsize=7, xytext=(-150, -15),
                    textcoords="offset points")
    ax.axvline(saved, color="tab:brown", ls="--", label=f"MAX_PARTICLE_SPEED = {saved}: refused / stopped above")
    ax.axvline(MACH_LIMIT * CS, color="tab:orange", ls=":", label=f"Mach guard: |u| = 0.5 c_s = {MACH_LIMIT * CS:.3f}")
    ax.axvspan(0, saved, color="tab:green", alpha=0.05)
    ax.set_xlabel("initial disc speed [lattice units per step] (D = 8, rho_s = 100, tau = 0.8)")
    ax.set_ylabel("max fluid speed / disc speed over 200 steps, guards off")
    ax.set_yscale("log")
    ax.set_title("a disc pushed through fluid at rest: markers = what the guarded run does")
    ax.legend(fontsize=7, loc="upper left")


# ------------------------------------------------------------------------------ 3c. gap
def gap_run(partner: str, tau: float = 0.8, radius: float = 5.0, v: float = 0.004,
            coupling: str = "inamuro") -> tuple[list[dict], dict]:
    """The approach, one row per step, and its outcome: {"cls": stable / guard:<check> (the runner's
    check_state every 25 steps) / refused, "message", "steps"}."""
    from taichi_lbmdem.errors import ConfigError, DivergenceError
    from taichi_lbmdem.runner import check_state
    from taichi_lbmdem.scene import Face, Scene, Wall
    from taichi_lbmdem.simulation import Simulation

    nu = (tau - 0.5) / 3
    scene = Scene("gap", 41, 61, tau, walls={f: Wall() for f in Face})
    if partner == "wall":
        scene.add_particles([20.0], [radius + 6.5], [2 * radius], [1000.0], vy=[-v], coupling=coupling)
        r_eff = radius
    else:
        scene.add_particles([20.0, 20.0], [12.0 + 2 * radius + 6.5, 12.0], [2 * radius] * 2, [1000.0, 1.0],
                            fixed=[False, True], vy=[-v, 0.0], coupling=coupling)
        r_eff = radius / 2
    try:
        sim = Simulation(scene)
    except ConfigError as exc:
        return [], {"partner": partner, "coupling": coupling, "cls": "refused", "message": str(exc), "steps": 0}
    rows = []
    outcome = {"partner": partner, "coupling": coupling, "cls": "stable", "message": ""}
    for step in range(2400):
        sim.advance(1)
        if (step + 1) % 25 == 0:
            try:
                check_state(sim, MACH_LIMIT)
            except DivergenceError as exc:
                outcome.update(cls="guard:" + guard_kind(str(exc)), message=str(exc))
                break
        p = sim.particles.state.pos.to_numpy()
        vel = sim.particles.state.vel.to_numpy()
        gap = p[0, 1] - radius if partner == "wall" else p[0, 1] - p[1, 1] - 2 * radius
        fh = float(sim.particles.state.f_hydro.to_numpy()[0, 1])
        fc = float(sim.particles.state.f_contact.to_numpy()[0, 1])
        u = -float(vel[0, 1])
        lub = 3 * math.sqrt(2) * math.pi * nu * u * (r_eff / max(gap, 1e-3)) ** 1.5
        rows.append({"partner": partner, "coupling": coupling, "step": step + 1, "gap": gap, "approach_speed": u, "f_hydro": fh,
                     "f_contact": fc, "lubrication": lub, "min_density": sim.min_density(),
                     "finite": bool(np.isfinite(sim.velocity()).all())})
        if vel[0, 1] > 0 and gap > 1.0:
            break
    outcome["steps"] = sim.step_count
    outcome["min_gap"] = min((r["gap"] for r in rows), default=float("nan"))
    return rows, outcome


def section_gap(args) -> None:
    rows, outcomes = [], []
    for coupling in args.couplings:
        for partner in ("wall", "disc"):
            mine, outcome = gap_run(partner, coupling=coupling)
            rows += mine
            outcomes.append(outcome)
            print(f"gap {coupling} {partner}: {outcome['cls']} at step {outcome['steps']}, min gap "
                  f"{outcome.get('min_gap', float('nan')):.3g} {outcome['message'][:80]}", flush=True)
    name = map_name("gap", args)
    write(name, rows, {"tau": 0.8, "radius": 5.0, "speed": 0.004, "density": 1000, "outcomes": outcomes})
    plot_gap(rows, outcomes, name)


def plot_gap(rows, outcomes, name: str = "gap") -> None:
    """One chart, or for the couplings map one panel per coupling, its outcomes in the title."""
    plt = plt_module()
    if not name.endswith("_couplings"):
        fig, ax = plt.subplots(figsize=(8, 5))
        draw_gap(ax, rows)
        save_map(fig, ax, "gap h [lattice units]", "hydrodynamic force F_y / approach speed U [lattice units]",
                 "D = 10 disc driven at U = 0.004 onto a wall / a fixed disc (tau = 0.8)", name, legend_beside=False)
        return
    fig, axes = coupling_panels(plt, list(dict.fromkeys(o["coupling"] for o in outcomes)))
    for coupling, ax in axes.items():
        draw_gap(ax, [r for r in rows if r["coupling"] == coupling])
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("gap h [lattice units]")
        said = "; ".join(f"{o['partner']}: {o['cls']}" for o in outcomes if o["coupling"] == coupling)
        ax.set_title(f"{coupling} ({said})", fontsize=8)
        ax.legend(fontsize=6)
    next(iter(axes.values())).set_ylabel("hydrodynamic force F_y / approach speed U [lattice units]")
    fig.suptitle("D = 10 disc driven at U = 0.004 onto a wall / a fixed disc (tau = 0.8), per coupling")
    fig.tight_layout()
    fig.savefig(ASSETS / f"stability_{name}.png", dpi=110)


def draw_gap(ax, rows) -> None:
    for partner, col in (("wall", "tab:blue"), ("disc", "tab:red")):
        mine = [r for r in rows if r["partner"] == partner]
        first = next((i for i, r in enumerate(mine) if r["f_contact"] != 0.0), len(mine))
        sel = [r for r in mine[:first] if r["approach_speed"] > 0 and r["gap"] > 0.01]  # approach, before contact
        g = np.array([r["gap"] for r in sel])
        ax.plot(g, [r["f_hydro"] / r["approach_speed"] for r in sel], color=col, label=f"measured F_y / U, {partner}")
        neg = [r for r in sel if r["f_hydro"] < 0]
        if neg:  # a force that pulls the disc on (invisible on the log axis otherwise)
            ax.plot([r["gap"] for r in neg], [-r["f_hydro"] / r["approach_speed"] for r in neg], color=col, ls="",
                    marker=".", markersize=2, label=f"-F_y / U where F_y < 0 (pulls the disc on), {partner}")
        ax.plot(g, [r["lubrication"] / r["approach_speed"] for r in sel], color=col, ls="--",
                label=f"lubrication 3 sqrt(2) pi mu (R_eff/h)^1.5, {partner}")
    ax.axvline(1.0, color="k", ls=":", label="gap = 1 dx: the stress circle (R + 1) touches the partner")


# ------------------------------------------------------------------------------ 3d. resolution
DIAMETERS = [2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0]


def fixed_disc_drag(n: int, diameter: float, dp: float, steps: int, tau: float = 1.0) -> float:
    from taichi_lbmdem.coupling import SurfaceStressConfig
    from taichi_lbmdem.scene import Scene
    from taichi_lbmdem.simulation import Simulation

    scene = Scene("drag", n, n, tau, steps=steps, pressure_drop=dp)
    scene.add_particles([n / 2], [n / 2], [diameter], [1.0], fixed=[True], fixed_forces=True,
                        stress=SurfaceStressConfig(points=400))
    sim = Simulation(scene)
    sim.advance(steps)
    return float(sim.particles.state.f_hydro.to_numpy()[0, 0]), float(sim.velocity()[..., 0].mean())


def drummond_tahir(c: float) -> float:
    """F / (mu U) of a square array of cylinders at solid fraction c, U the superficial velocity
    (Drummond & Tahir, Int. J. Multiphase Flow 10, 515 (1984); accurate to ~1 % for c < 0.2)."""
    return 4 * math.pi / (-0.5 * math.log(c) - 0.738 + c - 0.887 * c**2 + 2.038 * c**3)


def section_resolution(args) -> None:
    rows = []
    n, dp, steps = 40, 1e-3, 9000
    nu = (1.0 - 0.5) / 3
    for d in DIAMETERS:
        f, u_mean = fixed_disc_drag(n, d, dp, steps)
        c = math.pi * (d / 2) ** 2 / n**2
        k_ref = drummond_tahir(c)
        k_lbm = f / (nu * u_mean)
        rows.append({"diameter": d, "drag": f, "balance": dp * n, "error": f / (dp * n) - 1, "u_mean": u_mean,
                     "solid_fraction": c, "resistance": k_lbm, "drummond_tahir": k_ref,
                     "resistance_error": k_lbm / k_ref - 1})
        print(f"resolution D={d}: balance error {rows[-1]['error']:+.4f}, resistance vs Drummond-Tahir "
              f"{rows[-1]['resistance_error']:+.4f}", flush=True)
    write("resolution", rows, {"n": n, "dp": dp, "steps": steps, "tau": 1.0, "points": 400})
    plt = plt_module()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot([r["diameter"] for r in rows], [100 * abs(r["error"]) for r in rows], "o-",
            label="|F / (dp n) - 1|: stress integral vs momentum balance")
    ax.plot([r["diameter"] for r in rows], [100 * abs(r["resistance_error"]) for r in rows], "s-",
            label="|F/(mu U) / Drummond-Tahir - 1|: drag at the flow rate (true drag error)")
    ax.axvline(6.0, color="tab:orange", ls="--", label="MIN_RESOLVED_DIAMETER = 6: warning below (mobile discs)")
    ax.axvspan(6.0, 12.5, color="tab:green", alpha=0.05)
    save_map(fig, ax, "disc diameter D [lattice units]", "drag error against the momentum balance [%]",
             "fixed disc in a periodic 40^2 box, tau = 1: drag vs resolution", "resolution", log_x=False,
             legend_beside=False)


SECTIONS = {"cavity": section_cavity, "porous": section_porous, "settling": section_settling, "dem": section_dem,
            "density": section_density, "speed": section_speed, "gap": section_gap, "resolution": section_resolution}


def float_list(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(SECTIONS), help="comma-separated sections: " + ",".join(SECTIONS))
    parser.add_argument("--fp", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--operators", default=",".join(OPERATORS),
                        help="collision operators of the cavity, porous and settling maps (default all)")
    parser.add_argument("--couplings", default="inamuro",
                        help="couplings of the particle maps (settling, density, speed, gap): with any but inamuro "
                             "alone, one panel per coupling in stability_<map>_couplings.* (coarser ratio and "
                             "speed axes); e.g. " + ",".join(COUPLINGS))
    parser.add_argument("--taus", type=float_list, default=None,
                        help="a subset: these tau instead of the map's grid (and no edge refinement)")
    parser.add_argument("--drives", type=float_list, default=None,
                        help="a subset: these lid speeds / pressure drops / Galilei numbers instead of the grid")
    parser.add_argument("--merge", action="store_true",
                        help="merge the new points into benchmarks/out/stability_<map>.json (same points replaced)")
    parser.add_argument("--porous-steps", type=int, default=1500, help="length of each porous run (default 1500)")
    parser.add_argument("--settling-steps", type=int, default=60000,
                        help="most steps of a settling run (it stops earlier at terminal speed or near the bottom)")
    parser.add_argument("--replot", action="store_true",
                        help="redraw the cavity, porous, settling, density and gap charts (and their couplings "
                             "maps) from benchmarks/out")
    args = parser.parse_args()
    args.operators = args.operators.split(",")
    bad = [op for op in args.operators if op not in OPERATORS]
    if bad:
        parser.error(f"unknown operator(s) {bad}; use {','.join(OPERATORS)}")
    args.couplings = args.couplings.split(",")
    bad = [cp for cp in args.couplings if cp not in COUPLINGS]
    if bad:
        parser.error(f"--couplings: unknown {','.join(bad)}; use some of {','.join(COUPLINGS)}")
    if args.replot:  # the charts whose data is in benchmarks/out
        for name, fn in (("cavity", plot_cavity), ("porous", plot_porous)):
            if (OUT / f"stability_{name}.json").exists():
                meta = json.loads((OUT / f"stability_{name}.json").read_text())
                fn(meta["rows"], meta["steps"])
        if (OUT / "stability_settling.json").exists():
            plot_settling(json.loads((OUT / "stability_settling.json").read_text())["rows"])
        if (OUT / "stability_density.json").exists():
            meta = json.loads((OUT / "stability_density.json").read_text())
            plot_density(meta["rows"], meta["steps"], meta["min_density_ratio"])
        for name in ("gap", "gap_couplings"):
            if (OUT / f"stability_{name}.json").exists():
                meta = json.loads((OUT / f"stability_{name}.json").read_text())
                if "outcomes" in meta:  # written with the outcomes (since the couplings map)
                    plot_gap(meta["rows"], meta["outcomes"], name)
        for name in ("settling_couplings", "density_couplings"):
            if (OUT / f"stability_{name}.json").exists():
                meta = json.loads((OUT / f"stability_{name}.json").read_text())
                if name == "settling_couplings":
                    plot_settling(meta["rows"], name)
                else:
                    plot_density(meta["rows"], meta["steps"], meta["min_density_ratio"], name)
        return
    names = args.only.split(",")
    unknown = [n for n in names if n not in SECTIONS]
    if unknown:
        parser.error(f"unknown section(s) {unknown}; use {','.join(SECTIONS)}")
    if len(names) > 1:  # one process per section (see in_workers)
        import subprocess

        passed, argv = [], iter(sys.argv[1:])
        for a in argv:  # all but --only, given as "--only=X" or as the two words "--only X"
            if a == "--only":
                next(argv, None)
            elif not a.startswith("--only="):
                passed.append(a)
        for name in names:
            from taichi_lbmdem.runtime import worker_env

            subprocess.run([sys.executable, __file__, "--only", name] + passed, check=True,
                           env=worker_env(args.threads))
        return
    from taichi_lbmdem import runtime

    runtime.init("cpu", args.fp, threads=args.threads)
    ASSETS.mkdir(exist_ok=True)
    for name in names:
        t0 = time.perf_counter()
        SECTIONS[name](args)
        print(f"section {name}: {time.perf_counter() - t0:.0f} s (load {os.getloadavg()[0]:.1f})", flush=True)


if __name__ == "__main__":
    main()
