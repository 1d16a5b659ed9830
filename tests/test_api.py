"""The Python API (``import taichi_lbmdem as tl``): init's once-per-process rule, a scene loaded
with overrides, stepped, read, rendered and run into a run directory with its provenance."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import taichi_lbmdem as tl
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.runtime import worker_env

from .conftest import FP

ROOT = Path(__file__).resolve().parents[1]
POISEUILLE = str(ROOT / "scenes" / "poiseuille.py")

BEFORE_INIT = textwrap.dedent(f"""
    import taichi_lbmdem as tl
    from taichi_lbmdem import runtime
    from taichi_lbmdem.errors import ConfigError
    scene = tl.load_scene({POISEUILLE!r}, nx=16, ny=9)
    with tl.Simulation(scene) as sim:  # before tl.init: the defaults, with a warning
        sim.advance(2)
    assert runtime.precision() == 32
    tl.init(fp=32)  # the same settings: nothing happens
    tl.init(arch="cpu", fp=32)
    try:
        tl.init(fp=64)
    except ConfigError as exc:
        print("refused:", exc)
""")


def test_init_is_once_per_process():
    """A Simulation before tl.init initialises cpu/fp32 and logs one warning naming tl.init; then
    tl.init with those settings is a no-op and with fp=64 a one-line error (a fresh process: the
    suite's is initialised already)."""
    proc = subprocess.run([sys.executable, "-c", BEFORE_INIT], capture_output=True, text=True, timeout=300,
                          env=worker_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    warnings = [line for line in proc.stderr.splitlines() if "not initialised" in line]
    assert len(warnings) == 1 and "taichi_lbmdem.init(" in warnings[0], proc.stderr
    refused = [line for line in proc.stdout.splitlines() if line.startswith("refused:")]
    assert len(refused) == 1 and "fp=32 (asked 64)" in refused[0] and "new process" in refused[0], proc.stdout


def test_load_scene_checks_overrides_as_set_does():
    scene = tl.load_scene(POISEUILLE, nx=40, tau="0.9", drive="force")
    assert (scene.fluid.nx, scene.params["nx"], scene.params["tau"], scene.params["drive"]) == (40, 40, 0.9, "force")
    with pytest.raises(ConfigError, match="bogus: unknown scene parameter; valid keys: nx"):
        tl.load_scene(POISEUILLE, bogus=1)
    with pytest.raises(ConfigError, match="nx=abc: not a valid int"):
        tl.load_scene(POISEUILLE, nx="abc")


def test_scaled_steps_differ_from_the_params_value():
    """params.json's steps: a scaled scene's Params keep the s = 1 count, its scene the count at
    its scale (x s^2), which a run without --steps takes."""
    scene = tl.load_scene(ROOT / "scenes" / "sediment.py", scale=1.2)
    assert scene.params["steps"] == 70000 and scene.steps == 100800


def test_api_end_to_end(tmp_path):
    """Load, step, read, snapshot, render, close; then tl.run of the file into a run directory
    whose params.json records the call and the provenance, and whose steps are the run's."""
    scene = tl.load_scene(POISEUILLE, nx=24, ny=13)
    with tl.Simulation(scene) as sim:
        sim.advance(20)
        snap = sim.snapshot()
        assert snap["step"] == 20 and snap["velocity"].shape == (24, 13, 2) and snap["density"].shape == (24, 13)
        assert np.array_equal(snap["velocity"], sim.velocity()) and sim.pressure().shape == (24, 13)
        assert abs(sim.mass() - snap["density"][snap["fluid_mask"]].sum()) < 1e-6 * sim.mass()
        image = sim.render(field="speed")
        assert image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert sim.closed
    with pytest.raises(RuntimeError, match="closed"):
        sim.velocity()

    out = tmp_path / "run"
    summary = tl.run(POISEUILLE, out=out, steps=60, overrides={"nx": 24, "ny": 13, "output_every": 20})
    assert summary["status"] == "ok" and summary["steps"] == 60 and summary["fp"] == FP
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"
    params = json.loads((out / "params.json").read_text())
    assert (params["steps"], params["scene_steps"], params["params"]["steps"]) == (60, 20000, 20000)
    record = params["provenance"]
    for key in ("command", "package_version", "taichi_version", "platform", "python", "cpu_count",
                "scene_file", "scene_sha256", "overrides"):
        assert key in record, key
    assert record["package_version"] == tl.__version__ and record["overrides"] == ["nx=24", "ny=13", "output_every=20"]
    assert record["command"].startswith("taichi_lbmdem.run(") and "steps=60" in record["command"]
    if (ROOT / ".git").exists():
        assert len(record["git_commit"]) == 40 and isinstance(record["git_dirty"], bool)


def test_cli_params_json_records_the_command_line(tmp_path, capsys):
    """The command line's params.json: sys.argv, and without --steps the scene's own count."""
    from taichi_lbmdem.cli import main

    out = tmp_path / "run"
    assert main([POISEUILLE, "--fp", str(FP), "--quiet", "--out", str(out), "--set", "nx=24", "--set", "ny=13",
                 "--set", "steps=40", "--set", "output_every=20"]) == 0
    params = json.loads((out / "params.json").read_text())
    assert params["steps"] == params["scene_steps"] == params["params"]["steps"] == 40
    assert isinstance(params["provenance"]["command"], list) and params["provenance"]["overrides"][0] == "nx=24"


def test_run_of_a_scene_refuses_overrides(tmp_path):
    with pytest.raises(ConfigError, match="overrides apply to a scene file"):
        tl.run(tl.load_scene(POISEUILLE), out=tmp_path / "r", overrides={"nx": 20})
    assert not (tmp_path / "r").exists()


def test_memoised_kernel_sources_are_inspects_own_lines():
    """runtime._memoise_kernel_sources reads a function's source lines once: the memo returns
    what Taichi's own reader returns (for a ti.func of this test and a method of the package),
    a caller changing the returned list does not change the memo, and two instances of a kernel
    compiled through it compute what they should."""
    import taichi as ti
    from taichi.lang import kernel_impl

    from taichi_lbmdem import fluid

    lines, where = kernel_impl.getsourcelines, kernel_impl.getsourcefile
    assert getattr(lines, "memoised", False) and getattr(where, "memoised", False)

    def halve(v):
        return 0.5 * v

    for func in (halve, fluid.FluidModel.make_state):
        for _ in range(2):
            assert lines(func) == lines.original(func) and where(func) == where.original(func)
        lines(func)[0].append("# changed by a caller")
        assert lines(func) == lines.original(func)

    @ti.kernel
    def fill(f: ti.template()):
        for i in f:
            f[i] = ti.func(halve)(float(i))

    first, second = ti.field(float, shape=3), ti.field(float, shape=4)
    fill(first)
    fill(second)
    assert first.to_numpy().tolist() == [0.0, 0.5, 1.0] and second.to_numpy().tolist() == [0.0, 0.5, 1.0, 1.5]


def test_memoised_source_positions_are_taichis_own_text():
    """runtime._memoise_source_positions keeps Taichi's formatted source position per place in the
    source: every text it returns while a kernel compiles is the one Taichi's own formatter
    gives for that node, a second instance of the kernel reads them from the memo, and a compile
    error still names the file, the line and the caret."""
    import taichi as ti
    from taichi.lang.ast import ast_transformer_utils

    context = ast_transformer_utils.ASTTransformerContext
    memoised = context.get_pos_info
    assert getattr(memoised, "memoised", False)
    original = memoised.original
    checked = []

    def checking(self, node):
        text = memoised(self, node)
        assert text == original(self, node)
        checked.append(text)
        return text

    field = ti.field(float, shape=4)

    @ti.func
    def twice(v):
        return 2.0 * v + ti.sqrt(v * v)

    @ti.kernel
    def fill(f: ti.template()):
        for i in f:
            f[i] = twice(twice(float(i)))

    context.get_pos_info = checking
    try:
        fill(field)
        fill(ti.field(float, shape=5))  # another instance: the same places again
    finally:
        context.get_pos_info = memoised
    assert field.to_numpy().tolist() == [0.0, 9.0, 18.0, 27.0]  # twice(v) = 3 v for v >= 0
    assert len(checked) > 20 and any("twice(twice(float(i)))" in t for t in checked)

    @ti.kernel
    def broken(f: ti.template()):
        for i in f:
            f[i] = undefined_name  # noqa: F821

    with pytest.raises(ti.TaichiCompilationError) as err:
        broken(field)
    message = str(err.value)
    assert "test_api.py" in message and "undefined_name" in message and "^" in message
