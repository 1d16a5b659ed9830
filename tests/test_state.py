"""The model/state split: what a step changes lives in the states, and a state copies between
Simulations of one scene.

- FluidModel and DiscProperties are static: stepping a scene whose mobile fines move across
  nodes, driven by a periodic pressure drop past fixed grains, leaves every field and number they
  hold bit for bit as built. Everything a step writes is in the FluidState, the DiscState, or the per-step scratch
  of the coupling and the DEM (which a step rebuilds before it reads it).
- A state captured from one Simulation and restored into a fresh one of the same scene
  (checkpoint.capture / restore) makes the two step on bit for bit: nothing a step reads was
  left behind in the objects the split calls static.
"""

from pathlib import Path

import numpy as np
import pytest
from taichi.lang.field import Field

from taichi_lbmdem import checkpoint
from taichi_lbmdem.loader import build_scene
from taichi_lbmdem.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
#: A small porous channel: fines cross the periodic pressure face and touch the fixed grains.
POROUS = (str(ROOT / "scenes" / "porous.py"), ["fines=6", "output_every=20"])


def static_items(obj, skip: tuple = ()) -> dict:
    """Every field (as an array), NumPy array and number reachable from obj (checkpoint's walk),
    but those under the attributes ``skip``."""
    out: dict = {}
    checkpoint._walk(obj, "root", set(), out)
    return {path: (item.to_numpy() if isinstance(item, Field) else np.array(item, copy=True))
            for path, item in out.items() if not path.startswith(tuple(f"root.{name}." for name in skip))}


def assert_same_items(before: dict, after: dict) -> None:
    assert before.keys() == after.keys()
    changed = [path for path in before if not np.array_equal(before[path], after[path])]
    assert not changed, f"a step changed static data: {changed[:5]}"


@pytest.fixture(scope="module")
def porous_scene():
    scene, _ = build_scene(*POROUS)
    return scene


def test_model_and_disc_properties_do_not_change(porous_scene):
    with Simulation(porous_scene) as sim:
        # the model reads the discs (its ``solids``/``discs`` are the ParticleSystem, whose state moves)
        discs = ("solids", "discs")
        model, props = static_items(sim.model, discs), static_items(sim.particles.props)
        start = sim.particles.snapshot()
        sim.advance(300)
        moved = sim.particles.snapshot()
        mobile = ~start["fixed"]
        assert np.abs(moved["x"] - start["x"])[mobile].max() > 0.05  # the fines moved through nodes
        assert len(model) > 20 and len(props) > 5
        assert_same_items(model, static_items(sim.model, discs))
        assert_same_items(props, static_items(sim.particles.props))


def test_a_state_copies_between_simulations(porous_scene):
    with Simulation(porous_scene) as first, Simulation(porous_scene) as second:
        first.advance(150)
        arrays, numbers = checkpoint.capture(first)
        checkpoint.restore(second, arrays, numbers)
        assert second.step_count == first.step_count == 150
        first.advance(150)
        second.advance(150)
        assert np.array_equal(first.state.deviations(), second.state.deviations())
        a, b = first.particles.snapshot(), second.particles.snapshot()
        assert all(np.array_equal(a[key], b[key]) for key in a)
        assert np.array_equal(first.state.node_type.to_numpy(), second.state.node_type.to_numpy())
