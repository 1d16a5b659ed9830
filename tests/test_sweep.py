"""python -m taichi_lbmdem.sweep: ensembles on Dask, their tables against the run directories,
the bootstrap, resuming a killed sweep, diverging points, bad input, and the sweep figure.

The sweeps run tiny fluid-only channels (tests/scenes/noisy_channel.py: a seeded random start,
so that the members of an ensemble differ; scenes/poiseuille.py: no seed key), each run its own
process, on LocalClusters of at most two single-threaded workers."""

import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from taichi_lbmdem import stats, sweep
from taichi_lbmdem.output import live_writer, read_timeseries
from taichi_lbmdem.runtime import worker_env

pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")  # distributed's dependency: the processes of a sweep

ROOT = Path(__file__).resolve().parents[1]
NOISY = str(ROOT / "tests" / "scenes" / "noisy_channel.py")
POISEUILLE = str(ROOT / "scenes" / "poiseuille.py")
SEDIMENT = str(ROOT / "scenes" / "sediment.py")
SMALL_CHANNEL = ["--set", "nx=16", "--set", "ny=9", "--set", "output_every=100", "--steps", "300"]


def sweep_command(argv) -> list[str]:
    return [sys.executable, "-m", "taichi_lbmdem.sweep", *map(str, argv)]


def run_sweep(argv, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(sweep_command(argv), capture_output=True, text=True, timeout=timeout, env=worker_env(1))


def read_csv(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def error_lines(text: str) -> list[str]:
    return [line for line in text.strip().splitlines() if not line.startswith("[Taichi]")]


# ---------------------------------------------------------------------------------------------
# The statistics


def test_bootstrap_interval_of_a_normal_mean_matches_the_t_interval():
    """For a normal sample of 400 the percentile bootstrap of the mean and the t-interval agree
    to a few per cent of the half-width (the bootstrap's Monte Carlo error with 2000 resamples)."""
    from scipy import stats as scipy_stats

    x = np.random.default_rng(7).normal(3.0, 2.0, 400)
    low, high = stats.bootstrap_mean_ci(x)
    half = scipy_stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))
    assert low == pytest.approx(x.mean() - half, abs=0.08 * half)
    assert high == pytest.approx(x.mean() + half, abs=0.08 * half)
    # the columns of an array share the draws: each is the interval of that column alone
    pair = np.stack([x[:50], 2 * x[50:100]], axis=1)
    together = stats.bootstrap_mean_ci(pair)
    for j in range(2):
        alone = stats.bootstrap_mean_ci(pair[:, j])
        assert together[0][j] == pytest.approx(alone[0], rel=1e-12)
        assert together[1][j] == pytest.approx(alone[1], rel=1e-12)


def test_wilson_interval_matches_the_closed_form_and_scipy():
    """Wilson's score interval (Wilson 1927): at 0 of n successes the upper end is z^2/(n + z^2)
    (0.1936 for n = 16, z = 1.95996); elsewhere scipy's binomtest(...).proportion_ci('wilson')."""
    from scipy import stats as scipy_stats

    z = scipy_stats.norm.ppf(0.975)
    assert stats.wilson_interval(0, 16) == pytest.approx((0.0, z * z / (16 + z * z)), abs=1e-9)
    for k, n in ((3, 16), (8, 16), (16, 16), (41, 100)):
        ref = scipy_stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert stats.wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-9)


def test_ratio_interval_matches_the_delta_method():
    """For two large normal ensembles the bootstrap interval of mean(a)/mean(b) agrees with the
    delta method's r (1 +- 1.96 sqrt(s_a^2/(n a^2) + s_b^2/(n b^2))) to 10 % of its half-width."""
    rng = np.random.default_rng(3)
    a, b = rng.normal(180.0, 20.0, 400), rng.normal(120.0, 15.0, 300)
    r = a.mean() / b.mean()
    half = 1.959964 * r * math.sqrt(a.var(ddof=1) / (len(a) * a.mean() ** 2) + b.var(ddof=1) / (len(b) * b.mean() ** 2))
    low, high = stats.bootstrap_ratio_ci(a, b)
    assert low == pytest.approx(r - half, abs=0.1 * half)
    assert high == pytest.approx(r + half, abs=0.1 * half)


