"""Command line: ``python -m taichi_lbmdem SCENE.py [options]`` (also ``taichi-lbmdem``)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from . import logs, runtime, signals
from .errors import EXIT_DIVERGED, EXIT_OK, ConfigError, report

log = logging.getLogger(__name__)

#: Exit statuses; an interrupted run exits 128 + the signal's number (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP).


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="taichi-lbmdem", description="2D LBM-DEM simulator: run a scene file.")
    p.add_argument("scene", nargs="?", default=None,
                   help="path to a scene file (e.g. scenes/poiseuille.py); it is executed as Python")
    p.add_argument("--arch", default=None, choices=[a.value for a in runtime.Arch],
                   help="Taichi backend (default cpu; a resumed run: the one it ran on)")
    p.add_argument("--fp", type=int, default=None, choices=[32, 64],
                   help="floating-point precision (default 32; a resumed run keeps its own)")
    p.add_argument("--steps", type=int, default=None,
                   help="number of steps (default: the scene's; with --resume, the total to reach)")
    p.add_argument("--checkpoint-every", type=int, default=None, metavar="K",
                   help="steps between checkpoints in RUN_DIR/checkpoints (default: a tenth of the run, none "
                        "under 1000 steps; 0: none); an ok run also writes one at its end")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its newest checkpoint, appending to its files "
                        "(the scene file and --set values must be the run's own)")
    p.add_argument("--out", default=None, help="run directory (default runs/<scene>-<time>); must be new or empty")
    p.add_argument("--overwrite", action="store_true",
                   help="reuse a non-empty --out: remove the files an earlier run wrote there first")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene parameter (repeatable)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    p.add_argument("--fast-compile", action="store_true", default=None,
                   help="skip the compiler's optimisation passes: kernels compile several times faster and "
                        "step somewhat slower, with bit-identical results (short runs; also "
                        f"{runtime.FAST_COMPILE_VARIABLE}=1)")
    p.add_argument("--vtk-every", type=int, default=0, metavar="K",
                   help="write ParaView files (fluid .vti, discs .vtp, .pvd series) every K steps (default 0: none)")
    p.add_argument("--no-video", action="store_true", help="do not write the MP4 animation")
    p.add_argument("--video-scale", default=None, metavar="global|frame|fixed:VMAX",
                   help="the MP4's colour scale: global over the run (default; the MP4 is written again at the "
                        "end on it), each frame its own, or a fixed maximum in lattice units")
    loudness = p.add_mutually_exclusive_group()
    loudness.add_argument("--quiet", action="store_true", help="warnings and errors only, no progress bar")
    loudness.add_argument("--verbose", action="store_true", help="also debug messages (timings, tracebacks)")
    p.add_argument("--gui", action="store_true",
                   help="interactive window: space pause, n step, up/down pressure drop, p screenshot, esc quit")
    return p


def main(argv: list[str] | None = None, *, exiting: bool = False) -> int:
    """Run the CLI in-process; returns the exit status (0 ok, 1 failed, 2 bad input, 3 diverged,
    128 + signal when interrupted). exiting: the process exits right after (the command line),
    so stop signals stay held until it does."""
    args = make_parser().parse_args(argv)
    logs.configure(quiet=args.quiet, verbose=args.verbose)
    with signals.as_interrupts(restore=not exiting):
        try:
            return _main(args)
        except (KeyboardInterrupt, Exception) as exc:  # noqa: BLE001 (every error becomes its one-line report)
            return report(exc, log, before="run")


def _main(args) -> int:
    from .api import default_out
    from .checkpoint import file_hash
    from .loader import build_scene
    from .provenance import command_line
    from .runner import run

    check_counts(args)
    if args.resume is not None:
        return _resume(args)
    if args.scene is None:
        raise ConfigError("give a scene file (e.g. scenes/poiseuille.py), or --resume RUN_DIR")
    runtime.init(args.arch or "cpu", args.fp or 32, threads=args.threads, fast_compile=args.fast_compile)
    scene, params = build_scene(args.scene, args.overrides)
    out = args.out or default_out(scene.name)
    if args.no_video:
        scene.video = False
    if args.video_scale is not None:
        scene.video_scale = args.video_scale
    provenance = {"scene_file": str(Path(args.scene).resolve()), "scene_sha256": file_hash(args.scene),
                  "overrides": list(args.overrides)}
    if args.gui:
        return _gui(args, scene, out, params, provenance)
    summary = run(scene, out, steps=args.steps, quiet=args.quiet, params=params, overwrite=args.overwrite,
                  vtk_every=args.vtk_every, checkpoint_every=args.checkpoint_every, provenance=provenance,
                  command=command_line())
    return _report(scene.name, summary, out)


def _resume(args) -> int:
    """--resume RUN_DIR: the run's own scene file, parameters, precision and options, checked
    against what its newest checkpoint recorded; then the run continues."""
    from . import checkpoint
    from .loader import build_scene
    from .runner import run

    for flag, given in (("--out", args.out), ("--overwrite", args.overwrite), ("--gui", args.gui)):
        if given:
            raise ConfigError(f"--resume continues the run in its own directory; drop {flag}")
    from .output import live_writer

    path = checkpoint.latest(args.resume)
    writer = live_writer(args.resume)
    if writer is not None:
        raise ConfigError(f"--resume {args.resume}: its run is still going (process {writer}); "
                          "stop it or let it end first")
    meta = checkpoint.read_meta(path)
    scene_file = meta.get("scene_file")
    if not scene_file:
        raise ConfigError(f"--resume {args.resume}: the checkpoint names no scene file (the run was not started "
                          "from the command line); resume it from Python with runner.run(..., resume=...)")
    if args.scene is not None:
        scene_file = args.scene  # the run's file, perhaps moved: it must still hash the same
    if not Path(scene_file).is_file():
        raise ConfigError(f"--resume: the run's scene file {scene_file} is gone; give it as the scene argument")
    if checkpoint.file_hash(scene_file) != meta["scene_sha256"]:
        raise ConfigError(f"--resume: scene file {scene_file} changed since the checkpoint (sha256 "
                          f"{meta['scene_sha256'][:12]}... then, {checkpoint.file_hash(scene_file)[:12]}... now); "
                          "restore it or start a new run")
    if args.fp is not None and args.fp != meta["fp"]:
        raise ConfigError(f"--resume: the run used --fp {meta['fp']}, not {args.fp}; drop --fp")
    if args.vtk_every and args.vtk_every != meta["vtk_every"]:
        raise ConfigError(f"--resume: the run wrote ParaView files every {meta['vtk_every']} steps, not "
                          f"{args.vtk_every}; drop --vtk-every")
    runtime.init(args.arch or meta["arch"], meta["fp"], threads=args.threads, fast_compile=args.fast_compile)
    scene, params = build_scene(scene_file, meta["overrides"])
    if args.overrides:
        _, asked = build_scene(scene_file, args.overrides)
        for key, value in asked.items():
            if _jsonish(value) != _jsonish(params[key]):
                raise ConfigError(f"--resume: --set {key}={value} differs from the run's {key}={params[key]}; "
                                  "a resumed run keeps its parameters (start a new run to change them)")
    if _jsonish(params) != _jsonish(meta["params"]):
        changed = [k for k in params if _jsonish(params[k]) != _jsonish(meta["params"].get(k))]
        raise ConfigError(f"--resume: the scene now resolves {changed[0]}={params[changed[0]]}, the checkpoint has "
                          f"{meta['params'].get(changed[0])}; start a new run")
    scene.video = meta["video"]
    scene.video_scale = meta.get("video_scale", "global")  # checkpoints before video_scale: the default
    if args.no_video:
        scene.video = False
    if args.video_scale is not None:
        scene.video_scale = args.video_scale
    total = meta["steps"] if args.steps is None else args.steps
    if total < meta["step"]:
        raise ConfigError(f"--steps {total}: the checkpoint is at step {meta['step']}; give a larger total")
    _, arrays = checkpoint.load(path)
    every = meta["checkpoint_every"] if args.checkpoint_every is None else args.checkpoint_every
    provenance = {k: meta[k] for k in ("scene_file", "scene_sha256", "overrides")}
    summary = run(scene, args.resume, steps=total, quiet=args.quiet, params=params, vtk_every=meta["vtk_every"],
                  checkpoint_every=every, provenance=provenance, resume=(meta, arrays))
    return _report(scene.name, summary, args.resume)


def _jsonish(value):
    """A parameter as a checkpoint's JSON holds it (tuples as lists, enums as values)."""
    return json.loads(json.dumps(value, default=lambda v: getattr(v, "value", str(v))))


