"""The speed-accuracy benchmark's own code: its worker and its error computation.

benchmarks/speed_accuracy.py runs every configuration in a subprocess worker (Taichi fixes the
precision per process); here the worker runs the smallest Poiseuille channel and its error must be
the value the fluid tests report, and the parent's reference and Pareto helpers are checked on
numbers with a known answer.
"""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from taichi_lbmdem.runtime import worker_env

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "speed_accuracy.py"


def _module():
    spec = importlib.util.spec_from_file_location("speed_accuracy", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_worker_poiseuille_error_matches_the_fluid_tests():
    """Reference: the pressure-driven channel at H = 8, diffusive scaling (u_max = 0.04, tau = 1,
    8 H^2 steps), relative L2 = 2.80e-3 against the exact parabola in fp64, with BGK and MRT
    (tests/test_fluid_flows.py: PRESSURE_MEASURED). Tolerance 2 % (measured 2.80403e-3 BGK,
    2.80419e-3 MRT by the worker). The timing fields must be consistent; the operator knob must
    reach the scene (MRT's error differs from BGK's by 5.6e-5 relative, far more than their
    round-off of ~1e-14)."""
    runs = [{"knob": "resolution", "value": 8}, {"knob": "resolution", "value": 8, "collision": "mrt"}]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--worker", "--case", "poiseuille", "--fp", "64",
                           "--threads", "1", "--runs", json.dumps(runs)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, env=worker_env(1))
    assert proc.returncode == 0, f"the worker failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}"
    rows = [json.loads(line[7:]) for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert len(rows) == 2
    r, mrt = rows
    assert r["config"]["collision"] == "bgk" and mrt["config"]["collision"] == "mrt"
    assert mrt["error"] == pytest.approx(2.80e-3, rel=0.02) and mrt["error"] != pytest.approx(r["error"], rel=1e-6)
    assert r["case"] == "poiseuille" and r["config"]["H"] == 8 and r["fp"] == 64
    assert r["error"] == pytest.approx(2.80e-3, rel=0.02)
    assert r["steps"] == 512 and r["nodes"] == 4 * 9
    assert r["physical_time"] == pytest.approx(512 / 64 * (0.5 / 3))  # steps nu / H^2
    assert 0 < r["seconds_per_step_best"] <= r["seconds_per_step_median"]
    assert r["wall_seconds"] == pytest.approx(r["seconds_per_step_best"] * 512)


def test_richardson_and_pareto_helpers():
    """Reference: m = 0.99 + 0.3 h^2 sampled at h = 1/6, 1/12, 1/24 extrapolates to 0.99 with
    order 2 (tolerance 1e-9); the Pareto front of a hand-made set is known."""
    m = _module()
    hs = [1 / 6, 1 / 12, 1 / 24]
    value, order = m.richardson(hs, [0.99 + 0.3 * h**2 for h in hs])
    assert value == pytest.approx(0.99, abs=1e-9) and order == pytest.approx(2.0, abs=1e-6)
    points = [(1.0, 0.1), (2.0, 0.2), (3.0, 0.05), (0.5, 0.5), (4.0, 0.05)]
    assert m.pareto(points) == [3, 0, 2]
