"""The appendable frame stores, frames.h5 and particles.h5 (taichi_lbmdem.store): a frame costs
the same at frame 1,000 as at frame 1, a second process reads the store while it is written, the
npz export holds the store's arrays, a resumed store holds exactly the frames of an uninterrupted
one, and run directories of earlier versions (frames.npz only, without density) still load. (That
the density frames are the Simulation's density: tests/test_checkpoint.py, beside the closed-box
run whose kernels it reuses.)"""

import subprocess
import sys
import time

import numpy as np

from taichi_lbmdem.figures import FieldRecorder, load_frames, load_particle_frames
from taichi_lbmdem.output import FRAME_KEYS, ParticleRecorder
from taichi_lbmdem.store import read_store


def fields(k: int, nx: int = 12, ny: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A velocity and a density that differ from frame to frame."""
    x = np.arange(nx)[:, None] + 0.1 * np.arange(ny)[None, :]
    velocity = np.stack([np.sin(x + k), np.cos(x - k)], axis=-1) * 1e-2
    return velocity, 1.0 + 1e-3 * np.sin(x * k)


def test_appending_frame_1000_costs_what_frame_1_did(tmp_path):
    """Complexity (issue #16): frames.npz used to be rewritten whole at every frame, so frame k
    cost O(k) (200 frames of 350 x 100: 13 s, frame 200 alone 116 ms). Here the time of appends
    990-999 must stay under 2x that of appends 1-10 (append 0 creates the store), each the best
    of its ten: on a loaded machine a sub-millisecond append is often preempted, and the best of
    ten is the estimate of its own cost that such delays leave alone (a quadratic writer's best
    grows with k as its mean does). Measured on this 40 x 20 window: 0.6-1.0x, and 75x for the
    old rewrite (benchmarks/frame_store.py's npz_rewrite)."""
    recorder = FieldRecorder(tmp_path, np.zeros((40, 20), bool))
    velocity, density = fields(1, 40, 20)
    seconds = []
    for k in range(1000):
        v = velocity * k
        t0 = time.perf_counter()
        recorder.add(k, v, density=density)
        seconds.append(time.perf_counter() - t0)
    recorder.close(export=False)
    first, last = min(seconds[1:11]), min(seconds[990:1000])
    assert last < 2 * first, f"append 990-999: {last * 1e3:.3f} ms, 1-10: {first * 1e3:.3f} ms"
    stored = read_store(tmp_path / "frames.h5")
    assert stored["step"].tolist() == list(range(1000))
    np.testing.assert_array_equal(stored["velocity"][999], (velocity * 999).astype(np.float32))


READER = """
import sys
import h5py
from taichi_lbmdem.figures import load_frames
try:
    h5py.File(sys.argv[1] + "/frames.h5", "r").close()
    plain = "opened"
except OSError:
    plain = "refused"
frames = load_frames(sys.argv[1])
print(plain, frames.step.tolist(), repr(float(frames.velocity[-1, 3, 2, 1])), repr(float(frames.density[-1, 3, 2])))
"""


def read_in_another_process(run_dir) -> list[str]:
    done = subprocess.run([sys.executable, "-c", READER, str(run_dir)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip().split(maxsplit=1)


def test_another_process_reads_the_store_while_it_is_written_and_the_npz_export_equals_it(tmp_path):
    """A reader opens frames.h5 between two appends, while the writer keeps it open (HDF5 SWMR:
    readers must ask for swmr=True, load_frames does; a plain open is refused), and sees every
    frame written so far with its values. When the writer closes, frames.npz and particles.npz
    hold the same arrays, dtypes included, as the stores."""
    solid = np.zeros((12, 8), bool)
    solid[:, 0] = True
    recorder = FieldRecorder(tmp_path, solid, crop=(1, 11, 0, 8))
    particles = ParticleRecorder(tmp_path, diameter=np.full(3, 4.0), density=np.full(3, 2.0),
                                 fixed=np.array([True, False, False]))
    for k in range(4):
        recorder.add(10 * k, *fields(k)[:1], time=0.5 * k, density=fields(k)[1])
        particles.add(10 * k, {key: np.arange(3) + k + i for i, key in enumerate(FRAME_KEYS)})
    plain, seen = read_in_another_process(tmp_path)
    assert plain == "refused"
    velocity, density = fields(3)
    assert seen == f"[0, 10, 20, 30] {float(np.float32(velocity[4, 2, 1]))!r} {float(np.float32(density[4, 2]))!r}"
    recorder.add(40, *fields(4)[:1], time=2.0, density=fields(4)[1])
    assert read_in_another_process(tmp_path)[1].startswith("[0, 10, 20, 30, 40] ")
    recorder.close()
    particles.close()
    for stem in ("frames", "particles"):
        stored = read_store(tmp_path / f"{stem}.h5")
        with np.load(tmp_path / f"{stem}.npz") as exported:
            assert sorted(exported.files) == sorted(stored)
            for key in exported.files:
                assert exported[key].dtype == stored[key].dtype, (stem, key)
                np.testing.assert_array_equal(exported[key], stored[key], err_msg=f"{stem} {key}")
    frames = load_frames(tmp_path)
    assert frames.velocity.shape == (5, 10, 8, 2) and frames.density.shape == (5, 10, 8)
    assert frames.density.dtype == np.float32 and frames.origin == (1, 0)
    assert load_particle_frames(tmp_path)["x"].shape == (4, 3)


def test_a_resumed_store_holds_the_frames_of_an_uninterrupted_one(tmp_path):
    """A run stopped at step 30 (its store not closed: a kill) and resumed from a checkpoint at
    step 20 cuts the stores back to step 20 and appends: the same arrays as a run never stopped."""
    def record(run_dir, steps, resume_from=None):
        if resume_from is None:
            fields_recorder = FieldRecorder(run_dir, np.zeros((12, 8), bool))
            particles = ParticleRecorder(run_dir, np.full(2, 4.0), np.full(2, 2.0), np.zeros(2, bool))
        else:
            fields_recorder = FieldRecorder.resume(run_dir, resume_from)
            assert fields_recorder.saved.step.tolist() == list(range(0, resume_from + 1, 10))
            particles = ParticleRecorder(run_dir, np.full(2, 4.0), np.full(2, 2.0), np.zeros(2, bool))
            particles.resume(resume_from)
        for step in steps:
            velocity, density = fields(step)
            fields_recorder.add(step, velocity, density=density)
            particles.add(step, {key: np.full(2, step + i) for i, key in enumerate(FRAME_KEYS)})
        return fields_recorder, particles

    for output in record(tmp_path / "whole", range(0, 60, 10)):
        output.close()
    record(tmp_path / "stopped", range(0, 40, 10))  # never closed
    for output in record(tmp_path / "stopped", range(30, 60, 10), resume_from=20):
        output.close()
    def arrays(path):
        return read_store(path) if path.suffix == ".h5" else dict(np.load(path))

    for name in ("frames.h5", "frames.npz", "particles.h5", "particles.npz"):
        whole, resumed = arrays(tmp_path / "whole" / name), arrays(tmp_path / "stopped" / name)
        assert sorted(whole) == sorted(resumed)
        for key in whole:
            np.testing.assert_array_equal(whole[key], resumed[key], err_msg=f"{name} {key}")


def test_run_directories_of_earlier_versions_load_and_resume(tmp_path):
    """frames.npz as earlier versions wrote it (no density, no store): load_frames reads it with
    density None, and a resumed recorder continues it into frames.h5, without density (a frame
    store keeps the arrays its first frames had)."""
    velocity = np.stack([fields(k)[0] for k in range(3)]).astype(np.float32)
    np.savez(tmp_path / "frames.npz", step=np.array([0, 10, 20]), time=np.array([0.0, 1.0, 2.0]), velocity=velocity,
             solid=np.zeros((12, 8), bool), origin=np.array([0, 0]), grid=np.array([12, 8]))
    frames = load_frames(tmp_path)
    assert frames.density is None and frames.step.tolist() == [0, 10, 20]
    recorder = FieldRecorder.resume(tmp_path, 10)
    recorder.add(20, velocity[2], density=np.ones((12, 8)))
    recorder.close()
    stored = read_store(tmp_path / "frames.h5")
    assert stored["step"].tolist() == [0, 10, 20] and "density" not in stored
    np.testing.assert_array_equal(load_frames(tmp_path).velocity, velocity)
