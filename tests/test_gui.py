"""--gui under a virtual display (Xvfb), driven by key presses and clicks from xdotool.

Skipped where Xvfb, xdotool or Vulkan are missing (.ci/run installs them on Debian)."""

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)")


def wait_for_window(env, name: str, timeout: float) -> str:
    end = time.time() + timeout
    while time.time() < end:
        found = subprocess.run(["xdotool", "search", "--name", name], env=env, capture_output=True, text=True)
        if found.stdout.strip():
            return found.stdout.split()[0]
        time.sleep(0.5)
    return ""


def drive_gui(tmp_path, scene: str, settings: list[str], actions: list[list[str]]) -> tuple[int, str, Path]:
    """Run ``--gui`` on a scene under Xvfb, send xdotool commands (each with ``{window}`` for the
    window id) about a second apart, and return (exit code, stderr, run directory)."""
    display = f":{90 + os.getpid() % 100}"
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x1024x24"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    env = {**os.environ, "DISPLAY": display}
    out = tmp_path / "gui"
    try:
        time.sleep(1.0)
        app = subprocess.Popen([sys.executable, "-m", "taichi_lbmdem", str(ROOT / "scenes" / scene), "--gui",
                                "--steps", "10000000", "--out", str(out),
                                *[arg for setting in settings for arg in ("--set", setting)]],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        window = wait_for_window(env, "taichi_lbmdem", 120)
        if not window:
            app.kill()
            _, err = app.communicate()
            if "Vulkan" in err:
                pytest.skip("no Vulkan for the GGUI window: " + err.strip().splitlines()[-1])
            pytest.fail("no window appeared: " + err)
        subprocess.run(["xdotool", "windowfocus", window], env=env, check=False)
        for action in actions:
            time.sleep(1.2)  # a frame under load can take most of a second
            subprocess.run(["xdotool", *[a.format(window=window) for a in action]], env=env, check=True)
        _, err = app.communicate(timeout=60)
    finally:
        xvfb.terminate()
    return app.returncode, err, out


def test_gui_keys_pause_step_pressure_screenshot_quit(tmp_path):
    keys = [["key", k] for k in ("space", "n", "p", "Up", "space", "p", "Escape")]
    code, err, out = drive_gui(tmp_path, "poiseuille.py", ["output_every=10"], keys)
    assert code == 0, err
    assert "pressure drop 0.00011" in err  # Up raised the default dp = 1e-4 by 10 %
    shots = sorted(out.glob("screenshot_*.png"))
    assert len(shots) == 3  # two from the p key, one at exit
    assert shots[0].stat().st_size > 1000


def test_gui_click_adds_a_disc_where_clicked(tmp_path):
    """A left click adds a disc at the lattice point under the cursor (within half a node, the
    pixel -> lattice mapping of the renderer); a click on a disc is refused with a message."""
    from taichi_lbmdem.render import FrameRenderer

    renderer = FrameRenderer(41, 41, field="vy", title="sediment", backend="fallback")  # the scene's layout
    left, top = renderer.panel_origin
    p = renderer.pixels_per_node

    def pixel(x: float, y: float) -> list[str]:  # lattice point -> window pixel
        return [str(round(left + (x + 0.5) * p)), str(round(top + renderer.layout.panel_height - (y + 0.5) * p))]

    settings = ["nx=41", "ny=41", "rows=1", "columns=3", "output_every=10"]
    actions = [["key", "space"],
               ["mousemove", "--window", "{window}", *pixel(20.0, 10.0)], ["click", "1"],
               ["mousemove", "--window", "{window}", *pixel(20.0, 10.0)], ["click", "1"],
               ["key", "Escape"]]
    code, err, _ = drive_gui(tmp_path, "sediment.py", settings, actions)
    assert code == 0, err
    added = re.findall(r"added disc (\d+) at \(([-\d.]+), ([-\d.]+)\)", err)
    assert len(added) == 1, err
    index, x, y = int(added[0][0]), float(added[0][1]), float(added[0][2])
    assert index == 3 and abs(x - 20.0) <= 0.5 and abs(y - 10.0) <= 0.5
    assert "no disc added" in err and "overlap" in err  # the second click lands on the new disc


def test_gui_stops_a_diverging_run_with_the_guard_message(tmp_path):
    """The window runs the batch runs' guards after every batch: an over-driven channel (a
    pressure drop far beyond the Mach limit) closes the window with exit status 3 and the guard's
    message, without a screenshot of a non-finite state."""
    code, err, out = drive_gui(tmp_path, "poiseuille.py", ["output_every=10", "dp=0.5", "drive=force"], [])
    assert code == 3, err
    assert "diverged at step" in err and ("Mach" in err or "density" in err or "NaN" in err), err
    assert not list(out.glob("screenshot_*.png"))
