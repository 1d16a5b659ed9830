"""The time loop: steps in chunks, guards between chunks, files as it goes.

Every way out of :func:`run` once the run directory exists ends ``summary.json`` in ``ok``,
``diverged``, ``interrupted`` (Ctrl-C, SIGTERM, SIGHUP) or ``failed``; the MP4 and the other
files are finished first, with further stop signals held back (signals.py).
"""

from __future__ import annotations

import errno
import logging
import sys
import time
from pathlib import Path

import numpy as np

from . import checkpoint, runtime, signals
from .errors import DivergenceError, RunError
from .guards import GUARD_EVERY, check_quick, check_state, scene_driving
from .output import ParticleRecorder, RunDirectory, atomic_write, disk_full_message, prepare_out
from .provenance import command_line, run_provenance
from .scene import Scene
from .simulation import Simulation

log = logging.getLogger(__name__)


class Progress:
    """One stderr line with step rate, MLUPS and ETA, redrawn at most a few times a second."""

    def __init__(self, total: int, nodes: int, enabled: bool):
        self.total, self.nodes, self.enabled = total, nodes, enabled
        self._last = 0.0

    def update(self, step: int, elapsed: float, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.25:
            return
        self._last = now
        rate = step / elapsed if elapsed > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        frac = step / self.total if self.total else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(
            f"\r[{bar:<30}] {100 * frac:5.1f}% step {step}/{self.total} {rate:8.0f} steps/s "
            f"{rate * self.nodes / 1e6:7.1f} MLUPS ETA {eta:6.1f}s "
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def default_checkpoint_every(total: int) -> int:
    """Every tenth of the run; none for runs under MIN_CHECKPOINTED_STEPS (seconds long)."""
    return 0 if total < MIN_CHECKPOINTED_STEPS else -(-total // 10)


#: Runs shorter than this get no checkpoints unless --checkpoint-every asks for them.
MIN_CHECKPOINTED_STEPS = 1000


def run(scene: Scene, out: str, steps: int | None = None, quiet: bool = False, params: dict | None = None,
        overwrite: bool = False, vtk_every: int = 0, checkpoint_every: int | None = None,
        provenance: dict | None = None, resume: tuple[dict, dict] | None = None,
        command: list[str] | str | None = None) -> dict:
    """Run a scene to completion (or divergence, or a stop signal) and return the summary dict.

    A configuration refused while the Simulation is built (ConfigError) leaves no run directory.
    After that, a failure outside the physics (a full disk) raises RunError and any other
    exception is re-raised, each once the summary says ``failed``. vtk_every: steps between
    ParaView files (paraview.py; 0: none). checkpoint_every: steps between checkpoints (0: none;
    None: :func:`default_checkpoint_every`); a run that ends ``ok`` also writes one at its end.
    provenance: what a checkpoint records of where the scene came from (the CLI's scene file,
    its hash and the --set overrides), also in params.json. resume: (meta, arrays) of a
    checkpoint of the run in ``out``, which the run then continues from (checkpoint.py).
    command: what started the run, for params.json (default: this process's command line).
    """
    scene.validate()
    total = scene.steps if steps is None else int(steps)
    every = default_checkpoint_every(total) if checkpoint_every is None else int(checkpoint_every)
    path = Path(out) if resume else prepare_out(out, overwrite)
    t_start = time.perf_counter()
    with Simulation(scene) as sim:
        names = [name for name, _ in scene.diagnostics]
        if resume:
            meta, arrays = resume
            checkpoint.restore(sim, arrays, meta["numbers"])
            rundir = RunDirectory(path, names, resume_step=sim.step_count)
        else:
            rundir = RunDirectory(path, names)
        loop = _Loop(scene, sim, rundir, total, t_start, quiet, vtk_every, every, provenance or {},
                     command_line() if command is None else command)
        return loop.run(params or scene.params, resume[0] if resume else None)


class _Loop:
    """One run's schedule of steps, guards and outputs, and its way out."""

    def __init__(self, scene: Scene, sim: Simulation, rundir: RunDirectory, total: int, t_start: float,
                 quiet: bool, vtk_every: int, checkpoint_every: int = 0, provenance: dict | None = None,
                 command: list[str] | str = ""):
        self.scene, self.sim, self.rundir, self.total, self.t_start = scene, sim, rundir, total, t_start
        self.progress = Progress(total, sim.nx * sim.ny, enabled=not quiet)
        self.driving = scene_driving(scene)
        self.vtk_every = int(vtk_every)
        self.checkpoint_every = int(checkpoint_every)
        self.provenance = provenance or {}
        self.command = command
        self.params: dict = {}
        self.save_every = scene.output_every
        if scene.particles is not None:
            self.save_every = scene.particles.save_every or scene.output_every
        self.recorder = self.frames = self.vtk = None
        self.loop_seconds = 0.0
        self.timed_steps = 0
        self.row: dict = {}
        self.mass0 = None  # the fluid mass at the first row, for mass_drift

    def run(self, params: dict, resume: dict | None = None) -> dict:
        raised = None
        status, message, extra = "ok", "", {}
        try:
            if resume is None:
                self.start(params)
            else:
                self.continue_from(params, resume)
            self.steps()
            self.finish()
        except DivergenceError as exc:
            status, message = "diverged", str(exc)
        except KeyboardInterrupt as exc:
            name = signals.signal_name(exc)
            status, extra = "interrupted", {"signal": name}
            message = f"interrupted by {name} at step {self.sim.step_count}"
        except OSError as exc:
            status, message = "failed", self.os_error_message(exc)
            raised = RunError(message)
        except BaseException as exc:  # noqa: BLE001 (recorded as failed, then raised again)
            status, message = "failed", f"{type(exc).__name__}: {exc}"
            raised = exc
        with signals.deferred():
            self.close_outputs(quiet=raised is not None)
            if status != "ok":
                self.end(status, message, extra)
            self.rundir.close()
        if raised is not None:
            raise raised
        return self.rundir.summary

    # -- the run's parts ---------------------------------------------------------------
    def start(self, params: dict) -> None:
        scene, rundir = self.scene, self.rundir
        self.params = params
        # steps: this run's total (--steps, else the scene's); scene_steps: the scene's own count at
        # its scale; params["steps"]: the Params value as given (the s = 1 count for scaled scenes)
        rundir.write_params({"scene": scene.name, "steps": self.total, "scene_steps": scene.steps, "params": params,
                             "derived": scene.derived, "units": scene.units, "arch": runtime.arch_name(),
                             "fp": runtime.precision(), "fast_compile": runtime.fast_compile(),
                             "provenance": {**self.provenance, **run_provenance(self.command)}})
        rundir.write_summary(scene=scene.name, grid=[self.sim.nx, self.sim.ny], steps=0, wall_seconds=0.0, mlups=0.0,
                             arch=runtime.arch_name(), fp=runtime.precision(), status="running")
        self.open_outputs()
        self.after_steps()

    def continue_from(self, params: dict, meta: dict) -> None:
        """The outputs of a resumed run, cut back to the checkpoint's step, and the loop's own
        state as it was there; the summary says ``running`` again."""
        step = self.sim.step_count
        self.params = params
        loop = meta["loop"]
        self.mass0, self.row = loop["mass0"], loop["row"]
        self.loop_seconds, self.timed_steps = loop["loop_seconds"], loop["timed_steps"]
        self.t_start -= loop["wall_seconds"]
        self.open_outputs(resume_step=step, vmax=loop.get("vmax"))
        self.write_summary("running")
        log.info("resumed %s at step %d of %d", self.rundir.path, step, self.total)

    def steps(self) -> None:
        sim = self.sim
        if sim.step_count < self.total:  # the first step compiles the kernels: keep it out of the timed loop
            sim.advance(1)
            runtime_sync()
            self.after_steps()
        while sim.step_count < self.total:
            done = sim.step_count
            chunk = min([p - done % p for p in self.periods()] + [self.total - done])
            t0 = time.perf_counter()
            sim.advance(chunk)
            runtime_sync()
            self.loop_seconds += time.perf_counter() - t0
            self.timed_steps += chunk
            self.after_steps()
            self.progress.update(sim.step_count, self.loop_seconds)
            signals.raise_pending()

    def periods(self) -> list[int]:
        periods = [self.scene.output_every, self.save_every, GUARD_EVERY]
        if self.checkpoint_every:
            periods.append(self.checkpoint_every)
        if self.frames:
            periods.append(self.scene.frame_every)
        if self.vtk:
            periods.append(self.vtk_every)
        return periods

    def after_steps(self) -> None:
        """Guards and outputs due at the current step (step 0 included)."""
        step, last = self.sim.step_count, self.sim.step_count == self.total
        if step % self.scene.output_every == 0 or last:
            check_state(self.sim, self.scene.max_mach, self.driving)
            self.record()
            if step:
                self.write_summary("running")
        elif step % GUARD_EVERY == 0:
            check_quick(self.sim, self.scene.max_mach, self.driving)
        if self.recorder is not None and (step % self.save_every == 0 or last):
            self.recorder.add(step, self.sim.particles.snapshot())
        if self.frames and step % self.scene.frame_every == 0:
            self.frames.add()
        if self.vtk and (step % self.vtk_every == 0 or last):
            self.vtk.add()
        if self.checkpoint_every and step and (step % self.checkpoint_every == 0 or last):
            self.write_checkpoint()

    def write_checkpoint(self) -> None:
        """A checkpoint of this step (held from stop signals, so that it is whole)."""
        loop = {"mass0": self.mass0, "row": self.row, "loop_seconds": self.loop_seconds,
                "timed_steps": self.timed_steps, "wall_seconds": time.perf_counter() - self.t_start,
                "vmax": self.frames.vmax if self.frames else None}
        meta = {**self.provenance, "scene": self.scene.name, "steps": self.total, "params": self.params,
                "arch": runtime.arch_option(), "fp": runtime.precision(), "vtk_every": self.vtk_every,
                "checkpoint_every": self.checkpoint_every, "video": bool(self.scene.video),
                "video_scale": self.scene.video_scale, "loop": loop}
        with signals.held():
            checkpoint.write(self.rundir.path, self.sim, meta)

    def finish(self) -> None:
        final = {}
        for fn in self.scene.finishers:
            final.update(fn(self.sim))
        self.progress.update(self.sim.step_count, self.loop_seconds, force=True)
        self.write_summary("ok")
        self.rundir.write_summary(**final)

    def end(self, status: str, message: str, extra: dict) -> None:
        """The summary of a run that did not finish; an interrupted run also gets a last row of
        its current state, unless that state fails the guards."""
        if status == "interrupted":
            try:
                check_state(self.sim, self.scene.max_mach, self.driving)
                self.record()
            except Exception:  # noqa: BLE001, S110 (a failed state keeps the rows written so far)
                pass
        try:
            self.write_summary(status, final=True, message=message, **extra)
        except OSError as exc:
            log.error("could not write %s: %s", self.rundir.path / "summary.json", exc.strerror)

    # -- rows and summaries ------------------------------------------------------------------
    def record(self) -> None:
        sim = self.sim
        mass = sim.mass()
        if self.mass0 is None:
            self.mass0 = mass
        row = {"step": sim.step_count, "time": sim.step_count * self.scene.time_step, "mass": mass,
               "kinetic_energy": sim.kinetic_energy(), "max_speed": sim.max_speed(),
               "mass_drift": (mass - self.mass0) / self.mass0}
        for name, fn in self.scene.diagnostics:
            row[name] = self.diagnostic(name, fn)
        self.rundir.append_row(row)
        self.row = row

    def diagnostic(self, name: str, fn) -> float:
        """The value of the scene's diagnostic ``name`` now."""
        return float(fn(self.sim))

    def write_summary(self, status: str, final: bool = False, **extra) -> None:
        mlups = self.timed_steps * self.sim.nx * self.sim.ny / self.loop_seconds / 1e6 if self.loop_seconds > 0 else 0.0
        values = {k: v for k, v in self.row.items() if k not in ("step", "time")}
        write = self.rundir.write_final_summary if final else self.rundir.write_summary
        write(steps=self.sim.step_count, wall_seconds=time.perf_counter() - self.t_start, mlups=mlups,
              status=status, **values, **extra)

    # -- outputs besides the rows ------------------------------------------------------------
    def open_outputs(self, resume_step: int | None = None, vmax: float | None = None) -> None:
        """The recorders; resume_step: continue the run directory's files, cut back to that step."""
        scene, sim, path = self.scene, self.sim, self.rundir.path
        if sim.particles is not None:
            spec = scene.particles
            self.recorder = ParticleRecorder(path, spec.diameter, spec.density, spec.fixed)
            if resume_step is not None:
                self.recorder.resume(resume_step)
        if scene.frame_every > 0:
            self.frames = FrameOutput(scene, sim, path, self.rundir, resume_step=resume_step, vmax=vmax)
        if self.vtk_every > 0:
            from .paraview import VtkOutput

            self.vtk = VtkOutput(path, sim, scene.time_step)
            if resume_step is not None:
                self.vtk.resume(resume_step)

    def close_outputs(self, quiet: bool = False) -> None:
        """The stores closed and exported to particles.npz and frames.npz, then the MP4 finished
        (on the global scale written again from the closed stores: FrameOutput.close).
        quiet: the run failed already (a full disk): a failed export is not reported again."""
        self.progress.close()
        closing = [("particles.npz", self.recorder), ("frames.npz", self.frames and self.frames.fields),
                   ("animation.mp4", self.frames)]
        for name, output in closing:
            if not output:
                continue
            try:
                output.close()
            except Exception as exc:  # noqa: BLE001 (the summary must still be written)
                (log.debug if quiet else log.error)("%s could not be finished: %s", name, exc)

    def os_error_message(self, exc: OSError) -> str:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return disk_full_message(self.rundir.path, self.sim.step_count, self.total)
        where = exc.filename or self.rundir.path
        return f"could not write {where}: {exc.strerror or exc}; check the folder given with --out"


class FrameOutput:
    """Velocity and density frames (frames.h5, for the figures) and, unless turned off,
    animation.mp4.

    The video's colour scale is the scene's ``video_scale`` (render.ColourScale): ``frame`` and
    ``fixed:VMAX`` are known as each frame comes, so the MP4 is written as the run goes;
    ``global`` (the default; ``shown`` is the same, a video showing every frame), the largest
    value over the whole run, is known only at its end, so the MP4 is written as the run goes on
    a provisional scale (that of the first frame with moving fluid) and, when the outputs are
    closed (an ok, interrupted or failed run), written again from the saved frames
    (figures.load_frames: frames.h5, closed by then) on the global scale, replacing the first
    (atomically; should that fail, the first stays, with a warning). Writing as the run goes
    keeps a finished MP4 after a stop signal and makes a dying ffmpeg visible mid-run; the
    second pass costs the raster rendering and encoding once more, small beside the steps.

    If ffmpeg stops (killed, crashed) the run goes on without the video: the unfinished MP4,
    which no player could open, is removed, and summary.json says why (``video_error``)."""

    def __init__(self, scene: Scene, sim: Simulation, path, rundir: RunDirectory, resume_step: int | None = None,
                 vmax: float | None = None):
        from .figures import FRAMES_STEM, FieldRecorder
        from .render import ColourScale, VideoWriter
        from .store import read_saved

        self.sim, self.scene, self.rundir, self.path = sim, scene, rundir, Path(path)
        self.solid = sim.model.static_types != 0  # static solids; discs are drawn as discs
        resuming = resume_step is not None and read_saved(path, FRAMES_STEM) is not None
        self.fields = (FieldRecorder.resume(path, resume_step) if resuming
                       else FieldRecorder(path, self.solid, scene.frame_crop))
        self.scale = ColourScale.parse(scene.video_scale, "video_scale")
        if self.scale.mode == "fixed":
            vmax = self.scale.fixed[0]
        self.renderer = self.make_renderer(vmax) if scene.video else None
        self.video = VideoWriter(path / "animation.mp4") if scene.video else None
        spec = scene.particles
        self.discs = None if spec is None else {"diameter": spec.diameter, "fixed": spec.fixed}
        self.disc_frames: dict[int, dict] = {}  # the discs at each frame this process recorded, by step
        if resuming and self.video is not None:
            self.render_saved()

    def make_renderer(self, vmax: float | None):
        from .render import FrameRenderer

        scene, sim = self.scene, self.sim
        return FrameRenderer(sim.nx, sim.ny, field=scene.frame_field, crop=scene.frame_crop, vmax=vmax,
                             title=scene.name, periodic=(sim.model.periodic_x, sim.model.periodic_y))

    @property
    def vmax(self) -> float | None:
        """The streamed video's colour scale (provisional with the global scale: see the class)."""
        return None if self.renderer is None else self.renderer.vmax

    def stored_frames(self, frames, saved, upto: int | None = None):
        """(velocity on the whole lattice, particles, step, time) of each of ``frames``
        (figures.FieldFrames) up to step ``upto`` (default all): the discs of this process's frames
        as recorded, earlier ones from the particle frame nearest in ``saved``
        (figures.load_particle_frames)."""
        from .figures import particles_at

        velocity = np.zeros((self.sim.nx, self.sim.ny, 2))
        ox, oy = frames.origin
        wx, wy = frames.solid.shape
        shown = range(len(frames.step)) if upto is None else np.flatnonzero(frames.step <= upto)
        for i in shown:
            step = int(frames.step[i])
            velocity[ox:ox + wx, oy:oy + wy] = frames.velocity[i]
            particles = None
            if self.discs is not None:
                particles = self.disc_frames.get(step) or particles_at(saved, step, (0, 0))
            yield velocity, particles, step, float(frames.time[i])

    def render_saved(self) -> None:
        """A resumed run's video: its frames so far (those the resumed recorder kept, cut back to
        the checkpoint) rendered again with the saved particle frames (the stopped run's MP4 may
        be unfinished, and cannot be appended to)."""
        from .figures import load_particle_frames

        frames, self.fields.saved = self.fields.saved, None
        saved = load_particle_frames(self.path) if self.discs is not None else None
        for velocity, particles, step, when in self.stored_frames(frames, saved):
            self.append(self.render(velocity, particles, step, when))

    def render(self, velocity, particles, step: int, when: float):
        """One video frame; with the ``frame`` scale on that frame's own maximum."""
        if self.scale.mode == "frame":
            self.renderer.vmax = None  # the renderer takes it from the frame it draws
        return self.renderer.render(velocity, self.solid, particles, step, when)

    def add(self) -> None:
        sim = self.sim
        velocity = sim.velocity()
        time = sim.step_count * self.scene.time_step
        self.fields.add(sim.step_count, velocity, time=time, density=sim.density())
        if self.video is not None:
            particles = None
            if self.discs is not None:
                snap = sim.particles.snapshot()
                particles = {"x": snap["x"], "y": snap["y"], "angle": snap["angle"], **self.discs}
                self.disc_frames[sim.step_count] = particles
            self.append(self.render(velocity, particles, sim.step_count, time))

    def append(self, frame) -> None:
        try:
            with signals.held():
                self.video.append(frame)
        except OSError as exc:
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise
            self.drop_video(exc)

    def drop_video(self, exc: OSError) -> None:
        video, self.video = self.video, None
        try:
            video.close()
        except Exception:  # noqa: BLE001, S110 (ffmpeg is gone; there is nothing to finish)
            pass
        video.path.unlink(missing_ok=True)
        reason = str(exc).strip().splitlines()[0]
        message = f"ffmpeg stopped at frame {video.frames} ({reason}); the run goes on without animation.mp4"
        log.warning(message)
        self.rundir.write_summary(video_error=message)

    def close(self) -> None:
        """The MP4 finished; with the global scale then written again from the saved frames
        (figures.load_frames: frames.h5, else frames.npz). The run closes frames.h5 and
        particles.h5 first (see _Loop.close_outputs), so that the second pass reads whole
        stores."""
        if self.video is None:
            return
        self.video.close()
        if self.scale.mode in ("global", "shown") and self.video.frames:  # a video shows every frame
            try:
                self.rewrite_on_global_scale()
            except Exception as exc:  # noqa: BLE001 (the streamed MP4 stays)
                log.warning("animation.mp4 keeps its first frame's colour scale: writing it on the run's "
                            "global scale failed (%s)", str(exc).strip().splitlines()[0] if str(exc).strip() else exc)

    def rewrite_on_global_scale(self) -> None:
        """animation.mp4 again from the saved frames, on the largest value over all its frames."""
        from .figures import load_frames, load_particle_frames
        from .render import VideoWriter, field_scale, field_values

        upto = self.sim.step_count
        frames = load_frames(self.path)
        vmax = field_scale(field_values(frames.velocity[frames.step <= upto], self.scene.frame_field))
        if vmax == self.renderer.vmax:
            return  # the provisional scale was the run's largest: the MP4 stands
        self.renderer = self.make_renderer(vmax)
        saved = load_particle_frames(self.path) if self.discs is not None else None
        path = self.path / "animation.mp4"

        def write(tmp: Path) -> None:
            with VideoWriter(tmp) as video:
                for velocity, particles, step, when in self.stored_frames(frames, saved, upto):
                    video.append(self.renderer.render(velocity, self.solid, particles, step, when))

        atomic_write(path, write)  # stop signals are deferred while the outputs close (run())


def runtime_sync() -> None:
    import taichi as ti

    ti.sync()
