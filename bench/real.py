"""The engine on real footage nobody rendered: the two phone clips in ``../shared/real``.

    .venv/bin/python bench/real.py [--real-dir DIR] [--overlays artifacts/real] [--json OUT.json]
                                   [--diagnose]

The clips are never part of the repository (other people's footage, no licence): this script looks for
them in ``--real-dir``, else ``$MONOSHOT_REAL_DIR``, else ``../shared/real`` next to the repository
root, and when they are not there it prints that it skipped and why, and exits 0.

For each clip with a calibration in ``bench/real_calibrations/<clip stem>.json`` (made by hand from
what the frame shows, see docs/real-footage.md) it runs ``analyze.analyze_video`` exactly as
``monoshot analyze`` does and prints what we can check without ground truth:

- the number of shots (each clip holds exactly one free throw);
- release frame and time, speed, elevation, azimuth with their 1-sigma, fit RMS in pixels;
- where the flight comes down through the rim plane and its distance from the rim centre (the indoor
  shot is a make: the ball's centre must pass within the inner radius, 0.2286 m);
- the plausibility window of a free throw (6.5-7.5 m/s, 45-58 deg);
- the warnings.

``--diagnose`` adds a second, clearly labelled run per clip that is NOT the engine as shipped: the same
stages with the classic detector's colour gate changed as ``CLIPS[...]["diagnose"]`` says (indoor:
saturation floor 80 instead of 90; outdoor: purple-grey hues and a low floor for a backlit ball), to
show what the later stages make of the flight when the detector sees the ball; where we judged the
release frame by eye, the tracked ball (the track through the release, or starting within a second after it, up to
where a parabola stops explaining it) is also re-fitted from that frame (``analyze.refit_shot``, the review page's "coach's
correction" path), which separates the release finder's error from the fit's. ``--overlays DIR`` draws the tracked
observations, the fitted trajectory (projected with ``calibration.project_points``) and the rim over
frames of each clip and saves PNGs there (``artifacts/`` is gitignored).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from worker.pipeline import analyze, physics  # noqa: E402
from worker.pipeline.camera import calibration  # noqa: E402
from worker.pipeline.detect import detectors as detect  # noqa: E402
from worker.pipeline.track import tracker as track  # noqa: E402
from worker.pipeline.types import PhysicsParams, PipelineConfig  # noqa: E402
from worker.pipeline.video import decode as video  # noqa: E402

CALIB_DIR = ROOT / "bench" / "real_calibrations"
#: clip file -> what we know about it without truth
CLIPS: dict[str, dict[str, Any]] = {
    # release_frame: the first free-flight frame judged by eye on the frames (docs/real-footage.md)
    # diagnose: the classic detector's parameters of the --diagnose run (see docs/real-footage.md)
    "freethrow-indoor-side-1080p60.mp4": {"shots": 1, "make": True, "release_frame": 4,
                                          "diagnose": {"sat_min": 80}},
    "freethrow-outdoor-side-480p30.mp4": {"shots": 1, "make": None, "release_frame": 97,
                                          "diagnose": {"hue_ranges": ((0, 25), (110, 180)), "sat_min": 30,
                                                       "val_min": 20}},
}
RIM_INNER_RADIUS_M = 0.4572 / 2
SPEED_WINDOW_MPS = (6.5, 7.5)
ELEVATION_WINDOW_DEG = (45.0, 58.0)


def real_dir(explicit: str | None = None) -> tuple[Path | None, str]:
    """Where the real clips are, or None and why not."""
    candidates = [Path(explicit)] if explicit else []
    if os.environ.get("MONOSHOT_REAL_DIR"):
        candidates.append(Path(os.environ["MONOSHOT_REAL_DIR"]))
    candidates.append(ROOT.parent / "shared" / "real")
    for c in candidates:
        if c.is_dir() and any((c / name).is_file() for name in CLIPS):
            return c, ""
    return None, ("no real clips: none of " + ", ".join(str(c) for c in candidates)
                  + f" holds {' or '.join(CLIPS)} (they are never committed; see docs/real-footage.md)")


def rim_pass(shot: dict[str, Any]) -> dict[str, Any] | None:
    """Where the flight comes down through the rim plane, from the engine's rim metrics."""
    rim = shot.get("rim")
    if not rim:
        return None
    d = math.hypot(rim["depth_m"], rim["left_right_m"])
    return {"distance_m": d, "depth_m": rim["depth_m"], "left_right_m": rim["left_right_m"],
            "entry_angle_deg": rim["entry_angle_deg"], "inside": d < RIM_INNER_RADIUS_M,
            "rim_centre_m": rim["rim_centre_m"]}


