"""The appendable frame stores of a run directory: ``frames.h5`` and ``particles.h5`` (HDF5).

A store holds per-frame datasets, whose first axis is the frame (chunked, extensible, one frame
appended in O(1)), and static ones. It is written in HDF5's single-writer / multiple-reader
(SWMR) mode, so that it can be read while the run appends to it, and a killed run leaves it
readable. Readers open it with ``h5py.File(path, "r", swmr=True)`` (:func:`read_store` does):
a file whose writer is still open, or was killed, is refused to a reader without ``swmr=True``.
File locks are best effort (``locking="best-effort"``): a file system without them (some network
file systems, where a sweep's runs may write) does not stop the run.
A frame is written in two steps, its data first and ``step`` last, each followed by a flush: a
reader that sees a frame's step sees its data.

A full disk: HDF5 (h5py 3.16, HDF5 2.0) does not survive a failed write (the file then cannot be
closed, and the process crashes when it is freed), so each write first checks that the folder
has room for it and a margin, and raises ENOSPC itself (the run ends ``failed``, "disk full",
with a store readable up to its last frame).

At the end of the run (``ok``, ``diverged``, ``interrupted`` or ``failed``), :meth:`Recorder.close`
exports the store to ``frames.npz`` / ``particles.npz``, the files earlier versions rewrote at
every frame, for scripts that read them with ``np.load``. Why HDF5 (h5py) rather than zarr, and
the cost per frame before and after: benchmarks/frame_store.py (README, "Outputs").
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import zipfile
from pathlib import Path

import h5py
import numpy as np

from .output import atomic_write

#: The suffix of the live store and of its export.
STORE_SUFFIX, EXPORT_SUFFIX = ".h5", ".npz"
#: Bytes a chunk of a per-frame dataset aims at; a chunk holds whole frames, at least one.
CHUNK_BYTES = 1 << 16
#: The most frames a chunk holds (the ``step`` and ``time`` datasets).
CHUNK_FRAMES = 1024
#: ``step`` of a frame extended but not yet written (a reader skips it).
UNWRITTEN_STEP = -1
#: Bytes of one block streamed into the npz export.
EXPORT_BLOCK_BYTES = 1 << 24
#: Room left free beyond a write's own bytes (HDF5's metadata), bytes.
SPACE_MARGIN = 1 << 20


def free_bytes(folder: Path) -> int:
    """Bytes free for this process in ``folder``'s file system."""
    return shutil.disk_usage(folder).free


def check_room(path: Path, arrays) -> None:
    """Raise ENOSPC unless ``path``'s folder has room for ``arrays`` (each at least a whole new
    chunk) and SPACE_MARGIN: HDF5 must never meet a full disk."""
    need = SPACE_MARGIN + sum(max(np.asarray(a).nbytes, CHUNK_BYTES) for a in arrays)
    free = free_bytes(path.parent)
    if free < need:
        raise OSError(errno.ENOSPC, f"No space left on device ({free} bytes free, a frame needs {need})", str(path))


def _os_error(exc: Exception, path: Path) -> OSError:
    """An h5py error (a RuntimeError or OSError whose message names the errno) as an OSError."""
    found = re.search(r"errno = (\d+)", str(exc))
    if found is None:
        return exc if isinstance(exc, OSError) else OSError(f"{path}: {exc}")
    code = int(found.group(1))
    return OSError(code, os.strerror(code), str(path))


