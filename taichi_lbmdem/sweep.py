"""Sweeps and ensembles: one scene over a grid of parameter values and seeds, on Dask.distributed.

    python -m taichi_lbmdem.sweep SCENE.py --seeds N [--grid key=v1,v2,...] [--set key=value] --out DIR

Every run is ``python -m taichi_lbmdem`` in its own process, started by a Dask task (Taichi
initialises once per process, and a run that crashes cannot take its Dask worker along), into
``DIR/runs/<point>-seed<k>/`` with the usual run files. ``DIR`` also holds:

- ``sweep.json``: the command and the sweep's definition (scene hash, --set, grid, seeds, run
  options). A sweep into a DIR that holds one must have the same definition: it resumes it.
- ``runs.csv``: one row per finished run (rewritten as runs finish, at most every 5 s).
- ``stats.csv``: per parameter point and output step, the statistics of every diagnostic over
  the runs that ended ok (:mod:`taichi_lbmdem.stats`).
- ``logs/<run>.log``: each run's stdout and stderr.

The directories must be on a filesystem that the sweep and every Dask worker see.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import itertools
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from . import logs, signals
from .errors import EXIT_FAILED, EXIT_OK, ConfigError, report
from .output import atomic_write, live_writer, read_timeseries
from .runtime import MAX_THREADS_PER_CORE, worker_env
from .stats import BOOTSTRAP_RESAMPLES, ensemble_rows

log = logging.getLogger(__name__)

#: Runs that ended in one of these are kept when the sweep resumes; others are run again.
KEPT_STATUSES = ("ok", "diverged")
FINAL_STATUSES = ("ok", "diverged", "failed", "interrupted")
#: The label of the one parameter point of a sweep without --grid.
BASE_POINT = "base"
#: How often a task looks at the sweep's stop event while its run goes [s].
POLL_SECONDS = 1.0
#: How long a run asked to stop (SIGINT) may take to finish its files before it is killed [s].
STOP_GRACE_SECONDS = 60.0
#: Least time between two rewrites of runs.csv while runs finish (each rewrites every row) [s].
RUNS_CSV_SECONDS = 5.0
#: How long to wait for --scheduler to answer [s].
CONNECT_SECONDS = 10.0
#: runs.csv columns before the grid's; then the grid keys, RUN_COLUMNS and the final diagnostics.
POINT_COLUMNS = ("run", "point")
RUN_COLUMNS = ("seed", "status", "exit_code", "steps", "wall_seconds", "process_seconds", "mlups", "message")
#: summary.json keys that are not diagnostics (their numbers go to RUN_COLUMNS, or nowhere).
SUMMARY_META = {"scene", "grid", "steps", "wall_seconds", "mlups", "arch", "fp", "status", "message", "signal",
                "video_error"}
#: timeseries.csv columns that are the x axis, not diagnostics.
AXIS_COLUMNS = ("step", "time")
#: Column names of runs.csv and stats.csv that a grid key may not take.
RESERVED_KEYS = {*POINT_COLUMNS, *RUN_COLUMNS, *AXIS_COLUMNS}


@dataclasses.dataclass(frozen=True)
class Definition:
    """What a sweep computes: a DIR resumes only a sweep of the same definition."""

    scene_sha256: str
    overrides: tuple[str, ...]
    grid: tuple[tuple[str, tuple[str, ...]], ...]
    seed_key: str
    seeds: tuple[int, ...] | None  # None: the scene has no seed key; one run per point
    steps: int | None
    fp: int
    threads_per_run: int
    video: bool

    def as_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run of the sweep: its directory name, parameter point and seed."""

    name: str
    point: str
    values: dict[str, str]
    seed: int | None

    def overrides(self, definition: Definition) -> list[str]:
        seed = [] if self.seed is None else [f"{definition.seed_key}={self.seed}"]
        return [*definition.overrides, *(f"{k}={v}" for k, v in self.values.items()), *seed]


# ---------------------------------------------------------------------------------------------
# The sweep's definition, checked before anything runs


