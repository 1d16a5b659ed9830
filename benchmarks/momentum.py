"""Total momentum, fluid plus discs, in a fully periodic box with free discs and no external force.

Nothing outside the box acts on it, so the total momentum P = sum_nodes sum_i f_i c_i + sum_discs
M v is a physical invariant. The fluid-disc coupling exchanges momentum through the moving walls
(the closure at the discs' wall nodes), the force integral (which the discs feel) and the node
transitions; an exact exchange conserves P to round-off. This reports how far the coupling is from
that: the drift of P per step (a straight-line fit over the run) relative to the discs' initial
momentum, and the largest excursion.

Usage::

    python benchmarks/momentum.py [--steps 4000] [--fp 64] [--out benchmarks/out/momentum.json]

Runs in one process with the code it imports, so pointing PYTHONPATH at another checkout measures
that checkout (the closing notes compare the code before and after a change this way).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def build(seed: int = 5):
    from taichi_lbmdem.scene import Scene

    n, tau = 64, 0.8
    rng = np.random.default_rng(seed)
    scene = Scene("momentum", n, n, tau)
    xs = np.array([12.0, 32.0, 52.0, 12.0, 32.0, 52.0]) + rng.uniform(-1, 1, 6)
    ys = np.array([16.0, 16.0, 16.0, 46.0, 46.0, 46.0]) + rng.uniform(-1, 1, 6)
    vx, vy = rng.uniform(-0.01, 0.01, 6), rng.uniform(-0.01, 0.01, 6)
    scene.add_particles(xs, ys, 8.0, 1.5, vx=vx, vy=vy)
    return scene


def total_momentum(sim) -> tuple[np.ndarray, np.ndarray]:
    """(fluid momentum, discs' momentum), float64; the fluid's over every node's populations."""
    from taichi_lbmdem.lattice import C

    fluid = np.einsum("ixy,ia->a", sim.state.populations(), C.astype(np.float64))
    snap = sim.particles.snapshot()
    mass = sim.particles.props.mass_np
    discs = np.array([np.sum(mass * snap["vx"]), np.sum(mass * snap["vy"])])
    return fluid, discs


def measure(steps: int, fp: int) -> dict:
    from taichi_lbmdem import runtime

    runtime.init("cpu", fp, threads=1)
    from taichi_lbmdem.simulation import Simulation

    sim = Simulation(build())
    fluid0, discs0 = total_momentum(sim)
    scale = float(np.linalg.norm(discs0))
    times, drift = [], []
    every = max(steps // 40, 1)
    for _ in range(steps // every):
        sim.advance(every)
        fluid, discs = total_momentum(sim)
        times.append(sim.step_count)
        drift.append((fluid + discs - fluid0 - discs0) / scale)
    drift = np.array(drift)
    slope = np.polyfit(times, drift, 1)[0]
    fluid, discs = total_momentum(sim)
    return {"steps": steps, "fp": fp, "disc_momentum_0": discs0.tolist(), "fluid_momentum_0": fluid0.tolist(),
            "drift_per_step": slope.tolist(), "max_excursion": np.abs(drift).max(axis=0).tolist(),
            "momentum_moved_to_fluid": ((fluid - fluid0) / scale).tolist()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--fp", type=int, default=64)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "out" / "momentum.json"))
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(measure(args.steps, args.fp)))
        return 0
    out = subprocess.run([sys.executable, __file__, "--worker", "--steps", str(args.steps), "--fp", str(args.fp)],
                         capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1]
    result = json.loads(out)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
