"""The run directory: files written as the run goes, so nothing is lost on a crash or Ctrl-C.

- ``params.json``: the resolved scene parameters and run options, written before the first step.
- ``timeseries.csv``: one row every ``output_every`` steps, flushed after each row. Columns:
  ``step, time, mass, kinetic_energy, max_speed``, then the scene's diagnostics, then
  ``mass_drift`` (the relative change of ``mass`` since step 0).
- ``particles.h5`` (scenes with discs): appended to at every saved frame, readable while the run
  goes (store.py), with arrays ``step`` (frames,), ``x, y, angle, vx, vy, omega, fx, fy, torque``
  (frames, particles) and ``diameter, density, fixed`` (particles,). fx, fy, torque are
  hydrodynamic plus contact. ``particles.npz``: the same arrays, exported when the run ends.
- ``frames.h5`` / ``frames.npz`` (scenes with ``frame_every``): the same for the fluid frames
  (figures.py).
- ``summary.json``: rewritten atomically at every row and at the end. Keys: ``scene``, ``grid``
  [nx, ny], ``steps`` (steps done), ``wall_seconds``, ``mlups``, ``arch``, ``fp``, ``status``
  ("running", then "ok", "diverged", "interrupted" or "failed"), ``message`` (why it stopped, if
  not ok), ``signal`` (the signal that interrupted it) and the scene's final diagnostics. Every
  exit after the first write ends the status in one of the four.
- ``running.pid``: "<pid> <host>" of the process writing the run, while it runs.
- ``checkpoints/step_<step>.npz``: the newest two checkpoints (checkpoint.py), from which
  ``--resume`` continues the run; the files above are then cut back to the checkpoint's step and
  appended to.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import socket
from pathlib import Path

import numpy as np

from .errors import ConfigError

BASE_COLUMNS = ["step", "time", "mass", "kinetic_energy", "max_speed"]
#: after the scene's diagnostics, so that existing column positions stay
TAIL_COLUMNS = ["mass_drift"]


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and getattr(value, "shape", None) == ():
        value = value.item()
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)  # JSON has no NaN/inf
    if hasattr(value, "value") and not isinstance(value, (int, float, str, bool)):  # enums
        return value.value
    return value


#: Files and folders a run writes into its directory; --overwrite removes these (and only these).
RUN_FILES = ("params.json", "summary.json", "timeseries.csv", "particles.npz", "frames.npz", "animation.mp4",
             "fluid.pvd", "discs.pvd", "vtk", "imgui.ini", "checkpoints", "running.pid", "particles.h5", "frames.h5")
#: Holds "<pid> <host>" of the process writing the run while it runs; removed when it ends.
WRITER_FILE = "running.pid"
RUN_PATTERNS = ("screenshot_*.png", "*.tmp", "*.tmp.*")


def prepare_out(path: str | os.PathLike, overwrite: bool) -> Path:
    """Refuse a folder that already holds something (the files of two runs would mix), unless
    ``overwrite``: then the files a run writes are removed and anything else is left alone."""
    path = Path(path)
    if path.is_dir() and any(path.iterdir()):
        if not overwrite:
            held = ", ".join(sorted(p.name for p in path.iterdir())[:4])
            raise ConfigError(f"--out {path} is not empty (it holds {held}, ...); choose a new folder or add "
                              "--overwrite to replace the run files in it")
        remove_run_files(path)
    return path


def remove_run_files(path: Path) -> None:
    found = [path / name for name in RUN_FILES] + [p for pattern in RUN_PATTERNS for p in path.glob(pattern)]
    for item in found:
        if item.is_dir() and not item.is_symlink():
            shutil.rmtree(item)
        elif item.exists() or item.is_symlink():
            item.unlink()


def atomic_write(path: Path, write) -> None:
    """``write(tmp_path)``, then rename over ``path``: a reader never sees half a file, and a
    failed write (a full disk) leaves neither a half file nor the temporary behind."""
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class RunDirectory:
    """The files of one run. resume_step: continue an existing run directory from that step."""

    def __init__(self, path: str | os.PathLike, diagnostic_names: list[str], resume_step: int | None = None):
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            probe = self.path / ".write_test"
            probe.write_text("")
            probe.unlink()
        except OSError as exc:
            raise ConfigError(f"--out {self.path}: folder is not writable ({exc.strerror}); "
                              "choose another with --out DIR") from None
        (self.path / WRITER_FILE).write_text(f"{os.getpid()} {socket.gethostname()}\n")
        self.columns = BASE_COLUMNS + list(diagnostic_names) + TAIL_COLUMNS
        self.summary: dict = {}
        self.last_row_step: int | None = None
        if resume_step is None:
            self._csv_file = open(self.path / "timeseries.csv", "w", newline="")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(self.columns)
            self._csv_file.flush()
        else:
            self._reopen(resume_step)

    def _reopen(self, step: int) -> None:
        """Continue a run from ``step``: timeseries.csv keeps its rows up to that step (later ones
        were written after the checkpoint and will be written again), summary.json its keys but
        the stopped run's message."""
        table = self.path / "timeseries.csv"
        with open(table, newline="") as fh:
            rows = list(csv.reader(fh))
        if not rows or rows[0] != self.columns:
            raise ConfigError(f"--resume: {table} does not have this scene's columns; "
                              "the run directory was changed since the checkpoint")
        kept = [row for row in rows[1:] if row and int(row[0]) <= step]
        if kept:
            self.last_row_step = int(kept[-1][0])

        def rewrite(tmp):
            with open(tmp, "w", newline="") as fh:
                csv.writer(fh).writerows([rows[0], *kept])

        atomic_write(table, rewrite)
        self._csv_file = open(table, "a", newline="")
        self._csv = csv.writer(self._csv_file)
        try:
            self.summary = json.loads((self.path / "summary.json").read_text())
        except (OSError, ValueError):
            self.summary = {}
        for key in ("message", "signal"):
            self.summary.pop(key, None)

    def write_params(self, params: dict) -> None:
        self._write_json("params.json", params)

    def append_row(self, row: dict) -> None:
        """One row of timeseries.csv; a second row for the same step is not written."""
        if row["step"] == self.last_row_step:
            return
        self._csv.writerow([_format(row.get(c, float("nan"))) for c in self.columns])
        self._csv_file.flush()
        self.last_row_step = row["step"]

    def write_summary(self, **updates) -> None:
        self.summary.update(updates)
        self._write_json("summary.json", self.summary)

    def write_final_summary(self, **updates) -> None:
        """The last summary, written even on a full disk: if the atomic rewrite finds no room,
        the file is rewritten in place (truncating it first frees the blocks it needs)."""
        self.summary.update(updates)
        try:
            self._write_json("summary.json", self.summary)
        except OSError:
            (self.path / "summary.json").write_text(_json_text(self.summary))

    def _write_json(self, name: str, data: dict) -> None:
        atomic_write(self.path / name, lambda tmp: tmp.write_text(_json_text(data)))

    def close(self) -> None:
        if not self._csv_file.closed:
            try:
                self._csv_file.close()
            except OSError:  # the last buffered row found no room (a full disk); the rest is on disk
                pass
        (self.path / WRITER_FILE).unlink(missing_ok=True)


