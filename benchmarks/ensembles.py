"""The source study's observations as ensemble statistics (issue 14, item 5).

One run of a chaotic experiment is one sample; this script runs seeded ensembles of both
experiments through ``python -m taichi_lbmdem.sweep`` and turns the paper's statements into
probabilities and means with 95 % intervals:

- sediment (``--seeds N``): the probability that the final bed sags in the middle
  (``bed_sag`` > 0, Wilson interval); the bed porosity's decrease from step 10,000 to the end
  (per run, mean with its bootstrap interval);
- porous (``--grid model=1,2 --seeds N``): the model-2/model-1 ratio of the mean penetration at
  half and at full length (bootstrap of the ratio of the two ensembles' means), and model 2 at
  half length against model 1 at full length ("twice as far in half the time"); each entry
  path's closure probability against time (a path is closed at a row where its flow is below
  20 % of the largest it has carried so far: the scene's ``clogged_throats`` rule, per path).

Writes ``benchmarks/out/ensembles.{csv,json}`` and ``assets/ensembles_sediment.png``,
``assets/ensembles_porous.png``.

Usage::

    python benchmarks/ensembles.py run [--scenes sediment,porous] [--seeds 16] [--seed-start 1]
                                       [--workers 2] [--scale 1]
    python benchmarks/ensembles.py analyse [--scale 1]
    python benchmarks/ensembles.py run --scenes sediment --scale 1.5 --seeds 8 --steps 10000
    python benchmarks/ensembles.py convergence [--scenes sediment,porous] [--scales 1,1.5,2]
    python benchmarks/ensembles.py couplings --scenes sediment --seeds 8 [--couplings ...] [--run]

``--steps N`` shortens a run to the dimensionless time of N steps at s = 1 (the scene's
``--set steps=N``, which the scale multiplies by s^2); such parts are named ``..._stepsN_...``
and only ``convergence`` reads them.

``couplings`` (issue 11: both experiments with each coupling) runs one sweep per scene over
``--grid coupling=...`` (``benchmarks/out/ensembles/<scene>_couplings_seeds<first>-<last>``, with
``--run``; without it only the analysis) and writes each coupling's ensemble statistics, the
same as ``analyse``'s, with each coupling's difference to the first one (the source study's
``inamuro``) and the 95 % interval of that difference, to
``benchmarks/out/ensembles_couplings.{csv,json}`` and ``assets/ensembles_couplings_<scene>.png``. ``convergence`` compares the scales at equal dimensionless
times t* = t nu / D^2 (the scenes' ``time_star`` column): each diagnostic's ensemble mean with
its bootstrap interval per scale, and each scale's difference to the finest one with the
interval of the difference (``stats.bootstrap_difference_ci``), in
``benchmarks/out/ensembles_scale.{csv,json}`` and ``assets/ensembles_scale_<scene>.png``.

An ensemble may be run in parts (``--seed-start 9 --seeds 8`` after ``--seeds 8``): each part is
its own sweep directory, ``benchmarks/out/ensembles/<scene>[_scale<s>]_seeds<first>-<last>``, and
the analysis pools every part of a scene and scale.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import write_table

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"

#: A path is closed while its flow is below this fraction of its largest so far (scenes/porous.py).
CLOSED_FRACTION = 0.2
#: The step from which the sediment bed's consolidation is measured (the bed has formed).
BED_FORMED_STEP = 10000


#: scene: the sweep's grid
GRIDS = {"sediment": [], "porous": ["--grid", "model=1,2"]}


#: scene: the scale-free diagnostics the scale convergence compares (README, "Scale and seeds")
CONVERGENCE_COLUMNS = {"sediment": ["bed_porosity", "bed_height_D", "bed_sag_D", "settling_reynolds",
                                    "particle_kinetic_energy"],
                       "porous": ["penetration_mean_D", "penetration_max_D", "permeability_D2"]}


def scene_stem(scene: str, scale: float, steps: int = 0) -> str:
    stem = scene if scale == 1 else f"{scene}_scale{scale:g}"
    return f"{stem}_steps{steps}" if steps else stem


def sweep_dir(scene: str, scale: float, first: int, seeds: int, steps: int = 0) -> Path:
    return OUT / "ensembles" / f"{scene_stem(scene, scale, steps)}_seeds{first}-{first + seeds - 1}"


def sweep_parts(scene: str, scale: float) -> list[Path]:
    """Every finished or partial sweep directory of the scene at the scale."""
    return sorted(d for d in (OUT / "ensembles").glob(f"{scene_stem(scene, scale)}_seeds*") if (d / "runs.csv").exists())


def scale_parts(scene: str, scale: float) -> list[Path]:
    """Every sweep directory of the scene at the scale, full length or shortened (``--steps``)."""
    pattern = re.compile(rf"{re.escape(scene_stem(scene, scale))}(_steps\d+)?_seeds\d+-\d+")
    return sorted(d for d in (OUT / "ensembles").iterdir()
                  if pattern.fullmatch(d.name) and (d / "runs.csv").exists())


def run_sweeps(scenes: list[str], seeds: int, first: int, workers: int, scale: float, fp: int,
               steps: int = 0) -> None:
    common = ["--seeds", str(seeds), "--seed-start", str(first), "--workers", str(workers), "--fp", str(fp),
              "--set", f"scale={scale:g}", *(["--set", f"steps={steps}"] if steps else [])]
    for scene in scenes:
        command = [sys.executable, "-m", "taichi_lbmdem.sweep", str(ROOT / "scenes" / f"{scene}.py"), *common,
                   *GRIDS[scene], "--out", str(sweep_dir(scene, scale, first, seeds, steps))]
        print(" ".join(command), flush=True)
        subprocess.run(command, check=False, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
                                                                               os.environ.get("PYTHONPATH")]))})


def load_runs(directories: list[Path]) -> list[dict]:
    """The rows of the sweeps' runs.csv that ended ok, each with its timeseries as column arrays."""
    from taichi_lbmdem.output import read_timeseries

    rows = []
    for directory in directories:
        with open(directory / "runs.csv", newline="") as fh:
            rows += [{**row, "directory": directory} for row in csv.DictReader(fh) if row["status"] == "ok"]
    for row in rows:
        table = read_timeseries(row["directory"] / "runs" / row["run"] / "timeseries.csv")
        steps = sorted(table)
        row["series"] = {"step": np.array(steps, dtype=float),
                         **{c: np.array([table[s][c] for s in steps]) for c in table[steps[0]]}}
    return rows


