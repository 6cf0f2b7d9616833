"""Accuracy benchmark: the study's Table 1 beside our two 3D methods on the synthetic suite.

    .venv/bin/python bench/accuracy.py [--scenes bench/scenes] [--only NAME ...] [--jobs 2]

For every scene under bench/scenes/ it renders the clip (cached under bench/.cache/<scene hash>/),
runs the engine with ``fixed-depth`` and ``reprojection``, validates each result against the
rendered mocap-style truth with the study's Section 5 procedure (worker.pipeline.validate), and
prints one table: the study's Table 1 | our fixed-depth | our reprojection, plus recall and false
shots. A second table compares against the renderer's EXACT release (shots.json) instead of the
study's acceleration heuristic, which itself lags the true release by a few mocap samples.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from dataclasses import replace  # noqa: E402

from worker.pipeline.analyze import (  # noqa: E402
    ball_radius_at_rim_px,
    build_document,
    config_from_options,
    prepare_calibration,
    track_clip,
)
from worker.pipeline.errors import PipelineError  # noqa: E402
from worker.pipeline.fit import reprojection as fit  # noqa: E402
from worker.pipeline.fit import uncertainty  # noqa: E402
from worker.pipeline.physics import release_angles  # noqa: E402
from worker.pipeline.release import change_point as release  # noqa: E402
from worker.pipeline.result.build import shot_document  # noqa: E402
from worker.pipeline.types import (  # noqa: E402
    CalibrationInput,
    CalibrationReport,
    Flight,
    Observation,
    PipelineConfig,
    ShotFit,
)
from worker.pipeline.video import decode as video  # noqa: E402
from worker.synth import clip as synth  # noqa: E402
from worker.validation import gt_release, metrics, truth_io, validate  # noqa: E402

CACHE = ROOT / "bench" / ".cache"
METHODS = ("fixed-depth", "reprojection")
ROWS = [  # (metric key, label, unit scale, digits)
    ("temporal_error_s", "Temporal error (s)", 1.0, 4),
    ("release_position_error_m", "Release position error (m)", 1.0, 4),
    ("initial_offset_m", "Initial spatial offset (m)", 1.0, 4),
    ("rmse_m", "3D RMSE (m)", 1.0, 4),
    ("max_deviation_m", "Maximum deviation (m)", 1.0, 4),
    ("tracked_pct", "GT trajectory tracked (%)", 1.0, 2),
    ("speed_error_mps", "Speed abs. error (m/s)", 1.0, 4),
    ("elevation_error_deg", "Elevation abs. error (deg)", 1.0, 3),
    ("azimuth_error_deg", "Azimuth abs. error (deg)", 1.0, 3),
]


def scene_hash(scene_path: Path) -> str:
    """Cache key: the scene file and the renderer's source, so a renderer change re-renders."""
    h = hashlib.sha256(scene_path.read_bytes())
    for src in sorted((ROOT / "worker" / "synth").glob("*.py")):
        h.update(src.read_bytes())
    return h.hexdigest()[:16]