def summarise(doc: dict[str, Any]) -> dict[str, Any]:
    """The figures we check without truth, one dict per clip."""
    shots = []
    for s in doc["shots"]:
        unc = s.get("uncertainty", {})
        shots.append({
            "release_frame": s["release"]["frame"], "release_time_s": s["release"]["time_s"],
            "release_position_m": s["release"]["position_m"],
            "release_confidence": s["release"].get("confidence"),
            "speed_mps": s["speed_mps"], "elevation_deg": s["elevation_deg"], "azimuth_deg": s["azimuth_deg"],
            "sigma": {k: unc.get(k) for k in ("speed_mps", "elevation_deg", "azimuth_deg")},
            "rmse_px": s["fit"]["rmse_px"], "n_points": s["fit"]["n_points"],
            "first_obs_frame": s["observations"][0]["frame"] if s["observations"] else None,
            "last_obs_frame": s["observations"][-1]["frame"] if s["observations"] else None,
            "rim": rim_pass(s),
            "in_speed_window": SPEED_WINDOW_MPS[0] <= s["speed_mps"] <= SPEED_WINDOW_MPS[1],
            "in_elevation_window": ELEVATION_WINDOW_DEG[0] <= s["elevation_deg"] <= ELEVATION_WINDOW_DEG[1],
        })
    cal = doc["calibration"]
    return {"n_shots": len(shots), "shots": shots, "warnings": doc["warnings"],
            "calibration_rms_px": cal.get("reprojection_error_px"),
            "camera_position_m": cal.get("camera_position_m"), "fx": cal.get("intrinsics", {}).get("fx")}


def analyze_diagnostic(clip: Path, calib: Path, overrides: dict[str, Any]) -> tuple[dict[str, Any], list]:
    """The engine's stages with the classic detector's parameters changed (NOT the shipped engine)."""
    config = PipelineConfig()
    info = video.probe(clip)
    ci, report = analyze.prepare_calibration(str(calib), (info.width, info.height))
    det = detect.ClassicBallDetector((info.width, info.height), detect.ClassicParams(**overrides))
    obs = track.track_video(video.iter_frames(clip), det, config, frame_count=info.frame_count)
    return analyze.build_document(info, ci, report, obs, config), obs


def analyze_shipped(clip: Path, calib: Path) -> tuple[dict[str, Any], list]:
    """``monoshot analyze`` (default options), keeping the tracked observations for the overlays."""
    config = PipelineConfig()
    info, obs = analyze.track_clip(clip, config)
    ci, report = analyze.prepare_calibration(str(calib), (info.width, info.height))
    doc = analyze.build_document(info, ci, report, obs, config)
    # the same as analyze_video (which re-tracks): checked so this script never drifts from it
    return doc, obs