def at_time_star(run: dict, column: str, time_star: float) -> float:
    """The column at dimensionless time ``time_star``, linear between the output rows (NaN
    beyond the run's last row)."""
    series = run["series"]
    t = series["time_star"]
    if time_star > t[-1] * (1 + 1e-9):
        return float("nan")
    return float(np.interp(time_star, t, series[column]))


def at_step(run: dict, column: str, step: float) -> float:
    """The column's value at the output row nearest ``step``."""
    series = run["series"]
    return float(series[column][np.argmin(np.abs(series["step"] - step))])


def interval(values) -> dict:
    from taichi_lbmdem import stats

    values = np.asarray(values, dtype=float)
    low, high = stats.bootstrap_mean_ci(values)
    return {"mean": float(values.mean()), "std": float(values.std(ddof=1)), "ci_low": float(low),
            "ci_high": float(high), "n": len(values)}


def sediment_statistics(runs: list[dict]) -> tuple[dict, dict]:
    from taichi_lbmdem import stats

    final = [run["series"]["step"][-1] for run in runs]
    sag = np.array([run["series"]["bed_sag"][-1] for run in runs])
    sags = int((sag > 0).sum())
    decrease = [at_step(run, "bed_porosity", BED_FORMED_STEP) - run["series"]["bed_porosity"][-1] for run in runs]
    result = {
        "final_step": float(np.median(final)),
        "bed_sag_final": interval(sag),
        "probability_bed_sags": {"p": sags / len(runs), "successes": sags, "n": len(runs),
                                 "wilson": stats.wilson_interval(sags, len(runs))},
        "bed_porosity_decrease": interval(decrease),
        "bed_porosity_at_formed": interval([at_step(run, "bed_porosity", BED_FORMED_STEP) for run in runs]),
        "bed_porosity_final": interval([run["series"]["bed_porosity"][-1] for run in runs]),
    }
    curves = {c: np.array([run["series"][c] for run in runs]) for c in ("bed_porosity", "bed_sag", "bed_height")}
    curves["step"] = runs[0]["series"]["step"]
    return result, curves


