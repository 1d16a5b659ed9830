"""How still a settled sediment bed stays: the discs' kinetic energy late in sediment sweeps.

    python benchmarks/bed_quietness.py benchmarks/out/SWEEP_A benchmarks/out/SWEEP_B ...

Each argument is the --out folder of ``python -m taichi_lbmdem.sweep scenes/sediment.py
--seeds N``. Per sweep: the runs' statuses, the final ``particle_kinetic_energy`` (median, max,
and how many seeds end above 1e-4), the largest and the median kinetic energy after a settling
time (default 25,000 steps; median over seeds), and the final bed porosity (mean +- std of the
runs that ended ok). A bed that has settled should stay still: a closure of the contact forces
that makes beds slip long after settling shows here (README, "A uniform pressure at a contact").
Writes benchmarks/out/bed_quietness.{csv,json} and prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "out"


def sweep_row(folder: Path, settled: int) -> dict:
    finals, late_max, late_median, statuses = [], [], [], []
    for series in sorted(folder.glob("runs/*/timeseries.csv")):
        rows = list(csv.DictReader(series.open()))
        ke = np.array([float(r["particle_kinetic_energy"]) for r in rows if float(r["step"]) >= settled])
        if len(ke) == 0:
            continue
        finals.append(ke[-1])
        late_max.append(ke.max())
        late_median.append(float(np.median(ke)))
    porosity = []
    for run in csv.DictReader((folder / "runs.csv").open()):
        statuses.append(run["status"])
        if run["status"] == "ok":
            porosity.append(float(run["bed_porosity"]))
    porosity = np.array(porosity)
    return {"sweep": folder.name, "runs": len(statuses), "ok": statuses.count("ok"),
            "diverged": statuses.count("diverged"), "final_ke_median": float(np.median(finals)),
            "final_ke_max": float(np.max(finals)), "seeds_final_ke_above_1e-4": int(np.sum(np.array(finals) > 1e-4)),
            "late_ke_max_median": float(np.median(late_max)), "late_ke_max_max": float(np.max(late_max)),
            "late_ke_median_median": float(np.median(late_median)),
            "porosity_mean": float(porosity.mean()) if len(porosity) else float("nan"),
            "porosity_std": float(porosity.std(ddof=1)) if len(porosity) > 1 else float("nan"),
            "settled_from_step": settled}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", nargs="+", type=Path, help="sweep --out folders of the sediment scene")
    parser.add_argument("--settled", type=int, default=25000, help="the step after which the bed counts as settled")
    parser.add_argument("--name", default="bed_quietness", help="output file stem under benchmarks/out")
    args = parser.parse_args(argv)
    missing = [str(folder) for folder in args.sweeps if not (folder / "runs.csv").is_file()]
    if missing:
        print(f"error: sweeps: no runs.csv in {', '.join(missing)}; pass sweep --out folders", file=sys.stderr)
        return 2
    rows = [sweep_row(folder, args.settled) for folder in args.sweeps]
    OUT.mkdir(exist_ok=True)
    with (OUT / f"{args.name}.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (OUT / f"{args.name}.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        print(f"{r['sweep']}: {r['ok']}/{r['runs']} ok, {r['diverged']} diverged; final KE median {r['final_ke_median']:.1e} "
              f"(max {r['final_ke_max']:.1e}), {r['seeds_final_ke_above_1e-4']} above 1e-4; KE after "
              f"{args.settled} steps: largest {r['late_ke_max_median']:.1e} (median over seeds; max {r['late_ke_max_max']:.1e}),"
              f" median {r['late_ke_median_median']:.1e}; porosity {r['porosity_mean']:.3f} +- {r['porosity_std']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