def parse_grid(text: str) -> tuple[str, tuple[str, ...]]:
    """``key=v1,v2,...`` as (key, (v1, v2, ...))."""
    match = re.fullmatch(r"\s*([A-Za-z_]\w*)\s*=(.+)", text)
    values = tuple(v.strip() for v in match.group(2).split(",")) if match else ()
    if not match or not all(values):
        raise ConfigError(f"--grid {text!r}: expected key=v1,v2,... (e.g. --grid dp=1e-4,2e-4)")
    if len(set(values)) < len(values):
        raise ConfigError(f"--grid {text!r}: a value is given twice; give each value once")
    return match.group(1), values


def label_value(text: str) -> str:
    """A value as it appears in a directory name: letters, digits and . + - kept, anything else -."""
    return re.sub(r"[^A-Za-z0-9.+-]", "-", text)


def point_label(values: dict[str, str]) -> str:
    """The readable, filesystem-safe name of a parameter point, e.g. ``dp1=0.008_model=2``."""
    return "_".join(f"{k}={label_value(v)}" for k, v in values.items()) or BASE_POINT


def plan(args: argparse.Namespace) -> tuple[Definition, list[RunSpec]]:
    """The sweep's definition and runs, every key and value checked against the scene's Params
    and every point's scene built once (without Taichi): bad input is refused here, in one line."""
    from .checkpoint import file_hash
    from .loader import apply_overrides, build_scene, load_scene_module

    module = load_scene_module(args.scene)
    fields = {f.name: f for f in dataclasses.fields(module.Params)}
    apply_overrides(module.Params, args.overrides)
    set_keys = {item.split("=", 1)[0].strip() for item in args.overrides}
    grid: dict[str, tuple[str, ...]] = {}
    for text in args.grid:
        key, values = parse_grid(text)
        if key in grid:
            raise ConfigError(f"--grid {key} is given twice; give all its values in one --grid {key}=v1,v2,...")
        if key in set_keys:
            raise ConfigError(f"--grid {key} and --set {key} both fix {key}; keep one")
        if key in RESERVED_KEYS:
            raise ConfigError(f"--grid {key}: the tables have a column {key} of their own; a scene parameter of "
                              "this name cannot be swept")
        for value in values:
            apply_overrides(module.Params, [f"{key}={value}"], option="--grid")
        grid[key] = values
    seeds = seed_list(args, fields, set_keys | set(grid))
    if seeds is not None:
        for seed in (seeds[0], seeds[-1]):
            apply_overrides(module.Params, [f"{args.seed_key}={seed}"], option="--seed-key")
    specs = []
    for combination in itertools.product(*grid.values()):
        values = dict(zip(grid, combination))
        point = point_label(values)
        for seed in seeds or [None]:
            name = point if seed is None else f"{point}-seed{seed}"
            specs.append(RunSpec(name, point, values, seed))
    labels = [s.name for s in specs]
    if len(set(labels)) < len(labels):
        clash = next(n for n in labels if labels.count(n) > 1)
        raise ConfigError(f"--grid: two values give the same directory name {clash} (characters other than "
                          "letters, digits and .+- become -); give values that differ in those")
    definition = Definition(
        scene_sha256=file_hash(args.scene), overrides=tuple(args.overrides),
        grid=tuple(grid.items()), seed_key=args.seed_key, seeds=None if seeds is None else tuple(seeds),
        steps=args.steps, fp=args.fp, threads_per_run=args.threads_per_run, video=args.video)
    built = set()
    for spec in specs:  # each point's scene, once (its first seed)
        if spec.point not in built:
            scene, _ = build_scene(args.scene, spec.overrides(definition))
            scene.validate()
            built.add(spec.point)
    return definition, specs


