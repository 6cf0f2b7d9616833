"""The engine on real footage nobody rendered: every clip in ``../shared/real``, scored against our judgement.

    .venv/bin/python bench/real.py [--real-dir DIR] [--only STEM ...] [--jobs 2] [--overlays artifacts/real]
                                   [--json OUT.json] [--diagnose]

The clips are never part of the repository (other people's footage, no licence): this script looks for
them in ``--real-dir``, else ``$MONOSHOT_REAL_DIR``, else ``../shared/real`` next to the repository
root, and when they are not there it prints that it skipped and why, and exits 0.

For each clip (``*.mp4``/``*.mov`` at the top of that folder) it reads our judgement by eye,
``bench/real_judgements/<clip stem>.json`` (shots, release frames, outcomes; how each was judged is in
docs/real-judgements/<clip stem>.md), and our calibration, ``bench/real_calibrations/<clip stem>.json``
(made by hand from what the frame shows), runs ``analyze`` exactly as ``monoshot analyze`` does
(default options) and prints per clip: shots judged / found / false, each judged shot's release
frame error, speed, elevation, azimuth with their 1-sigma, and where the flight crosses the rim plane
(distance from the rim centre; a make must pass inside the ring's inner radius, 0.2286 m). A clip
without a calibration cannot be measured (the engine needs one) and is listed as such; a clip without
a judgement is run and its shots printed, unscored. The totals at the end are the real-footage goals:
every judged shot found where the ball is visible in flight, no false shot, release within 1 frame.

Matching: an engine shot belongs to the judged shot whose flight (release frame, or first flight
frame, to the last flight frame) contains the engine's release frame, within 15 frames before it;
an engine shot that belongs to none is false.

``--diagnose`` adds, for the two free-throw clips only, a clearly labelled run that is NOT the
engine as shipped (the classic detector's colour gate changed, and the tracked ball re-fitted from
the release we judged through ``analyze.refit_shot``): it separates the detector's, the release
finder's and the fit's errors (docs/real-footage.md). ``--overlays DIR`` draws the observations, the
fitted flight and the rim over frames of each clip (``artifacts/`` is gitignored).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from worker.pipeline import analyze, physics  # noqa: E402
from worker.pipeline import camera as calibration  # noqa: E402
from worker.pipeline.detect import classic  # noqa: E402
from worker.pipeline.track import tracker as track  # noqa: E402
from worker.pipeline.types import PhysicsParams, PipelineConfig  # noqa: E402
from worker.pipeline.video import decode as video  # noqa: E402

CALIB_DIR = ROOT / "bench" / "real_calibrations"
JUDGE_DIR = ROOT / "bench" / "real_judgements"
VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v")
#: --diagnose: the classic detector's parameters of the diagnostic run (see docs/real-footage.md)
DIAGNOSE: dict[str, dict[str, Any]] = {
    "freethrow-indoor-side-1080p60.mp4": {"sat_min": 80},
    "freethrow-outdoor-side-480p30.mp4": {"hue_ranges": ((0, 25), (110, 180)), "sat_min": 30, "val_min": 20},
}
RIM_INNER_RADIUS_M = 0.4572 / 2
# an engine release this many frames before a judged flight's first frame still belongs to it
MATCH_EARLY_FRAMES = 15
# the plausibility window of a free throw (only checked on shots judged "free throw")
SPEED_WINDOW_MPS = (6.5, 7.5)
ELEVATION_WINDOW_DEG = (45.0, 58.0)


def real_dir(explicit: str | None = None) -> tuple[Path | None, str]:
    """Where the real clips are, or None and why not."""
    candidates = [Path(explicit)] if explicit else []
    if os.environ.get("MONOSHOT_REAL_DIR"):
        candidates.append(Path(os.environ["MONOSHOT_REAL_DIR"]))
    candidates.append(ROOT.parent / "shared" / "real")
    for c in candidates:
        if c.is_dir() and clips_in(c):
            return c, ""
    return None, ("no real clips: none of " + ", ".join(str(c) for c in candidates)
                  + " holds a video (they are never committed; see docs/real-footage.md)")


def clips_in(folder: Path) -> list[Path]:
    """The shooting clips of a real-clip folder (its top level; rim-make-miss/ is another test set)."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)


