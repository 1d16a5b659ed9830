"""ParaView files (``--vtk-every K``): the fluid as image data, the discs as points, one series each.

Written with pyevtk (the optional extra ``vtk``: ``pip install ".[vtk]"``), VTK's XML formats
with raw binary data, into the run directory:

- ``vtk/fluid_<step>.vti``: image data on the lattice (nx x ny points, spacing 1, origin 0),
  point arrays ``density`` (rho), ``velocity`` (u_x, u_y, 0) and ``node_type`` (0 fluid,
  1 solid, 2 wall node; boundary.NodeType).
- ``vtk/discs_<step>.vtp`` (scenes with discs): poly data, one vertex per disc at its centre,
  point arrays ``radius``, ``velocity`` (v_x, v_y, 0), ``omega``, ``angle``, ``force``
  (F_x, F_y, 0: hydrodynamic + contact), ``torque`` and ``fixed`` (1 for a fixed grain).
- ``fluid.pvd`` and ``discs.pvd``: the series, each file with its time (step x time_step),
  rewritten after every file so that an interrupted run still opens.

All in lattice units. Every file is written under a temporary name and renamed.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .output import atomic_write


def _pyevtk():
    try:
        from pyevtk import hl, vtk
    except ImportError:
        raise ConfigError('--vtk-every needs pyevtk: pip install "taichi_lbmdem[vtk]" (or pip install pyevtk)'
                          ) from None
    return hl, vtk


class VtkOutput:
    """The run's ParaView series; :meth:`add` writes the current state."""

    def __init__(self, run_dir: Path, sim, time_step: float = 1.0):
        _pyevtk()
        self.sim, self.time_step = sim, time_step
        self.run_dir = Path(run_dir)
        self.folder = self.run_dir / "vtk"
        self.folder.mkdir(parents=True, exist_ok=True)
        self.series: dict[str, list[tuple[Path, float]]] = {"fluid": [], "discs": []}

    def resume(self, upto: int) -> None:
        """Continue the series in the run directory with its files up to step ``upto``; later
        ones (written after the checkpoint) are removed."""
        for name in self.series:
            for path in sorted(self.folder.glob(f"{name}_*.vt[ip]")):
                match = re.fullmatch(rf"{name}_(\d+)\.vt[ip]", path.name)
                if match is None:  # a temporary file of a write the stop cut short
                    path.unlink()
                    continue
                step = int(match.group(1))
                if step <= upto:
                    self.series[name].append((path, step * self.time_step))
                else:
                    path.unlink()

    def add(self) -> None:
        sim = self.sim
        step = sim.step_count
        time = step * self.time_step
        self._piece("fluid", step, time, ".vti", self._write_fluid)
        if sim.particles is not None:
            self._piece("discs", step, time, ".vtp", self._write_discs)

    def _piece(self, name: str, step: int, time: float, suffix: str, write) -> None:
        entries = self.series[name]
        if entries and entries[-1][1] == time:
            return
        path = self.folder / f"{name}_{step:08d}{suffix}"
        atomic_write(path, lambda tmp: write(str(tmp.with_suffix(""))))
        entries.append((path, time))
        atomic_write(self.run_dir / f"{name}.pvd", lambda tmp: _write_collection(str(tmp.with_suffix("")), entries))

    def _write_fluid(self, stem: str) -> None:
        hl, _ = _pyevtk()
        sim = self.sim
        velocity = sim.velocity()
        zero = np.zeros((sim.nx, sim.ny, 1))
        hl.imageToVTK(stem, origin=(0.0, 0.0, 0.0), spacing=(1.0, 1.0, 1.0), pointData={
            "density": _column(sim.density()),
            "velocity": (_column(velocity[..., 0]), _column(velocity[..., 1]), zero),
            "node_type": _column(sim.state.node_type.to_numpy().astype(np.uint8)),
        })

    def _write_discs(self, stem: str) -> None:
        snap = self.sim.particles.snapshot()
        n = len(snap["x"])
        zero = np.zeros(n)
        arrays = {
            "radius": 0.5 * np.asarray(snap["diameter"], np.float64),
            "velocity": (_flat(snap["vx"]), _flat(snap["vy"]), zero),
            "omega": _flat(snap["omega"]),
            "angle": _flat(snap["angle"]),
            "force": (_flat(snap["fx"]), _flat(snap["fy"]), zero),
            "torque": _flat(snap["torque"]),
            "fixed": np.asarray(self.sim.particles.props.fixed_np[:n], np.int32),
        }
        _points_as_poly_data(stem, _flat(snap["x"]), _flat(snap["y"]), zero.copy(), arrays)


def _column(a: np.ndarray) -> np.ndarray:
    """(nx, ny) as the (nx, ny, 1) contiguous array pyevtk's image data takes."""
    return np.ascontiguousarray(np.asarray(a)[:, :, None])


def _flat(a) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(a, np.float64))


def _points_as_poly_data(stem: str, x, y, z, point_data: dict) -> None:
    """Points as VTK poly data (.vtp), one vertex cell each: pyevtk's pointsToVTK writes the same
    as an unstructured grid (.vtu); ParaView reads both, the issue asks for poly data."""
    _, vtk = _pyevtk()
    n = len(x)
    connectivity = np.arange(n, dtype=np.int32)
    offsets = np.arange(1, n + 1, dtype=np.int32)
    w = vtk.VtkFile(stem, vtk.VtkPolyData)
    w.openGrid()
    w.openPiece(npoints=n, nverts=n)
    w.openElement("Points")
    w.addData("points", (x, y, z))
    w.closeElement("Points")
    w.openElement("Verts")
    w.addData("connectivity", connectivity)
    w.addData("offsets", offsets)
    w.closeElement("Verts")
    w.openData("Point", scalars="radius", vectors="velocity")
    for key, data in point_data.items():
        w.addData(key, data)
    w.closeData("Point")
    w.closePiece()
    w.closeGrid()
    w.appendData((x, y, z)).appendData(connectivity).appendData(offsets)
    for data in point_data.values():
        w.appendData(data)
    w.save()


def _write_collection(stem: str, entries: list[tuple[Path, float]]) -> None:
    _, vtk = _pyevtk()
    group = vtk.VtkGroup(stem)
    for path, time in entries:
        group.addFile(str(path), sim_time=time)
    group.save()
