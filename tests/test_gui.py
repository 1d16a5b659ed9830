"""--gui under a virtual display (Xvfb), driven by key presses from xdotool.

Skipped where Xvfb, xdotool or Vulkan are missing (.ci/run installs them on Debian)."""

import os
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


def test_gui_keys_pause_step_pressure_screenshot_quit(tmp_path):
    display = f":{90 + os.getpid() % 100}"
    xvfb = subprocess.Popen(["Xvfb", display, "-screen", "0", "1280x1024x24"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    env = {**os.environ, "DISPLAY": display}
    out = tmp_path / "gui"
    try:
        time.sleep(1.0)
        app = subprocess.Popen([sys.executable, "-m", "taichi_lbmdem", str(ROOT / "scenes" / "poiseuille.py"), "--gui",
                                "--steps", "10000000", "--out", str(out), "--set", "output_every=10"],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        window = wait_for_window(env, "taichi_lbmdem", 120)
        if not window:
            app.kill()
            _, err = app.communicate()
            if "Vulkan" in err:
                pytest.skip("no Vulkan for the GGUI window: " + err.strip().splitlines()[-1])
            pytest.fail("no window appeared: " + err)
        subprocess.run(["xdotool", "windowfocus", window], env=env, check=False)
        for key in ["space", "n", "p", "Up", "space", "p", "Escape"]:
            time.sleep(1.2)  # a frame under load can take most of a second
            subprocess.run(["xdotool", "key", key], env=env, check=True)
        _, err = app.communicate(timeout=60)
    finally:
        xvfb.terminate()
    assert app.returncode == 0, err
    assert "pressure drop 0.00011" in err  # Up raised the default dp = 1e-4 by 10 %
    shots = sorted(out.glob("screenshot_*.png"))
    assert len(shots) == 3  # two from the p key, one at exit
    assert shots[0].stat().st_size > 1000