def live_writer(path: str | os.PathLike) -> int | None:
    """The process id of a process on this host still writing the run in ``path``, if any (a
    killed run leaves its running.pid behind, naming a process that is gone)."""
    try:
        pid_text, host = (Path(path) / WRITER_FILE).read_text().split()
        pid = int(pid_text)
    except (OSError, ValueError):
        return None
    if host != socket.gethostname() or pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:  # alive, another user's
        return pid
    return pid


def _json_text(data: dict) -> str:
    return json.dumps(_jsonable(data), indent=2) + "\n"


def disk_full_message(folder: Path, steps_done: int, steps_total: int) -> str:
    """Where the disk filled up, how much room is left and about how much the run still needs
    (what it wrote per step so far, times the steps left, plus room for rewriting its largest
    file atomically)."""
    files = [p for p in folder.rglob("*") if p.is_file()]
    written = sum(p.stat().st_size for p in files)
    largest = max((p.stat().st_size for p in files), default=0)
    per_step = written / max(steps_done, 1)
    need = per_step * max(steps_total - steps_done, 0) + 2 * largest
    free = shutil.disk_usage(folder).free
    return (f"disk full: {folder} has {free / 1e6:.1f} MB free and the run needs about {need / 1e6:.1f} MB more "
            f"(stopped at step {steps_done} of {steps_total}); free space there or choose another --out")


def read_timeseries(path: str | os.PathLike) -> dict[int, dict[str, float]]:
    """timeseries.csv as {step: {column: value}} (every column but ``step``; "nan" and "inf"
    read as such). A missing file reads as no rows; a torn last line (a run killed while writing
    it) is left out."""
    try:
        fh = open(path, newline="")
    except FileNotFoundError:
        return {}
    with fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        table = {}
        for row in reader:
            if header is None or len(row) != len(header):
                continue
            try:
                values = [float(v) for v in row]
            except ValueError:
                continue
            table[int(values[0])] = dict(zip(header[1:], values[1:]))
    return table


def _format(value) -> str:
    if isinstance(value, (int,)) and not isinstance(value, bool):
        return str(value)
    return repr(float(value))


FRAME_KEYS = ("x", "y", "angle", "vx", "vy", "omega", "fx", "fy", "torque")


class ParticleRecorder:
    """Particle frames appended to particles.h5 one by one (taichi_lbmdem.store); :meth:`close`
    exports particles.npz."""

    def __init__(self, path: Path, diameter, density, fixed):
        from .store import Recorder

        self.recorder = Recorder(path, "particles", {"diameter": np.asarray(diameter),
                                                     "density": np.asarray(density), "fixed": np.asarray(fixed)})
        self.path = self.recorder.npz_path

    def resume(self, step: int) -> None:
        """Continue the particle frames in the folder (particles.h5, else particles.npz) with
        those up to ``step``."""
        self.recorder.resume(step)

    def add(self, step: int, snapshot: dict) -> None:
        self.recorder.add({"step": np.int64(step),
                           **{k: np.asarray(snapshot[k], dtype=np.float64) for k in FRAME_KEYS}})

    def close(self, export: bool = True) -> None:
        """Close particles.h5; export: write particles.npz from it."""
        self.recorder.close(export)
