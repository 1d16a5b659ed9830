"""Every scene through the real command line, and the guards' one-line errors."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from taichi_lbmdem import runtime
from taichi_lbmdem.cli import main
from taichi_lbmdem.runtime import worker_env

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
        (["--set", "nx=inf"], ["nx=inf", "finite"]),
        (["--set", "nx=1e400"], ["nx=1e400", "finite"]),
        (["--set", "tau=inf"], ["tau=inf", "finite"]),
        (["--set", "dp=nan"], ["dp=nan", "finite"]),
        (["--threads", "0"], ["--threads 0", "at least 1"]),
        (["--threads", "-1"], ["--threads -1", "at least 1"]),
        (["--vtk-every", "-1"], ["--vtk-every"]),
        (["--video-scale", "fixed:0"], ["--video-scale fixed:0", "global, shown, frame, fixed:VMAX"]),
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


@pytest.mark.parametrize("scene", ["sediment", "porous"])
def test_unknown_coupling_one_line_error(tmp_path, capsys, scene):
    """Every scene with discs takes --set coupling=...; an unknown one is refused in one line that
    names the parameter and the valid values, before anything is written."""
    code, err = run_cli([str(ROOT / "scenes" / f"{scene}.py"), "--out", str(tmp_path / "r"), "--quiet",
                         "--set", "coupling=ibm"], capsys)
    assert code == 2 and not (tmp_path / "r").exists()
    lines = [line for line in err.strip().splitlines() if not line.startswith("[Taichi]")]
    known = "inamuro, inamuro_exact, bounce_back, psm"
    assert len(lines) == 1 and "coupling='ibm'" in lines[0] and known in lines[0], err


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
                           "--quiet", "--set", "nx=16", "--set", "ny=9"], capture_output=True, text=True, timeout=300,
                          env=worker_env())
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"


def test_import_does_not_initialise_taichi():
    code = "import taichi_lbmdem, taichi_lbmdem.scene, taichi_lbmdem.fluid; from taichi_lbmdem import runtime; " \
           "import taichi.lang.impl as impl; assert impl.get_runtime().prog is None; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=worker_env())
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr


def one_error_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if not line.startswith("[Taichi]")]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def test_more_threads_than_four_per_core_are_refused(tmp_path, capsys):
    """--threads 64 on a machine with fewer than 16 cores: one line, exit 2, before Taichi starts
    any thread (huge values are never tried: they exhaust a shared host's thread limit)."""
    if 64 <= 4 * (os.cpu_count() or 1):
        pytest.skip("64 threads are within 4 per core on this machine")
    code, err = run_cli([POISEUILLE, "--out", str(tmp_path / "r"), "--quiet", "--threads", "64"], capsys)
    assert code == 2 and "--threads 64" in one_error_line(err) and "cores" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("text, threshold", [("0", 0.0), ("1e5", 1e5), ("inf", float("inf")), ("", None)])
def test_parallel_min_work_variable_reads_the_loop_schedule(monkeypatch, text, threshold):
    monkeypatch.setenv(runtime.PARALLEL_MIN_WORK_VARIABLE, text)
    assert runtime.parallel_min_work_requested() == threshold


def test_parallel_min_work_variable_sets_the_schedule_in_a_new_process():
    """TAICHI_LBMDEM_PARALLEL_MIN_WORK=0 (2 threads): init makes every CPU loop parallel."""
    code = ("from taichi_lbmdem import runtime; runtime.init('cpu', 32, threads=2); "
            "print(runtime.PARALLEL_MIN_WORK, runtime.parallel_pays(10))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          env={**worker_env(), runtime.PARALLEL_MIN_WORK_VARIABLE: "0"})
    assert proc.returncode == 0 and proc.stdout.split()[-2:] == ["0.0", "True"], proc.stderr


@pytest.mark.parametrize("text", ["-1", "nan", "many"])
def test_bad_parallel_min_work_is_refused_in_one_line(tmp_path, capsys, monkeypatch, text):
    monkeypatch.setenv(runtime.PARALLEL_MIN_WORK_VARIABLE, text)
    code, err = run_cli([POISEUILLE, "--out", str(tmp_path / "r"), "--quiet", "--steps", "10"], capsys)
    line = one_error_line(err)
    assert code == 2 and f"{runtime.PARALLEL_MIN_WORK_VARIABLE}={text!r}" in line and ">= 0" in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("scene, setting, words", [
    ("porous.py", "seed=-1", ["seed=-1", ">= 0"]),
    ("porous.py", "fines=0", ["fines=0"]),
    ("porous.py", "frame_every=-1", ["frame_every=-1", ">= 0"]),
    ("porous.py", "fine_diameter=0", ["particle", "diameter"]),
    ("porous.py", "restitution=2", ["restitution"]),
    ("porous.py", "friction=-1", ["friction"]),
    ("sediment.py", "rows=0", ["rows"]),
    ("sediment.py", "density=0", ["density"]),
])
def test_refused_configuration_writes_no_run_directory(tmp_path, capsys, scene, setting, words):
    """Values the scene or the Simulation refuse (some only while the Simulation is built, after
    the scene file ran): one line naming the parameter, exit 2, and no run directory (it used to
    be left with status "running")."""
    out = tmp_path / "r"
    code, err = run_cli([str(ROOT / "scenes" / scene), "--out", str(out), "--quiet", "--no-video", "--set", setting],
                        capsys)
    line = one_error_line(err)
    assert code == 2
    for w in words:
        assert w.lower() in line.lower(), (w, line)
    assert not out.exists()


@pytest.mark.parametrize("name, text, words", [
    ("syntax.py", "def build(p:\n", ["syntax.py", "line 1", "syntax error"]),
    ("raises.py", "raise RuntimeError('broken at import')\n",
     ["raises.py", "RuntimeError", "broken at import", "line 1"]),
    ("build_raises.py", "from dataclasses import dataclass\n@dataclass\nclass Params:\n    nx: int = 8\n"
                        "def build(p):\n    return 1 / 0\n", ["build()", "ZeroDivisionError", "line 6"]),
    ("scene.txt", "print('hi')\n", ["scene.txt", ".py"]),
])
def test_malformed_scene_file_one_line_error(tmp_path, capsys, name, text, words):
    scene = tmp_path / name
    scene.write_text(text)
    code, err = run_cli([str(scene), "--out", str(tmp_path / "r"), "--quiet"], capsys)
    line = one_error_line(err)
    assert code == 2 and "Traceback" not in err
    for w in words:
        assert w in line, (w, line)


def test_non_empty_out_is_refused_unless_overwrite(tmp_path, capsys):
    """A second run into the same folder used to mix its files with the first's (the sediment
    run's MP4 and particles beside a Poiseuille run's csv)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "particles.npz").write_bytes(b"an earlier run")
    (out / "notes.txt").write_text("mine")
    args = [POISEUILLE, "--out", str(out), "--quiet", "--steps", "10", "--set", "nx=16", "--set", "ny=9"]
    code, err = run_cli(args, capsys)
    assert code == 2 and "--overwrite" in one_error_line(err) and "not empty" in err
    assert (out / "particles.npz").read_bytes() == b"an earlier run"
    code, err = run_cli([*args, "--overwrite"], capsys)
    assert code == 0, err
    assert not (out / "particles.npz").exists()  # the earlier run's file is gone, the user's stays
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"


def test_every_row_is_written_once_from_step_1(tmp_path, capsys):
    """output_every=1: rows 0, 1, 2, ...; the step-1 row was missing (the compile step ran
    outside the loop's bookkeeping)."""
    out = tmp_path / "run"
    code, _ = run_cli([POISEUILLE, "--out", str(out), "--quiet", "--steps", "5", "--set", "nx=16", "--set", "ny=9",
                       "--set", "output_every=1"], capsys)
    assert code == 0
    steps = [int(line.split(",")[0]) for line in (out / "timeseries.csv").read_text().splitlines()[1:]]
    assert steps == [0, 1, 2, 3, 4, 5]


def test_exception_in_a_diagnostic_ends_the_summary_in_failed(tmp_path, capsys):
    """Any exception that is neither a guard nor a stop signal: status failed with the message,
    one error line, exit 1 (summary.json used to stay at "running")."""
    scene = tmp_path / "bad_diagnostic.py"
    scene.write_text(textwrap.dedent("""
        from dataclasses import dataclass
        from taichi_lbmdem.scene import Scene

        @dataclass
        class Params:
            nx: int = 8
            ny: int = 8

        def explode(sim):
            if sim.step_count >= 3:
                raise KeyError("no such probe")
            return 0.0

        def build(p):
            scene = Scene("bad", p.nx, p.ny, 0.8, steps=10, output_every=1)
            scene.add_diagnostic("probe", explode)
            return scene
    """))
    out = tmp_path / "run"
    code, err = run_cli([str(scene), "--out", str(out), "--quiet"], capsys)
    assert code == 1 and "KeyError" in one_error_line(err) and "no such probe" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "no such probe" in summary["message"] and summary["steps"] == 3
    assert not list(out.glob("*.tmp*"))


def test_fp32_memory_advice_does_not_suggest_fp32():
    from taichi_lbmdem import fluid

    code = ("from taichi_lbmdem import runtime, fluid; runtime.init('cpu', 32); "
            "fluid.check_memory(2_000_000, 2_000_000)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=worker_env())
    assert "GiB" in proc.stderr and "--fp 32" not in proc.stderr
    assert fluid.bytes_per_node() > 0



def test_blow_up_is_reported_by_its_cause_not_as_nan(tmp_path, capsys):
    """dp = 0.5 with the default output_every = 500: the flow blows up within a few dozen steps;
    the cheap guards every GUARD_EVERY steps catch it while the density is still merely negative
    (measured: step 25, min rho = -74) instead of "NaN in the populations" at step 500."""
    from taichi_lbmdem.guards import GUARD_EVERY

    out = tmp_path / "run"
    code, err = run_cli([POISEUILLE, "--out", str(out), "--quiet", "--set", "dp=0.5", "--steps", "2000"], capsys)
    line = one_error_line(err)
    assert code == 3 and "NaN" not in line and ("negative density" in line or "Mach" in line), line
    assert json.loads((out / "summary.json").read_text())["steps"] <= GUARD_EVERY
    assert "lower the driving (pressure drop)" in line


def test_advice_names_what_drives_the_scene():
    """Sediment with gravity = 1: the advice must name gravity, not the pressure drop the scene
    does not have; an unforced lid-driven box names the wall speed."""
    from taichi_lbmdem.guards import scene_driving
    from taichi_lbmdem.loader import build_scene
    from taichi_lbmdem.scene import Face, Scene, Wall

    sediment, _ = build_scene(str(ROOT / "scenes" / "sediment.py"), ["gravity=1"])
    assert scene_driving(sediment) == "gravity"
    box = Scene("box", 9, 9, 0.8, walls={f: Wall((0.1, 0.0) if f == Face.TOP else (0.0, 0.0)) for f in Face})
    assert scene_driving(box) == "wall speed"


def test_limits_are_printed_with_the_digits_that_tell_them_apart():
    from taichi_lbmdem.guards import distinct

    assert distinct(0.2500731, 0.25) == ("0.2501", "0.25")  # was "0.25 > 0.25"
    assert distinct(0.31, 0.25) == ("0.31", "0.25")
    assert distinct(0.578, 0.5) == ("0.578", "0.5")


def test_interrupt_at_step_0_writes_the_step_0_row_once(tmp_path, capsys, monkeypatch):
    from taichi_lbmdem.simulation import Simulation

    def interrupted(self, n):
        raise KeyboardInterrupt

    monkeypatch.setattr(Simulation, "advance", interrupted)
    out = tmp_path / "run"
    code, _ = run_cli([POISEUILLE, "--out", str(out), "--quiet", "--steps", "10", "--set", "nx=16", "--set", "ny=9"],
                      capsys)
    assert code == 130
    assert [line.split(",")[0] for line in (out / "timeseries.csv").read_text().splitlines()[1:]] == ["0"]
    assert json.loads((out / "summary.json").read_text())["status"] == "interrupted"