def test_difference_interval_matches_the_normal_theory():
    """For two large normal ensembles the bootstrap interval of mean(a) - mean(b) agrees with
    Welch's normal interval d +- 1.96 sqrt(s_a^2/n_a + s_b^2/n_b) to 10 % of its half-width."""
    rng = np.random.default_rng(5)
    a, b = rng.normal(0.50, 0.03, 400), rng.normal(0.48, 0.02, 300)
    d = a.mean() - b.mean()
    half = 1.959964 * math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    low, high = stats.bootstrap_difference_ci(a, b)
    assert low == pytest.approx(d - half, abs=0.1 * half)
    assert high == pytest.approx(d + half, abs=0.1 * half)


def documented_bootstrap(values: np.ndarray) -> tuple[float, float]:
    """The interval exactly as stats.py's docstring and the README state it."""
    rng = np.random.default_rng(stats.BOOTSTRAP_SEED)
    idx = rng.integers(0, len(values), size=(stats.BOOTSTRAP_RESAMPLES, len(values)))
    low, high = np.percentile(values[idx].mean(axis=1), [2.5, 97.5])
    return float(low), float(high)


def test_ensemble_rows_count_the_runs_present_and_their_finite_values():
    """A run whose rows end early stops counting; a NaN lowers its column's n; one value has
    no spread (std and interval NaN)."""
    full = {0: {"time": 0.0, "a": 1.0, "b": 5.0}, 10: {"time": 10.0, "a": 2.0, "b": 6.0}}
    short = {0: {"time": 0.0, "a": 3.0, "b": 7.0}}
    holed = {0: {"time": 0.0, "a": 5.0, "b": math.nan}, 10: {"time": 10.0, "a": 4.0, "b": 8.0}}
    rows = stats.ensemble_rows([full, short, holed], ["a", "b"])
    assert [r["step"] for r in rows] == [0, 10]
    first, second = rows
    assert (first["a_n"], first["b_n"], second["a_n"], second["b_n"]) == (3, 2, 2, 2)
    assert first["a_mean"] == pytest.approx(3.0) and first["a_std"] == pytest.approx(2.0)
    assert first["b_mean"] == pytest.approx(6.0)
    assert (first["b_ci_low"], first["b_ci_high"]) == pytest.approx(documented_bootstrap(np.array([5.0, 7.0])))
    assert second["a_mean"] == pytest.approx(3.0)
    only = stats.ensemble_rows([short], ["a"])[0]
    assert only["a_n"] == 1 and only["a_mean"] == 3.0
    assert math.isnan(only["a_std"]) and math.isnan(only["a_ci_low"]) and math.isnan(only["a_ci_high"])


# ---------------------------------------------------------------------------------------------
# An ensemble: 3 seeds x 2 values of tau on two workers


@pytest.fixture(scope="module")
def ensemble(tmp_path_factory):
    out = tmp_path_factory.mktemp("ensemble") / "sweep"
    started = time.perf_counter()
    proc = run_sweep([NOISY, "--seeds", 3, "--seed-key", "noise_seed", "--grid", "tau=0.7,0.9", "--steps", 200,
                      "--workers", 2, "--out", out])
    assert proc.returncode == 0, proc.stderr
    return out, proc, time.perf_counter() - started


def test_ensemble_tables_match_the_run_directories(ensemble):
    out, proc, _ = ensemble
    assert "6/6 runs done (0 failed, 0 diverged)" in proc.stderr
    runs = read_csv(out / "runs.csv")
    names = [f"tau={tau}-seed{k}" for tau in ("0.7", "0.9") for k in range(1, 4)]
    assert [r["run"] for r in runs] == names
    diagnostics = ["mass", "kinetic_energy", "max_speed", "centre_speed", "mass_drift"]
    for row in runs:
        run_dir = out / "runs" / row["run"]
        summary = json.loads((run_dir / "summary.json").read_text())
        params = json.loads((run_dir / "params.json").read_text())["params"]
        assert (row["status"], row["exit_code"], row["steps"]) == ("ok", "0", "200")
        assert params["tau"] == float(row["tau"]) and params["noise_seed"] == int(row["seed"])
        assert row["point"] == f"tau={row['tau']}" and float(row["process_seconds"]) > 0
        for name in diagnostics:
            assert float(row[name]) == summary[name]
    table = read_csv(out / "stats.csv")
    for point in ("tau=0.7", "tau=0.9"):
        series = [read_timeseries(out / "runs" / f"{point}-seed{k}" / "timeseries.csv") for k in range(1, 4)]
        rows = [r for r in table if r["point"] == point]
        assert [int(r["step"]) for r in rows] == sorted(series[0]) == [0, 50, 100, 150, 200]
        for row in rows:
            step = int(row["step"])
            for name in diagnostics:
                values = np.array([s[step][name] for s in series])
                mean, low, high = (float(row[f"{name}_{k}"]) for k in ("mean", "ci_low", "ci_high"))
                assert int(row[f"{name}_n"]) == 3
                assert mean == pytest.approx(values.mean(), rel=1e-12, abs=1e-300)
                assert float(row[f"{name}_std"]) == pytest.approx(values.std(ddof=1), rel=1e-9, abs=1e-300)
                assert (low, high) == pytest.approx(documented_bootstrap(values), rel=1e-12, abs=1e-300)
                slack = 1e-12 * abs(mean)
                assert low - slack <= mean <= high + slack
    # the seeds differ (the ensemble has a spread) and tau moves the flow
    centre = {r["point"]: float(r["centre_speed_mean"]) for r in table if r["step"] == "200"}
    assert float(next(r for r in table if r["step"] == "0")["centre_speed_std"]) > 0
    assert centre["tau=0.7"] > centre["tau=0.9"]


