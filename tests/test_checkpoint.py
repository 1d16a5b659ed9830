"""Checkpoints and --resume: a run killed with SIGKILL and resumed from its newest checkpoint
writes the same timeseries.csv, particles.npz and frames.npz (and the same arrays in the stores
particles.h5 and frames.h5), bit for bit, as the run never stopped, and
summary.json the same apart from wall times; resuming with a changed scene file or parameters
is refused in one line.

The slow kill tests run the CLI in subprocesses with two Taichi threads: on a CPU the step sums
the walls' closure mass in a fixed order (FluidModel.sum_closure_mass), so a run repeats bit for
bit whatever the thread count (README, "Checkpoints and resume"). The default one runs on one
thread, which the suite's other worker leaves it.
"""

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from taichi_lbmdem import checkpoint
from taichi_lbmdem.runtime import FAST_COMPILE_VARIABLE, worker_env
from taichi_lbmdem.store import read_store

from .conftest import FP
from .test_cli import one_error_line, run_cli

ROOT = Path(__file__).resolve().parents[1]
CLOSED_BOX = ROOT / "tests" / "scenes" / "closed_box.py"

#: (scene, --set values, steps, checkpoint every): the sediment box (walls, contacts with
#: history, the bed's diagnostics) and the porous channel (periodic pressure drop, fixed grains,
#: fines crossing the period, diagnostics that keep state between rows).
KILL_CASES = {
    "sediment": (ROOT / "scenes" / "sediment.py", ["output_every=100", "frame_every=300"], 1200, 300),
    "porous": (ROOT / "scenes" / "porous.py", ["output_every=100", "frame_every=300"], 1200, 300),
}


def cli(scene_or_resume: list[str], out: Path | None, *args: str, threads: int = 2,
        fast_compile: bool = True) -> subprocess.Popen:
    command = [sys.executable, "-m", "taichi_lbmdem", *scene_or_resume, "--quiet", *args]
    if out is not None:
        command += ["--out", str(out)]
    env = {**worker_env(threads), FAST_COMPILE_VARIABLE: "1" if fast_compile else "0"}
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def killed_and_resumed(tmp_path: Path, case: str, fp: int, threads: int = 2):
    """(uninterrupted run, run killed after its first checkpoint and resumed); both directories."""
    scene, sets, steps, every = KILL_CASES[case]
    args = ["--fp", str(fp), "--steps", str(steps), "--checkpoint-every", str(every),
            *[a for s in sets for a in ("--set", s)]]
    reference, victim = tmp_path / "reference", tmp_path / "victim"
    ref = cli([str(scene)], reference, *args, threads=threads)
    run = cli([str(scene)], victim, *args, threads=threads)
    first = victim / checkpoint.FOLDER / f"step_{every:09d}.npz"
    end = time.monotonic() + 600
    while not first.exists() and run.poll() is None and time.monotonic() < end:
        time.sleep(0.02)
    run.send_signal(signal.SIGKILL)
    run.communicate(timeout=60)
    assert summary(victim)["status"] == "running", "the run ended before it could be killed mid-run"
    assert summary(victim)["steps"] < steps
    _, err = ref.communicate(timeout=600)
    assert ref.returncode == 0, err[-2000:]
    resumed = cli(["--resume", str(victim)], None, threads=threads)
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err[-2000:]
    return reference, victim


def assert_same_run(reference: Path, victim: Path) -> None:
    assert (reference / "timeseries.csv").read_bytes() == (victim / "timeseries.csv").read_bytes()
    with np.load(reference / "particles.npz") as a, np.load(victim / "particles.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key
    with np.load(reference / "frames.npz") as a, np.load(victim / "frames.npz") as b:
        assert sorted(a.files) == sorted(b.files) and "density" in a.files
        assert all(np.array_equal(a[k], b[k]) for k in a.files)
    for name in ("particles.h5", "frames.h5"):  # the live stores: cut back to the checkpoint, appended to
        a, b = read_store(reference / name), read_store(victim / name)
        assert sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a), name
    timing = {"wall_seconds", "mlups"}
    a, b = summary(reference), summary(victim)
    assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
    assert b["status"] == "ok"
    import imageio_ffmpeg

    frames = len(np.load(reference / "frames.npz")["step"])
    assert imageio_ffmpeg.count_frames_and_secs(str(victim / "animation.mp4"))[0] == frames


