"""``monoshot analyze VIDEO --calibration CALIB.json``: the engine from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from worker.commands._progress import ProgressBar


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("video", help="video file (MP4/MOV/MKV/AVI)")
    p.add_argument("--calibration", required=True, help="calibration JSON (docs/calibration.md)")
    p.add_argument("--output", "-o", help="write the monoshot.result/1 document here")
    p.add_argument("--method", choices=["reprojection", "fixed-depth"], default=None,
                   help="3D method (default: reprojection)")
    p.add_argument("--ball-model", help="YOLOv8/YOLO11 detection export (.onnx); default: classic detector")
    p.add_argument("--ball-class", type=int, default=None, help="class id of the ball (32 = COCO sports ball)")
    p.add_argument("--pose-model", help="the shooter's wrist for the hybrid release: a YOLOv8-pose export "
                                        "(.onnx), or 'blazepose' (built in, after 'monoshot models install --pose')")
    p.add_argument("--release-model", help="ReleaseRelationNet ONNX (default: the shipped model)")
    p.add_argument("--fixed-depth-m", type=float, default=None, help="depth for --method fixed-depth")
    p.add_argument("--rolling-shutter-readout-s", type=float, default=None,
                   help="sensor readout time, first to last row (default: the calibration's value, else 0)")
    p.add_argument("--options", metavar="JSON",
                   help="job options as JSON, as the API takes them (docs/api.md), e.g. "
                        "'{\"physics\": {\"cd\": 0.5}, \"max_bridge_frames\": 8}'; the flags above win")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def options_from_args(args: argparse.Namespace) -> dict:
    """The job options the flags ask for (``--options`` JSON first, the typed flags over it)."""
    from worker.pipeline.options import OptionError

    options: dict = {}
    if getattr(args, "options", None):
        try:
            given = json.loads(args.options)
        except json.JSONDecodeError as exc:
            raise OptionError(f"--options is not JSON ({exc.msg} at character {exc.pos}); "
                              "give an object such as '{\"method\": \"fixed-depth\"}'") from exc
        if not isinstance(given, dict):
            raise OptionError("--options must be a JSON object such as '{\"method\": \"fixed-depth\"}'")
        options.update(given)
    if args.method is not None:
        options["method"] = args.method
    if args.ball_model:
        options["ball_model"] = args.ball_model
    if args.ball_class is not None:
        options["ball_class"] = args.ball_class
    if args.pose_model:
        options["pose_model"] = args.pose_model
    if args.release_model:
        options["release_model"] = args.release_model
    if args.fixed_depth_m is not None:
        options["fixed_depth_m"] = args.fixed_depth_m
    if args.rolling_shutter_readout_s is not None:
        options["rolling_shutter_readout_s"] = args.rolling_shutter_readout_s
    return options


def _fmt(value: float | None, unc: float | None, digits: int) -> str:
    if value is None:
        return "?"
    if unc is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f}±{unc:.{digits}f}"


def run(args: argparse.Namespace) -> int:
    from worker.pipeline.analyze import analyze_video
    from worker.pipeline.errors import PipelineError
    from worker.pipeline.options import config_from_options

    # The options first: a typo is reported before any file is opened (exit 2, one line).
    config = config_from_options(options_from_args(args))
    video = Path(args.video)
    if not video.is_file():
        raise PipelineError(f"video '{video}' does not exist; give the path of a clip")
    calib = Path(args.calibration)
    if not calib.is_file():
        raise PipelineError(f"calibration '{calib}' does not exist; make one in the calibration editor "
                            "or see docs/calibration.md")
    with ProgressBar(video.name, disable=True if args.no_progress else None) as bar:
        doc = analyze_video(video, calib, config, progress=bar)
    if args.output:
        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        tmp.replace(out)
    for shot in doc["shots"]:
        unc = shot.get("uncertainty", {})
        rel = shot["release"]
        print(f"shot {shot['index'] + 1}: release {rel['time_s']:.3f} s (frame {rel['frame']}) "
              f"height {rel['position_m'][1]:.2f} m  "
              f"speed {_fmt(shot['speed_mps'], unc.get('speed_mps'), 2)} m/s  "
              f"elevation {_fmt(shot['elevation_deg'], unc.get('elevation_deg'), 1)} deg  "
              f"azimuth {_fmt(shot['azimuth_deg'], unc.get('azimuth_deg'), 1)} deg")
    if not doc["shots"]:
        print("no shot found", file=sys.stderr)
    for w in doc["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0
