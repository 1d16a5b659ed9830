"""D2Q9 BGK fluid throughput: taichi_lbmdem against lbmpy and the memory-bandwidth roofline.

One run measures, on this machine and under the same load:

1. the memory bandwidth (a 256 MiB NumPy copy, split over ``--threads`` Python threads, best
   copy; read + write bytes counted) and the D2Q9 roofline it implies: 72 bytes per node update
   in f32 (9 reads + 9 writes of 4 bytes), 144 in f64;
2. ``FluidModel.step`` of taichi_lbmdem on fully periodic N x N grids;
3. an lbmpy (pystencils-generated C, OpenMP) D2Q9 SRT stream-collide step with periodic ghost-layer
   synchronisation, on the same grids, precision and thread count.

Each (code, precision) pair runs in its own subprocess: Taichi fixes its precision at
initialisation, and a separate process keeps Taichi's and OpenMP's thread pools apart. Both codes
start from the same decaying shear wave and are timed the same way (see :func:`time_steps`).
Every timing records how much CPU other processes used meanwhile: the machine may be shared.

``--operators bgk,trt,mrt`` times taichi_lbmdem with each collision operator (collision.py; the
same lane-vector kernel, only the collision differs), in one worker per precision with the
operators' repetitions interleaved (a shared machine's load drifts between workers), and reports
each one's ratio to BGK at the same size and precision; ``--no-lbmpy`` skips lbmpy (which has only
the BGK reference).

Usage::

    python benchmarks/fluid_mlups.py [--threads 2] [--sizes 128,256,...] [--fp 32,64]
                                     [--repetitions 3] [--patience 20] [--quick]
                                     [--operators bgk,trt,mrt] [--no-lbmpy]

Writes ``benchmarks/out/fluid_mlups.{csv,json,png}`` and copies the plot to
``assets/fluid_mlups.png``; with ``--operators`` other than bgk alone, ``fluid_mlups_operators.*``
and ``assets/fluid_mlups_operators.png`` instead.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import hashlib
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "benchmarks" / "out"
ASSET_PLOT = ROOT / "assets" / "fluid_mlups.png"

DEFAULT_SIZES = (128, 256, 512, 1024, 2048, 4096)
QUICK_SIZES = (256, 1024)
CODES = ("taichi_lbmdem", "lbmpy")
OPERATORS = ("bgk", "trt", "mrt")
CSV_COLUMNS = ("code", "collision", "fp", "threads", "n", "mlups", "roofline_mlups", "fraction_of_roofline",
               "ratio_to_lbmpy", "ratio_to_bgk")
BYTES_PER_NODE = {32: 72, 64: 144}  # 9 reads + 9 writes per node update

TAU = 0.8  # relaxation time of the shear stress; nu = (tau - 1/2) / 3 for every operator
SHEAR_AMPLITUDE = 0.05  # u_x(y) = A sin(2 pi y / N), lattice units
TARGET_SECONDS = 1.5  # wall time of one timed repetition
QUIET_CORES = 0.25  # a repetition is "quiet" if other processes used less CPU than this meanwhile
DEFAULT_PATIENCE_S = 20.0  # extra time per grid spent waiting for quiet repetitions
COPY_MIB = 256
COPY_REPETITIONS = 10


# ---------------------------------------------------------------------------- shared helpers
def shear_wave(n: int) -> np.ndarray:
    """Velocity (n, n, 2), indexed [x, y]: u_x = A sin(2 pi y / n), u_y = 0."""
    u = np.zeros((n, n, 2))
    u[:, :, 0] = SHEAR_AMPLITUDE * np.sin(2.0 * np.pi * np.arange(n) / n)[None, :]
    return u


def shear_wave_check(ux: np.ndarray, steps: int) -> dict:
    """Measured over analytic amplitude of the decayed shear wave (1 for a correct solver).

    A sin(k y) decays as exp(-nu k^2 t) with nu = (tau - 1/2)/3; a value far from 1, or a NaN,
    means the timed kernel did not solve the problem it was given.
    """
    n = ux.shape[1]
    k = 2.0 * np.pi / n
    profile = np.sin(k * np.arange(n))
    measured = 2.0 * float(np.mean(np.asarray(ux, dtype=np.float64) * profile[None, :]))
    nu = (TAU - 0.5) / 3.0
    analytic = SHEAR_AMPLITUDE * math.exp(-nu * k * k * steps)
    return {"steps_total": steps, "amplitude_ratio": measured / analytic, "finite": bool(np.isfinite(ux).all())}


def cpu_counters() -> tuple[float, float, float]:
    """(wall clock, CPU seconds busy on the whole machine, CPU seconds of this process) now."""
    with open("/proc/stat") as fh:
        ticks = [int(v) for v in fh.readline().split()[1:]]
    busy = sum(ticks[:3]) + sum(ticks[5:8])  # user nice system + irq softirq steal
    own = os.times()
    return time.perf_counter(), busy / os.sysconf("SC_CLK_TCK"), own.user + own.system


def foreign_cores(start: tuple, end: tuple) -> float:
    """CPU cores' worth of other processes' work between two :func:`cpu_counters` readings."""
    wall = end[0] - start[0]
    return max(0.0, ((end[1] - start[1]) - (end[2] - start[2])) / wall)


def time_steps(step, sync, nodes: int, repetitions: int, patience_s: float, target_s: float = TARGET_SECONDS) -> dict:
    """Best-repetition throughput of ``step()`` in MLUPS (million node updates per second).

    The first call (compilation, first touch) is excluded. The number of steps per repetition is
    calibrated so that one repetition lasts about ``target_s``, and recalibrated when a
    repetition took under half or over twice that (the load of a shared machine changes);
    ``sync()`` waits for the device before the clock is read. At least ``repetitions`` are
    timed; more follow, for up to ``patience_s`` seconds, until ``repetitions`` of them were quiet
    (other processes below ``QUIET_CORES`` of CPU). Returns each repetition's steps, time and
    foreign CPU load (in cores, from /proc/stat), the best MLUPS with its steps and foreign load,
    and the total number of steps taken (for the shear-wave check).
    """
    return time_interleaved({"": step}, sync, nodes, repetitions, patience_s, target_s)[""]


def time_interleaved(steppers: dict, sync, nodes: int, repetitions: int, patience_s: float,
                     target_s: float = TARGET_SECONDS) -> dict:
    """:func:`time_steps` for several step functions at once, their repetitions interleaved (one of
    each in turn), so that a drifting load on a shared machine hits them alike. Returns
    {name: result}; each name gets at least ``repetitions`` and waits for as many quiet ones."""
    total = dict.fromkeys(steppers, 0)

    def run(name: str, count: int) -> tuple[float, float]:
        start = cpu_counters()
        for _ in range(count):
            steppers[name]()
        sync()
        end = cpu_counters()
        total[name] += count
        return end[0] - start[0], foreign_cores(start, end)

    steps = {}
    for name in steppers:
        run(name, 1)
        count = 1
        while (elapsed := run(name, count)[0]) < 0.2 * target_s:
            count *= 2
        steps[name] = max(1, round(count * target_s / elapsed))
    reps = {name: [] for name in steppers}

    def quiet(name: str) -> int:
        return sum(r["foreign_cores"] < QUIET_CORES for r in reps[name])

    deadline = time.perf_counter() + patience_s
    while any(len(reps[n]) < repetitions for n in steppers) or (
        any(quiet(n) < repetitions for n in steppers) and time.perf_counter() < deadline
    ):
        for name in steppers:
            elapsed, load = run(name, steps[name])
            reps[name].append({"steps": steps[name], "seconds": elapsed, "foreign_cores": load,
                               "mlups": nodes * steps[name] / elapsed / 1e6})
            if not 0.5 * target_s <= elapsed <= 2.0 * target_s:
                steps[name] = max(1, round(steps[name] * target_s / elapsed))
    results = {}
    for name in steppers:
        best = max(reps[name], key=lambda r: r["mlups"])
        results[name] = {
            "repetitions": reps[name],
            "quiet_repetitions": quiet(name),
            "mlups": best["mlups"],
            "steps": best["steps"],
            "seconds": best["seconds"],
            "foreign_cores_best": best["foreign_cores"],
            "steps_total": total[name],
        }
    return results


def source_version() -> dict:
    """Which taichi_lbmdem was timed: git HEAD, uncommitted changes under taichi_lbmdem/, fluid.py hash."""

    def git(*cmd: str) -> str:
        return subprocess.run(["git", *cmd], cwd=ROOT, capture_output=True, text=True, check=False).stdout.strip()

    return {
        "git_head": git("rev-parse", "--short", "HEAD"),
        "taichi_lbmdem_dirty": bool(git("status", "--porcelain", "--", "taichi_lbmdem")),
        "fluid_py_sha256": hashlib.sha256((ROOT / "taichi_lbmdem" / "fluid.py").read_bytes()).hexdigest()[:12],
    }


def thread_count() -> int:
    """Threads of this process now (Linux /proc)."""
    return len(os.listdir("/proc/self/task"))


def report(code: str, fp: int, n: int, result: dict) -> None:
    print(
        f"  {code:14s} f{fp} n={n:5d}: {result['mlups']:8.1f} MLUPS "
        f"({len(result['repetitions'])} repetitions, {result['quiet_repetitions']} quiet; best: "
        f"{result['steps']} steps in {result['seconds']:.2f} s, other processes at {result['foreign_cores_best']:.2f} cores)",
        flush=True,
    )


# ---------------------------------------------------------------------------- workers
def taichi_runner(fp: int, threads: int, collisions: tuple = ("bgk",)):
    """Initialise Taichi; return (info, measure) where measure(n, repetitions, patience_s) times one
    grid with each collision operator, interleaved (:func:`time_interleaved`); {operator: result}."""
    from taichi_lbmdem import runtime

    runtime.init("cpu", fp, threads=threads)
    import taichi as ti

    from taichi_lbmdem.fluid import FluidConfig, FluidModel

    info = {
        "taichi_version": ".".join(str(v) for v in ti.__version__),
        "arch": runtime.arch_name(),
        "cpu_max_num_threads": ti.lang.impl.current_cfg().cpu_max_num_threads,
        "collisions": list(collisions),
    }

    def measure(n: int, repetitions: int, patience_s: float) -> dict:
        models = {op: FluidModel(FluidConfig(nx=n, ny=n, tau=TAU, collision=op)) for op in collisions}
        states = {op: model.make_state(1.0, shear_wave(n)) for op, model in models.items()}
        steppers = {op: (lambda m=models[op], st=states[op]: m.step(st)) for op in collisions}
        results = time_interleaved(steppers, ti.sync, n * n, repetitions, patience_s)
        for op, result in results.items():
            models[op].compute_moments(states[op])
            result.update(shear_wave_check(states[op].velocity.to_numpy()[:, :, 0], result["steps_total"]))
            result["dtype"] = str(states[op].f.dtype)
        return results

    return info, measure


def lbmpy_runner(fp: int, threads: int, collisions: tuple = ("bgk",)):
    """Import lbmpy; return (info, measure) where measure(n, repetitions, patience_s) times one grid.

    The kernel is lbmpy's fused pull stream-collide for D2Q9 SRT (compressible, zero-centred
    storage, like ours), generated with the widest SIMD intrinsics available (AVX-512 here) and an
    OpenMP ``num_threads(threads)`` clause; one time step is ``LatticeBoltzmannStep.time_step``:
    periodic ghost-layer copy, kernel, buffer swap. ``measure`` checks that the populations have
    the requested dtype and that OpenMP really started ``threads`` threads.
    """
    import lbmpy
    import pystencils
    from lbmpy import LBMConfig, LBStencil, Method, Stencil
    from lbmpy.lbstep import LatticeBoltzmannStep
    from pystencils import CreateKernelConfig, Target

    dtype = {32: "float32", 64: "float64"}[fp]
    target = Target.auto_cpu()
    info = {
        "lbmpy_version": lbmpy.__version__,
        "pystencils_version": pystencils.__version__,
        "target": target.name,
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
    }
    threads_before_openmp = thread_count()

    def measure(n: int, repetitions: int, patience_s: float) -> dict:
        config = CreateKernelConfig(target=target, default_dtype=dtype)
        config.cpu.openmp.enable = True
        config.cpu.openmp.num_threads = threads
        if target.is_vector_cpu():
            config.cpu.vectorize.enable = True
            config.cpu.vectorize.assume_inner_stride_one = True
        method = LBMConfig(
            stencil=LBStencil(Stencil.D2Q9), method=Method.SRT, relaxation_rate=1.0 / TAU, compressible=True
        )
        sim = LatticeBoltzmannStep(domain_size=(n, n), periodicity=(True, True), lbm_config=method, config=config)
        dh = sim.data_handling
        dh.cpu_arrays[sim.velocity_data_name][1:-1, 1:-1, :] = shear_wave(n)
        sim.set_pdf_fields_from_macroscopic_values()
        pdf_dtype = str(dh.cpu_arrays[sim.pdf_array_name].dtype)
        if pdf_dtype != dtype:
            raise RuntimeError(f"lbmpy populations are {pdf_dtype}, expected {dtype}")
        if f"num_threads({threads})" not in sim.ast.get_c_code():
            raise RuntimeError(f"lbmpy kernel lacks an OpenMP num_threads({threads}) clause")
        result = time_steps(sim.time_step, lambda: None, n * n, repetitions, patience_s)
        omp_threads = thread_count() - threads_before_openmp + 1  # the OpenMP pool persists
        if omp_threads != threads:
            raise RuntimeError(f"OpenMP ran {omp_threads} threads, expected {threads}")
        sim.post_run()
        result.update(shear_wave_check(sim.velocity_slice(masked=False)[:, :, 0], result["steps_total"]))
        result.update(dtype=pdf_dtype, omp_threads=omp_threads)
        return {"bgk": result}

    return info, measure


RUNNERS = {"taichi_lbmdem": taichi_runner, "lbmpy": lbmpy_runner}


def worker_main(args: argparse.Namespace) -> int:
    """Entry point of a worker subprocess: one code at one precision, all sizes.

    The JSON result file is rewritten after every size, so a crash (say, out of memory on the
    largest grid) keeps the sizes measured before it; an exception in one size is recorded and
    the next size runs.
    """
    fp = args.fp[0]
    out = {"status": "ok", "rows": [], "errors": []}
    result_file = Path(args.result_file)
    try:
        out["info"], measure = RUNNERS[args.worker](fp, args.threads, tuple(args.collision.split(",")))
    except Exception as exc:  # noqa: BLE001  (recorded; the parent carries on with the other code)
        out.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        result_file.write_text(json.dumps(out))
        return 1
    for n in args.sizes:
        try:
            results = measure(n, args.repetitions, args.patience)
        except Exception as exc:  # noqa: BLE001  (recorded; the next size runs)
            out["errors"].append({"n": n, "error": f"{type(exc).__name__}: {exc}"})
            print(f"  {args.worker:14s} f{fp} n={n:5d}: failed: {out['errors'][-1]['error']}", flush=True)
        else:
            for collision, result in results.items():
                result.update(n=n, collision=collision, load_1min=os.getloadavg()[0])
                out["rows"].append(result)
                report(f"{args.worker} {collision}", fp, n, result)
        result_file.write_text(json.dumps(out))
    return 0


def run_worker(code: str, fp: int, args: argparse.Namespace, collisions: list = ("bgk",)) -> dict:
    """Run one worker subprocess (OMP_NUM_THREADS = --threads) and return its JSON result."""
    with tempfile.TemporaryDirectory() as tmp:
        result_file = Path(tmp) / "result.json"
        cmd = [
            sys.executable, str(Path(__file__).resolve()), "--worker", code, "--fp", str(fp),
            "--threads", str(args.threads), "--sizes", ",".join(map(str, args.sizes)),
            "--repetitions", str(args.repetitions), "--patience", str(args.patience),
            "--result-file", str(result_file), "--collision", ",".join(collisions),
        ]  # fmt: skip
        python_path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), PYTHONPATH=python_path)
        t0 = time.time()
        source_before = source_version()
        proc = subprocess.run(cmd, check=False, env=env, cwd=ROOT)
        if result_file.exists():
            out = json.loads(result_file.read_text())
        else:
            out = {"status": "failed", "error": f"worker exited with code {proc.returncode}", "rows": []}
    out.update(wall_s=time.time() - t0, source_before=source_before, source_after=source_version())
    if code == "taichi_lbmdem" and out["source_before"] != out["source_after"]:
        print(f"  warning: taichi_lbmdem changed during the f{fp} run: {source_before} -> {out['source_after']}")
    if out["status"] != "ok":
        print(f"  {code} f{fp} failed: {out['error']}", flush=True)
    return out


# ---------------------------------------------------------------------------- parent steps
def measure_bandwidth(threads: int, patience_s: float, mib: int = COPY_MIB) -> dict:
    """Best copy bandwidth of a ``mib`` MiB float64 array, read + write counted, in GB/s.

    The copy is split into ``threads`` contiguous chunks copied concurrently (NumPy releases the
    GIL in ``copyto``), so the figure matches the thread count the kernels run with; the
    one-thread figure is reported too. Copies run in batches of ``COPY_REPETITIONS``; more batches
    follow, for up to ``patience_s`` seconds, until one was quiet (as in :func:`time_steps`).
    """
    src = np.random.default_rng(0).random(mib * 2**20 // 8)
    dst = np.empty_like(src)

    def batch(parts: int) -> tuple[float, float]:
        pairs = list(zip(np.array_split(dst, parts), np.array_split(src, parts)))
        with ThreadPoolExecutor(parts) as pool:
            start = cpu_counters()
            times = []
            for _ in range(COPY_REPETITIONS):
                t0 = time.perf_counter()
                list(pool.map(lambda p: np.copyto(*p), pairs))
                times.append(time.perf_counter() - t0)
            end = cpu_counters()
        return 2 * src.nbytes / min(times) / 1e9, foreign_cores(start, end)

    def best(parts: int) -> tuple[float, float]:
        batches = [batch(parts)]
        deadline = time.perf_counter() + patience_s
        while min(load for _, load in batches) >= QUIET_CORES and time.perf_counter() < deadline:
            batches.append(batch(parts))
        return max(batches)

    (gbps, foreign), (gbps_1thread, _) = best(threads), best(1)
    return {"copy_mib": mib, "copies_per_batch": COPY_REPETITIONS, "threads": threads, "gbps": gbps,
            "gbps_1thread": gbps_1thread, "foreign_cores": foreign}  # fmt: skip


def ensure_lbmpy() -> dict:
    """Import lbmpy, installing it with pip first if it is missing."""
    check = [sys.executable, "-c", "import lbmpy, pystencils; print(lbmpy.__version__, pystencils.__version__)"]
    found = subprocess.run(check, check=False, capture_output=True, text=True)
    if found.returncode == 0:
        return {"available": True, "installed_now": False, "versions": found.stdout.strip()}
    print("lbmpy not found: pip install lbmpy", flush=True)
    install = [sys.executable, "-m", "pip", "install", "lbmpy"]
    pip = subprocess.run(install, check=False, capture_output=True, text=True)
    found = subprocess.run(check, check=False, capture_output=True, text=True)
    if found.returncode == 0:
        return {"available": True, "installed_now": True, "versions": found.stdout.strip()}
    tail = (pip.stdout + pip.stderr + found.stderr).strip().splitlines()[-5:]
    return {"available": False, "installed_now": False, "error": "\n".join(tail)}


def roofline_mlups(bandwidth_gbps: float, fp: int) -> float:
    return bandwidth_gbps * 1e9 / BYTES_PER_NODE[fp] / 1e6


def table_rows(results: dict, bandwidth: dict, threads: int) -> list[dict]:
    """One row per (code, collision, fp, n) measured: the CSV columns, then details for the JSON.
    results is keyed by (code, fp, collision); lbmpy's is BGK."""
    rows = []
    order = sorted(results.items(), key=lambda kv: (CODES.index(kv[0][0]), OPERATORS.index(kv[0][2]), kv[0][1]))
    for (code, fp, collision), out in order:
        lbmpy_by_n = {r["n"]: r["mlups"] for r in results.get(("lbmpy", fp, "bgk"), {}).get("rows", [])}
        bgk_by_n = {r["n"]: r["mlups"] for r in results.get(("taichi_lbmdem", fp, "bgk"), {}).get("rows", [])}
        roof = roofline_mlups(bandwidth["gbps"], fp)
        for r in out["rows"]:
            ref = lbmpy_by_n.get(r["n"])
            bgk = bgk_by_n.get(r["n"]) if code == "taichi_lbmdem" else None
            rows.append({
                "code": code, "collision": collision, "fp": fp, "threads": threads, "n": r["n"], "mlups": r["mlups"],
                "roofline_mlups": roof, "fraction_of_roofline": r["mlups"] / roof,
                "ratio_to_lbmpy": r["mlups"] / ref if ref else None,
                "ratio_to_bgk": r["mlups"] / bgk if bgk else None,
                "steps": r["steps"], "seconds": r["seconds"], "foreign_cores_best": r["foreign_cores_best"],
                "quiet_repetitions": r["quiet_repetitions"], "repetitions": r["repetitions"],
                "shear_wave_amplitude_ratio": r["amplitude_ratio"], "dtype": r["dtype"],
            })  # fmt: skip
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    formats = {"mlups": ".1f", "roofline_mlups": ".1f", "fraction_of_roofline": ".3f", "ratio_to_lbmpy": ".3f",
               "ratio_to_bgk": ".3f"}
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: "" if row[k] is None else format(row[k], formats.get(k, "")) for k in CSV_COLUMNS})