def load_judgement(clip: Path) -> dict[str, Any] | None:
    path = JUDGE_DIR / (clip.stem + ".json")
    return json.loads(path.read_text()) if path.is_file() else None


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
            "outcome": (s.get("outcome") or {}).get("result"),
            "outcome_kind": (s.get("outcome") or {}).get("kind"),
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
    det = classic.ClassicBallDetector((info.width, info.height), classic.ClassicParams(**overrides))
    obs = track.track_video(video.iter_frames(clip), det, config, frame_count=info.frame_count)
    return analyze.build_document(info, ci, report, obs, config), obs


def analyze_shipped(clip: Path, calib: Path) -> tuple[dict[str, Any], list]:
    """``monoshot analyze`` (default options), keeping the tracked observations for the overlays."""
    config = PipelineConfig()
    info = video.probe(clip)
    ci, report = analyze.prepare_calibration(str(calib), (info.width, info.height))
    info, obs = analyze.track_clip(clip, config, info=info,
                                radius_prior_px=analyze.ball_radius_at_rim_px(ci, report, config))
    doc = analyze.build_document(info, ci, report, obs, config)
    analyze.add_outcomes(doc, clip, ci, report, config)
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


def match_shots(judged: list[dict[str, Any]], found: list[dict[str, Any]]) -> tuple[dict[int, int], list[int]]:
    """Judged shot id -> index of the engine shot that belongs to it, and the false engine shots."""
    taken: dict[int, int] = {}
    false: list[int] = []
    for k, s in enumerate(found):
        frame = s["release_frame"]
        best = None
        for j in judged:
            lo = j.get("release_frame") if j.get("release_frame") is not None else j.get("first_flight_frame")
            hi = j.get("last_flight_frame")
            if lo is None or hi is None or j["id"] in taken:
                continue
            if lo - MATCH_EARLY_FRAMES <= frame <= hi:
                d = abs(frame - lo)
                if best is None or d < best[0]:
                    best = (d, j["id"])
        if best is None:
            false.append(k)
        else:
            taken[best[1]] = k
    return taken, false


def score_clip(clip: Path, calib: Path | None, judgement: dict[str, Any] | None) -> dict[str, Any]:
    """Run the shipped engine on one clip and score it against the judgement (a worker process)."""
    row: dict[str, Any] = {"clip": clip.name, "judged": None, "found": None, "false": None, "shots": [],
                           "calibration": str(calib.name) if calib else None}
    judged = list((judgement or {}).get("shots", []))
    if judgement is not None:
        row["judged"] = len(judged)
        row["judged_visible"] = sum(1 for j in judged if j.get("ball_visible_in_flight", True))
    if calib is None:
        row["error"] = "no calibration (bench/real_calibrations/<stem>.json): the engine cannot measure it"
        return row
    t0 = time.perf_counter()
    try:
        doc, obs = analyze_shipped(clip, calib)
    except Exception as exc:  # a real clip that breaks the engine is a finding, printed, not a crash
        row["error"] = f"{type(exc).__name__}: {exc}"
        return row
    row["seconds"] = round(time.perf_counter() - t0, 1)
    summ = summarise(doc)
    row["warnings"] = summ["warnings"]
    row["n_observations"] = len(obs)
    row["n_tracks"] = len({o.track_id for o in obs})
    row["calibration_rms_px"] = summ["calibration_rms_px"]
    found = summ["shots"]
    row["found_total"] = len(found)
    row["engine_shots"] = found
    if judgement is None:
        return row
    taken, false = match_shots(judged, found)
    row["found"] = len(taken)
    row["false"] = len(false)
    row["false_shots"] = [found[k] for k in false]
    for j in judged:
        k = taken.get(j["id"])
        s = found[k] if k is not None else None
        err = (s["release_frame"] - j["release_frame"]
               if s is not None and j.get("release_frame") is not None else None)
        row["shots"].append({"id": j["id"], "judged_release": j.get("release_frame"), "outcome": j.get("outcome"),
                             "visible": j.get("ball_visible_in_flight", True), "shot_type": j.get("shot_type"),
                             "found": s is not None, "release_error_frames": err, "engine": s})
    return row