def render_cached(scene_path: Path) -> Path:
    out = CACHE / f"{scene_path.stem}-{scene_hash(scene_path)}"
    if (out / "clip.mp4").is_file() and (out / "shots.json").is_file():
        return out
    tmp = out.with_name(out.name + ".tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    synth.render_scene(synth.load_scene(scene_path), tmp)
    tmp.replace(out)
    return out


def x_end_for(scene_path: Path) -> float:
    """The study's RMSE window ends at X = 2.8 m (its table); court scenes end at the rim plane."""
    scene = json.loads(scene_path.read_text())
    return float(scene.get("validation", {}).get("x_end_m", 2.8))


def matched_shots(result: dict[str, Any], shots_truth: list[dict[str, Any]]) -> list[tuple[float, dict, dict]]:
    """(dt, engine shot, truth shot) for each truth shot with an engine shot within 0.5 s (the nearest)."""
    out = []
    for t in shots_truth:
        best = None
        for s in result["shots"]:
            dt = s["release"]["time_s"] - t["release_time_s"]
            if abs(dt) <= 0.5 and (best is None or abs(dt) < abs(best[0])):
                best = (dt, s)
        if best is not None:
            out.append((best[0], best[1], t))
    return out


def exact_errors(result: dict[str, Any], shots_truth: list[dict[str, Any]], fps: float) -> list[dict]:
    """Errors against the renderer's exact release state (matched by time within 0.5 s)."""
    out = []
    for dt, s, t in matched_shots(result, shots_truth):
        v = np.asarray(t["release_velocity_mps"], dtype=float)
        speed, elev, azim = release_angles(v)
        # Compare at the true release instant: the engine's state propagated there when it gives one.
        pos = np.asarray(s["release"]["position_m"], dtype=float)
        out.append({
            "frames": abs(dt) * fps,
            "position_m": float(np.linalg.norm(pos - np.asarray(t["release_position_m"], dtype=float))),
            "speed_mps": abs(s["speed_mps"] - speed),
            "elevation_deg": abs(s["elevation_deg"] - elev),
            "azimuth_deg": abs(s["azimuth_deg"] - azim),
        })
    return out


COVERAGE_KEYS = ("speed_mps", "elevation_deg", "azimuth_deg", "position_m")
SIGMA_SETS = ("reported", "no_focal", "with_focal")


def _sigmas(f: ShotFit, report: CalibrationReport, fps: float) -> dict[str, Any]:
    u = shot_document(f, report.pose, [], fps)["uncertainty"]
    return {k: u[k] for k in COVERAGE_KEYS}


def coverage_rows(result: dict[str, Any], shots_truth: list[dict[str, Any]], ci: CalibrationInput,
                  report: CalibrationReport, config: PipelineConfig) -> list[dict[str, Any]]:
    """Signed errors and 1-sigma of each matched shot, for the coverage of the reported sigmas.

    Errors are the result document's values against the renderer's exact release state (the same
    matching and the same comparison as ``exact_errors``). Sigmas: ``reported`` (the document's),
    ``no_focal`` (the engine's reprojection fit of the shot's own observations, focal length taken as
    exact) and ``with_focal`` (the same fit widened by uncertainty.with_focal_uncertainty); the two
    refits repeat the engine's (release found again on the document's observations), so they show
    the focal term's effect whether or not the engine applies it.
    """
    fps = float(result["video"]["fps"])
    readout = float(config.rolling_shutter_readout_s if config.rolling_shutter_readout_s is not None
                    else ci.rolling_shutter_readout_s)
    rows = []
    for _dt, s, t in matched_shots(result, shots_truth):
        v = np.asarray(t["release_velocity_mps"], dtype=float)
        speed, elev, azim = release_angles(v)
        err = {"speed_mps": s["speed_mps"] - speed, "elevation_deg": s["elevation_deg"] - elev,
               "azimuth_deg": s["azimuth_deg"] - azim,
               "position_m": list(np.asarray(s["release"]["position_m"], dtype=float)
                                  - np.asarray(t["release_position_m"], dtype=float))}
        row: dict[str, Any] = {"error": err, "reported": {k: s["uncertainty"][k] for k in COVERAGE_KEYS}}
        obs = tuple(Observation(int(o["frame"]), float(o["time_s"]), float(o["u"]), float(o["v"]),
                                float("nan") if o.get("radius_px") is None else float(o["radius_px"]),
                                o.get("source", "detected")) for o in s["observations"])
        flight = Flight(obs)
        rel = release.find_release(flight, fps)
        if rel.frame == s["release"]["frame"]:
            try:
                nominal = fit.fit_reprojection(flight, rel, report.pose, config,
                                               pose_covariance=report.pose_covariance, readout_s=readout)
                wide = uncertainty.with_focal_uncertainty(flight, rel, report, ci, config, nominal)
                if nominal.diagnostics.covariance_no_focal is not None:   # the engine already applied the term
                    nominal = replace(nominal, covariance=nominal.diagnostics.covariance_no_focal)
                row["no_focal"] = _sigmas(nominal, report, fps)
                row["with_focal"] = _sigmas(wide, report, fps)
                focal_ms, fit_ms = wide.diagnostics.focal_ms, nominal.diagnostics.elapsed_ms
                row["focal_ms"] = float("nan") if focal_ms is None else float(focal_ms)
                row["fit_ms"] = float("nan") if fit_ms is None else float(fit_ms)
                row["refit_speed_diff_mps"] = abs(float(np.linalg.norm(nominal.v0_mps)) - s["speed_mps"])
            except PipelineError:
                pass
        rows.append(row)
    return rows


def _z_values(rows: list[dict[str, Any]], key: str, which: str) -> np.ndarray:
    z = []
    for r in rows:
        sig = r.get(which, {}).get(key)
        if sig is None:
            continue
        e = r["error"][key]
        if key == "position_m":
            z.extend(ei / si for ei, si in zip(e, sig, strict=True) if si)
        elif sig:
            z.append(e / sig)
    return np.abs(np.asarray(z, dtype=float))


def print_coverage(rows: list[dict[str, Any]], focal_note: str) -> None:
    print("\n## Coverage of the reported 1-sigma (reprojection, against the exact release state)\n")
    print(f"z = error / sigma per shot (release position: per axis). Ideal: 68 % within 1 sigma, 95 % within "
          f"2, median |z| 0.67. {focal_note}\n")
    print("| quantity | sigmas | N | within 1 sigma | within 2 sigma | median abs(z) | median sigma |")
    print("|---|---|---|---|---|---|---|")
    for key in COVERAGE_KEYS:
        for which in SIGMA_SETS:
            z = _z_values(rows, key, which)
            sig = [v for r in rows for v in np.atleast_1d(r.get(which, {}).get(key) or []) if v is not None]
            if z.size == 0:
                continue
            print(f"| {key} | {which} | {z.size} | {100 * np.mean(z <= 1):.0f} % | {100 * np.mean(z <= 2):.0f} % | "
                  f"{np.median(z):.2f} | {np.median(sig):.4f} |")
    ms = [r["focal_ms"] for r in rows if "focal_ms" in r]
    fit_ms = [r["fit_ms"] for r in rows if "fit_ms" in r]
    if ms:
        print(f"\nfocal term: {np.median(ms):.1f} ms a shot (median; max {np.max(ms):.1f}), the fit itself "
              f"{np.median(fit_ms):.1f} ms; {len(ms)} of {len(rows)} shots refitted "
              f"(refit vs document speed within {max(r.get('refit_speed_diff_mps', 0) for r in rows):.4f} m/s)")


def run_scene(scene_path: str, gt_fit: str = "free") -> dict[str, Any]:
    path = Path(scene_path)
    t0 = time.perf_counter()
    clip_dir = render_cached(path)
    render_s = time.perf_counter() - t0
    truth = truth_io.load_truth(clip_dir / "truth.csv")
    shots_truth = json.loads((clip_dir / "shots.json").read_text())
    if isinstance(shots_truth, dict):
        shots_truth = shots_truth.get("shots", [])
    calib = json.loads((clip_dir / "calibration.json").read_text())
    out: dict[str, Any] = {"scene": path.stem, "render_s": render_s, "truth_shots": len(shots_truth)}
    # Both methods share one decode + tracking pass (they differ only in the 3D fit); the tracking
    # time is reported once. `monoshot analyze` runs exactly these two calls.
    t1 = time.perf_counter()
    info = video.probe(clip_dir / "clip.mp4")
    ci, report = prepare_calibration(calib, (info.width, info.height))
    info, observations = track_clip(clip_dir / "clip.mp4", config_from_options({}), info=info,
                                 radius_prior_px=ball_radius_at_rim_px(ci, report, config_from_options({})))
    out["track_s"] = time.perf_counter() - t1
    gt_params = gt_release.GtReleaseParams(fit_model=gt_fit)
    gt_shots = gt_release.find_gt_releases(truth_io.regrid(truth), gt_params)
    for method in METHODS:
        t2 = time.perf_counter()
        result = build_document(info, ci, report, observations, config_from_options({"method": method}))
        val = validate.validate(truth, result, offset_s=0.0, x_end=x_end_for(path), gt_params=gt_params,
                                gt_shots=gt_shots)
        out[method] = {"validation": val, "fit_s": time.perf_counter() - t2, "n_shots": len(result["shots"]),
                       "exact": exact_errors(result, shots_truth, result["video"]["fps"]),
                       "fps": result["video"]["fps"]}
        if method == "reprojection":
            out[method]["coverage"] = coverage_rows(result, shots_truth, ci, report, config_from_options({}))
            out["focal"] = {"sigma_rel": report.focal_sigma_rel, "source": report.focal_source,
                            "true_rel_error": float(json.loads(path.read_text()).get("calibration", {})
                                                    .get("intrinsics_rel_error", 0.0))}
    return out


def fmt_stats(stats: dict[str, float] | None, digits: int) -> str:
    if not stats or stats.get("mean") is None or not math.isfinite(stats["mean"]):
        return "n/a"
    sd = stats.get("sd")
    sd_txt = f"{sd:.{digits}f}" if sd is not None else "-"
    return f"{stats['mean']:.{digits}f} ± {sd_txt} (med {stats['median']:.{digits}f})"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=str(ROOT / "bench" / "scenes"))
    ap.add_argument("--only", nargs="*", help="scene names (file stems) to run")
    ap.add_argument("--jobs", type=int, default=2, help="scenes in parallel (processes)")
    ap.add_argument("--json", help="write all per-scene figures here")
    ap.add_argument("--gt-fit", choices=["free", "study"], default="free",
                    help="GT release parameters: 'study' fits the study's drag-only ODE (g 9.81, no buoyancy, "
                         "no lift), which is itself biased on a truth with Magnus lift and buoyancy; 'free' "
                         "also fits gravity and lift (see docs/validation.md)")
    args = ap.parse_args()
    scenes = sorted(Path(args.scenes).glob("*.json"))
    if args.only:
        scenes = [s for s in scenes if s.stem in set(args.only)]
    if not scenes:
        print(f"no scenes under {args.scenes}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(run_scene, [str(s) for s in scenes], [args.gt_fit] * len(scenes)))
    wall = time.perf_counter() - t0

    print(f"\n# monoshot accuracy benchmark: {len(scenes)} set-ups, "
          f"{sum(r['truth_shots'] for r in results)} shots, {wall:.0f} s wall\n")
    print("| scene | fps | truth shots | fixed-depth found | reprojection found | reprojection false |")
    print("|---|---|---|---|---|---|")
    for r in results:
        rv = r["reprojection"]["validation"]
        fv = r["fixed-depth"]["validation"]
        print(f"| {r['scene']} | {r['reprojection']['fps']:.2f} | {r['truth_shots']} | {fv['matched']} | "
              f"{rv['matched']} | {rv['false_shots']} |")

    pooled: dict[str, dict[str, Any]] = {}
    for method in METHODS:
        pooled[method] = metrics.combine(r[method]["validation"] for r in results)["metrics"]
    study = metrics.STUDY_TABLE_1
    print(f"\n## Section 5 metrics (mean ± SD (median)); truth release from the study's heuristic, "
          f"GT fit '{args.gt_fit}'\n")
    print("| metric | study (Table 1, N=67) | fixed-depth | reprojection |")
    print("|---|---|---|---|")
    for key, label, _scale, digits in ROWS:
        s = study.get(key)
        s_txt = f"{s['mean']:.{digits}f} ± {s['sd']:.{digits}f} (med {s['median']:.{digits}f})" if s else "n/a"
        print(f"| {label} | {s_txt} | {fmt_stats(pooled['fixed-depth'].get(key), digits)} | "
              f"{fmt_stats(pooled['reprojection'].get(key), digits)} |")
    n_truth = sum(r["truth_shots"] for r in results)
    for method in METHODS:
        matched = sum(r[method]["validation"]["matched"] for r in results)
        false = sum(r[method]["validation"]["false_shots"] for r in results)
        print(f"\n{method}: recall {matched}/{n_truth}, false shots {false}")

    print("\n## Against the renderer's exact release state (median / mean / worst)\n")
    print("| method | release time (frames) | release position (m) | speed (m/s) | elevation (deg) | azimuth (deg) |")
    print("|---|---|---|---|---|---|")
    for method in METHODS:
        rows = [e for r in results for e in r[method]["exact"]]
        cells = []
        for key in ("frames", "position_m", "speed_mps", "elevation_deg", "azimuth_deg"):
            vals = np.array([e[key] for e in rows]) if rows else np.array([np.nan])
            cells.append(f"{np.median(vals):.3f} / {np.mean(vals):.3f} / {np.max(vals):.3f}")
        print(f"| {method} | " + " | ".join(cells) + " |")
    cov_rows = [row for r in results for row in r["reprojection"]["coverage"]]
    focal = ", ".join(f"{r['scene']} fx {100 * r['focal']['true_rel_error']:+.1f} % "
                      f"(sigma {100 * r['focal']['sigma_rel']:.0f} % {r['focal']['source']})" for r in results)
    print_coverage(cov_rows, f"Focal lengths written in the calibrations vs the truth: {focal}.")
    render = sum(r["render_s"] for r in results)
    tracking = sum(r["track_s"] for r in results)
    fitting = sum(r[m]["fit_s"] for r in results for m in METHODS)
    print(f"\nrender {render:.0f} s (0 when cached), decode+track {tracking:.0f} s, fit {fitting:.1f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
