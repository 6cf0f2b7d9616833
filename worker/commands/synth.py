"""``monoshot synth SCENE.json OUTDIR [--seed N] [--frames-only]``: render a synthetic clip with truth.

SCENE may be a path or the name of a shipped scene (``lab``, ``court_phone60``, ... see
``--list``). Writes clip.mp4, truth.csv, shots.json, calibration.json and scene_truth.json into OUTDIR
and prints a one-line summary (frames, render speed) on stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from worker.commands._progress import ProgressBar


def shipped_scenes() -> dict[str, Path]:
    """Name -> path of the scenes shipped in ``worker/scenes``."""
    # Next to this package on disk (package data): importlib.resources would hand back a
    # MultiplexedPath for the editable install when run from some directories.
    root = Path(__file__).resolve().parent.parent / "scenes"
    return {p.stem: p for p in sorted(root.glob("*.json"))}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", nargs="?", help="scene JSON file, or the name of a shipped scene")
    parser.add_argument("outdir", nargs="?", help="output folder (created)")
    parser.add_argument("--seed", type=int, default=None, help="override the scene's random seed")
    parser.add_argument("--frames-only", action="store_true",
                        help="write the truth files and PNG stills (frame 0 and each release frame) "
                             "instead of the video (fast preview)")
    parser.add_argument("--list", action="store_true", help="list the shipped scenes and exit")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace) -> int:
    from worker.commands import UsageError
    from worker.synth.clip import render_scene

    if args.list:
        for name, path in shipped_scenes().items():
            print(f"{name}\t{path}")
        return 0
    if not args.scene or not args.outdir:
        raise UsageError("usage: monoshot synth SCENE.json OUTDIR [--seed N] [--frames-only]")
    scene_path = Path(args.scene)
    if not scene_path.exists() and args.scene in shipped_scenes():
        scene_path = shipped_scenes()[args.scene]
    if args.seed is not None and args.seed < 0:
        raise UsageError("--seed must be a non-negative integer")
    with ProgressBar("synth", disable=True if args.no_progress else None) as bar:
        summary = render_scene(scene_path, args.outdir, progress=bar, frames_only=args.frames_only,
                               seed=args.seed)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        speed = f", {summary['frames_per_s']} frames/s" if summary.get("frames_per_s") else ""
        print(f"{summary['scene']}: {summary['frame_count']} frames at {summary['fps']} fps, "
              f"{summary['width']}x{summary['height']}, {summary['shots']} shot(s), "
              f"{summary['calibration_points']} calibration points; rendered in {summary['render_s']} s{speed} "
              f"-> {summary['outdir']}")
        if summary["dropped_points"]:
            print(f"note: calibration points outside the image left out: {', '.join(summary['dropped_points'])}",
                  file=sys.stderr)
    return 0