def seed_list(args: argparse.Namespace, fields: dict, fixed: set[str]) -> list[int] | None:
    """The seeds --seeds and --seed-start ask for; None when the scene has no seed key and one
    run per point is asked for (a deterministic scene such as scenes/poiseuille.py)."""
    key = args.seed_key
    if args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds} must be at least 1")
    if args.seed_start < 0:
        raise ConfigError(f"--seed-start {args.seed_start} must be >= 0")
    if key not in fields:
        if args.seeds == 1 and key == "seed":
            return None
        raise ConfigError(f"--seeds {args.seeds}: scene {args.scene} has no parameter {key} to vary; give "
                          f"--seed-key KEY naming its seed (its keys: {', '.join(fields)}), or --seeds 1 for one "
                          "run per point")
    if key in fixed:
        raise ConfigError(f"--seed-key {key} is also given with --set or --grid; the sweep sets it to each seed")
    if fields[key].type not in (int, "int"):
        raise ConfigError(f"--seed-key {key}: the scene's {key} is a {fields[key].type}, not an integer seed")
    return list(range(args.seed_start, args.seed_start + args.seeds))


def check_out(out: Path, definition: Definition) -> None:
    """DIR is new, or holds a sweep of this definition (which is then resumed)."""
    record = out / "sweep.json"
    if record.is_file():
        try:
            earlier = json.loads(record.read_text())["definition"]
        except (OSError, ValueError, KeyError):
            raise ConfigError(f"--out {out}: its sweep.json cannot be read; choose a new folder") from None
        now = definition.as_json()
        for key in now:
            if earlier.get(key) != now[key]:
                raise ConfigError(f"--out {out} holds a sweep of another definition ({key}: {earlier.get(key)} "
                                  f"there, {now[key]} now); resume it with its own command (sweep.json) or "
                                  "choose a new --out")
    elif out.is_dir() and any(out.iterdir()):
        raise ConfigError(f"--out {out} is not empty and holds no sweep.json; choose a new folder")


# ---------------------------------------------------------------------------------------------
# One run, on a Dask worker


def die_with_parent():
    """A ``preexec_fn`` (Linux; None elsewhere) that has the run's process sent SIGTERM when the
    thread that started it ends. A killed sweep takes its LocalCluster workers along, and their
    runs would otherwise go on as orphans; SIGTERM lets a run end ``interrupted`` with its files
    finished. prctl is looked up here, in the parent: the child between fork and exec must not
    import (another thread may have held the import lock at the fork)."""
    if sys.platform != "linux":
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    pr_set_pdeathsig = 1
    return lambda: prctl(pr_set_pdeathsig, signal.SIGTERM)


def execute_run(arguments: list[str], log_file: str, threads: int, stop_event: str) -> dict:
    """The Dask task of one run: ``python -m taichi_lbmdem ARGUMENTS`` in a subprocess, its
    output into ``log_file``. When the sweep sets its stop event the run gets SIGINT and ends
    ``interrupted``; a task that starts after that returns {"stopped": True} at once. Returns
    the exit code and the process's wall time."""
    from distributed import Event

    stop = Event(stop_event)
    if stop.is_set():
        return {"stopped": True}
    Path(log_file).parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with open(log_file, "w") as output:
        process = subprocess.Popen([sys.executable, "-m", "taichi_lbmdem", *arguments], stdout=output,
                                   stderr=subprocess.STDOUT, env=worker_env(threads), preexec_fn=die_with_parent())
        while process.poll() is None and not stop.is_set():
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=POLL_SECONDS)
        deadline = time.monotonic() + STOP_GRACE_SECONDS
        while process.poll() is None and time.monotonic() < deadline:
            # again until it ends: a run still starting up has not installed its SIGINT handler
            process.send_signal(signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=POLL_SECONDS)
        if process.poll() is None:
            process.kill()
        code = process.wait()
    return {"exit_code": code, "process_seconds": time.perf_counter() - start}


def run_arguments(definition: Definition, scene: str, spec: RunSpec, run_dir: Path, fast_compile: bool) -> list[str]:
    """The command-line arguments of one run (after ``python -m taichi_lbmdem``). fast_compile
    is no part of the definition: it leaves the results as they are, bit for bit."""
    arguments = [scene, "--out", str(run_dir), "--overwrite", "--quiet", "--fp", str(definition.fp),
                 "--threads", str(definition.threads_per_run)]
    if definition.steps is not None:
        arguments += ["--steps", str(definition.steps)]
    if not definition.video:
        arguments.append("--no-video")
    if fast_compile:
        arguments.append("--fast-compile")
    for item in spec.overrides(definition):
        arguments += ["--set", item]
    return arguments