def predicted_vs_later_track(shot: dict[str, Any], obs: list, calib: Path, clip: Path) -> dict[str, Any] | None:
    """A check without truth: carry the fitted flight on past its tracked part and compare it with the
    ball detected later by another track (the indoor ball leaves the top of the frame at its apex and
    is tracked again near the rim). Returns the per-frame pixel distances, or None if nothing matches."""
    rel = shot["release"]
    if "velocity_mps" not in rel or not shot["observations"]:
        return None
    info = video.probe(clip)
    ci, report = analyze.prepare_calibration(str(calib), (info.width, info.height))
    last = shot["observations"][-1]["frame"]
    later = [o for o in obs if o.source == "detected" and last < o.frame <= last + int(1.2 * info.fps_float)]
    if not later:
        return None
    ts = np.array([o.time_s for o in later])
    xyz = physics.simulate(np.asarray(rel["position_m"]), np.asarray(rel["velocity_mps"]), ts, PhysicsParams(),
                           rel["time_s"])
    uv = calibration.project_points(report.pose, calibration.from_user_frame(xyz, ci.handedness))
    d = np.hypot(uv[:, 0] - np.array([o.u for o in later]), uv[:, 1] - np.array([o.v for o in later]))
    # only detections near the prediction are the same ball (the shooter's hands, a second ball are not)
    near = [(o.frame, float(e), float(o.radius_px)) for o, e in zip(later, d, strict=True) if e < 4.0 * o.radius_px]
    if not near:
        return None
    return {"frames": [f for f, _, _ in near], "distance_px": [round(e, 1) for _, e, _ in near],
            "median_px": float(np.median([e for _, e, _ in near])),
            "median_radius_px": float(np.median([r for _, _, r in near]))}


def _track_as_shot(obs: list, release_frame: int | None, clip: Path) -> dict[str, Any] | None:
    """The ball's track through the release (or starting within a second after it), as a shot's
    observations, up to where it stops being one free flight."""
    if release_frame is None:
        return None
    fps = video.probe(clip).fps_float
    tracks: dict[int, list] = {}
    for o in obs:
        tracks.setdefault(o.track_id, []).append(o)
    cands = [t for t in tracks.values()
             if t[0].frame <= release_frame + fps and t[-1].frame > release_frame + 5]
    if not cands:
        return None
    best = max(cands, key=lambda t: sum(o.source == "detected" for o in t))
    # keep the free part: the longest prefix a parabola per coordinate explains within 2 px + 0.1 radius
    # (after it the ball hits the rim or is held)
    det = [o for o in best if o.source == "detected" and math.isfinite(o.radius_px)]
    n = min(8, len(det))
    while n < len(det):
        t = np.array([o.time_s for o in det[: n + 1]])
        res = max(float(np.max(np.abs(np.polyval(np.polyfit(t, c, 2), t) - c)))
                  for c in (np.array([o.u for o in det[: n + 1]]), np.array([o.v for o in det[: n + 1]])))
        if res > 2.0 + 0.1 * float(np.median([o.radius_px for o in det[: n + 1]])):
            break
        n += 1
    last = det[n - 1].frame if det else best[-1].frame
    return {"observations": [{"frame": o.frame, "time_s": o.time_s, "u": o.u, "v": o.v,
                              "radius_px": o.radius_px if math.isfinite(o.radius_px) else None,
                              "source": o.source} for o in best if o.frame <= last]}


def _fmt_shot(s: dict[str, Any]) -> str:
    sig = s["sigma"]

    def pm(v: float, e: float | None, d: int) -> str:
        return f"{v:.{d}f}" + (f"±{e:.{d}f}" if e is not None else "")

    rim = s["rim"]
    rim_txt = ("rim plane: not crossed" if rim is None else
               f"rim plane: {rim['distance_m']:.3f} m from the centre (depth {rim['depth_m']:+.3f}, "
               f"left-right {rim['left_right_m']:+.3f}) {'INSIDE' if rim['inside'] else 'OUTSIDE'} the ring, "
               f"entry {rim['entry_angle_deg']:.1f} deg")
    return (f"  release frame {s['release_frame']} ({s['release_time_s']:.3f} s, conf "
            f"{s['release_confidence']}) at {np.round(s['release_position_m'], 2).tolist()} m; "
            f"speed {pm(s['speed_mps'], sig['speed_mps'], 2)} m/s "
            f"{'ok' if s['in_speed_window'] else 'OUT of 6.5-7.5'}; "
            f"elevation {pm(s['elevation_deg'], sig['elevation_deg'], 1)} deg "
            f"{'ok' if s['in_elevation_window'] else 'OUT of 45-58'}; "
            f"azimuth {pm(s['azimuth_deg'], sig['azimuth_deg'], 1)} deg; fit {s['rmse_px']:.2f} px "
            f"on {s['n_points']} points (obs frames {s['first_obs_frame']}-{s['last_obs_frame']})\n  {rim_txt}")


