"""Every scene through the real command line, and the guards' one-line errors."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_lbmdem.cli import main

from .conftest import FP

ROOT = Path(__file__).resolve().parents[1]
POISEUILLE = str(ROOT / "scenes" / "poiseuille.py")


def run_cli(args, capsys):
    """In-process CLI at the session's precision (Taichi is initialised once per process)."""
    code = main([*args, "--fp", str(FP)])
    captured = capsys.readouterr()
    return code, captured.err


def test_poiseuille_run_directory(tmp_path, capsys):
    out = tmp_path / "run"
    code, _ = run_cli([POISEUILLE, "--steps", "300", "--out", str(out), "--quiet", "--set", "output_every=100"], capsys)
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scene", "grid", "steps", "wall_seconds", "mlups", "arch", "fp", "status", "l2_error"):
        assert key in summary, key
    assert summary["status"] == "ok" and summary["steps"] == 300 and summary["grid"] == [64, 33]
    assert summary["mlups"] > 0
    lines = (out / "timeseries.csv").read_text().strip().splitlines()
    assert lines[0].split(",")[:5] == ["step", "time", "mass", "kinetic_energy", "max_speed"]
    assert [int(line.split(",")[0]) for line in lines[1:]] == [0, 100, 200, 300]
    params = json.loads((out / "params.json").read_text())
    assert params["params"]["nx"] == 64


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "tau=0.5"], ["tau=0.5", "> 0.5"]),
        (["--set", "tau=0.3"], ["tau=0.3"]),
        (["--set", "bogus=1"], ["bogus", "unknown scene parameter", "valid keys"]),
        (["--set", "nx=abc"], ["nx=abc", "not a valid int"]),
        (["--set", "drive=wind"], ["drive", "pressure"]),
        (["--steps", "-5"], ["--steps"]),
        (["--set", "nx=2000000", "--set", "ny=2000000"], ["nx=2000000", "GiB"]),
        (["--set", "collision=lbgk"], ["collision='lbgk'", "bgk, trt, mrt"]),
        (["--set", "collision=trt", "--set", "tau=0.5"], ["tau=0.5", "> 0.5"]),
    ],
)
def test_bad_input_one_line_error(tmp_path, capsys, args, words):
    code, err = run_cli([POISEUILLE, "--out", str(tmp_path / "r"), "--quiet", *args], capsys)
    assert code == 2
    lines = [line for line in err.strip().splitlines() if not line.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, err = run_cli([POISEUILLE, "--out", str(blocker / "sub"), "--quiet", "--steps", "1"], capsys)
    assert code == 2 and "--out" in err and "not writable" in err


def test_missing_scene_file(capsys):
    code, err = run_cli(["scenes/does_not_exist.py", "--quiet"], capsys)
    assert code == 2 and "not found" in err


def test_divergence_stops_and_keeps_files(tmp_path, capsys):
    """A flow driven far beyond the Mach limit must stop with 'diverged', keeping its files."""
    out = tmp_path / "run"
    code, err = run_cli([POISEUILLE, "--out", str(out), "--quiet", "--set", "dp=0.05", "--set", "tau=0.51",
                         "--set", "output_every=50", "--steps", "20000"], capsys)
    assert code == 3
    assert "diverged at step" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["steps"] < 20000
    assert "Mach" in summary["message"] or "NaN" in summary["message"] or "density" in summary["message"]
    assert len((out / "timeseries.csv").read_text().splitlines()) >= 2


def test_module_entry_point(tmp_path):
    """`python -m taichi_lbmdem` works as a process (exit status and files)."""
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "taichi_lbmdem", POISEUILLE, "--steps", "50", "--out", str(out),
                           "--quiet", "--set", "nx=16", "--set", "ny=9"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"


def test_import_does_not_initialise_taichi():
    code = "import taichi_lbmdem, taichi_lbmdem.scene, taichi_lbmdem.fluid; from taichi_lbmdem import runtime; " \
           "import taichi.lang.impl as impl; assert impl.get_runtime().prog is None; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr
