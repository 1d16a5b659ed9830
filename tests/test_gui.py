"""--gui under a virtual display (Xvfb), driven by key presses and clicks from xdotool.

Each action waits for what it causes (a line on the window's stderr, a file), with a timeout,
never for a fixed time; Xvfb picks a free display itself (-displayfd). Skipped where Xvfb,
xdotool or Vulkan are missing (.ci/run installs them on Debian)."""

import json
import os
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from taichi_lbmdem.output import read_timeseries
from taichi_lbmdem.runtime import worker_env

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)")
TIMEOUT = 120.0  # a frame of a cold, loaded machine can take seconds; the first one compiles


class Display:
    """An Xvfb server on a display number it chose free itself."""

    def __init__(self):
        read, write = os.pipe()
        self.server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x1024x24",
                                        "-nolisten", "tcp"], pass_fds=(write,), stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL)
        os.close(write)
        with os.fdopen(read) as fh:
            number = fh.readline().strip()  # written once the server accepts clients
        if not number:
            self.close()
            pytest.skip("Xvfb did not start")
        self.name = f":{number}"

    def close(self) -> None:
        self.server.terminate()
        self.server.wait(timeout=30)


class GuiRun:
    """``python -m taichi_lbmdem SCENE --gui`` on a display, its stderr read line by line."""

    def __init__(self, display: Display, tmp_path: Path, scene: str, settings: list[str]):
        self.env = {**worker_env(), "DISPLAY": display.name}
        self.out = tmp_path / "gui"
        self.cwd = tmp_path / "cwd"  # ImGui's imgui.ini must not land in the working directory
        self.cwd.mkdir()
        self.proc = subprocess.Popen([sys.executable, "-m", "taichi_lbmdem", str(ROOT / "scenes" / scene), "--gui",
                                      "--steps", "10000000", "--out", str(self.out),
                                      *[arg for setting in settings for arg in ("--set", setting)]],
                                     env=self.env, cwd=self.cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        self._queue: queue.Queue = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self._queue.put(line.rstrip("\n"))
        self._queue.put(None)

    def wait_line(self, pattern: str) -> re.Match:
        """The next stderr line matching ``pattern``."""
        end = time.monotonic() + TIMEOUT
        while time.monotonic() < end:
            try:
                line = self._queue.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                pytest.fail(f"the window closed before {pattern!r}:\n" + "\n".join(self.lines[-20:]))
            self.lines.append(line)
            if "Vulkan" in line and "error" in line.lower():
                self.proc.kill()
                pytest.skip("no Vulkan for the GGUI window: " + line)
            found = re.search(pattern, line)
            if found:
                return found
        self.proc.kill()
        pytest.fail(f"timed out waiting for {pattern!r}:\n" + "\n".join(self.lines[-20:]))

    def window(self) -> str:
        self.wait_line("space: pause/resume")  # printed when the window is open
        found = subprocess.run(["xdotool", "search", "--sync", "--name", "taichi_lbmdem"], env=self.env,
                               capture_output=True, text=True, timeout=TIMEOUT)
        window = found.stdout.split()[0]
        subprocess.run(["xdotool", "windowfocus", "--sync", window], env=self.env, check=False, timeout=TIMEOUT)
        return window

    def xdotool(self, *args: str) -> None:
        subprocess.run(["xdotool", *args], env=self.env, check=True, timeout=TIMEOUT)

    def finish(self) -> int:
        code = self.proc.wait(timeout=TIMEOUT)
        while (line := self._queue.get(timeout=TIMEOUT)) is not None:
            self.lines.append(line)
        assert not (self.cwd / "imgui.ini").exists()
        return code


@pytest.fixture
def display():
    server = Display()
    yield server
    server.close()


def test_gui_keys_pause_step_pressure_screenshot_quit(tmp_path, display):
    gui = GuiRun(display, tmp_path, "poiseuille.py", ["output_every=10"])
    gui.window()
    gui.xdotool("key", "space")
    paused = int(gui.wait_line(r"paused at step (\d+)").group(1))
    gui.xdotool("key", "n")
    assert int(gui.wait_line(r"stepped to step (\d+)").group(1)) == paused + 10
    gui.xdotool("key", "p")
    gui.wait_line(r"screenshot .*screenshot_.*\.png")
    gui.xdotool("key", "Up")
    gui.wait_line(r"pressure drop 0\.00011")  # Up raised the default dp = 1e-4 by 10 %
    gui.xdotool("key", "space")
    gui.wait_line("resumed at step")
    gui.xdotool("key", "p")
    gui.wait_line(r"screenshot .*screenshot_.*\.png")
    gui.xdotool("key", "Escape")
    assert gui.finish() == 0, "\n".join(gui.lines)
    shots = sorted(gui.out.glob("screenshot_*.png"))
    assert len(shots) == 3  # two from the p key, one at exit
    assert shots[0].stat().st_size > 1000
    # the run directory of a batch run (it used to hold the screenshots only)
    summary = assert_run_directory(gui.out, "ok", "poiseuille")
    rows = read_timeseries(gui.out / "timeseries.csv")
    assert rows and min(rows) == 0 and max(rows) == summary["steps"] > paused
    assert all(b - a >= 10 for a, b in zip(sorted(rows), sorted(rows)[1:]))  # output_every=10: at most one a batch


@pytest.mark.slow
def test_gui_click_adds_a_disc_where_clicked(tmp_path, display):
    """A left click adds a disc at the lattice point under the cursor (within half a node, the
    pixel -> lattice mapping of the renderer); a click on a disc is refused with a message."""
    from taichi_lbmdem.render import FrameRenderer

    renderer = FrameRenderer(41, 41, field="vy", title="sediment", backend="fallback")  # the scene's layout
    left, top = renderer.panel_origin
    p = renderer.pixels_per_node

    def pixel(x: float, y: float) -> list[str]:  # lattice point -> window pixel
        return [str(round(left + (x + 0.5) * p)), str(round(top + renderer.layout.panel_height - (y + 0.5) * p))]

    gui = GuiRun(display, tmp_path, "sediment.py", ["nx=41", "ny=41", "rows=1", "columns=3", "output_every=10"])
    window = gui.window()
    gui.xdotool("key", "space")
    gui.wait_line("paused at step")
    gui.xdotool("mousemove", "--window", window, *pixel(20.0, 10.0))
    gui.xdotool("click", "1")
    added = gui.wait_line(r"added disc (\d+) at \(([-\d.]+), ([-\d.]+)\)")
    index, x, y = int(added.group(1)), float(added.group(2)), float(added.group(3))
    assert index == 3 and abs(x - 20.0) <= 0.5 and abs(y - 10.0) <= 0.5
    gui.xdotool("mousemove", "--window", window, *pixel(20.0, 10.0))
    gui.xdotool("click", "1")
    assert "overlap" in gui.wait_line("no disc added").string  # the second click lands on the new disc
    gui.xdotool("key", "Escape")
    assert gui.finish() == 0, "\n".join(gui.lines)
    assert len(re.findall("added disc", "\n".join(gui.lines))) == 1
    # the scene's diagnostics read the discs' fields, which the spare slots make longer than its
    # own arrays: nan columns, named once, and the run still ends ok
    assert_run_directory(gui.out, "ok", "sediment")
    warnings = [line for line in gui.lines if "nan in the window's rows" in line]
    assert len(warnings) == 1 and "bed_height" in warnings[0], warnings


def test_gui_stops_a_diverging_run_with_the_guard_message(tmp_path, display):
    """The window runs the batch runs' guards after every batch: an over-driven channel (a
    pressure drop far beyond the Mach limit) closes the window with exit status 3 and the guard's
    message, without a screenshot of a non-finite state."""
    gui = GuiRun(display, tmp_path, "poiseuille.py", ["output_every=10", "dp=0.5", "drive=force"])
    gui.wait_line("diverged at step")
    assert gui.finish() == 3, "\n".join(gui.lines)
    err = "\n".join(gui.lines)
    assert "Mach" in err or "density" in err or "NaN" in err, err
    assert not list(gui.out.glob("screenshot_*.png"))
    summary = assert_run_directory(gui.out, "diverged", "poiseuille")
    assert summary["message"].startswith("diverged at step")


def assert_run_directory(out: Path, status: str, scene: str) -> dict:
    """params.json, timeseries.csv and summary.json as a batch run writes them, the summary ended
    in ``status``; returns the summary."""
    params = json.loads((out / "params.json").read_text())
    assert params["scene"] == scene and params["params"]["output_every"] == 10
    assert "--gui" in params["provenance"]["command"]
    assert read_timeseries(out / "timeseries.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == status and summary["scene"] == scene
    assert not (out / "running.pid").exists()
    return summary