def draw_overlays(clip: Path, doc: dict[str, Any], obs: list, calib: Path, out_dir: Path, tag: str) -> list[Path]:
    """Observations (all tracks), fitted trajectory and rim over two frames of the clip."""
    out_dir.mkdir(parents=True, exist_ok=True)
    info = video.probe(clip)
    ci, report = analyze.prepare_calibration(str(calib), (info.width, info.height))
    pose = report.pose
    written = []
    frames = [0]
    for s in doc["shots"]:
        frames.append(int(s["release"]["frame"]))
        rim = s.get("rim")
        if rim:
            frames.append(int(round(rim["time_s"] * info.fps_float)))
    frames = sorted({min(max(0, f), info.frame_count - 1) for f in frames})
    thick = max(1, info.height // 540)
    for f in frames:
        img = video.read_frame(clip, f).copy()
        # calibration points: clicked (magenta cross) vs solved projection (green circle)
        world = np.array([p.world for p in ci.points], dtype=np.float64)
        world_int = calibration.from_user_frame(world, ci.handedness)
        proj = calibration.project_points(pose, world_int)
        for p, q in zip(ci.points, proj, strict=True):
            cv2.drawMarker(img, (int(round(p.image[0])), int(round(p.image[1]))), (255, 0, 255),
                           cv2.MARKER_CROSS, 6 * thick, 1)
            cv2.circle(img, (int(round(q[0])), int(round(q[1]))), 3 * thick, (0, 255, 0), 1)
        for o in obs:
            col = (0, 200, 255) if o.source == "detected" else (160, 160, 160)
            r = o.radius_px if math.isfinite(o.radius_px) else 2
            cv2.circle(img, (int(round(o.u)), int(round(o.v))), max(1, int(round(r))), col, 1)
        for s in doc["shots"]:
            traj = np.array([t["position_m"] for t in s["trajectory"]], dtype=np.float64)
            if len(traj):
                uv = calibration.project_points(pose, calibration.from_user_frame(traj, ci.handedness))
                cv2.polylines(img, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], False, (0, 0, 255), thick)
                rel = uv[0]
                cv2.drawMarker(img, (int(rel[0]), int(rel[1])), (0, 0, 255), cv2.MARKER_TILTED_CROSS, 12 * thick,
                               thick)
            rel = s["release"]
            if "velocity_mps" in rel:
                # the fitted flight carried on past the tracked part (to the rim plane and beyond), with the
                # engine's drag model (lift left out: this is a picture, not a measurement); dotted
                t_end = rel["time_s"] + 1.2
                ts = np.arange(rel["time_s"], t_end, 1.0 / info.fps_float)
                xyz = physics.simulate(np.asarray(rel["position_m"]), np.asarray(rel["velocity_mps"]), ts,
                                       PhysicsParams(), rel["time_s"])
                xyz = xyz[xyz[:, 1] > 0.0]
                uv = calibration.project_points(pose, calibration.from_user_frame(xyz, ci.handedness))
                for a in uv[::2]:
                    cv2.circle(img, (int(round(a[0])), int(round(a[1]))), thick, (0, 0, 255), -1)
            rim = s.get("rim")
            if rim:
                c = np.asarray(rim["rim_centre_m"], dtype=np.float64)
                th = np.linspace(0, 2 * np.pi, 120)
                ring = np.c_[c[0] + RIM_INNER_RADIUS_M * np.cos(th), np.full_like(th, c[1]),
                             c[2] + RIM_INNER_RADIUS_M * np.sin(th)]
                uv = calibration.project_points(pose, calibration.from_user_frame(ring, ci.handedness))
                cv2.polylines(img, [np.round(uv).astype(np.int32).reshape(-1, 1, 2)], True, (255, 255, 0), 1)
                cp = calibration.project_points(pose, calibration.from_user_frame(
                    np.asarray([rim["position_m"]], dtype=np.float64), ci.handedness))[0]
                cv2.circle(img, (int(cp[0]), int(cp[1])), 4 * thick, (255, 255, 0), -1)
        cv2.putText(img, f"{clip.stem} {tag} frame {f}", (10, 30 * thick), cv2.FONT_HERSHEY_SIMPLEX,
                    0.7 * thick, (0, 255, 255), thick)
        path = out_dir / f"{clip.stem}-{tag}-f{f:03d}.png"
        cv2.imwrite(str(path), img)
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real-dir", help="folder with the real clips (default: ../shared/real)")
    ap.add_argument("--overlays", help="write overlay PNGs into this folder (e.g. artifacts/real)")
    ap.add_argument("--json", help="write the per-clip summaries here")
    ap.add_argument("--diagnose", action="store_true",
                    help="also run with each clip's detector overrides (diagnostic only, not the engine)")
    args = ap.parse_args(argv)
    where, why = real_dir(args.real_dir)
    if where is None:
        print(f"bench/real.py: skipped: {why}")
        return 0
    out: dict[str, Any] = {}
    for name, known in CLIPS.items():
        clip = where / name
        calib = CALIB_DIR / (Path(name).stem + ".json")
        if not clip.is_file() or not calib.is_file():
            print(f"{name}: skipped ({'no clip' if not clip.is_file() else 'no calibration ' + str(calib)})")
            continue
        tags = ["engine"] + (["diagnose"] if args.diagnose else [])
        for tag in tags:
            doc, obs = (analyze_shipped(clip, calib) if tag == "engine"
                        else analyze_diagnostic(clip, calib, known["diagnose"]))
            summ = summarise(doc)
            summ["expected"] = known
            out[f"{name}:{tag}"] = summ
            print(f"{name} [{tag}]: {summ['n_shots']} shot(s) (expected {known['shots']}); calibration "
                  f"{summ['calibration_rms_px']:.2f} px, fx {summ['fx']:.0f}, camera "
                  f"{np.round(summ['camera_position_m'], 2).tolist()} m; {len(obs)} observations in "
                  f"{len({o.track_id for o in obs})} tracks")
            for s in summ["shots"]:
                print(_fmt_shot(s))
            if doc["shots"]:
                summ["prediction_check"] = predicted_vs_later_track(doc["shots"][0], obs, calib, clip)
                print(f"  prediction check: {summ['prediction_check']}")
            # the tracked ball itself (not the splitter's flights, which may cut or duplicate it)
            base = _track_as_shot(obs, known.get("release_frame"), clip)
            if tag != "engine" and known.get("release_frame") is not None and base is not None:
                info = video.probe(clip)
                fixed = analyze.refit_shot(base, str(calib), doc["options"],
                                           release_frame=known["release_frame"],
                                           video_size=(info.width, info.height))
                fdoc = dict(doc, shots=[fixed])
                fsumm = summarise(fdoc)
                fsumm["prediction_check"] = predicted_vs_later_track(fixed, obs, calib, clip)
                out[f"{name}:{tag}+release{known['release_frame']}"] = fsumm
                print(f"  re-fitted with the release at frame {known['release_frame']} (judged by eye):")
                print(_fmt_shot(fsumm["shots"][0]))
                print(f"  prediction check: {fsumm['prediction_check']}")
                if args.overlays:
                    for p in draw_overlays(clip, fdoc, obs, calib, Path(args.overlays),
                                           f"{tag}-release{known['release_frame']}"):
                        print(f"  overlay: {p}")
            for w in summ["warnings"]:
                print(f"  warning: {w}")
            if args.overlays:
                for p in draw_overlays(clip, doc, obs, calib, Path(args.overlays), tag):
                    print(f"  overlay: {p}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