def test_sweep_figure_from_the_ensemble(ensemble, tmp_path):
    from taichi_lbmdem import figures

    out, _, _ = ensemble
    assert figures.main(["sweep", str(out)]) == 0
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert figures.main(["sweep", str(out), "--out", str(tmp_path / "ensemble.pdf")]) == 0
    assert (tmp_path / "ensemble.pdf").read_bytes()[:5] == b"%PDF-"
    # one grid parameter: no map to draw
    assert figures.main(["sweep", str(out), "--final", "centre_speed"]) == 2


def test_sweep_figure_maps_a_final_diagnostic_over_two_grid_parameters(tmp_path, capsys):
    """A sweep directory written by the sweep's own table code from made-up runs (2 x 3 points,
    one without an ok run): the map panel is drawn; an unknown --final is refused."""
    from taichi_lbmdem import figures

    grid = [("dp", ["1e-4", "2e-4"]), ("model", ["1", "2", "3"])]
    (tmp_path / "sweep.json").write_text(json.dumps({"definition": {"grid": grid}}))
    rows = []
    for a in grid[0][1]:
        for b in grid[1][1]:
            if (a, b) == ("2e-4", "3"):
                continue
            tables = [{s: {"time": s, "flux": float(a) * int(b) * s + k, "time_star": s / 100} for s in (0, 10, 20)}
                      for k in range(3)]
            for row in stats.ensemble_rows(tables, ["flux", "time_star"]):
                rows.append({"point": sweep.point_label({"dp": a, "model": b}), "dp": a, "model": b, **row})
    sweep.write_csv(tmp_path / "stats.csv", rows, ["point", "dp", "model", "step", "time"])
    assert figures.main(["sweep", str(tmp_path), "--out", str(tmp_path / "map.svg"), "--final", "flux"]) == 0
    assert b"<svg" in (tmp_path / "map.svg").read_bytes()[:400]
    capsys.readouterr()
    assert figures.main(["sweep", str(tmp_path), "--final", "speed"]) == 2
    assert figures.main(["sweep", str(tmp_path), "--out", str(tmp_path / "map.jpg")]) == 2
    errors = error_lines(capsys.readouterr().err)
    assert len(errors) == 2 and all(line.startswith("error: ") for line in errors)
    assert "--final speed" in errors[0] and "flux" in errors[0]


# ---------------------------------------------------------------------------------------------
# Resuming, diverging, a scene with discs


