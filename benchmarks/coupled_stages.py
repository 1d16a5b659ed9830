"""Per-stage cost of one coupled step (reconstruction, LBM, disc surfaces, stress, DEM).

Times each stage through its own launcher on the scene as built (after a short warm-up, so
that the discs are in motion), repeated and best-of. The coupled step itself fuses the first
four stages into one kernel; its time is reported as ``coupled_step``.

    python benchmarks/coupled_stages.py [--scenes sediment,porous] [--couplings inamuro,inamuro_exact,bounce_back,psm]
                                        [--threads 2] [--fp 32] [--warmup 500]

For bounce-back and PSM "stress" is the booking of the link forces (no moments are recorded)
and "disc_surfaces" their link or cell nodes.

Writes benchmarks/out/coupled_stages.csv and .json.
"""

import argparse
import csv
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"


def time_call(fn, repeats: int, sync) -> float:
    """Best of 3 batches: seconds per call."""
    fn()
    sync()
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        sync()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def fused_tasks(step, repeats: int) -> dict:
    """The coupled kernel's offloaded tasks, timed by Taichi's kernel profiler (mean per step);
    named ``task_<index>_<kind>`` in kernel order: the serial reconstruction (with the moment
    requests), the interior LBM (preceded by the periodic images in pressure-driven scenes), the
    special nodes (edges, static and disc walls), then serial stress integration with the DEM."""
    import taichi as ti

    ti.profiler.clear_kernel_profiler_info()
    for _ in range(repeats):
        step()
    ti.sync()
    prog = ti.lang.impl.get_runtime().prog
    prog.sync_kernel_profiler()
    prog.update_kernel_profiler()
    times: dict[str, list[float]] = {}
    for record in prog.get_kernel_profiler_records():
        if "_fluid_step" in record.name:
            times.setdefault("task_" + record.name.split("_kernel_")[-1], []).append(record.kernel_time * 1e-3)
    # the median of the calls: robust to the other jobs of a shared machine
    return {name: float(np.median(t)) for name, t in sorted(times.items(), key=lambda kv: int(kv[0].split("_")[1]))}


def stage_times(scene_name: str, warmup: int, repeats: int, coupling_kind: str = "inamuro") -> dict:
    import taichi as ti

    from taichi_lbmdem.boundary import CouplingKind
    from taichi_lbmdem.loader import build_scene
    from taichi_lbmdem.simulation import Simulation

    scene, _ = build_scene(str(ROOT / "scenes" / f"{scene_name}.py"), [f"coupling={coupling_kind}"])
    sim = Simulation(scene)
    sim.advance(warmup)
    model, coupling, state = sim.model, sim.coupling, sim.state
    surfaces = state.n_surface[None]

    def fluid_only():
        state.n_surface[None] = 0
        model._step(state, state.parity)

    def fluid_with_surfaces():
        state.n_surface[None] = surfaces
        model._step(state, state.parity)

    results = {
        "coupled_step": time_call(lambda: coupling.step(state), repeats, ti.sync),
        "reconstruct": time_call(lambda: coupling.reconstruct_stage(state), repeats, ti.sync),
        "moment_requests": time_call(lambda: (coupling.request_moments_stage(state, 1), coupling.request_moments_stage(state, 0)),
                                     repeats, ti.sync),
    }
    coupling.request_moments_stage(state, 1)  # the LBM records the moments near the discs, as in the coupled step
    marked = state.moment_blocks.to_numpy()[1:-1, 1:-1]  # the lane blocks the vector loop handles
    results["lbm"] = time_call(fluid_only, repeats, ti.sync)
    results["disc_surfaces"] = time_call(fluid_with_surfaces, repeats, ti.sync) - results["lbm"]
    results["stress"] = time_call(lambda: coupling.stress_stage(state), repeats, ti.sync)
    coupling.request_moments_stage(state, 0)
    results.update(fused_tasks(lambda: coupling.step(state), repeats))
    results["dem"] = time_call(sim.particles.advance, repeats, ti.sync)
    state.n_surface[None] = surfaces
    return {
        "scene": scene_name,
        "coupling": coupling_kind,
        "grid": [sim.nx, sim.ny],
        "particles": sim.particles.n,
        "mobile": sim.particles.n_mobile,
        "wall_nodes": int(surfaces),
        "dem_substeps": sim.particles.n_substeps,
        "stress_points": coupling.forces.config.points if CouplingKind(coupling_kind).wall_layers else 0,
        # which physics the scene switched on: the stages that exist for it
        "physics": {
            "fixed_grains_static": int(sim.particles.props.fixed_np.sum()),
            "discs_reconstructed": coupling.mobile.size,
            "discs_stress_integrated": coupling.measured.size,
            "gravity_buoyancy": sim.particles.has_body_force,
            "contact_pass": sim.particles.contacts_possible,
            "moment_blocks_recorded": float(marked.mean()) if marked.size else 0.0,
        },
        "microseconds": {k: 1e6 * v for k, v in results.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="sediment,porous")
    parser.add_argument("--couplings", default="inamuro",
                        help="comma-separated: inamuro, inamuro_exact, bounce_back, psm (each gets its per-stage split)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--fp", type=int, default=32)
    parser.add_argument("--warmup", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    from taichi_lbmdem import runtime

    runtime.init("cpu", args.fp, threads=args.threads, profile=True)
    load_before = os.getloadavg()
    rows = [stage_times(name, args.warmup, args.repeats, kind) for name in args.scenes.split(",")
            for kind in args.couplings.split(",")]
    OUT.mkdir(parents=True, exist_ok=True)
    meta = {
        "threads": args.threads,
        "fp": args.fp,
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    (OUT / "coupled_stages.json").write_text(json.dumps({"meta": meta, "scenes": rows}, indent=2))
    stages = ["coupled_step", "reconstruct", "moment_requests", "lbm", "disc_surfaces", "stress", "dem"]
    with open(OUT / "coupled_stages.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["scene", "nx", "ny", "mobile", "wall_nodes", "stage", "microseconds", "fraction_of_step",
                         "coupling"])
        for row in rows:
            step = row["microseconds"]["coupled_step"]
            for stage in stages:
                us = row["microseconds"][stage]
                writer.writerow(
                    [
                        row["scene"],
                        *row["grid"],
                        row["mobile"],
                        row["wall_nodes"],
                        stage,
                        f"{us:.1f}",
                        f"{us / step:.3f}",
                        row["coupling"],
                    ]
                )
    for row in rows:
        print(row["scene"], row["coupling"], {k: round(v, 1) for k, v in row["microseconds"].items()}, row["physics"])
    print("load", meta["load_before"], meta["load_after"])


if __name__ == "__main__":
    main()
