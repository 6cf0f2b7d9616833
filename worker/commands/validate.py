"""``monoshot validate --truth truth.csv --result result.json``: the study's Section 5 metrics.

Prints the study's Table 1 beside ours; ``--json`` writes the validation document and ``--report``
a Markdown report with Bland-Altman plots (docs/validation.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _x_end(text: str) -> float | None:
    if text.strip().lower() in ("none", "off", "impact"):
        return None
    try:
        return float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--x-end wants metres or 'none', got {text!r}") from exc


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--truth", required=True, help="truth trajectory: monoshot truth.csv or a Motive CSV export")
    p.add_argument("--result", required=True, help="monoshot.result/1 JSON from 'monoshot analyze'")
    p.add_argument("--offset-s", type=float, default=0.0,
                   help="truth time = video time + this (from 'monoshot sync'); default 0")
    p.add_argument("--x-end", type=_x_end, default=2.8,
                   help="compare trajectories from T_GT up to X = this (m; the study: 2.8); 'none' = to impact")
    p.add_argument("--json", dest="json_out", help="write the validation document here")
    p.add_argument("--report", help="write report.md and Bland-Altman PNGs into this folder")
    p.add_argument("--title", default=None, help="report title")
    p.add_argument("--truth-format", choices=["auto", "monoshot", "motive"], default="auto")
    p.add_argument("--axis-remap", default=None,
                   help="map the truth's axes to ours: 'x,y,-z', 'z,y,x' or a 3x3 matrix '1,0,0;0,1,0;0,0,-1'")
    p.add_argument("--rigid-body", default=None, help="Motive: the ball's rigid body name")
    p.add_argument("--length-units", choices=["m", "cm", "mm"], default=None,
                   help="override the truth's length units")
    p.add_argument("--tolerance-s", type=float, default=0.5, help="matching window +/- seconds (0.5)")
    p.add_argument("--gt-buoyancy", action="store_true",
                   help="fit the GT with buoyancy (g_eff 9.67) instead of the study's 9.81")
    p.add_argument("--gt-fit", choices=["study", "free"], default="study",
                   help="GT segment fit: the study's fixed physics, or with gravity and lift fitted too")
    p.add_argument("--refine-release", action="store_true",
                   help="use the change-point release instead of the study's heuristic for T_GT")


def run(args: argparse.Namespace) -> int:
    from worker.pipeline.errors import TruthError
    from worker.pipeline.types import PhysicsParams
    from worker.validation import gt_release, truth_io, validate
    from worker.validation.report import format_table, write_report

    truth = truth_io.load_truth(args.truth, fmt=args.truth_format, axis_remap=args.axis_remap,
                                rigid_body=args.rigid_body, length_units=args.length_units)
    result_path = Path(args.result)
    if not result_path.is_file():
        raise TruthError(f"result file not found: {result_path}")
    try:
        doc = json.loads(result_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TruthError(f"{result_path}: not a JSON result document ({exc})") from exc
    phys = PhysicsParams(g_mps2=9.81, buoyancy=bool(args.gt_buoyancy))
    gt_params = gt_release.GtReleaseParams(refine=bool(args.refine_release), fit_model=args.gt_fit)
    out = validate.validate(truth, doc, offset_s=args.offset_s, x_end=args.x_end, physics=phys,
                            gt_params=gt_params, tolerance_s=args.tolerance_s)
    if args.json_out:
        path = Path(args.json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(out, indent=1), encoding="utf-8")
        tmp.replace(path)
    if args.report:
        settings = {"truth": args.truth, "result": str(result_path), "offset_s": args.offset_s,
                    "x_end_m": args.x_end, "tolerance_s": args.tolerance_s, "gt_fit": args.gt_fit,
                    "gt_buoyancy": bool(args.gt_buoyancy), "refine_release": bool(args.refine_release)}
        write_report(out, args.report, title=args.title or f"monoshot validation: {result_path.name}",
                     settings=settings)
    print(format_table(out))
    return 0