#: a fluid-only case for the default suite: an optimised build of the disc scenes' kernels takes
#: about a minute of CPU, the channel's a few seconds (the compiler settings are process-wide)
FAST_COMPILE_CASES = {**KILL_CASES, "channel": (ROOT / "scenes" / "poiseuille.py", ["output_every=50"], 1600, 0)}


@pytest.mark.parametrize("case", [
    "channel", pytest.param("sediment", marks=pytest.mark.slow), pytest.param("porous", marks=pytest.mark.slow)])
def test_fast_compile_is_bit_identical_to_the_optimised_build(tmp_path, case):
    """The suite runs on kernels compiled without optimisation passes (tests/conftest.py); users
    run the optimised build. With strict IEEE arithmetic the two give the same files bit for bit
    (the channel: the periodic pressure drop between Inamuro walls; the sediment box: walls,
    settling discs and the DEM sub-steps, not yet in contact after 300 steps; the porous channel:
    the periodic pressure drop, fixed grains, mobile fines)."""
    scene, sets, steps, _ = FAST_COMPILE_CASES[case]
    args = ["--fp", "32", "--steps", str(steps // 4), *[a for s in sets for a in ("--set", s)]]
    runs = {fast: cli([str(scene)], tmp_path / f"fast_{fast}", *args, threads=1, fast_compile=fast)
            for fast in (True, False)}
    for run in runs.values():
        _, err = run.communicate(timeout=900)
        assert run.returncode == 0, err[-2000:]
    fast, optimised = tmp_path / "fast_True", tmp_path / "fast_False"
    assert json.loads((fast / "params.json").read_text())["fast_compile"] is True
    assert json.loads((optimised / "params.json").read_text())["fast_compile"] is False
    if case == "channel":
        assert (optimised / "timeseries.csv").read_bytes() == (fast / "timeseries.csv").read_bytes()
        timing = {"wall_seconds", "mlups"}
        a, b = summary(optimised), summary(fast)
        assert {k: v for k, v in a.items() if k not in timing} == {k: v for k, v in b.items() if k not in timing}
        assert a["status"] == "ok" and a["steps"] == steps // 4 and a["l2_error"] > 0
    else:
        assert_same_run(optimised, fast)


def test_killed_sediment_run_resumes_bit_identical(tmp_path):
    assert_same_run(*killed_and_resumed(tmp_path, "sediment", 32, threads=1))


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(KILL_CASES))
@pytest.mark.parametrize("fp", [32, 64])
def test_killed_runs_resume_bit_identical(tmp_path, case, fp):
    assert_same_run(*killed_and_resumed(tmp_path, case, fp))


# -- in-process: refusals, extension ------------------------------------------------------
REFUSALS = [  # (change, words of the one-line error)
    ("scene", ["scene file", "changed since the checkpoint"]),
    ("set", ["--set tau=0.9", "differs from the run's tau=0.8"]),
    ("fp", ["--fp", "drop --fp"]),
    ("out", ["drop --out"]),
    ("steps", ["--steps 30", "the checkpoint is at step 60"]),
    ("alive", ["still going", "stop it or let it end first"]),
]


def test_resume_refuses_changes_then_extends_a_finished_run(tmp_path, capsys):
    """One closed-box run (the in-process Simulations cost a compile each), then: every refused
    change leaves it untouched; resuming it to 100 steps gives the rows of one 100-step run."""
    from taichi_lbmdem.cli import main

    scene = tmp_path / "box.py"
    scene.write_text(CLOSED_BOX.read_text())
    out = tmp_path / "run"
    sets = ["--set", "output_every=10"]
    code, err = run_cli([str(scene), "--out", str(out), "--steps", "60", "--checkpoint-every", "20", "--quiet",
                         *sets], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (out / checkpoint.FOLDER).iterdir()) == ["step_000000040.npz",
                                                                          "step_000000060.npz"]
    original = scene.read_text()
    for change, words in REFUSALS:
        args = ["--resume", str(out), "--steps", "80"]
        if change == "scene":
            scene.write_text(original.replace("lid: float = 0.05", "lid: float = 0.06"))
        elif change == "set":
            args += ["--set", "tau=0.9"]
        elif change == "fp":
            args += ["--fp", str(96 - FP)]
        elif change == "out":
            args += ["--out", str(tmp_path / "elsewhere")]
        elif change == "steps":
            args[-1] = "30"
        elif change == "alive":  # a live process named as the run's writer
            other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
            (out / "running.pid").write_text(f"{other.pid} {socket.gethostname()}\n")
        code = main(args)
        if change == "alive":
            other.kill()
            other.wait()
            (out / "running.pid").unlink()
        line = one_error_line(capsys.readouterr().err)
        assert code == 2 and all(w in line for w in words), (change, line)
        assert summary(out)["steps"] == 60
        scene.write_text(original)

    code, err = run_cli(["--resume", str(out), "--steps", "100", "--quiet"], capsys)
    assert code == 0, err
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == [str(s) for s in range(0, 101, 10)]
    assert summary(out)["steps"] == 100 and summary(out)["status"] == "ok"
    longer = tmp_path / "longer"
    code, err = run_cli([str(scene), "--out", str(longer), "--steps", "100", "--quiet", *sets], capsys)
    assert code == 0, err
    # the session may run more than one thread (module docstring): equal to round-off
    a = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(longer / "timeseries.csv", delimiter=",", skiprows=1)
    assert np.allclose(a, b, rtol=1e-5 if FP == 32 else 1e-12, atol=0)

    for old in (out / checkpoint.FOLDER).iterdir():
        old.unlink()
    code, err = run_cli(["--resume", str(out)], capsys)
    assert code == 2 and "no readable checkpoint" in one_error_line(err)


def test_density_frames_are_the_simulations_density(tmp_path):
    """The run's frames (runner.FrameOutput) record the density beside the velocity on the same
    window, float32: equal to Simulation.density() rounded to float32, in a lid-driven box where
    the density varies (the lid's pressure field). The box of the test above, whose compiled
    kernels it reuses (cold alone it spends ~15 s compiling them)."""
    from taichi_lbmdem.figures import load_frames
    from taichi_lbmdem.loader import build_scene
    from taichi_lbmdem.output import RunDirectory
    from taichi_lbmdem.runner import FrameOutput
    from taichi_lbmdem.simulation import Simulation

    scene, _ = build_scene(str(CLOSED_BOX), ["steps=100", "output_every=50"])
    scene.frame_every, scene.frame_crop, scene.video = 50, (3, 30, 5, 31), False
    rundir = RunDirectory(tmp_path, [])
    with Simulation(scene) as sim:
        output = FrameOutput(scene, sim, tmp_path, rundir)
        sim.advance(50)
        output.add()
        density, velocity = sim.density()[3:30, 5:31], sim.velocity()[3:30, 5:31]
        output.fields.close()
    rundir.close()
    frames = load_frames(tmp_path)
    assert frames.step.tolist() == [50] and frames.density.shape == (1, 27, 26)
    assert np.ptp(density) > 1e-5  # a field that a wrong window or a constant would not match
    np.testing.assert_array_equal(frames.density[0], density.astype(np.float32))
    np.testing.assert_array_equal(frames.velocity[0], velocity.astype(np.float32))