def plot(rows: list[dict], bandwidth: dict, meta: dict, path: Path) -> None:
    """MLUPS vs grid size (log-log), both codes and precisions, rooflines as horizontal lines.

    Open markers flag points whose best repetition ran while other processes used at least
    ``QUIET_CORES`` of CPU.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    colours = {32: "tab:blue", 64: "tab:red"}
    styles = {("taichi_lbmdem", "bgk"): {"marker": "o", "linestyle": "-"},
              ("taichi_lbmdem", "trt"): {"marker": "^", "linestyle": "-."},
              ("taichi_lbmdem", "mrt"): {"marker": "D", "linestyle": ":"},
              ("lbmpy", "bgk"): {"marker": "s", "linestyle": "--"}}
    fig, ax = plt.subplots(figsize=(8, 5.5))
    sizes = sorted({r["n"] for r in rows})
    for fp in sorted({r["fp"] for r in rows}):
        for code, collision in styles:
            pts = sorted((r["n"], r["mlups"], r["foreign_cores_best"]) for r in rows
                         if r["code"] == code and r["fp"] == fp and r["collision"] == collision)
            if not pts:
                continue
            n, mlups, _ = zip(*pts)
            label = f"{code} f{fp}" if code == "lbmpy" else f"{code} {collision.upper()} f{fp}"
            style = styles[(code, collision)]
            ax.plot(n, mlups, color=colours[fp], label=label, markersize=7, **style)
            busy = [(x, y) for x, y, f in pts if f >= QUIET_CORES]
            if busy:
                ax.plot(*zip(*busy), linestyle="none", marker=style["marker"], markersize=5, color="white")
        roof = roofline_mlups(bandwidth["gbps"], fp)
        ax.axhline(roof, color=colours[fp], linestyle=":", linewidth=1.5,
                   label=f"roofline f{fp}: {roof:.0f} MLUPS ({BYTES_PER_NODE[fp]} B/node)")  # fmt: skip
    ax.plot([], [], linestyle="none", marker="o", markerfacecolor="white", color="grey",
            label=f"open marker: other processes ≥ {QUIET_CORES} cores")  # fmt: skip
    ax.set_xscale("log", base=2)
    ax.set_xticks(sizes, [f"{n}²" for n in sizes])
    ax.set_xlabel("grid size N × N [nodes], fully periodic")
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda v, _: f"{v:g}" if f"{v:g}"[0] in "25" else ""))
    ax.set_ylabel("throughput [MLUPS = 10⁶ node updates / s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(
        f"D2Q9 step ({', '.join(op.upper() for op in meta['operators'])}), {meta['threads']} thread(s), "
        f"copy bandwidth {bandwidth['gbps']:.1f} GB/s "
        f"(other processes {bandwidth['foreign_cores']:.2f} cores)\n"
        f"load avg {meta['load_before'][0]:.2f} before, {meta['load_after'][0]:.2f} after ({meta['timestamp'][:16]})",
        fontsize=10,
    )
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def print_table(rows: list[dict]) -> None:
    print(f"\n{'code':14s} {'op':>4s} {'fp':>3s} {'n':>5s} {'MLUPS':>8s} {'roof':>6s} {'frac':>6s} {'/lbmpy':>7s} "
          f"{'/bgk':>6s} {'other':>6s}")
    for r in rows:
        ratio = f"{r['ratio_to_lbmpy']:7.2f}" if r["ratio_to_lbmpy"] is not None else "      -"
        to_bgk = f"{r['ratio_to_bgk']:6.3f}" if r["ratio_to_bgk"] is not None else "     -"
        print(f"{r['code']:14s} {r['collision']:>4s} {r['fp']:3d} {r['n']:5d} {r['mlups']:8.1f} "
              f"{r['roofline_mlups']:6.0f} {r['fraction_of_roofline']:6.2f} {ratio} {to_bgk} "
              f"{r['foreign_cores_best']:6.2f}")  # fmt: skip
    print("(other: CPU cores' worth of other processes' load during the best repetition)")


def run_all(args: argparse.Namespace) -> None:
    """Bandwidth, then each code at each precision, then the CSV, JSON and plot."""
    started = time.time()
    meta = {
        "timestamp": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "threads": args.threads, "sizes": args.sizes, "fp": args.fp, "repetitions": args.repetitions,
        "patience_s": args.patience, "quiet_cores": QUIET_CORES,
        "tau": TAU, "initial_state": f"shear wave u_x = {SHEAR_AMPLITUDE} sin(2 pi y / N), rho = 1",
        "target_seconds_per_repetition": TARGET_SECONDS,
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "python": platform.python_version(), "numpy": np.__version__},
        "load_before": os.getloadavg(),
    }  # fmt: skip
    print(f"load average {meta['load_before']}; measuring copy bandwidth...", flush=True)
    bandwidth = measure_bandwidth(args.threads, args.patience)
    print(f"  {bandwidth['gbps']:.1f} GB/s on {args.threads} thread(s), {bandwidth['gbps_1thread']:.1f} on 1 "
          f"(other processes {bandwidth['foreign_cores']:.2f} cores)", flush=True)  # fmt: skip
    meta["operators"] = args.operators
    meta["lbmpy_install"] = ensure_lbmpy() if args.lbmpy else {"available": False, "error": "skipped (--no-lbmpy)"}
    results = {}
    for fp in args.fp:
        for code in CODES:
            if code == "lbmpy" and not meta["lbmpy_install"]["available"]:
                results[(code, fp, "bgk")] = {"status": "unavailable", "error": meta["lbmpy_install"]["error"],
                                              "rows": []}
                continue
            collisions = args.operators if code == "taichi_lbmdem" else ["bgk"]
            print(f"{code} {','.join(collisions)} f{fp}:", flush=True)
            out = run_worker(code, fp, args, collisions)
            for collision in collisions:  # one worker times the operators interleaved
                results[(code, fp, collision)] = {**out, "rows": [r for r in out["rows"]
                                                                  if r.get("collision", "bgk") == collision]}
    meta["load_after"] = os.getloadavg()
    meta["wall_s"] = time.time() - started
    meta["bandwidth"] = bandwidth
    meta["roofline_mlups"] = {f"f{fp}": roofline_mlups(bandwidth["gbps"], fp) for fp in args.fp}
    rows = table_rows(results, bandwidth, args.threads)
    meta["workers"] = {f"{code}_{collision}_f{fp}": out for (code, fp, collision), out in results.items()}
    meta["rows"] = rows

    OUT_DIR.mkdir(parents=True, exist_ok=True)
    # the operator comparison gets its own files; the BGK-against-lbmpy run keeps fluid_mlups.*
    stem = "fluid_mlups" if args.operators == ["bgk"] else "fluid_mlups_operators"
    write_csv(rows, OUT_DIR / f"{stem}.csv")
    (OUT_DIR / f"{stem}.json").write_text(json.dumps(meta, indent=2))
    plot(rows, bandwidth, meta, OUT_DIR / f"{stem}.png")
    asset = ASSET_PLOT.with_name(f"{stem}.png")
    asset.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(OUT_DIR / f"{stem}.png", asset)
    print_table(rows)
    print(f"\nload average {meta['load_before']} before, {meta['load_after']} after; {meta['wall_s']:.0f} s in all")
    print(f"wrote {OUT_DIR}/{stem}.{{csv,json,png}} and {asset}")


def int_list(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=2, help="CPU threads for both codes (default 2)")
    parser.add_argument("--sizes", type=int_list, default=list(DEFAULT_SIZES), help="grid sizes N, comma-separated")
    parser.add_argument("--fp", type=int_list, default=[32, 64], help="precisions, comma-separated: 32,64")
    parser.add_argument("--repetitions", type=int, default=3, help="timed repetitions per size (best is kept)")
    parser.add_argument(
        "--patience", type=float, default=DEFAULT_PATIENCE_S,
        help="seconds per grid for extra repetitions until --repetitions quiet ones (other processes "
        f"< {QUIET_CORES} cores) were seen; 0 disables (default {DEFAULT_PATIENCE_S:g})",
    )  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="smoke check: sizes 256,1024, one repetition, no patience")
    parser.add_argument("--operators", default="bgk",
                        help="collision operators of taichi_lbmdem, comma-separated: bgk,trt,mrt (default bgk)")
    parser.add_argument("--no-lbmpy", dest="lbmpy", action="store_false", help="skip the lbmpy reference")
    parser.add_argument("--worker", choices=CODES, help=argparse.SUPPRESS)
    parser.add_argument("--collision", default="bgk", help=argparse.SUPPRESS)
    parser.add_argument("--result-file", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.sizes, args.repetitions, args.patience = list(QUICK_SIZES), 1, 0.0
    args.operators = [op for op in args.operators.split(",") if op]
    if any(op not in OPERATORS for op in args.operators):
        parser.error(f"--operators takes {','.join(OPERATORS)}, got {args.operators}")
    if any(fp not in BYTES_PER_NODE for fp in args.fp):
        parser.error(f"--fp takes 32 and/or 64, got {args.fp}")
    if args.threads < 1 or args.repetitions < 1 or args.patience < 0 or any(n < 3 for n in args.sizes):
        parser.error("--threads and --repetitions must be >= 1, --patience >= 0 and sizes >= 3")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        return worker_main(args)
    run_all(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
