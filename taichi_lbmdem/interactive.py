"""``--gui``: run a scene in a window, with pause, single steps, pressure control and screenshots.

Keys: space pauses or resumes; n advances one batch while paused; up / down raise or lower the
pressure drop by 10 % (scenes driven by one); p saves a screenshot (PNG) in the run directory;
escape (or closing the window) stops. A left click adds a mobile disc at rest under the cursor,
a copy of the scene's first mobile disc (up to SPARE_DISCS of them; refused, with a message, on
a solid or too close to a disc or wall). The frames are drawn by the same renderer as the MP4
(its NumPy back end: the window is the only GGUI window of the process) and shown through
GGUI's canvas, so a display with Vulkan is needed (under Xvfb, the software driver serves).

The run directory is a batch run's (runner.py): params.json, timeseries.csv (a row after the
batch that reaches each multiple of ``output_every``, and one at the end) and summary.json,
ending in ``ok``, ``diverged``, ``interrupted`` or ``failed``; besides them only the screenshots,
no frames or particle files (discs added with the mouse change the particle count). A scene
diagnostic that fails on the window's simulation (written for the scene's discs, it meets the
spare slots' longer arrays) is ``nan`` in the rows, named once in a warning.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .guards import check_state
from .output import RunDirectory
from .render import destroy_window
from .runner import _Loop, runtime_sync
from .scene import Scene
from .simulation import Simulation

log = logging.getLogger(__name__)

KEYS_HELP = ("space: pause/resume, n: step, up/down: pressure drop +-10 %, p: screenshot, left click: add a disc, "
             "esc: quit")
#: Spare particle slots the window allocates for discs added with the mouse.
SPARE_DISCS = 32


class InteractiveRun(_Loop):
    """A scene advanced ``batch`` steps per frame in a GGUI window, up to ``max_steps``, writing
    the run directory ``out`` (see the module docstring; the CLI prepares it with prepare_out).
    provenance and command: as for runner.run."""

    def __init__(self, scene: Scene, out: str, batch: int, max_steps: int, provenance: dict | None = None,
                 command: list[str] | str = ""):
        import taichi as ti

        from .render import FrameRenderer

        self.ti = ti
        sim = Simulation(scene, spare_discs=SPARE_DISCS)
        self.batch = max(1, int(batch))
        model = sim.model
        self.renderer = FrameRenderer(sim.nx, sim.ny, field=scene.frame_field, crop=scene.frame_crop,
                                      title=scene.name, backend="fallback",
                                      periodic=(model.periodic_x, model.periodic_y))
        self.solid = model.static_types != 0
        height, width = self.renderer.frame_shape[:2]
        self.frame_size = (width, height)
        try:
            self.window = ti.ui.Window(f"taichi_lbmdem: {scene.name}", (width, height), vsync=False)
        except Exception as exc:  # noqa: BLE001 (GGUI raises plain RuntimeErrors without a display or Vulkan)
            sim.close()
            raise ConfigError(f"--gui needs a display with Vulkan ({exc}); run without --gui") from None
        try:
            rundir = RunDirectory(out, [name for name, _ in scene.diagnostics])
        except BaseException:
            destroy_window(self.window)
            sim.close()
            raise
        super().__init__(scene, sim, rundir, int(max_steps), time.perf_counter(), quiet=True, vtk_every=0,
                         provenance=provenance, command=command)
        self.out = rundir.path
        self.canvas = self.window.get_canvas()
        self.image = ti.Vector.field(3, ti.f32, shape=(width, height))
        self.paused = False
        self.compiled = False
        self.unavailable: dict[str, str] = {}  # diagnostics that failed here: name -> the error
        self.screenshots: list[Path] = []

    def frame(self) -> np.ndarray:
        sim = self.sim
        particles = None if sim.particles is None else sim.particles.snapshot()
        return self.renderer.render(sim.velocity(), self.solid, particles, sim.step_count,
                                    sim.step_count * self.scene.time_step)

    def handle(self, key: str) -> None:
        ui = self.ti.ui
        if key == ui.SPACE:
            self.paused = not self.paused
            log.info("%s at step %d", "paused" if self.paused else "resumed", self.sim.step_count)
        elif key == "n" and self.paused:
            self.advance(self.batch)
            log.info("stepped to step %d", self.sim.step_count)
        elif key in (ui.UP, ui.DOWN):
            factor = 1.1 if key == ui.UP else 1 / 1.1
            model, state = self.sim.model, self.sim.state
            if model.with_pressure_jump:
                model.set_pressure_drop(state, model.pressure_drop(state) * factor)
                log.info("pressure drop %.4g", model.pressure_drop(state))
        elif key == "p":
            self.save_screenshot()
        elif key == ui.ESCAPE:
            self.window.running = False
        elif key == ui.LMB:
            self.add_disc_at_cursor()

    def add_disc_at_cursor(self) -> None:
        """A disc under the mouse: GGUI gives the cursor in [0, 1]^2 of the window, y up."""
        u, v = self.window.get_cursor_pos()
        width, height = self.frame_size
        x, y = self.renderer.lattice_point(u * width, (1.0 - v) * height)
        try:
            i = self.sim.add_disc(x, y)
        except ConfigError as exc:
            log.info("no disc added: %s", exc)
        else:
            log.info("added disc %d at (%.1f, %.1f)", i, x, y)

    def save_screenshot(self) -> Path:
        from .render import write_png

        path = self.out / f"screenshot_{self.sim.step_count:07d}.png"
        write_png(path, self.frame())
        self.screenshots.append(path)
        log.info("screenshot %s", path)
        return path

    def run(self, params: dict | None = None) -> dict:
        """The window loop (runner._Loop.run: the same guards, rows and summaries, and the same
        ways out); returns the summary. params: what params.json records (default the scene's)."""
        try:
            return super().run(self.scene.params if params is None else params)
        finally:
            destroy_window(self.window)
            self.sim.close()

    def open_outputs(self, resume_step: int | None = None, vmax: float | None = None) -> None:
        """No frames, particle or ParaView files (see the module docstring)."""

    def steps(self) -> None:
        """Batches until the window closes or max_steps is reached; then a last row and a
        screenshot (a diverged state raises before: its fields are not finite)."""
        log.info(KEYS_HELP)
        while self.window.running and self.sim.step_count < self.total:
            for event in self.window.get_events(self.ti.ui.PRESS):
                self.handle(event.key)
            if not self.paused:
                self.advance(min(self.batch, self.total - self.sim.step_count))
            rgb = self.frame()
            # GGUI images are indexed (x, y) with y up; the frame is (row, column) with row 0 on top
            self.image.from_numpy(np.ascontiguousarray(rgb[::-1].transpose(1, 0, 2)).astype(np.float32) / 255.0)
            self.canvas.set_image(self.image)
            self.window.show()
        if self.rundir.last_row_step != self.sim.step_count:
            self.record()
        self.save_screenshot()

    def record(self) -> None:
        failed = len(self.unavailable)
        super().record()
        if len(self.unavailable) > failed:
            new = list(self.unavailable)[failed:]
            log.warning("diagnostics %s are nan in the window's rows (%s: %s)", ", ".join(new), new[0],
                        self.unavailable[new[0]])

    def diagnostic(self, name: str, fn) -> float:
        """The scene's diagnostic, or nan where it fails on the window's simulation (see the
        module docstring)."""
        if name in self.unavailable:
            return float("nan")
        try:
            return super().diagnostic(name, fn)
        except Exception as exc:  # noqa: BLE001 (named in a warning, the column is nan)
            self.unavailable[name] = f"{type(exc).__name__}: {exc}"
            return float("nan")

    def advance(self, steps: int) -> None:
        """``steps`` steps, then the batch runs' guards (guards.check_state) and, once the step
        count has passed a multiple of ``output_every`` since the last row, a row and a summary."""
        t0 = time.perf_counter()
        self.sim.advance(steps)
        runtime_sync()
        if self.compiled:  # the first batch compiles the kernels: kept out of mlups, as in batch runs
            self.loop_seconds += time.perf_counter() - t0
            self.timed_steps += steps
        self.compiled = True
        check_state(self.sim, self.scene.max_mach, self.driving)
        every, last = self.scene.output_every, self.rundir.last_row_step
        if last is None or self.sim.step_count // every > last // every:
            self.record()
            self.write_summary("running")