def check_counts(args) -> None:
    if args.steps is not None and args.steps < 0:
        raise ConfigError(f"--steps {args.steps} must be >= 0")
    if args.vtk_every < 0:
        raise ConfigError(f"--vtk-every {args.vtk_every} must be >= 0 (0: no ParaView files)")
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise ConfigError(f"--checkpoint-every {args.checkpoint_every} must be >= 0 (0: no checkpoints)")
    if args.video_scale is not None:
        from .render import ColourScale

        ColourScale.parse(args.video_scale, "--video-scale")


def _report(name: str, summary: dict, out: str) -> int:
    status = summary.get("status")
    if status == "diverged":
        log.error("%s (run directory %s keeps what was written)", summary.get("message"), out)
        return EXIT_DIVERGED
    if status == "interrupted":
        log.warning("%s: results so far are in %s", summary.get("message"), out)
        return signals.exit_status_of(summary.get("signal", "SIGINT"))
    keys = [k for k in summary if k not in ("scene", "grid", "arch", "fp", "status")]
    log.info("%s: done, %s", name, out)
    log.info("  %s", ", ".join(f"{k}={_short(summary[k])}" for k in keys))
    return EXIT_OK


def _gui(args, scene, out: str, params: dict, provenance: dict) -> int:
    """--gui: the run directory of a batch run (params.json, timeseries.csv, summary.json), and
    the same exit statuses."""
    from .interactive import InteractiveRun
    from .output import prepare_out
    from .provenance import command_line

    prepare_out(out, args.overwrite)
    batch = scene.frame_every or scene.output_every
    steps = scene.steps if args.steps is None else args.steps
    summary = InteractiveRun(scene, out, batch, steps, provenance=provenance, command=command_line()).run(params)
    return _report(scene.name, summary, out)


def _short(v):
    return f"{v:.4g}" if isinstance(v, float) else v


def entry() -> None:
    """The ``taichi-lbmdem`` and ``python -m taichi_lbmdem`` command."""
    sys.exit(main(exiting=True))


if __name__ == "__main__":
    entry()