def closure_probability(runs: list[dict], path: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps, probability that the path is closed, the Wilson band (2, steps))."""
    from taichi_lbmdem import stats

    length = min(len(run["series"]["step"]) for run in runs)
    flows = np.array([run["series"][f"flow_path{path}"][:length] for run in runs])
    closed = flows < CLOSED_FRACTION * np.maximum.accumulate(flows, axis=1)
    counts = closed.sum(axis=0)
    band = np.array([stats.wilson_interval(int(k), len(runs)) for k in counts]).T
    return runs[0]["series"]["step"][:length], counts / len(runs), band


def porous_statistics(model1: list[dict], model2: list[dict]) -> tuple[dict, dict]:
    from taichi_lbmdem import stats

    full = min(run["series"]["step"][-1] for run in model1 + model2)
    half = full / 2
    result: dict = {"full_step": full, "half_step": half}
    for name, step in (("half", half), ("full", full)):
        a = [at_step(run, "penetration_mean", step) for run in model2]
        b = [at_step(run, "penetration_mean", step) for run in model1]
        result[f"penetration_model1_{name}"] = interval(b)
        result[f"penetration_model2_{name}"] = interval(a)
        result[f"penetration_ratio_{name}"] = {"ratio": float(np.mean(a) / np.mean(b)),
                                               "ci": stats.bootstrap_ratio_ci(a, b)}
    a = [at_step(run, "penetration_mean", half) for run in model2]
    b = [at_step(run, "penetration_mean", full) for run in model1]
    result["penetration_model2_half_over_model1_full"] = {"ratio": float(np.mean(a) / np.mean(b)),
                                                         "ci": stats.bootstrap_ratio_ci(a, b)}
    curves = {}
    for model, runs in ((1, model1), (2, model2)):
        for path in (1, 2, 3):
            steps, p, band = closure_probability(runs, path)
            curves[(model, path)] = (steps, p, band)
            result[f"model{model}_path{path}_closed_at_end"] = {"p": float(p[-1]), "wilson": tuple(band[:, -1])}
            ever = sum(bool((run["series"][f"flow_path{path}"] < CLOSED_FRACTION
                             * np.maximum.accumulate(run["series"][f"flow_path{path}"])).any()) for run in runs)
            result[f"model{model}_path{path}_ever_closed"] = {"p": ever / len(runs),
                                                             "wilson": stats.wilson_interval(ever, len(runs))}
        result[f"permeability_model{model}_final"] = interval([run["series"]["permeability"][-1] for run in runs])
    return result, curves


def plot_sediment(curves: dict, result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_lbmdem import stats

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for ax, column, label in ((axes[0], "bed_porosity", "bed porosity"), (axes[1], "bed_sag", "bed sag [nodes]")):
        values = curves[column]
        low, high = stats.bootstrap_mean_ci(values)
        ax.plot(curves["step"], values.T, color="0.8", lw=0.6)
        ax.fill_between(curves["step"], low, high, color="C0", alpha=0.35, label="95 % CI of the mean")
        ax.plot(curves["step"], values.mean(axis=0), color="C0", label=f"mean of {len(values)} seeds")
        ax.set_xlabel("step")
        ax.set_ylabel(label)
    axes[1].axhline(0.0, color="k", lw=0.5)
    p = result["probability_bed_sags"]
    axes[1].set_title(f"P(sags in the middle) = {p['p']:.2f} [{p['wilson'][0]:.2f}, {p['wilson'][1]:.2f}]")
    axes[0].legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_porous(curves: dict, model1: list[dict], model2: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_lbmdem import stats

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8), constrained_layout=True)
    for model, runs, colour in ((1, model1, "C0"), (2, model2, "C3")):
        length = min(len(run["series"]["step"]) for run in runs)
        steps = runs[0]["series"]["step"][:length]
        depth = np.array([run["series"]["penetration_mean"][:length] for run in runs])
        low, high = stats.bootstrap_mean_ci(depth)
        axes[0].fill_between(steps, low, high, color=colour, alpha=0.3)
        axes[0].plot(steps, depth.mean(axis=0), color=colour, label=f"model {model} ({len(runs)} seeds)")
        for path_id, style in ((1, "-"), (2, "--"), (3, ":")):
            s, p, _ = curves[(model, path_id)]
            axes[model].plot(s, p, style, color=colour, label=f"path {path_id}")
        axes[model].set_title(f"model {model}: P(entry path closed)")
        axes[model].set_ylim(-0.02, 1.02)
        axes[model].set_xlabel("step")
        axes[model].legend()
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("mean penetration [nodes]")
    axes[0].legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def flatten(prefix: str, value, rows: list[dict]) -> None:
    if isinstance(value, dict):
        for key, inner in value.items():
            flatten(f"{prefix}.{key}" if prefix else key, inner, rows)
    elif isinstance(value, (tuple, list)):
        rows.append({"quantity": prefix, "value": value[0], "upper": value[1]})
    else:
        rows.append({"quantity": prefix, "value": value})


def analyse(scale: float) -> dict:
    document: dict = {"scale": scale, "date": time.strftime("%Y-%m-%d %H:%M")}
    suffix = "" if scale == 1 else f"_scale{scale:g}"
    sediment = sweep_parts("sediment", scale)
    if sediment:
        runs = load_runs(sediment)
        document["sediment"], curves = sediment_statistics(runs)
        plot_sediment(curves, document["sediment"], ROOT / "assets" / f"ensembles_sediment{suffix}.png")
    porous = sweep_parts("porous", scale)
    if porous:
        runs = load_runs(porous)
        model1 = [run for run in runs if run["model"] == "1"]
        model2 = [run for run in runs if run["model"] == "2"]
        if len(model1) >= 2 and len(model2) >= 2:
            document["porous"], curves = porous_statistics(model1, model2)
            plot_porous(curves, model1, model2, ROOT / "assets" / f"ensembles_porous{suffix}.png")
        else:  # a sweep still running, or one model's runs all failed
            print(f"porous: {len(model1)} finished run(s) of model 1 and {len(model2)} of model 2; "
                  "the statistics need two of each, skipped", file=sys.stderr)
    rows: list[dict] = []
    flatten("", {k: v for k, v in document.items() if k in ("sediment", "porous")}, rows)
    write_table(OUT / f"ensembles{suffix}", rows, document)
    return document


def convergence(scenes: list[str], scales: list[float], times: int = 8) -> dict:
    """Each scene's diagnostics at equal t* for every scale, against the finest scale."""
    from taichi_lbmdem import stats

    document: dict = {"date": time.strftime("%Y-%m-%d %H:%M"), "scales": scales}
    rows: list[dict] = []
    for scene in scenes:
        runs = {scale: load_runs(scale_parts(scene, scale)) for scale in scales}
        runs = {scale: r for scale, r in runs.items() if r}
        if len(runs) < 2:
            continue
        points = sorted({run.get("model", "") for r in runs.values() for run in r})
        end = min(run["series"]["time_star"][-1] for r in runs.values() for run in r)
        grid = np.linspace(end / times, end, times)
        finest = max(runs)
        result: dict = {}
        for point in points:
            members = {scale: [run for run in r if run.get("model", "") == point] for scale, r in runs.items()}
            for column in CONVERGENCE_COLUMNS[scene]:
                series = {scale: np.array([[at_time_star(run, column, t) for t in grid] for run in m])
                          for scale, m in members.items()}
                for scale, values in series.items():
                    for j, t in enumerate(grid):
                        row = {"scene": scene, "point": point, "scale": scale, "time_star": float(t),
                               "column": column, **interval(values[:, j])}
                        if scale != finest:
                            row["difference_to_finest"] = float(values[:, j].mean() - series[finest][:, j].mean())
                            row["difference_ci_low"], row["difference_ci_high"] = stats.bootstrap_difference_ci(
                                values[:, j], series[finest][:, j])
                        rows.append(row)
                key = f"{scene}{'_model' + point if point else ''}.{column}"
                result[key] = {f"{scale:g}": interval(series[scale][:, -1]) for scale in series}
            plot_convergence(scene, point, members, grid, ROOT / "assets" / f"ensembles_scale_{scene}{point}.png")
        document[scene] = {"time_star_end": float(end), "seeds": {f"{s:g}": len(r) for s, r in runs.items()},
                           "at_end": result}
    write_table(OUT / "ensembles_scale", rows, document)
    return document


