"""Command line: ``python -m taichi_lbmdem SCENE.py [options]`` (also ``taichi-lbmdem``)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import runtime
from .errors import ConfigError


def make_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="taichi-lbmdem", description="2D LBM-DEM simulator: run a scene file.")
    p.add_argument("scene", help="path to a scene file (e.g. scenes/poiseuille.py)")
    p.add_argument("--arch", default="cpu", choices=[a.value for a in runtime.Arch], help="Taichi backend (default cpu)")
    p.add_argument("--fp", type=int, default=32, choices=[32, 64], help="floating-point precision (default 32)")
    p.add_argument("--steps", type=int, default=None, help="number of steps (default: the scene's)")
    p.add_argument("--out", default=None, help="run directory (default runs/<scene>-<time>)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene parameter (repeatable)")
    p.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores)")
    p.add_argument("--no-video", action="store_true", help="do not write the MP4 animation")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--gui", action="store_true",
                   help="interactive window: space pause, n step, up/down pressure drop, p screenshot, esc quit")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the CLI in-process; returns the exit status (0 ok, 2 bad input, 3 diverged, 130 Ctrl-C)."""
    args = make_parser().parse_args(argv)
    try:
        from .loader import build_scene
        from .runner import run

        if args.steps is not None and args.steps < 0:
            raise ConfigError(f"--steps {args.steps} must be >= 0")
        runtime.init(args.arch, args.fp, threads=args.threads)
        scene, params = build_scene(args.scene, args.overrides)
        out = args.out or str(Path("runs") / f"{scene.name}-{time.strftime('%Y%m%d-%H%M%S')}")
        if args.no_video:
            scene.video = False
        if args.gui:
            from .interactive import InteractiveRun

            batch = scene.frame_every or scene.output_every
            result = InteractiveRun(scene, out, batch, scene.steps if args.steps is None else args.steps).run()
            if result["diverged"]:
                print(f"error: {result['diverged']}", file=sys.stderr)
                return 3
            print(f"{scene.name}: {result['steps']} steps; screenshots in {out}")
            return 0
        summary = run(scene, out, steps=args.steps, quiet=args.quiet, params=params)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    status = summary.get("status")
    if status == "diverged":
        print(f"error: {summary.get('message')} (run directory {out} keeps what was written)", file=sys.stderr)
        return 3
    if status == "interrupted":
        print(f"interrupted: results so far are in {out}", file=sys.stderr)
        return 130
    if not args.quiet:
        keys = [k for k in summary if k not in ("scene", "grid", "arch", "fp", "status")]
        print(f"{scene.name}: done, {out}")
        print("  " + ", ".join(f"{k}={_short(summary[k])}" for k in keys))
    return 0


def _short(v):
    return f"{v:.4g}" if isinstance(v, float) else v


if __name__ == "__main__":
    sys.exit(main())
