"""The model/state split: what a step changes lives in the states, and a state copies between
Simulations of one scene.

- FluidModel and DiscProperties are static: stepping a scene whose mobile fines move across
  nodes, driven by a periodic pressure drop past fixed grains, leaves every field and number they
  hold bit for bit as built. Everything a step writes is in the FluidState, the DiscState, or the per-step scratch
  of the coupling and the DEM (which a step rebuilds before it reads it).
- A state captured from one Simulation and restored into a fresh one of the same scene
  (checkpoint.capture / restore) makes the two step on bit for bit: nothing a step reads was
  left behind in the objects the split calls static.
- A closed Simulation's objects, taken over by a new one of the same static configuration
  (Simulation, "Reuse"), start from the new scene's initial state exactly as a new build does.
"""

from pathlib import Path

import numpy as np
import pytest
from taichi.lang.field import Field

from taichi_lbmdem import checkpoint, simulation
from taichi_lbmdem.errors import ConfigError
from taichi_lbmdem.loader import build_scene
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation, static_key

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


@pytest.mark.slow  # the default suite checks the same through reuse and --resume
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


def test_static_key_ignores_the_initial_state_only():
    """Another seed moves the fines (state): same key. Another viscosity, grain size or number of
    fines changes the static objects: another key."""
    key = static_key(build_scene(POROUS[0], POROUS[1] + ["seed=11"])[0])
    assert static_key(build_scene(POROUS[0], POROUS[1] + ["seed=12"])[0]) == key
    for change in ("tau=0.9", "grain_diameter=14", "fines=5"):
        assert static_key(build_scene(POROUS[0], POROUS[1] + ["seed=11", change])[0]) != key, change


def test_a_reused_simulation_starts_as_a_new_one(porous_scene):
    """A Simulation that ran 100 steps (fines moved, nodes covered and uncovered) and was closed
    is taken over by one of another seed; 200 steps later it equals a new build of that seed bit
    for bit: populations, node types, discs and their contact history."""
    other, _ = build_scene(POROUS[0], POROUS[1] + ["seed=7"])
    used = Simulation(porous_scene)
    used.advance(100)
    used.close()
    with Simulation(other) as reused:
        assert reused.model is used.model and reused.state is used.state
        simulation.release_pool()
        with Simulation(other) as fresh:
            assert fresh.model is not used.model
            for sim in (reused, fresh):
                assert sim.step_count == 0
                sim.advance(200)
            assert np.array_equal(reused.state.deviations(), fresh.state.deviations())
            assert np.array_equal(reused.state.node_type.to_numpy(), fresh.state.node_type.to_numpy())
            a, b = reused.particles.snapshot(), fresh.particles.snapshot()
            assert all(np.array_equal(a[key], b[key]) for key in a)
            for name in ("partner", "history", "n_contacts"):
                assert np.array_equal(getattr(reused.particles.state, name).to_numpy(),
                                      getattr(fresh.particles.state, name).to_numpy()), name


def test_reuse_checks_the_new_discs_as_a_build_does():
    """Overlapping discs are refused on reuse as on a new build (one line), and the objects that
    were to be reused are freed, not handed to the next Simulation."""
    def box(x2: float) -> Scene:
        scene = Scene("box", 32, 24, 0.8, walls={face: Wall() for face in Face})
        scene.add_particles([10.0, x2], [12.0, 12.0], 6.0, 2.0)
        return scene

    Simulation(box(20.0)).close()
    assert static_key(box(20.0)) == static_key(box(13.0))
    with pytest.raises(ConfigError, match="overlap"):
        Simulation(box(13.0))
    assert not any(entry[0] == static_key(box(20.0)) for entry in simulation._pool)
