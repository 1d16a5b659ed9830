"""A Simulation frees its Taichi fields when closed or collected (snode_trees.py).

Taichi keeps every field until ti.reset() and has 512 SNode-tree slots per process: before
Simulation.close() the 86th fluid-only Simulation of a loop segfaulted, and each one kept its
fields' memory. These tests build, step and close Simulations in one process and watch the tree
slots and the resident memory.
"""

import gc
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from taichi_lbmdem import simulation, snode_trees
from taichi_lbmdem.runtime import worker_env
from taichi_lbmdem.scene import Face, Scene, Wall
from taichi_lbmdem.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


def channel(nx: int = 16, ny: int = 9) -> Scene:
    return Scene("channel", nx, ny, 0.8, walls={Face.BOTTOM: Wall(), Face.TOP: Wall()}, pressure_drop=1e-4)


def resident_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def test_close_and_collection_free_the_tree_slots():
    """A closed Simulation refuses further use; its tree ids are handed out again, and so are a
    garbage-collected one's, when the next Simulation is built (__del__ may run inside any
    Taichi call, where freeing is not safe)."""
    with Simulation(channel()) as sim:
        sim.advance(2)
        assert sim.mass() > 0
    assert sim.closed
    slots = snode_trees.tree_count()
    other = Simulation(channel())
    other.advance(1)
    other.close()
    other.close()  # idempotent
    Simulation(channel()).advance(1)  # dropped at once, collected
    gc.collect()
    Simulation(channel()).close()
    assert snode_trees.tree_count() == slots
    with pytest.raises(RuntimeError, match="closed"):
        sim.advance(1)
    with pytest.raises(RuntimeError, match="closed"):
        sim.velocity()


def test_fields_memory_is_returned():
    """1024^2 channel: populations and moments take ~100-200 MB per Simulation. Closed, the next
    Simulation of the configuration takes its fields over: three more in a row grow the process
    by less than 50 MB (before the pool: +99 MB after four closed ones, +247 MB after ten, from
    the kernels compiled for each; kept open, four grew it by 1096 MB). release_pool() frees
    them: the tree slots are handed out again."""
    with Simulation(channel(1024, 1024)) as sim:  # the first one compiles and sets the high-water mark
        sim.advance(1)
    start = resident_mb()
    for _ in range(3):
        with Simulation(channel(1024, 1024)) as sim:
            sim.advance(1)
    assert resident_mb() - start < 50
    slots = snode_trees.tree_count()
    simulation.release_pool()
    Simulation(channel(1024, 1024)).close()
    assert snode_trees.tree_count() == slots


def test_failed_construction_frees_what_it_allocated():
    """A scene refused while the Simulation is being built (a disc crossing the wall) must not
    leave its fields' trees behind."""
    from taichi_lbmdem.errors import ConfigError

    Simulation(channel()).close()
    slots = snode_trees.tree_count()
    for _ in range(2):
        scene = channel()
        scene.add_particles(8.0, 1.0, 6.0, 2.0)
        with pytest.raises(ConfigError):
            Simulation(scene)
    assert snode_trees.tree_count() == slots


LOOP = textwrap.dedent("""
    import gc, os, sys, time
    from taichi_lbmdem import runtime
    runtime.init("cpu", 32, threads=1)
    from taichi_lbmdem.scene import Face, Scene, Wall
    from taichi_lbmdem.simulation import Simulation

    def rss():
        return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6

    n, mode, variant = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    start = time.monotonic()
    for i in range(n):
        # "same": one static configuration, a new initial state each time (a disc settling in a
        # closed box from another height); "distinct": another viscosity each time
        tau = 0.8 + (1e-3 * i if variant == "distinct" else 0.0)
        scene = Scene("c", 24, 24, tau, walls={face: Wall() for face in Face})
        scene.add_particles(12.0, 10.0 + (i % 7) * 0.5, 6.0, 2.0, gravity=(0.0, -1e-5))
        sim = Simulation(scene)
        sim.advance(2)
        if mode == "close":
            sim.close()
        del sim
        gc.collect()
        if i == 9:
            print("rss10", rss(), flush=True)
            print("seconds10", time.monotonic() - start, flush=True)
    print("rss", rss(), flush=True)
    print("seconds", time.monotonic() - start, flush=True)
""")


def loop(tmp_path: Path, n: int, mode: str, variant: str) -> dict:
    script = tmp_path / "loop.py"
    script.write_text(LOOP)
    proc = subprocess.run([sys.executable, str(script), str(n), mode, variant], capture_output=True, text=True,
                          timeout=3000, env=worker_env())
    assert proc.returncode == 0, proc.stderr[-2000:]
    words = [line.split() for line in proc.stdout.splitlines()]
    return {w[0]: float(w[1]) for w in words if len(w) == 2 and w[0] in ("rss10", "seconds10", "rss", "seconds")}


@pytest.mark.parametrize("mode, count", [("close", 60), ("gc", 60),
                                         pytest.param("close", 1000, marks=pytest.mark.slow),
                                         pytest.param("gc", 1000, marks=pytest.mark.slow)])
def test_a_thousand_simulations_in_one_process(tmp_path, mode, count):
    """#13's check: 1,000 disc Simulations of one static configuration, each from another initial
    state, built, stepped and closed (or dropped for the collector) in one process: no crash, and
    the resident memory flat within 50 MB from the 10th on (the leak this replaced grew 8.8 MB per
    Simulation: 2.6 GB over 300, and crashed at the 43rd). Each takes over the objects of the one
    before (Simulation, "Reuse"): no field is allocated and no kernel compiled after the first.
    Both loops run 60 in the default suite (the old leak: 530 MB), 1,000 under -m slow."""
    result = loop(tmp_path, count, mode, "same")
    assert result["rss"] - result["rss10"] < 50.0, result


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["close", "gc"])
def test_more_simulations_than_taichi_has_tree_slots(tmp_path, mode):
    """100 disc Simulations of as many static configurations (another tau each: no reuse), more
    trees than Taichi's 512 slots, built, stepped and dropped in one process: exit 0 (was a
    segfault at the 43rd). Each compiles its own kernels (Taichi's kernel keys contain the fields'
    SNode ids), seconds each: several minutes."""
    loop(tmp_path, 100, mode, "distinct")
