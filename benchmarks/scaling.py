"""Cost of a coupled step against the number of discs and against the grid size.

"Model no more than a scene needs": the per-disc stages (reconstruction over bounding boxes,
wall nodes, stress, DEM) should grow with the number of discs, not with the grid, and the
fluid stage with the grid, not with the discs. Two sweeps in a closed box with neutrally
buoyant discs of D = 8 on a square lattice (no gravity, so the layout stays as built):

- discs: 4 ... 64 discs in a 161 x 161 box;
- grid: 8 discs in boxes of 81 ... 641 nodes a side.

    python benchmarks/scaling.py [--fp 32] [--threads 2]

Writes benchmarks/out/scaling.csv and .json and assets/scaling.png (log-log, with the fitted
exponents in the legend).
"""

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"


def step_cost(n_side: int, n_discs: int, repeats: int = 200) -> dict:
    import taichi as ti

    from taichi_lbmdem.scene import Face, Scene, Wall
    from taichi_lbmdem.simulation import Simulation

    scene = Scene("scaling", n_side, n_side, 0.8, walls={face: Wall() for face in Face})
    if n_discs:
        per_row = int(np.ceil(np.sqrt(n_discs)))
        pitch = (n_side - 1) / (per_row + 1)
        k = np.arange(n_discs)
        x = pitch * (1 + k % per_row)
        y = pitch * (1 + k // per_row)
        scene.add_particles(x, y, 8.0, 1.0)
    sim = Simulation(scene)
    sim.advance(20)
    ti.sync()
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        sim.advance(repeats)
        ti.sync()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return {"nodes": n_side * n_side, "n_side": n_side, "discs": n_discs, "us_per_step": best * 1e6}


def fit_exponent(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fp", type=int, default=32)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    from taichi_lbmdem import runtime

    runtime.init("cpu", args.fp, threads=args.threads)
    load = os.getloadavg()
    fluid_only = {n: step_cost(n, 0) for n in (161,)}
    by_discs = [step_cost(161, n) for n in (4, 8, 16, 32, 64)]
    by_grid = [step_cost(n, 8) for n in (81, 161, 321, 641)]
    grid_fluid = [step_cost(n, 0) for n in (81, 161, 321, 641)]
    # the per-disc part: coupled step minus the fluid-only step of the same grid
    base = fluid_only[161]["us_per_step"]
    disc_part = [r["us_per_step"] - base for r in by_discs]
    exponents = {
        "per_disc_cost_vs_discs": fit_exponent([r["discs"] for r in by_discs], disc_part),
        "step_vs_nodes_8_discs": fit_exponent([r["nodes"] for r in by_grid[1:]], [r["us_per_step"] for r in by_grid[1:]]),
        "fluid_vs_nodes": fit_exponent([r["nodes"] for r in grid_fluid[1:]], [r["us_per_step"] for r in grid_fluid[1:]]),
        # the discs' share of the step against the grid: 0 if it scales with the discs only
        "disc_overhead_vs_nodes": fit_exponent([r["nodes"] for r in by_grid],
                                               [max(a["us_per_step"] - b["us_per_step"], 1.0)
                                                for a, b in zip(by_grid, grid_fluid)]),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    rows = [dict(sweep="discs", **r) for r in by_discs] + [dict(sweep="grid", **r) for r in by_grid] + \
           [dict(sweep="grid_fluid_only", **r) for r in grid_fluid]
    with open(OUT / "scaling.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (OUT / "scaling.json").write_text(json.dumps({"fp": args.fp, "threads": args.threads, "load_before": load,
                                                  "load_after": os.getloadavg(), "exponents": exponents,
                                                  "rows": rows}, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.loglog([r["discs"] for r in by_discs], disc_part, "o-",
                label=f"coupled - fluid-only step (slope {exponents['per_disc_cost_vs_discs']:.2f})")
    left.set_xlabel("mobile discs (D = 8, 161 x 161 box)")
    left.set_ylabel("per-disc stages [us per step]")
    left.legend()
    right.loglog([r["nodes"] for r in by_grid], [r["us_per_step"] for r in by_grid], "o-",
                 label=f"8 discs (slope {exponents['step_vs_nodes_8_discs']:.2f})")
    right.loglog([r["nodes"] for r in grid_fluid], [r["us_per_step"] for r in grid_fluid], "s--",
                 label=f"no discs (slope {exponents['fluid_vs_nodes']:.2f})")
    right.loglog([r["nodes"] for r in by_grid],
                 [max(a["us_per_step"] - b["us_per_step"], 1.0) for a, b in zip(by_grid, grid_fluid)], "^:",
                 label=f"8 discs minus no discs (slope {exponents['disc_overhead_vs_nodes']:.2f})")
    right.set_xlabel("lattice nodes")
    right.set_ylabel("coupled step [us]")
    right.legend()
    fig.suptitle(f"cost per step, f{args.fp}, {args.threads} threads (load {load[0]:.1f})")
    fig.tight_layout()
    fig.savefig(ROOT / "assets" / "scaling.png", dpi=110)
    print(json.dumps(exponents, indent=2))


if __name__ == "__main__":
    main()