def test_a_killed_sweep_resumes_and_a_diverging_point_is_recorded(tmp_path):
    """SIGKILL once some runs ended; the runs in flight die with the cluster (SIGTERM: they end
    interrupted, or never start). The same command then keeps the finished directories as they
    are (mtimes unchanged) and runs the rest, a stale 'running' directory included. The point
    dp=5 diverges within 25 steps: recorded as diverged (exit code 3), left out of stats.csv,
    and the sweep exits 0; a sweep resumed again finds nothing to run."""
    out = tmp_path / "sweep"
    argv = [POISEUILLE, "--seeds", 1, "--grid", "dp=1e-5,2e-5,3e-5,5", *SMALL_CHANNEL, "--workers", 2, "--out", out]
    first = subprocess.Popen(sweep_command(argv), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=worker_env(1))
    names = ["dp=1e-5", "dp=2e-5", "dp=3e-5", "dp=5"]

    def status(name):
        return sweep.read_summary(out / "runs" / name).get("status")

    deadline = time.monotonic() + 240
    while not any(status(n) == "ok" for n in names) and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    started = psutil.Process(first.pid).children(recursive=True)  # Dask's workers and their runs
    first.kill()
    first.wait()
    _, alive = psutil.wait_procs(started, timeout=60)  # they end with the sweep (runs: SIGTERM, sweep.die_with_parent)
    assert not alive
    assert not any(live_writer(out / "runs" / n) for n in names)
    finished = [n for n in names if status(n) in ("ok", "diverged")]
    assert 1 <= len(finished) < len(names)
    stale = next(n for n in names if n not in finished)
    (out / "runs" / stale).mkdir(parents=True, exist_ok=True)
    (out / "runs" / stale / "summary.json").write_text(json.dumps({"status": "running"}))
    mtimes = {p: p.stat().st_mtime_ns for n in finished for p in (out / "runs" / n).rglob("*")}
    # the killed sweep's runs.csv (rewritten at most every RUNS_CSV_SECONDS) may hold some of them
    runs_csv = out / "runs.csv"
    earlier = {r["run"]: r["process_seconds"] for r in read_csv(runs_csv)} if runs_csv.exists() else {}
    second = run_sweep(argv)
    assert second.returncode == 0, second.stderr
    assert f"{len(names) - len(finished)} to run, {len(finished)} finished before" in second.stderr
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    runs = {r["run"]: r for r in read_csv(out / "runs.csv")}
    assert list(runs) == names
    assert [runs[n]["status"] for n in names] == ["ok", "ok", "ok", "diverged"]
    # runs of this invocation measured now; the earlier ones keep what runs.csv had recorded
    assert all(runs[n]["process_seconds"] == earlier.get(n, "") for n in finished)
    assert all(float(runs[n]["process_seconds"]) > 0 for n in names if n not in finished)
    diverged = runs["dp=5"]
    assert diverged["exit_code"] == "3" and "diverged at step" in diverged["message"]
    assert diverged["seed"] == "" and int(diverged["steps"]) < 300
    table = read_csv(out / "stats.csv")
    assert [r["point"] for r in table] == [p for p in names[:3] for _ in range(4)]  # steps 0, 100, 200, 300
    third = run_sweep(argv)
    assert third.returncode == 0 and "0 to run, 4 finished before" in third.stderr


@pytest.mark.slow
def test_disc_diagnostics_flow_through_a_sediment_sweep(tmp_path):
    out = tmp_path / "sweep"
    proc = run_sweep([SEDIMENT, "--seeds", 2, "--set", "rows=1", "--set", "columns=3", "--steps", 200,
                      "--set", "output_every=100", "--workers", 2, "--out", out])
    assert proc.returncode == 0, proc.stderr
    runs = read_csv(out / "runs.csv")
    assert [r["run"] for r in runs] == ["base-seed1", "base-seed2"]
    for row in runs:
        summary = json.loads((out / "runs" / row["run"] / "summary.json").read_text())
        assert float(row["bed_height"]) == summary["bed_height"] and row["particles"] == "3"
        assert (out / "runs" / row["run"] / "particles.npz").is_file()
    last = read_csv(out / "stats.csv")[-1]
    assert last["step"] == "200" and last["bed_height_n"] == "2"
    heights = [float(r["bed_height"]) for r in runs]
    assert float(last["bed_height_mean"]) == pytest.approx(np.mean(heights), rel=1e-12)
    from taichi_lbmdem import figures

    assert figures.main(["sweep", str(out)]) == 0  # against the scene's time_star


# ---------------------------------------------------------------------------------------------
# Bad input: one line, exit 2, nothing written