# ---------------------------------------------------------------------------------------------
# Rows from run directories


def read_summary(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def exit_code_of(summary: dict) -> int:
    """The CLI's exit status for a finished run's summary (for runs of an earlier invocation)."""
    status = summary.get("status")
    if status == "interrupted":
        return signals.exit_status_of(summary.get("signal", "SIGINT"))
    return {"ok": 0, "diverged": 3}.get(status, EXIT_FAILED)


def last_log_line(log_file: Path) -> str:
    """The last line of a run's log that is not Taichi's banner (the CLI's ``error: ...``)."""
    try:
        lines = [line.strip() for line in log_file.read_text(errors="replace").splitlines()]
    except OSError:
        return ""
    lines = [line for line in lines if line and not line.startswith("[Taichi]")]
    return lines[-1] if lines else ""


def run_row(spec: RunSpec, out: Path, result: dict | None) -> dict | None:
    """runs.csv's row of a run, from its directory; result: what its task returned in this
    invocation (None: not run now). None when the run has no outcome (never started, or its
    directory is a stale ``running`` one that this invocation did not get to)."""
    run_dir = out / "runs" / spec.name
    summary = read_summary(run_dir)
    status = summary.get("status")
    if result is None and status not in FINAL_STATUSES:
        return None
    row = {"run": spec.name, "point": spec.point, **spec.values,
           "seed": "" if spec.seed is None else spec.seed, "status": status, "message": summary.get("message", "")}
    if result is None:
        row["exit_code"] = exit_code_of(summary)
    elif "error" in result:  # the task itself failed (a lost worker, an unwritable log)
        row.update(status="failed", exit_code="", message=result["error"])
    else:
        row.update(exit_code=result["exit_code"], process_seconds=result["process_seconds"])
        if status not in FINAL_STATUSES:
            line = last_log_line(out / "logs" / f"{spec.name}.log")
            row.update(status="failed", message=line or f"the run exited with status {result['exit_code']} "
                                                        "before its summary.json ended")
    for key in ("steps", "wall_seconds", "mlups"):
        row[key] = summary.get(key, "")
    series = read_timeseries(run_dir / "timeseries.csv")
    final = dict(series[max(series)]) if series else {}
    final.update({k: v for k, v in summary.items() if k not in SUMMARY_META and _is_number(v)})
    row.update({k: v for k, v in final.items() if k not in AXIS_COLUMNS})
    return row


def earlier_process_seconds(runs_csv: Path) -> dict[str, str]:
    """The process seconds an earlier invocation recorded in runs.csv, by run (the run
    directories do not hold them): a resumed sweep keeps them for the runs it does not repeat."""
    try:
        with open(runs_csv, newline="") as fh:
            return {row["run"]: row.get("process_seconds", "") for row in csv.DictReader(fh) if row.get("run")}
    except (OSError, csv.Error):
        return {}


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def write_csv(path: Path, rows: list[dict], leading: list[str]) -> None:
    """rows as CSV, atomically: the leading columns, then every other key in order of first
    appearance (blank where a row lacks one)."""
    columns = list(leading)
    for row in rows:
        columns += [k for k in row if k not in columns]

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, restval="")
            writer.writeheader()
            writer.writerows(rows)

    atomic_write(path, write)