def _fmt_row(r: dict[str, Any]) -> list[str]:
    head = (f"{r['clip']}: judged {r['judged'] if r['judged'] is not None else '-'}, "
            f"found {r['found'] if r['found'] is not None else r.get('found_total', '-')}, "
            f"false {r['false'] if r['false'] is not None else '-'}")
    if r.get("error"):
        return [head + f"  [{r['error']}]"]
    lines = [head + f"  ({r['n_observations']} observations in {r['n_tracks']} tracks, "
             f"calibration {r['calibration_rms_px']:.2f} px, {r['seconds']} s)"]
    for sh in r["shots"]:
        s = sh["engine"]
        if s is None:
            lines.append(f"  shot {sh['id']} (release {sh['judged_release']}, {sh['outcome']}"
                         f"{'' if sh['visible'] else ', ball not visible in flight'}): NOT FOUND")
            continue
        rim = s["rim"]
        rim_txt = ("rim plane not crossed" if rim is None else
                   f"rim {rim['distance_m']:.3f} m {'inside' if rim['inside'] else 'OUTSIDE'}")
        err = sh["release_error_frames"]
        sig = s["sigma"]
        lines.append(f"  shot {sh['id']} ({sh['outcome']}): release {s['release_frame']} vs {sh['judged_release']} "
                     f"({'-' if err is None else f'{err:+d}'} fr), {s['speed_mps']:.2f}±{sig['speed_mps'] or 0:.2f} m/s, "
                     f"{s['elevation_deg']:.1f}±{sig['elevation_deg'] or 0:.1f} deg, "
                     f"az {s['azimuth_deg']:.1f} deg, fit {s['rmse_px']:.2f} px, {rim_txt}, "
                     f"outcome {s.get('outcome')} ({s.get('outcome_kind')})")
    for s in r.get("false_shots", []):
        lines.append(f"  FALSE shot: release {s['release_frame']}, {s['speed_mps']:.2f} m/s, "
                     f"{s['elevation_deg']:.1f} deg (obs {s['first_obs_frame']}-{s['last_obs_frame']})")
    if r["judged"] is None:
        for s in r["engine_shots"]:
            lines.append(f"  (unjudged) release {s['release_frame']}, {s['speed_mps']:.2f} m/s, "
                         f"{s['elevation_deg']:.1f} deg")
    return lines


def totals(rows: list[dict[str, Any]]) -> dict[str, Any]:
    shots = [sh for r in rows for sh in r["shots"]]
    visible = [sh for sh in shots if sh["visible"]]
    timed = [sh for sh in shots if sh["release_error_frames"] is not None]
    makes = [sh for sh in shots if sh["found"] and sh["outcome"] == "make" and sh["engine"]["rim"] is not None]
    return {
        "clips": len(rows), "clips_measured": sum(1 for r in rows if not r.get("error")),
        "judged": len(shots), "judged_visible": len(visible),
        "found": sum(1 for sh in shots if sh["found"]), "found_visible": sum(1 for sh in visible if sh["found"]),
        "false": sum(r["false"] or 0 for r in rows),
        "release_within_1": sum(1 for sh in timed if abs(sh["release_error_frames"]) <= 1), "release_timed": len(timed),
        "median_abs_release_error": (float(np.median([abs(sh["release_error_frames"]) for sh in timed]))
                                     if timed else None),
        "makes_inside": sum(1 for sh in makes if sh["engine"]["rim"]["inside"]), "makes_crossing": len(makes),
        # make or miss against our judgement, over found shots judged make or miss: right / decided
        "outcome_judged": len(judged_oc := [sh for sh in shots if sh["found"] and sh["outcome"] in ("make", "miss")]),
        "outcome_decided": sum(1 for sh in judged_oc if sh["engine"].get("outcome") in ("make", "miss")),
        "outcome_right": sum(1 for sh in judged_oc if sh["engine"].get("outcome") == sh["outcome"]),
    }


