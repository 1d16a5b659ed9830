"""GPU runs, checked against the CPU (skipped cleanly without a CUDA device).

Each run is a subprocess of the real CLI, so this file never initialises Taichi on a GPU in the
test process (which runs on the CPU, tests/conftest.py)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def cli(tmp_path: Path, arch: str, scene: str, *settings: str, steps: int) -> dict | None:
    out = tmp_path / f"{Path(scene).stem}-{arch}"
    cmd = [sys.executable, "-m", "taichi_lbmdem", str(ROOT / "scenes" / scene), "--arch", arch, "--steps", str(steps),
           "--out", str(out), "--no-video", "--quiet", *[a for s in settings for a in ("--set", s)]]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    if arch != "cpu" and done.returncode == 2 and "could not start this backend" in done.stderr:
        return None
    assert done.returncode == 0, done.stderr[-2000:]
    return {"summary": json.loads((out / "summary.json").read_text()), "dir": out}


@pytest.fixture(scope="module")
def cuda(tmp_path_factory):
    probe = cli(tmp_path_factory.mktemp("probe"), "cuda", "poiseuille.py", steps=1)
    if probe is None:
        pytest.skip("no CUDA device (Taichi could not start the cuda backend)")
    return True


def test_poiseuille_on_the_gpu_matches_the_cpu(cuda, tmp_path):
    """The same f32 channel on both: the profile's L2 error against the parabola agrees to 1 %
    of itself (the arithmetic differs only in the order of operations)."""
    gpu = cli(tmp_path, "cuda", "poiseuille.py", steps=4000)["summary"]
    cpu = cli(tmp_path, "cpu", "poiseuille.py", steps=4000)["summary"]
    assert gpu["status"] == "ok" and gpu["arch"] == "cuda"
    assert gpu["l2_error"] == pytest.approx(cpu["l2_error"], rel=0.01)


def test_sediment_on_the_gpu_stays_close_to_the_cpu(cuda, tmp_path):
    """The coupled scene on the GPU (parallel reconstruction and DEM schedule) for 1000 steps:
    the discs' mean height and spread agree with the CPU run within 0.05 nodes (before the
    first contacts, the two differ only by round-off order)."""
    runs = {arch: cli(tmp_path, arch, "sediment.py", steps=1000) for arch in ("cuda", "cpu")}
    moments = {}
    for arch, run in runs.items():
        assert run["summary"]["status"] == "ok"
        data = np.load(run["dir"] / "particles.npz")
        x, y = data["x"][-1], data["y"][-1]
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(y))
        moments[arch] = np.array([x.mean(), y.mean(), x.std(), y.std()])
    np.testing.assert_allclose(moments["cuda"], moments["cpu"], atol=0.05)