def stats_rows(specs: list[RunSpec], out: Path, rows: dict[str, dict], grid_keys: list[str]) -> list[dict]:
    """stats.csv's rows: per parameter point (in the sweep's order) and output step, the
    statistics of every diagnostic over the point's runs that ended ok."""
    points: dict[str, list[RunSpec]] = {}
    for spec in specs:
        points.setdefault(spec.point, []).append(spec)
    table, empty = [], []
    for point, members in points.items():
        ok = [spec for spec in members if rows.get(spec.name, {}).get("status") == "ok"]
        series = [read_timeseries(out / "runs" / spec.name / "timeseries.csv") for spec in ok]
        columns: list[str] = []
        for run in series:
            for step_row in run.values():
                columns += [c for c in step_row if c not in columns and c not in AXIS_COLUMNS]
        if not ok:
            empty.append(point)
        for row in ensemble_rows(series, columns):
            table.append({"point": point, **members[0].values, **row})
    if empty:
        log.warning("no run ended ok at %d of %d points (%s%s): stats.csv has no rows for them", len(empty),
                    len(points), ", ".join(empty[:3]), ", ..." if len(empty) > 3 else "")
    return table


# ---------------------------------------------------------------------------------------------
# The sweep


class Progress:
    """Runs done, failed and diverged, and the ETA, logged as each run finishes."""

    def __init__(self, total: int, skipped: int):
        self.total, self.skipped = total, skipped
        self.done = self.failed = self.diverged = 0
        self.start = time.perf_counter()

    def update(self, status: str) -> None:
        self.done += 1
        self.failed += status not in KEPT_STATUSES
        self.diverged += status == "diverged"
        elapsed = time.perf_counter() - self.start
        left = self.total - self.skipped - self.done
        eta = elapsed / self.done * left
        log.info("%d/%d runs done (%d failed, %d diverged%s), %s elapsed, ETA %s", self.skipped + self.done,
                 self.total, self.failed, self.diverged, f", {self.skipped} from before" if self.skipped else "",
                 _duration(elapsed), _duration(eta))


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int):
    """A Dask client of the cluster at ``scheduler``, or of a LocalCluster of ``workers``
    single-threaded worker processes (closed on the way out)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError("the sweep needs Dask.distributed; install it with pip install 'taichi_lbmdem[sweep]'"
                          ) from None
    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_SECONDS)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answered ({exc}); start one with "
                              "`dask scheduler` and give the address it prints") from None
    else:
        # The workers start with SIGINT ignored (and keep it so): a Ctrl-C at the terminal reaches
        # the whole process group, and would end each worker with its runs' results. The runs set
        # their own handlers and end 'interrupted'; the sweep collects them.
        handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
        finally:
            signal.signal(signal.SIGINT, handler)
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


class Sweep:
    """The runs of one sweep into ``out``, their rows and the tables written from them."""

    def __init__(self, args: argparse.Namespace, definition: Definition, specs: list[RunSpec]):
        self.args, self.definition, self.specs = args, definition, specs
        self.out = Path(args.out).absolute()  # the runs' paths must not depend on a worker's directory
        self.scene = str(Path(args.scene).resolve())
        self.grid_keys = [key for key, _ in definition.grid]
        self.rows: dict[str, dict] = {}
        self.recorded = False  # sweep.json written: the tables may be too
        self.runs_written = -math.inf  # when runs.csv was last rewritten (time.monotonic)
        self.to_run: list[RunSpec] = []
        measured = earlier_process_seconds(self.out / "runs.csv")
        for spec in specs:
            row = run_row(spec, self.out, None)
            if row is not None and row["status"] in KEPT_STATUSES:
                row["process_seconds"] = measured.get(spec.name, "")
                self.rows[spec.name] = row
                continue
            writer = live_writer(self.out / "runs" / spec.name)
            if writer is not None:
                raise ConfigError(f"--out {self.out}: run {spec.name} is still being written by process {writer} "
                                  "(another sweep into this folder, or runs still stopping); wait for it to end")
            self.to_run.append(spec)

    def record(self) -> None:
        """sweep.json: the command and the definition."""
        self.out.mkdir(parents=True, exist_ok=True)
        document = {"command": [sys.executable, "-m", "taichi_lbmdem.sweep", *self.args.argv],
                    "scene": self.scene, "definition": self.definition.as_json(),
                    "bootstrap_resamples": BOOTSTRAP_RESAMPLES}
        atomic_write(self.out / "sweep.json", lambda tmp: tmp.write_text(json.dumps(document, indent=2) + "\n"))
        self.recorded = True

    def run(self, client) -> None:
        """Run what is left. A stop signal (KeyboardInterrupt) asks the runs in flight to stop
        (they end ``interrupted``), records them and is raised again."""
        from distributed import Event, as_completed, wait

        stop_name = f"taichi-lbmdem-sweep-stop-{uuid.uuid4().hex}"
        progress = Progress(len(self.specs), len(self.specs) - len(self.to_run))
        futures = {}
        try:
            for spec in self.to_run:
                run_dir = self.out / "runs" / spec.name
                arguments = run_arguments(self.definition, self.scene, spec, run_dir, self.args.fast_compile)
                log_file = str(self.out / "logs" / f"{spec.name}.log")
                future = client.submit(execute_run, arguments, log_file, self.definition.threads_per_run, stop_name,
                                       key=f"run-{spec.name}-{uuid.uuid4().hex}", pure=False)
                futures[future] = spec
            for future in as_completed(futures):
                self.collect(futures[future], future, progress)
        except KeyboardInterrupt as exc:
            log.warning("interrupted by %s: stopping the runs in flight; they end 'interrupted' and the next "
                        "sweep with this command runs them again", signals.signal_name(exc))
            try:
                Event(stop_name, client=client).set()
                wait(list(futures), timeout=STOP_GRACE_SECONDS + 2 * POLL_SECONDS)
            except (OSError, TimeoutError) as error:  # the cluster is gone: its runs got SIGTERM (die_with_parent)
                log.warning("the Dask cluster did not answer while stopping (%s: %s)", type(error).__name__, error)
            for spec in futures.values():  # the runs that ended, interrupted or not; the rest run next time
                row = run_row(spec, self.out, None)
                if spec.name not in self.rows and row is not None:
                    self.rows[spec.name] = row
            raise

    def collect(self, spec: RunSpec, future, progress: Progress) -> None:
        try:
            result = future.result()
        except Exception as exc:  # noqa: BLE001 (a lost worker or a task error: the run is recorded as failed)
            result = {"error": f"the run's Dask task failed: {type(exc).__name__}: {exc}"}
        row = run_row(spec, self.out, result)
        self.rows[spec.name] = row
        if row["status"] not in KEPT_STATUSES:
            log.warning("run %s %s: %s (log: %s)", spec.name, row["status"], row["message"],
                        self.out / "logs" / f"{spec.name}.log")
        progress.update(row["status"])
        if time.monotonic() - self.runs_written > RUNS_CSV_SECONDS:
            self.write_runs()

    def write_runs(self) -> None:
        self.runs_written = time.monotonic()
        rows = [self.rows[spec.name] for spec in self.specs if spec.name in self.rows]
        write_csv(self.out / "runs.csv", rows, [*POINT_COLUMNS, *self.grid_keys, *RUN_COLUMNS])

    def write_tables(self) -> None:
        self.write_runs()
        stats = stats_rows(self.specs, self.out, self.rows, self.grid_keys)
        write_csv(self.out / "stats.csv", stats, ["point", *self.grid_keys, "step", "time"])

    def exit_status(self) -> int:
        bad = [row for row in self.rows.values() if row["status"] not in KEPT_STATUSES]
        return EXIT_FAILED if bad else EXIT_OK


# ---------------------------------------------------------------------------------------------
# Command line


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad usage as one ``error:`` line and exit 2 (no usage block)."""

    def error(self, message: str):
        raise ConfigError(message)


