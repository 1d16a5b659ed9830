"""--vtk-every: the ParaView files read back with VTK's own XML readers (the ones ParaView uses)
and compared with the run's NumPy state."""

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from taichi_lbmdem.boundary import NodeType
from taichi_lbmdem.cli import main
from taichi_lbmdem.paraview import VtkOutput
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation

from .conftest import FP

vtk = pytest.importorskip("vtk", reason="the read-back needs VTK's readers: pip install vtk (the test extra)")
pytest.importorskip("pyevtk", reason="--vtk-every writes with pyevtk: pip install pyevtk (the vtk extra)")
from vtk.util.numpy_support import vtk_to_numpy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-12 if FP == 64 else 1e-6


def read(path: Path, reader_type):
    reader = reader_type()
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


def point_array(data, name: str) -> np.ndarray:
    array = data.GetPointData().GetArray(name)
    assert array is not None, name
    return vtk_to_numpy(array)


def settling_scene() -> Scene:
    """Two discs falling in a closed box with a fixed grain and a static obstacle."""
    obstacle = np.zeros((41, 33), bool)
    obstacle[30:35, 2:6] = True
    scene = Scene("vtk_box", 41, 33, 0.8, steps=40, walls={face: Wall() for face in Face}, obstacle=obstacle,
                  output_every=20)
    scene.add_particles([12.0, 24.0, 20.0], [22.0, 20.0, 8.0], [7.0, 7.0, 8.0], [2.0, 2.0, 1.0],
                        fixed=[False, False, True], gravity=(0.0, -1e-4))
    return scene


def test_vtk_files_hold_the_simulation_state(tmp_path):
    """Image data: nx x ny points, spacing 1; density, velocity (x fastest, as VTK orders points)
    and node types equal the Simulation's read-outs; poly data: one vertex per disc at its centre
    with radius, velocity, omega, force and the fixed flag of its snapshot."""
    with Simulation(settling_scene()) as sim:
        sim.advance(7)
        out = VtkOutput(tmp_path, sim)
        out.add()
        fluid = read(tmp_path / "vtk" / "fluid_00000007.vti", vtk.vtkXMLImageDataReader)
        assert fluid.GetDimensions() == (41, 33, 1) and fluid.GetSpacing() == (1.0, 1.0, 1.0)
        as_grid = lambda a: a.reshape(33, 41, *a.shape[1:]).swapaxes(0, 1)  # noqa: E731 (VTK: x fastest)
        np.testing.assert_allclose(as_grid(point_array(fluid, "density")), sim.density(), rtol=0, atol=TOL)
        velocity = as_grid(point_array(fluid, "velocity"))
        np.testing.assert_allclose(velocity[..., :2], sim.velocity(), rtol=0, atol=TOL)
        assert not velocity[..., 2].any()
        types = as_grid(point_array(fluid, "node_type"))
        np.testing.assert_array_equal(types, sim.state.node_type.to_numpy())
        assert (types == NodeType.SOLID).any() and (types == NodeType.BOUNDARY).any()

        discs = read(tmp_path / "vtk" / "discs_00000007.vtp", vtk.vtkXMLPolyDataReader)
        snap = sim.particles.snapshot()
        assert discs.GetNumberOfPoints() == 3 and discs.GetNumberOfVerts() == 3
        xyz = vtk_to_numpy(discs.GetPoints().GetData())
        np.testing.assert_allclose(xyz[:, :2], np.stack([snap["x"], snap["y"]], axis=1), atol=TOL)
        np.testing.assert_allclose(point_array(discs, "radius"), [3.5, 3.5, 4.0])
        velocity = np.stack([snap["vx"], snap["vy"]], 1)
        np.testing.assert_allclose(point_array(discs, "velocity")[:, :2], velocity, atol=TOL)
        np.testing.assert_allclose(point_array(discs, "omega"), snap["omega"], atol=TOL)
        np.testing.assert_allclose(point_array(discs, "force")[:, :2], np.stack([snap["fx"], snap["fy"]], 1), atol=TOL)
        np.testing.assert_array_equal(point_array(discs, "fixed"), [0, 0, 1])
        assert snap["vy"][0] < 0  # the state is not trivial: the mobile discs have started to fall


def test_cli_vtk_series_matches_the_run_files(tmp_path, capsys):
    """--vtk-every 20 over 50 steps: files at steps 0, 20, 40 and the last, 50; the .pvd series
    lists them with their times; the discs match particles.npz (the run's saved state) at those
    steps and the fluid mass matches the timeseries row."""
    scene_file = tmp_path / "box.py"
    scene_file.write_text(
        "from dataclasses import dataclass\n"
        "import numpy as np\n"
        "from taichi_lbmdem.scene import Face, Scene, Wall\n"
        "@dataclass\nclass Params:\n    nx: int = 33\n    ny: int = 33\n"
        "def build(p):\n"
        "    s = Scene('box', p.nx, p.ny, 0.8, steps=50, walls={f: Wall() for f in Face}, output_every=10,\n"
        "              time_step=0.5)\n"
        "    s.add_particles([12.0, 22.0], [20.0, 18.0], [7.0, 7.0], [2.0, 2.0], gravity=(0.0, -1e-4))\n"
        "    return s\n")
    out = tmp_path / "run"
    assert main([str(scene_file), "--out", str(out), "--quiet", "--fp", str(FP), "--vtk-every", "20"]) == 0
    steps = [0, 20, 40, 50]
    for name, suffix in (("fluid", "vti"), ("discs", "vtp")):
        datasets = ET.parse(out / f"{name}.pvd").getroot().find("Collection").findall("DataSet")
        assert [d.get("file") for d in datasets] == [f"vtk/{name}_{s:08d}.{suffix}" for s in steps]
        assert [float(d.get("timestep")) for d in datasets] == [0.5 * s for s in steps]
    frames = np.load(out / "particles.npz")
    rows = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    for step in steps:
        discs = read(out / "vtk" / f"discs_{step:08d}.vtp", vtk.vtkXMLPolyDataReader)
        k = list(frames["step"]).index(step)
        xyz = vtk_to_numpy(discs.GetPoints().GetData())
        np.testing.assert_allclose(xyz[:, 0], frames["x"][k], atol=TOL)
        np.testing.assert_allclose(point_array(discs, "omega"), frames["omega"][k], atol=TOL)
        fluid = read(out / "vtk" / f"fluid_{step:08d}.vti", vtk.vtkXMLImageDataReader)
        density = point_array(fluid, "density")
        mass = density.sum(dtype=np.float64)  # no static solid here: every node holds fluid
        row = rows[list(rows["step"]).index(step)]
        assert mass == pytest.approx(row["mass"], rel=1e-6 if FP == 32 else 1e-12)
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"
    assert not list((out / "vtk").glob("*.tmp*"))
