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
    (tests/test_channel_flows.py: PRESSURE_MEASURED). Tolerance 2 % (measured 2.80403e-3 BGK,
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


def test_couplings_shear_reference_and_curves():
    """Reference: with two couplings, the shear reference is the mean of each coupling's finest run
    (here Omega/(gamma/2) = 0.98 and 0.99 at D = 12: 0.985, tolerance 1e-12), every row's error is
    against it, and a coupling's curve holds its resolution runs at the base settings only (not
    the other knobs, not the other coupling's runs), by D."""
    m = _module()

    def row(coupling, d, measured, knob="resolution", points=400):
        return {"case": "shear", "knob": knob, "value": d, "fp": 32, "measured": measured,
                "wall_seconds": 1.0, "physical_time": 1.0,
                "config": {"D": d, "points": points, "offset": 1.0, "coupling": coupling}}

    rows = [row("inamuro", 6.0, 0.97, knob="default"), row("inamuro", 12.0, 0.98),
            row("inamuro", 6.0, 0.90, knob="points", points=25),
            row("psm", 6.0, 1.01), row("psm", 12.0, 0.99)]
    refs = m.finish_errors(rows)
    assert refs["shear"]["omega_over_half_gamma"] == pytest.approx(0.985, abs=1e-12)
    assert refs["shear"]["spread_of_couplings"] == pytest.approx(0.01, abs=1e-12)
    assert rows[0]["error"] == pytest.approx(abs(0.97 / 0.985 - 1), abs=1e-12)
    assert rows[4]["error"] == pytest.approx(abs(0.99 / 0.985 - 1), abs=1e-12)
    curve = m.coupling_curve("shear", rows, "inamuro")
    assert [r["config"]["D"] for r in curve] == [6.0, 12.0] and rows[2] not in curve
    assert [r["measured"] for r in m.coupling_curve("shear", rows, "psm")] == [1.01, 0.99]


@pytest.mark.slow
def test_worker_dense_array_against_sangani_acrivos():
    """Reference: Sangani & Acrivos (1982), F/(mu U) = 102.9 for the square array at c = 0.3
    (validation.square_array_drag). Bounce-back at D = 8 (cell 13) is -8.5 % off as a mean over 4
    positions (README "Couplings", benchmarks/square_array.py; the worker's 4 seeded positions: mean
    |error| 8.53 %); its first two positions must each lie below the table, with a mean |error| of
    0.076 +- 0.01 (measured -5.81 % and -9.38 % in the speed-accuracy run, 2026-12-21), and the
    timing fields must be consistent. Slow: one Simulation build, ~1 min on a loaded 2-core host."""
    runs = [{"knob": "resolution", "value": 8, "coupling": "bounce_back", "positions": 2}]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--worker", "--case", "dense_array", "--fp", "64",
                           "--threads", "1", "--runs", json.dumps(runs)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600, env=worker_env(1))
    assert proc.returncode == 0, f"the worker failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}"
    (r,) = [json.loads(line[7:]) for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert r["config"]["coupling"] == "bounce_back" and r["cell"] == 13
    assert r["reference"] == pytest.approx(102.9, rel=1e-9)
    assert all(e < 0 for e in r["signed_errors"]) and len(r["signed_errors"]) == 2
    assert r["error"] == pytest.approx(0.076, abs=0.01)
    assert r["error_min"] <= r["error"] <= r["error_max"]
    assert 0 < r["seconds_per_step_best"] <= r["seconds_per_step_median"]
    assert r["physical_time"] == pytest.approx(r["steps"] * (0.5 / 3) / 64)