@pytest.mark.parametrize("argv, says", [
    (["scenes/none.py", "--seeds", "2"], "not found"),
    ([NOISY, "--seeds", "2", "--grid", "tau"], "expected key=v1,v2"),
    ([NOISY, "--seeds", "2", "--grid", "tau=0.7,0.7"], "given twice"),
    ([NOISY, "--seeds", "2", "--grid", "viscosity=0.1,0.2"], "--grid viscosity: unknown scene parameter"),
    ([NOISY, "--seeds", "2", "--grid", "nx=8,eight"], "--grid nx=eight: not a valid int"),
    ([NOISY, "--seeds", "2", "--set", "speed=1"], "--set speed: unknown scene parameter"),
    ([NOISY, "--seeds", "2", "--grid", "tau=0.7", "--set", "tau=0.8"], "both fix tau"),
    ([NOISY, "--seeds", "2", "--grid", "tau=0.7,0.4"], "tau"),
    ([NOISY, "--seeds", "2"], "no parameter seed to vary; give --seed-key"),
    ([NOISY, "--seeds", "2", "--seed-key", "tau"], "not an integer seed"),
    ([NOISY, "--seeds", "0", "--seed-key", "noise_seed"], "--seeds 0"),
    ([POISEUILLE, "--seeds", "3"], "--seeds 1 for one run per point"),
    ([NOISY, "--seeds", "1", "--seed-key", "noise_seed", "--workers", "0"], "--workers 0"),
    ([NOISY, "--seeds", "1", "--seed-key", "noise_seed", "--workers", "1000"], "--workers 1000"),
    ([NOISY, "--seeds", "1", "--seed-key", "noise_seed", "--workers", "1", "--scheduler", "tcp://x:1"], "--workers"),
    ([NOISY, "--seeds", "two"], "--seeds"),
])
def test_bad_input_is_one_line_and_exit_2(argv, says, tmp_path, capsys):
    out = tmp_path / "sweep"
    capsys.readouterr()
    assert sweep.main([*argv, "--out", str(out)]) == 2
    errors = error_lines(capsys.readouterr().err)
    assert len(errors) == 1 and errors[0].startswith("error: ") and says in errors[0], errors
    assert not out.exists()


def test_resuming_with_another_definition_is_refused(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = [NOISY, "--seeds", "2", "--seed-key", "noise_seed", "--grid", "tau=0.7,0.9", "--out", str(out)]
    args = sweep.make_parser().parse_args(argv)
    args.argv = argv
    sweep.Sweep(args, *sweep.plan(args)).record()  # sweep.json as a sweep writes it, no run
    capsys.readouterr()
    assert sweep.main([*argv[:-2], "--grid", "force=1e-5", "--out", str(out)]) == 2
    assert sweep.main([*argv[:-2], "--steps", "100", "--out", str(out)]) == 2
    errors = error_lines(capsys.readouterr().err)
    assert len(errors) == 2 and all("holds a sweep of another definition" in line for line in errors)
    assert "(grid:" in errors[0] and "(steps: None there, 100 now)" in errors[1]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert sweep.main([*argv[:-1], str(tmp_path / "other")]) == 2
    assert "holds no sweep.json" in capsys.readouterr().err


def test_the_command_line_exits_2_with_one_line(tmp_path):
    proc = run_sweep([POISEUILLE, "--seeds", 4, "--out", tmp_path / "sweep"], timeout=120)
    assert proc.returncode == 2
    errors = error_lines(proc.stderr)
    assert len(errors) == 1 and errors[0].startswith("error: --seeds 4:"), proc.stderr
    assert not (tmp_path / "sweep").exists()


def test_point_labels_are_readable_and_filesystem_safe():
    assert sweep.point_label({"dp1": "0.008", "model": "2"}) == "dp1=0.008_model=2"
    assert sweep.point_label({"collision": "trt", "drive": "a/b c"}) == "collision=trt_drive=a-b-c"
    assert sweep.point_label({}) == sweep.BASE_POINT
    assert sweep.parse_grid(" dp = 1e-4, 2e-4 ") == ("dp", ("1e-4", "2e-4"))
    assert os.sep not in sweep.label_value("a/b")


def test_the_grids_multiply_and_name_the_runs_in_order():
    argv = [NOISY, "--seeds", "2", "--seed-start", "5", "--seed-key", "noise_seed", "--grid", "tau=0.7,0.9",
            "--grid", "force=1e-5,2e-5", "--set", "nx=10", "--out", "unused"]
    definition, specs = sweep.plan(sweep.make_parser().parse_args(argv))
    assert [s.name for s in specs[:3]] == ["tau=0.7_force=1e-5-seed5", "tau=0.7_force=1e-5-seed6",
                                           "tau=0.7_force=2e-5-seed5"]
    assert len(specs) == 8 and specs[-1].overrides(definition) == ["nx=10", "tau=0.9", "force=2e-5", "noise_seed=6"]