def plot_convergence(scene: str, point: str, members: dict, grid: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from taichi_lbmdem import stats

    columns = CONVERGENCE_COLUMNS[scene]
    fig, axes = plt.subplots(1, len(columns), figsize=(3.4 * len(columns), 3.4), constrained_layout=True)
    fine = np.linspace(0.0, grid[-1], 120)[1:]
    for k, (scale, runs) in enumerate(sorted(members.items())):
        for ax, column in zip(axes, columns):
            values = np.array([[at_time_star(run, column, t) for t in fine] for run in runs])
            low, high = stats.bootstrap_mean_ci(values)
            ax.fill_between(fine, low, high, color=f"C{k}", alpha=0.3)
            ax.plot(fine, values.mean(axis=0), color=f"C{k}", label=f"s = {scale:g} ({len(runs)} seeds)")
            ax.set_xlabel("t* = t nu / D^2")
            ax.set_title(column)
    axes[0].legend()
    fig.suptitle(f"{scene}{' model ' + point if point else ''}: ensemble means, 95 % bootstrap bands")
    fig.savefig(path, dpi=120)
    plt.close(fig)


#: the couplings compared by ``couplings``, the source study's first
COUPLINGS = ("inamuro", "inamuro_exact", "bounce_back", "psm")


def couplings_dir(scene: str, first: int, seeds: int) -> Path:
    return OUT / "ensembles" / f"{scene}_couplings_seeds{first}-{first + seeds - 1}"


def run_coupling_sweeps(scenes: list[str], couplings: list[str], seeds: int, first: int, workers: int,
                        fp: int) -> None:
    for scene in scenes:
        command = [sys.executable, "-m", "taichi_lbmdem.sweep", str(ROOT / "scenes" / f"{scene}.py"),
                   "--seeds", str(seeds), "--seed-start", str(first), "--workers", str(workers), "--fp", str(fp),
                   *GRIDS[scene], "--grid", "coupling=" + ",".join(couplings),
                   "--out", str(couplings_dir(scene, first, seeds))]
        print(" ".join(command), flush=True)
        subprocess.run(command, check=False, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
                                                                               os.environ.get("PYTHONPATH")]))})


