"""Both experiments with each coupling: wall time and how the outcomes move.

Runs ``scenes/sediment.py`` and ``scenes/porous.py`` (models 1 and 2) through the CLI, one
subprocess per (scene, model, coupling), each on ``--threads`` threads, ``--workers`` at a time
(default 1: the wall times are then comparable within the run), with ``--no-video``. Per run it
records the run's wall time (summary.json ``wall_seconds``, compilation included) and its
``mlups`` (the stepping alone), the steps, the final
diagnostics (sediment: bed height, porosity, sag, fluid mass drift; porous: penetration,
permeability, clogged throats, mass drift) and, for the porous scene, the peak permeability of
the run (the developed flow before the fines clog it; the flow starts from rest) and its ratio
to the final one.
A chaotic experiment's single run is one sample (README, "Experiments"): these rows say how a
coupling moves an outcome, not its ensemble mean.

Writes benchmarks/out/experiments.{csv,json}; the run directories go to benchmarks/out/experiments/.

Usage::

    python benchmarks/experiments.py [--couplings inamuro,inamuro_exact,bounce_back,psm]
        [--scenes sediment,porous1,porous2] [--steps N] [--threads 1] [--workers 1] [--fp 32]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from records import write_table

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"
SCENES = {"sediment": ("scenes/sediment.py", []), "porous1": ("scenes/porous.py", ["--set", "model=1"]),
          "porous2": ("scenes/porous.py", ["--set", "model=2"])}
KEYS = ("status", "steps", "wall_seconds", "mlups", "mass_drift", "bed_height", "bed_porosity", "lower_porosity",
        "bed_sag", "penetration_max", "penetration_mean", "permeability", "clogged_throats")


def peak_permeability(run_dir: Path) -> float | None:
    """The largest permeability in timeseries.csv, if the scene reports one."""
    with open(run_dir / "timeseries.csv", newline="") as fh:
        values = [float(row["permeability"]) for row in csv.DictReader(fh) if row.get("permeability")]
    return max(values) if values else None


def run_one(scene: str, coupling: str, args) -> dict:
    path, extra = SCENES[scene]
    run_dir = OUT / "experiments" / f"{scene}-{coupling}"
    command = [sys.executable, "-m", "taichi_lbmdem", path, "--arch", "cpu", "--fp", str(args.fp),
               "--threads", str(args.threads), "--no-video", "--quiet", "--out", str(run_dir), "--overwrite",
               "--set", f"coupling={coupling}", *extra]
    if args.steps:
        command += ["--steps", str(args.steps)]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    row = {"scene": scene, "coupling": coupling, "exit_code": done.returncode}
    summary_file = run_dir / "summary.json"
    if summary_file.exists():
        summary = json.loads(summary_file.read_text())
        row.update({k: summary[k] for k in KEYS if k in summary})
        peak = peak_permeability(run_dir)
        if peak is not None:
            row["permeability_peak"] = peak
            if summary.get("permeability"):
                row["permeability_peak_over_final"] = peak / summary["permeability"]
    else:
        row["error"] = (done.stderr or done.stdout).strip().splitlines()[-1:] or ["no output"]
    print(row, flush=True)
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--couplings", default="inamuro,inamuro_exact,bounce_back,psm")
    p.add_argument("--scenes", default="sediment,porous1,porous2")
    p.add_argument("--steps", type=int, default=0, help="override the scenes' step counts (0: theirs)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workers", type=int, default=1, help="runs at a time (at most the machine's cores)")
    p.add_argument("--fp", type=int, default=32)
    args = p.parse_args(argv)
    cores = os.cpu_count() or 1
    if not 1 <= args.workers <= cores:
        p.error(f"--workers {args.workers} must be between 1 and the machine's {cores} cores")
    jobs = [(scene, coupling) for scene in args.scenes.split(",") for coupling in args.couplings.split(",")]
    for scene, _ in jobs:
        if scene not in SCENES:
            p.error(f"--scenes: unknown scene {scene!r}; use some of {', '.join(SCENES)}")
    with ThreadPoolExecutor(args.workers) as pool:
        rows = list(pool.map(lambda job: run_one(*job, args), jobs))
    write_table(OUT / "experiments", rows, {"fp": args.fp, "threads": args.threads, "workers": args.workers,
                                            "load_average": os.getloadavg(), "rows": rows})
    return 0 if all(r["exit_code"] == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