def _chunk(frame_shape: tuple[int, ...], dtype: np.dtype) -> tuple[int, ...]:
    frame_bytes = max(1, int(np.prod(frame_shape, dtype=np.int64)) * dtype.itemsize)
    return (max(1, min(CHUNK_FRAMES, CHUNK_BYTES // frame_bytes)), *frame_shape)


class FrameStore:
    """One open store, appended to frame by frame. Made by :meth:`create`."""

    def __init__(self, file: h5py.File, path: Path, names: list[str], count: int):
        self.file, self.path, self.names, self.count = file, path, names, count
        self.datasets = [file[name] for name in names]

    @classmethod
    def create(cls, path: str | os.PathLike, static: dict[str, np.ndarray],
               frames: dict[str, np.ndarray]) -> FrameStore:
        """A new store at ``path`` (replacing any there) holding ``static`` and the first frames:
        ``frames`` maps each per-frame name, ``step`` among them, to an array (frames, ...), whose
        dtype and frame shape the store keeps. It is written under a temporary name and renamed,
        so that a reader finds either the old store or the new one."""
        path = Path(path)
        if "step" not in frames:
            raise ValueError("frames must include 'step'")
        tmp = path.with_name(path.stem + ".tmp" + path.suffix)
        check_room(path, [*static.values(), *frames.values()])
        file = None
        try:
            file = h5py.File(tmp, "w", libver="latest", locking="best-effort")
            for name, value in static.items():
                file.create_dataset(name, data=np.asarray(value))
            for name, value in frames.items():
                value = np.asarray(value)
                file.create_dataset(name, data=value, maxshape=(None, *value.shape[1:]),
                                    chunks=_chunk(value.shape[1:], value.dtype),
                                    fillvalue=UNWRITTEN_STEP if name == "step" else None)
            file.attrs["per_frame"] = list(frames)
            file.flush()
            file.swmr_mode = True  # no dataset or attribute can be added from here on
            os.replace(tmp, path)
        except BaseException as exc:
            if file is not None:
                file.close()
            tmp.unlink(missing_ok=True)
            if isinstance(exc, (OSError, RuntimeError)):
                raise _os_error(exc, path) from exc
            raise
        names = [name for name in frames if name != "step"] + ["step"]
        return cls(file, path, names, len(frames["step"]))

    def append(self, frame: dict[str, np.ndarray]) -> None:
        """One frame (a value for each per-frame name): its data, a flush, then its step."""
        if sorted(frame) != sorted(self.names):
            raise ValueError(f"{self.path}: a frame has {sorted(frame)}, the store {sorted(self.names)}")
        check_room(self.path, frame.values())
        k = self.count
        try:
            for name, dataset in zip(self.names, self.datasets):
                if name == "step":
                    self.file.flush()
                dataset.resize(k + 1, axis=0)
                dataset[k] = frame[name]
            self.file.flush()
        except (OSError, RuntimeError) as exc:
            raise _os_error(exc, self.path) from exc
        self.count = k + 1

    def close(self) -> None:
        if self.file.id.valid:
            self.file.close()


def read_store(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All arrays of a store, also one that a run is still writing: its frames up to the last
    whose step was written."""
    with h5py.File(path, "r", swmr=True, locking="best-effort") as file:
        names, count = _frames_written(file)
        arrays = {name: file[name][()] for name in file if name not in names}
        arrays.update({name: file[name][:count] for name in names})
    return arrays


def _frames_written(file: h5py.File) -> tuple[list[str], int]:
    """The per-frame names of an open store and how many frames it holds whole."""
    names = [str(n) for n in file.attrs["per_frame"]]
    step = file["step"][()]  # first: the data of every frame it lists were flushed before it
    unwritten = np.flatnonzero(step == UNWRITTEN_STEP)
    return names, min([int(unwritten[0]) if len(unwritten) else len(step)] + [file[n].shape[0] for n in names])


def saved_path(run_dir: str | os.PathLike, stem: str) -> Path | None:
    """The file :func:`read_saved` reads: ``run_dir/<stem>.h5``, else ``<stem>.npz``, else None."""
    base = Path(run_dir) / stem
    for suffix in (STORE_SUFFIX, EXPORT_SUFFIX):
        if base.with_suffix(suffix).exists():
            return base.with_suffix(suffix)
    return None


def read_saved(run_dir: str | os.PathLike, stem: str) -> dict[str, np.ndarray] | None:
    """The arrays of ``run_dir/<stem>.h5``, else of ``<stem>.npz`` (a run directory of an earlier
    version, or one whose store was removed), else None."""
    path = saved_path(run_dir, stem)
    if path is None:
        return None
    if path.suffix == STORE_SUFFIX:
        return read_store(path)
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def write_npz(path: str | os.PathLike, arrays: dict) -> None:
    """``np.savez``'s layout (one stored ``<name>.npy`` member per array), written block by block
    from arrays or h5py datasets, so that a store larger than memory can be exported."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as archive:
        for name, array in arrays.items():
            shape, dtype = tuple(array.shape), np.dtype(array.dtype)
            with archive.open(name + ".npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array_header_1_0(
                    fh, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": shape})
                if not shape:
                    fh.write(np.asarray(array[()], dtype).tobytes())
                    continue
                row_bytes = max(1, int(np.prod(shape[1:], dtype=np.int64)) * dtype.itemsize)
                block = max(1, EXPORT_BLOCK_BYTES // row_bytes)
                for start in range(0, shape[0], block):
                    fh.write(np.ascontiguousarray(array[start:start + block], dtype).tobytes())


def export_npz(store_path: str | os.PathLike, npz_path: str | os.PathLike) -> None:
    """The store's arrays (in the order it holds them) into an npz, written atomically."""
    with h5py.File(store_path, "r", swmr=True, locking="best-effort") as file:
        names, count = _frames_written(file)
        arrays = {name: file[name][()] for name in file if name not in names}
        arrays.update({name: file[name][:count] if count < file[name].shape[0] else file[name] for name in names})
        atomic_write(Path(npz_path), lambda tmp: write_npz(tmp, arrays))


class Recorder:
    """Frames appended to ``run_dir/<stem>.h5`` as they come; :meth:`close` exports
    ``<stem>.npz``. The store is created by the first frame (its arrays fix the frame shapes).
    static: the arrays every frame shares; the other arrays of a frame are per-frame."""

    def __init__(self, run_dir: str | os.PathLike, stem: str, static: dict[str, np.ndarray]):
        base = Path(run_dir) / stem
        base.parent.mkdir(parents=True, exist_ok=True)
        self.store_path, self.npz_path = base.with_suffix(STORE_SUFFIX), base.with_suffix(EXPORT_SUFFIX)
        self.static = static
        self.store: FrameStore | None = None
        self.last_step: int | None = None

    def resume(self, upto: int) -> dict[str, np.ndarray] | None:
        """Continue the frames saved in the run directory (store or npz), cut back to those up to
        step ``upto``: the store is written again with them. Returns the frames kept (None when
        none were saved)."""
        saved = read_saved(self.store_path.parent, self.store_path.stem)
        if saved is None:
            return None
        keep = saved["step"] <= upto
        frames = {k: v[keep] for k, v in saved.items() if k not in self.static}
        self.close(export=False)
        if keep.any():
            self.store = FrameStore.create(self.store_path, self.static, frames)
            self.last_step = int(frames["step"][-1])
        else:
            self.store_path.unlink(missing_ok=True)
            self.npz_path.unlink(missing_ok=True)
        return frames

    def add(self, frame: dict[str, np.ndarray]) -> bool:
        """Append ``frame`` (``step`` among its arrays); a repeated step is ignored (False)."""
        step = int(frame["step"])
        if step == self.last_step:
            return False
        if self.store is None:
            self.store = FrameStore.create(self.store_path, self.static,
                                           {k: np.asarray(v)[None] for k, v in frame.items()})
        else:
            self.store.append(frame)
        self.last_step = step
        return True

    def close(self, export: bool = True) -> None:
        """Close the store; export: then write it to the npz as well."""
        if self.store is None:
            return
        self.store.close()
        self.store = None
        if export:
            export_npz(self.store_path, self.npz_path)