#: scene: the final diagnostics compared between couplings (their values at the run's end)
COUPLING_COLUMNS = {"sediment": ["bed_porosity", "bed_height", "bed_sag", "mass_drift"],
                    "porous": ["penetration_mean", "penetration_max", "permeability", "mass_drift"]}


def coupling_statistics(scene: str, directories: list[Path], couplings: list[str]) -> dict:
    """Per coupling (and porous model): each column's ensemble interval at the end of the runs
    (sediment: also at BED_FORMED_STEP, the decrease between, and the probability of a sag), and
    its difference to the first coupling's with the 95 % bootstrap interval of the difference."""
    from taichi_lbmdem import stats

    runs = load_runs(directories)
    models = sorted({run.get("model", "") for run in runs})
    result: dict = {}
    for model in models:
        finals: dict = {}
        for coupling in couplings:
            members = [run for run in runs if run["coupling"] == coupling and run.get("model", "") == model]
            if not members:
                continue
            key = coupling if not model else f"model{model}_{coupling}"
            entry = {column: interval([run["series"][column][-1] for run in members])
                     for column in COUPLING_COLUMNS[scene]}
            finals[coupling] = {column: [run["series"][column][-1] for run in members]
                                for column in COUPLING_COLUMNS[scene]}
            if scene == "sediment":
                entry.update(sediment_statistics(members)[0])
                finals[coupling]["bed_porosity_decrease"] = [
                    at_step(run, "bed_porosity", BED_FORMED_STEP) - run["series"]["bed_porosity"][-1]
                    for run in members]
            entry["process_seconds"] = interval([float(run["process_seconds"]) for run in members])
            result[key] = entry
        base = couplings[0]
        for coupling, values in finals.items():
            if coupling == base or base not in finals:
                continue
            key = coupling if not model else f"model{model}_{coupling}"
            result[key]["minus_" + base] = {
                column: dict(zip(("difference", "ci_low", "ci_high"),
                                 (float(np.mean(values[column]) - np.mean(finals[base][column])),
                                  *stats.bootstrap_difference_ci(values[column], finals[base][column]))))
                for column in values}
    return result


