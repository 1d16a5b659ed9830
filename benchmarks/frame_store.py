"""Output cost per frame against the frame count: the frames.npz rewrite of earlier versions, the
HDF5 store (taichi_lbmdem.store, what the runner writes now) and a zarr store (the alternative).

Each backend records frames of a ``--nx`` x ``--ny`` window (default 350 x 100, issue #16's
case) and times every frame's write:

- ``npz_rewrite``: the recorder before #16, verbatim: velocity only, the whole file rewritten
  (atomically) at every frame, so frame k costs O(k);
- ``hdf5``: ``figures.FieldRecorder``: velocity and density appended to frames.h5 (SWMR), then
  the export to frames.npz at the end (``export_seconds``);
- ``zarr``: velocity, density, time and step appended to a zarr v3 group with the same chunks
  (one frame a chunk, uncompressed), if zarr imports (``--zarr-path`` adds a folder to sys.path,
  for a zarr installed with ``pip install --target``).

Writes ``benchmarks/out/frame_store.{csv,json}`` (per frame: backend, frame, seconds; per backend:
the mean of frames 1-10 and of the last ten, the total, the file size, the import time) and
``assets/frame_store.png``.

Usage::

    python benchmarks/frame_store.py [--frames 1000] [--npz-frames 200] [--nx 350 --ny 100]
                                     [--zarr-path /tmp/zarr]
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from records import write_table  # noqa: E402


def frame_fields(k: int, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    return rng.random((nx, ny, 2)) * 1e-2, 1.0 + 1e-3 * rng.random((nx, ny))


def npz_rewrite(folder: Path, frames: int, nx: int, ny: int) -> tuple[list[float], float]:
    """The FieldRecorder of earlier versions: lists of frames, np.savez of them all at each one."""
    from taichi_lbmdem.output import atomic_write

    path = folder / "frames.npz"
    steps, times, velocity = [], [], []
    solid = np.zeros((nx, ny), bool)
    seconds = []
    for k in range(frames):
        u, _ = frame_fields(k, nx, ny)
        t0 = time.perf_counter()
        steps.append(k)
        times.append(float(k))
        velocity.append(u.astype(np.float32))
        arrays = {"step": np.asarray(steps, np.int64), "time": np.asarray(times, np.float64),
                  "velocity": np.stack(velocity), "solid": solid, "origin": np.zeros(2, np.int64),
                  "grid": np.asarray((nx, ny), np.int64)}
        atomic_write(path, lambda tmp, arrays=arrays: np.savez(tmp, **arrays))
        seconds.append(time.perf_counter() - t0)
    return seconds, 0.0


def hdf5(folder: Path, frames: int, nx: int, ny: int) -> tuple[list[float], float]:
    from taichi_lbmdem.figures import FieldRecorder

    recorder = FieldRecorder(folder, np.zeros((nx, ny), bool))
    seconds = []
    for k in range(frames):
        u, rho = frame_fields(k, nx, ny)
        t0 = time.perf_counter()
        recorder.add(k, u, density=rho)
        seconds.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    recorder.close()
    return seconds, time.perf_counter() - t0


def zarr_store(folder: Path, frames: int, nx: int, ny: int) -> tuple[list[float], float]:
    import zarr

    group = zarr.open_group(folder / "frames.zarr", mode="w")
    arrays = {"velocity": group.create_array("velocity", shape=(0, nx, ny, 2), chunks=(1, nx, ny, 2), dtype="f4",
                                             compressors=None),
              "density": group.create_array("density", shape=(0, nx, ny), chunks=(1, nx, ny), dtype="f4",
                                            compressors=None),
              "time": group.create_array("time", shape=(0,), chunks=(1024,), dtype="f8", compressors=None),
              "step": group.create_array("step", shape=(0,), chunks=(1024,), dtype="i8", compressors=None)}
    seconds = []
    for k in range(frames):
        u, rho = frame_fields(k, nx, ny)
        t0 = time.perf_counter()
        arrays["velocity"].append(u.astype(np.float32)[None])
        arrays["density"].append(rho.astype(np.float32)[None])
        arrays["time"].append(np.array([float(k)]))
        arrays["step"].append(np.array([k], np.int64))
        seconds.append(time.perf_counter() - t0)
    return seconds, 0.0


BACKENDS = {"npz_rewrite": (npz_rewrite, None), "hdf5": (hdf5, "h5py"), "zarr": (zarr_store, "zarr")}


def import_seconds(module: str, extra_path: str | None) -> float | None:
    """The time a fresh interpreter takes to import ``module`` (None if it cannot)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [extra_path, os.environ.get("PYTHONPATH")]))}
    code = f"import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    return float(done.stdout) if done.returncode == 0 else None


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1000, help="frames for the stores")
    p.add_argument("--npz-frames", type=int, default=200, help="frames for the npz rewrite (quadratic)")
    p.add_argument("--nx", type=int, default=350)
    p.add_argument("--ny", type=int, default=100)
    p.add_argument("--zarr-path", default=None, help="a folder to import zarr from (pip install --target)")
    args = p.parse_args(argv)
    if args.zarr_path:
        sys.path.insert(0, args.zarr_path)
    rows, results = [], {}
    for name, (fn, module) in BACKENDS.items():
        if module is not None:
            try:
                importlib.import_module(module)
            except ImportError as exc:
                results[name] = {"error": f"{module} does not import: {exc}"}
                print(f"{name}: skipped ({module} does not import)")
                continue
        frames = args.npz_frames if name == "npz_rewrite" else args.frames
        folder = Path(tempfile.mkdtemp(prefix=f"frame_store_{name}_"))
        try:
            seconds, export = fn(folder, frames, args.nx, args.ny)
            size = folder_bytes(folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        ms = np.asarray(seconds) * 1e3
        results[name] = {"frames": frames, "first_10_ms": float(ms[1:11].mean()), "last_10_ms": float(ms[-10:].mean()),
                         "last_over_first": float(ms[-10:].mean() / ms[1:11].mean()), "total_s": float(ms.sum() / 1e3),
                         "export_s": export, "folder_bytes": size,
                         "import_s": None if module is None else import_seconds(module, args.zarr_path)}
        rows += [{"backend": name, "frame": k, "seconds": s} for k, s in enumerate(seconds)]
        print(f"{name}: {frames} frames, frames 1-10 {results[name]['first_10_ms']:.2f} ms, last 10 "
              f"{results[name]['last_10_ms']:.2f} ms, total {results[name]['total_s']:.2f} s, export {export:.2f} s")
    document = {"window": [args.nx, args.ny], "load_average": os.getloadavg(), "results": results}
    write_table(ROOT / "benchmarks" / "out" / "frame_store", rows, document)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name in results:
        frame = [r["frame"] for r in rows if r["backend"] == name]
        ms = [1e3 * r["seconds"] for r in rows if r["backend"] == name]
        if frame:
            ax.plot(frame, ms, ".", ms=2, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("frame")
    ax.set_ylabel("write time of the frame [ms]")
    ax.set_title(f"output cost per frame, {args.nx} x {args.ny} window")
    ax.legend()
    fig.tight_layout()
    fig.savefig(ROOT / "assets" / "frame_store.png", dpi=120)
    return 0


if __name__ == "__main__":
    sys.exit(main())