def make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m taichi_lbmdem.sweep",
                                description="Run a scene over a parameter grid and seeds on Dask.distributed; "
                                            "write runs.csv and stats.csv.")
    p.add_argument("scene", help="scene file (e.g. scenes/sediment.py); it is executed as Python")
    p.add_argument("--seeds", type=int, required=True, metavar="N", help="runs per parameter point, seeds "
                   "--seed-start ... --seed-start + N - 1 (a scene without the seed key: --seeds 1)")
    p.add_argument("--seed-start", type=int, default=1, metavar="K", help="first seed (default 1)")
    p.add_argument("--seed-key", default="seed", metavar="KEY",
                   help="the scene parameter that takes the seed (default seed), e.g. a perturbation's seed")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="a scene parameter fixed for every run (repeatable)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="a scene parameter swept over these values (repeatable: the cartesian product)")
    p.add_argument("--steps", type=int, default=None, help="steps per run (default: the scene's)")
    p.add_argument("--fp", type=int, default=32, choices=[32, 64], help="floating-point precision (default 32)")
    p.add_argument("--threads-per-run", type=int, default=1, metavar="T", help="CPU threads of each run (default 1)")
    p.add_argument("--fast-compile", action="store_true",
                   help="runs compile without optimisation passes (bit-identical results; short runs)")
    p.add_argument("--video", action="store_true", help="keep each run's animation.mp4 (default: none)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="local Dask worker processes, one run each at a time (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster at this address (tcp://host:8786) instead of a local one")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep directory: new, or a sweep to resume")
    loudness = p.add_mutually_exclusive_group()
    loudness.add_argument("--quiet", action="store_true", help="warnings and errors only")
    loudness.add_argument("--verbose", action="store_true", help="also debug messages")
    return p


def check_options(args: argparse.Namespace) -> None:
    cores = os.cpu_count() or 1
    most = MAX_THREADS_PER_CORE * cores
    if args.scheduler and args.workers is not None:
        raise ConfigError("--workers sets up a local cluster; with --scheduler the cluster's own workers run")
    if args.workers is not None and not 1 <= args.workers <= most:
        raise ConfigError(f"--workers {args.workers} must lie between 1 and {most} "
                          f"({MAX_THREADS_PER_CORE} x this machine's {cores} cores)")
    if not 1 <= args.threads_per_run <= most:
        raise ConfigError(f"--threads-per-run {args.threads_per_run} must lie between 1 and {most}")
    if args.steps is not None and args.steps < 0:
        raise ConfigError(f"--steps {args.steps} must be >= 0")


def main(argv: list[str] | None = None) -> int:
    """The sweep command; returns 0 when every run ended ok or diverged, 1 when some failed (or
    were interrupted), 2 on bad input, 128 + the signal when the sweep was stopped."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = make_parser()
    logs.configure()
    with signals.as_interrupts():
        try:
            args = parser.parse_args(argv)
            args.argv = argv
            logs.configure(quiet=args.quiet, verbose=args.verbose)
            check_options(args)
            definition, specs = plan(args)
            check_out(Path(args.out), definition)
            sweep = Sweep(args, definition, specs)
        except (KeyboardInterrupt, Exception) as exc:  # noqa: BLE001 (every error becomes its one-line report)
            return report(exc, log, before="sweep")
        points, seeds = len({s.point for s in specs}), len(definition.seeds or [None])
        log.info("%s (%s x %s): %d to run, %d finished before", _count(len(specs), "run"), _count(points, "point"),
                 _count(seeds, "seed"), len(sweep.to_run), len(specs) - len(sweep.to_run))
        status = None
        try:
            if sweep.to_run:
                with dask_client(args.scheduler, args.workers or os.cpu_count() or 1) as client:
                    sweep.record()
                    sweep.run(client)
            else:
                sweep.record()
        except (KeyboardInterrupt, Exception) as exc:  # noqa: BLE001 (a cluster that fails to start: one line)
            status = report(exc, log)
            if isinstance(exc, ConfigError):
                return status
        if not sweep.recorded:
            return status
        with signals.deferred():
            sweep.write_tables()
        log.info("wrote %s and %s", Path(args.out) / "runs.csv", Path(args.out) / "stats.csv")
        return sweep.exit_status() if status is None else status


if __name__ == "__main__":
    # run the package's module rather than this __main__ copy, so that Dask sends execute_run by name
    from taichi_lbmdem.sweep import main as package_main

    sys.exit(package_main())