def plot_couplings(scene: str, result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = COUPLING_COLUMNS[scene][:3]
    fig, axes = plt.subplots(1, len(columns), figsize=(4 * len(columns), 3.6), constrained_layout=True)
    names = list(result)
    for ax, column in zip(axes, columns):
        for k, name in enumerate(names):
            entry = result[name][column]
            ax.errorbar([k], [entry["mean"]], yerr=[[entry["mean"] - entry["ci_low"]], [entry["ci_high"] - entry["mean"]]],
                        fmt="o", color=f"C{k % 10}", capsize=4)
        ax.set_xticks(range(len(names)), [f"{name} (n = {result[name][column]['n']})" for name in names],
                      rotation=30, ha="right")
        ax.set_ylabel(f"final {column}")
    fig.suptitle(f"{scene}: ensemble means per coupling (bars: 95 % bootstrap CI; n: the runs that ended ok)")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def couplings_analysis(scenes: list[str], couplings: list[str]) -> dict:
    document: dict = {"date": time.strftime("%Y-%m-%d %H:%M"), "couplings": couplings}
    for scene in scenes:
        directories = sorted(d for d in (OUT / "ensembles").glob(f"{scene}_couplings_seeds*")
                             if (d / "runs.csv").exists())
        if not directories:
            continue
        document[scene] = coupling_statistics(scene, directories, couplings)
        plot_couplings(scene, document[scene], ROOT / "assets" / f"ensembles_couplings_{scene}.png")
    rows: list[dict] = []
    flatten("", {k: v for k, v in document.items() if k in scenes}, rows)
    write_table(OUT / "ensembles_couplings", rows, document)
    return document


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("action", choices=["run", "analyse", "convergence", "couplings"])
    p.add_argument("--scenes", default="sediment,porous")
    p.add_argument("--seeds", type=int, default=16)
    p.add_argument("--seed-start", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--fp", type=int, default=32, choices=[32, 64])
    p.add_argument("--steps", type=int, default=0,
                   help="run: shorten to the dimensionless time of this many steps at s = 1 (0: the scene's)")
    p.add_argument("--scales", default="1,1.5,2", help="convergence: the scales to compare")
    p.add_argument("--couplings", default=",".join(COUPLINGS), help="couplings: the couplings, the reference first")
    p.add_argument("--run", action="store_true", help="couplings: run the sweeps first (else only the analysis)")
    args = p.parse_args(argv)
    import json

    if args.action == "couplings":
        couplings = args.couplings.split(",")
        if args.run:
            run_coupling_sweeps(args.scenes.split(","), couplings, args.seeds, args.seed_start, args.workers, args.fp)
        print(json.dumps(couplings_analysis(args.scenes.split(","), couplings), indent=1, default=float))
        return 0

    if args.action == "convergence":
        scales = [float(v) for v in args.scales.split(",")]
        print(json.dumps(convergence(args.scenes.split(","), scales), indent=1, default=float))
        return 0
    if args.action == "run":
        run_sweeps(args.scenes.split(","), args.seeds, args.seed_start, args.workers, args.scale, args.fp, args.steps)
        if args.steps:
            return 0

    print(json.dumps(analyse(args.scale), indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