def run_diagnose(clip: Path, calib: Path, judgement: dict[str, Any] | None, overlays: str | None) -> None:
    """The --diagnose run of one free-throw clip (NOT the engine as shipped)."""
    doc, obs = analyze_diagnostic(clip, calib, DIAGNOSE[clip.name])
    summ = summarise(doc)
    print(f"{clip.name} [diagnose]: {summ['n_shots']} shot(s)")
    for s in summ["shots"]:
        print(_fmt_shot(s))
    judged = (judgement or {}).get("shots", [{}])[0].get("release_frame")
    base = _track_as_shot(obs, judged, clip)
    if judged is not None and base is not None:
        info = video.probe(clip)
        fixed = analyze.refit_shot(base, str(calib), doc["options"], release_frame=judged,
                                   video_size=(info.width, info.height))
        fsumm = summarise(dict(doc, shots=[fixed]))
        print(f"  re-fitted with the release at frame {judged} (judged by eye):")
        print(_fmt_shot(fsumm["shots"][0]))
        print(f"  prediction check: {predicted_vs_later_track(fixed, obs, calib, clip)}")
    if overlays:
        for p in draw_overlays(clip, doc, obs, calib, Path(overlays), "diagnose"):
            print(f"  overlay: {p}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real-dir", help="folder with the real clips (default: ../shared/real)")
    ap.add_argument("--only", nargs="*", help="clip stems (or parts of them) to run")
    ap.add_argument("--jobs", type=int, default=2, help="clips analysed in parallel (processes)")
    ap.add_argument("--overlays", help="write overlay PNGs into this folder (e.g. artifacts/real)")
    ap.add_argument("--json", help="write the per-clip rows and the totals here")
    ap.add_argument("--diagnose", action="store_true",
                    help="also the diagnostic runs of the two free-throw clips (not the engine as shipped)")
    args = ap.parse_args(argv)
    where, why = real_dir(args.real_dir)
    if where is None:
        print(f"bench/real.py: skipped: {why}")
        return 0
    clips = [c for c in clips_in(where) if not args.only or any(o in c.stem for o in args.only)]
    jobs = []
    for clip in clips:
        calib = CALIB_DIR / (clip.stem + ".json")
        jobs.append((clip, calib if calib.is_file() else None, load_judgement(clip)))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = list(pool.map(score_clip, *zip(*jobs, strict=True)))
    print(f"# monoshot on {len(rows)} real clips ({where}), default options, {time.perf_counter() - t0:.0f} s wall\n")
    for r in rows:
        for line in _fmt_row(r):
            print(line)
    tot = totals(rows)
    print("\n| clips measured | judged shots (ball visible) | found (of visible) | false | release within 1 frame "
          "| median abs release error | makes crossing inside the ring | make/miss right (decided, of judged) |")
    print("|---|---|---|---|---|---|---|---|")
    med = tot["median_abs_release_error"]
    print(f"| {tot['clips_measured']}/{tot['clips']} | {tot['judged']} ({tot['judged_visible']}) | {tot['found']} "
          f"({tot['found_visible']}) | {tot['false']} | {tot['release_within_1']}/{tot['release_timed']} | "
          f"{'-' if med is None else f'{med:.1f} fr'} | {tot['makes_inside']}/{tot['makes_crossing']} | "
          f"{tot['outcome_right']} ({tot['outcome_decided']} of {tot['outcome_judged']}) |")
    for clip, calib, judgement in jobs:
        if args.diagnose and clip.name in DIAGNOSE and calib is not None:
            run_diagnose(clip, calib, judgement, args.overlays)
        if args.overlays and calib is not None:
            doc, obs = analyze_shipped(clip, calib)
            for p in draw_overlays(clip, doc, obs, calib, Path(args.overlays), "engine"):
                print(f"  overlay: {p}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "totals": tot}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
