"""Hard-hand release benchmark: the engine on held balls partly hidden by the hands.

    .venv/bin/python bench/hard_hand.py [--scenes bench/scenes_hard] [--only NAME ...] [--jobs 1]
                                        [--options '{"pose_model": "blazepose"}'] [--json out.json] [--shots]
                                        [--no-hand]

For every scene under bench/scenes_hard/ (fingers hiding 20-50 % of the held ball, two-hand set shots,
follow-throughs that stay near the ball, slow shutters and low bitrates: docs/scenes.md, "The hard
hand") it renders the clip (cached under bench/.cache/<scene>-<hash of the scene and the renderer>/),
runs the engine as ``monoshot analyze`` does (``analyze.analyze_video``, default options unless
``--options`` gives others) and compares each shot with the renderer's EXACT release (shots.json:
the time contact ends), matched one to one within 0.5 s, closest pairs first:

- shots found / missed / false;
- release error in frames, (engine time - true time) x fps: median and mean of its absolute value and
  the signed mean (positive: late);
- the release methods the engine reported (kinematic, kinematic:fading, kinematic:track-start,
  kinematic:held-tail, ...);
- speed, elevation and azimuth errors: the engine's reported values (at its release) against the true
  release velocity, mean absolute and signed mean.

Targets (the issue this suite comes from): release median <= 0.5 frame and mean <= 1 frame, speed
<= 0.05 m/s and elevation <= 0.5 deg mean absolute error. ``--shots`` prints every matched shot;
``--no-hand`` runs the control (the same scenes without the hand options, cached as control_<scene>),
which separates what the hand costs from what the blur and the bitrate cost.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from worker.pipeline import physics  # noqa: E402
from worker.pipeline.analyze import analyze_video  # noqa: E402
from worker.pipeline.options import config_from_options  # noqa: E402
from worker.pipeline.physics import release_angles  # noqa: E402
from worker.pipeline.types import PhysicsParams  # noqa: E402
from worker.synth import clip as synth  # noqa: E402
from worker.validation.validate import result_physics  # noqa: E402

CACHE = ROOT / "bench" / ".cache"
MATCH_S = 0.5
HELD_MIN_FRAMES = 5   # a shot whose track holds this many frames before release has its held ball tracked
TARGETS = {"median_frames": 0.5, "mean_frames": 1.0, "speed_mps": 0.05, "elevation_deg": 0.5}


HAND_KEYS = ("finger_cover", "two_hand", "follow_through")


def scene_doc(scene_path: Path, no_hand: bool) -> tuple[str, bytes, dict[str, Any]]:
    """(name, bytes for the cache key, scene dict); ``no_hand`` strips the hand options (the control:
    the same cameras, blur, bitrate and seeds without the hand in the way)."""
    raw = scene_path.read_bytes()
    doc = json.loads(raw)
    if not no_hand:
        return scene_path.stem, raw, doc
    for shot in doc.get("shots", []):
        for key in HAND_KEYS:
            shot.pop(key, None)
    doc["name"] = f"control_{doc.get('name', scene_path.stem)}"
    return f"control_{scene_path.stem}", json.dumps(doc, sort_keys=True).encode(), doc


def scene_hash(scene_bytes: bytes) -> str:
    """Cache key: the scene and the renderer's sources (worker/synth), so a renderer change re-renders."""
    h = hashlib.sha256(scene_bytes)
    for src in sorted((ROOT / "worker" / "synth").glob("*.py")):
        h.update(src.read_bytes())
    return h.hexdigest()[:16]


def render_cached(name: str, scene_bytes: bytes, scene: dict[str, Any]) -> tuple[Path, float]:
    """The rendered clip's folder and the render time (0 when cached)."""
    out = CACHE / f"{name}-{scene_hash(scene_bytes)}"
    if (out / "clip.mp4").is_file() and (out / "shots.json").is_file():
        return out, 0.0
    t0 = time.perf_counter()
    tmp = out.with_name(out.name + ".tmp")
    tmp.mkdir(parents=True, exist_ok=True)
    synth.render_scene(synth.load_scene(scene), tmp)
    tmp.replace(out)
    return out, time.perf_counter() - t0


def match(engine: list[dict[str, Any]], truth: list[dict[str, Any]]) -> tuple[list[tuple[int, int]], int]:
    """One-to-one pairs (engine index, truth index) within MATCH_S, closest first; and the false count."""
    pairs = sorted((abs(s["release"]["time_s"] - t["release_time_s"]), i, j)
                   for i, s in enumerate(engine) for j, t in enumerate(truth)
                   if abs(s["release"]["time_s"] - t["release_time_s"]) <= MATCH_S)
    used_e: set[int] = set()
    used_t: set[int] = set()
    out = []
    for _d, i, j in pairs:
        if i not in used_e and j not in used_t:
            used_e.add(i)
            used_t.add(j)
            out.append((i, j))
    return sorted(out, key=lambda p: p[1]), len(engine) - len(used_e)


def shot_row(scene: str, s: dict[str, Any], t: dict[str, Any], fps: float, phys: PhysicsParams) -> dict[str, Any]:
    """One matched shot: release error in frames (signed, + late), method, release-state errors (signed),
    ``track_from``: the shot's first detected observation less the true release frame, and ``held_frames``:
    its detected observations before the true release frame (the held ball in the shot's track). ``at_true``: the engine's fitted flight evaluated at the true
    release time (its own physics and fitted lift), against the true velocity: the fit's error without
    the release time's."""
    speed, elev, azim = release_angles(np.asarray(t["release_velocity_mps"], dtype=float))
    hard = t.get("hard_hand", {})
    detected = [o["frame"] for o in s.get("observations", []) if o.get("source", "detected") == "detected"]
    at_true: dict[str, float] = {}
    rel = s["release"]
    if rel.get("velocity_mps") is not None and rel.get("position_m") is not None:
        lift = (s.get("fit") or {}).get("lift_linear_per_s") or 0.0
        _p, v = physics.state_at(np.asarray(rel["position_m"], dtype=float), np.asarray(rel["velocity_mps"], dtype=float),
                                 float(t["release_time_s"]), phys, float(rel["time_s"]), lift_linear=float(lift))
        sp, el, az = release_angles(v)
        at_true = {"speed_mps": sp - speed, "elevation_deg": el - elev, "azimuth_deg": az - azim}
    return {"scene": scene, "truth_index": t["index"], "push": t["push"], "hand": t["hand"],
            "finger_cover": hard.get("finger_cover", 0.0), "two_hand": hard.get("two_hand", False),
            "follow_through": hard.get("follow_through", "away"),
            "true_frame": t["release_frame"], "engine_frame": s["release"]["frame"],
            "frames": (s["release"]["time_s"] - t["release_time_s"]) * fps,
            "method": s["release"].get("method", "?"),
            "track_from": (min(detected) - t["release_frame"]) if detected else None,
            "held_frames": sum(1 for f in detected if f < t["release_frame"]),
            "speed_mps": s["speed_mps"] - speed, "elevation_deg": s["elevation_deg"] - elev,
            "azimuth_deg": s["azimuth_deg"] - azim, "at_true": at_true}


def run_scene(scene_path: str, options_json: str, no_hand: bool = False) -> dict[str, Any]:
    name, scene_bytes, scene = scene_doc(Path(scene_path), no_hand)
    clip_dir, render_s = render_cached(name, scene_bytes, scene)
    truth = json.loads((clip_dir / "shots.json").read_text())
    t0 = time.perf_counter()
    result = analyze_video(clip_dir / "clip.mp4", clip_dir / "calibration.json",
                           config_from_options(json.loads(options_json)))
    analyze_s = time.perf_counter() - t0
    fps = float(result["video"]["fps"])
    pairs, false = match(result["shots"], truth["shots"])
    phys = result_physics(result)
    rows = [shot_row(name, result["shots"][i], truth["shots"][j], fps, phys) for i, j in pairs]
    return {"scene": name, "fps": fps, "size": f"{result['video']['width']}x{result['video']['height']}",
            "truth_shots": len(truth["shots"]), "truth_pushes": [t["push"] for t in truth["shots"]],
            "found": len(pairs), "false": false, "rows": rows,
            "render_s": render_s, "analyze_s": analyze_s, "warnings": result.get("warnings", [])}


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Release error (frames) median/mean of |e| and signed mean; release-state errors; method counts."""
    if not rows:
        return {"n": 0}
    fr = np.array([r["frames"] for r in rows])
    out: dict[str, Any] = {"n": len(rows), "median_frames": float(np.median(np.abs(fr))),
                           "mean_frames": float(np.mean(np.abs(fr))), "signed_frames": float(np.mean(fr)),
                           "worst_frames": float(np.max(np.abs(fr)))}
    for key in ("speed_mps", "elevation_deg", "azimuth_deg"):
        v = np.array([r[key] for r in rows])
        out[key] = float(np.mean(np.abs(v)))
        out[key + "_signed"] = float(np.mean(v))
    for key in ("speed_mps", "elevation_deg", "azimuth_deg"):
        v = np.array([r["at_true"][key] for r in rows if r.get("at_true")])
        out["at_true_" + key] = float(np.mean(np.abs(v))) if v.size else float("nan")
    out["methods"] = dict(Counter(r["method"] for r in rows).most_common())
    out["held_tracked"] = sum(1 for r in rows if r["held_frames"] >= HELD_MIN_FRAMES)
    return out


def _cell(v: float | None, digits: int) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def print_tables(results: list[dict[str, Any]], wall_s: float, options: str, show_shots: bool) -> dict[str, Any]:
    n_truth = sum(r["truth_shots"] for r in results)
    print(f"\n# monoshot hard-hand benchmark: {len(results)} scenes, {n_truth} shots, options {options}, "
          f"{wall_s:.0f} s wall\n")
    print("| scene | fps | size | found | false | release err median / mean / signed (frames) | speed (m/s) "
          "| elevation (deg) | azimuth (deg) | release methods |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    all_rows = [row for r in results for row in r["rows"]]
    overall = summary(all_rows)
    n_push = Counter(t for r in results for t in r["truth_pushes"])
    totals = [("**all**", all_rows, n_truth, sum(x["false"] for x in results))] + [
        (f"**{push}**", [row for row in all_rows if row["push"] == push], n_push[push], None)
        for push in ("abrupt", "fade")]
    for r in results + totals:
        if isinstance(r, tuple):
            name, fps, size = r[0], "", ""
            found, truth_n, false = len(r[1]), r[2], ("" if r[3] is None else r[3])
            s = summary(r[1])
        else:
            name, fps, size = r["scene"], f"{r['fps']:.2f}", r["size"]
            found, truth_n, false = r["found"], r["truth_shots"], r["false"]
            s = summary(r["rows"])
        if s["n"] == 0:
            print(f"| {name} | {fps} | {size} | 0/{truth_n} | {false} | n/a | n/a | n/a | n/a | |")
            continue
        methods = ", ".join(f"{m} {c}" for m, c in s["methods"].items())
        print(f"| {name} | {fps} | {size} | {found}/{truth_n} | {false} | {_cell(s['median_frames'], 2)} / "
              f"{_cell(s['mean_frames'], 2)} / {_cell(s['signed_frames'], 2):>5} | "
              f"{_cell(s['speed_mps'], 3)} ({_cell(s['speed_mps_signed'], 3)}) | "
              f"{_cell(s['elevation_deg'], 2)} ({_cell(s['elevation_deg_signed'], 2)}) | "
              f"{_cell(s['azimuth_deg'], 2)} ({_cell(s['azimuth_deg_signed'], 2)}) | {methods} |")
    print("\n(release error: (engine - true) x fps against shots.json's exact release, |.| median / mean and the "
          "signed mean, + late; speed, elevation, azimuth: mean |error| (signed mean) of the reported values; "
          f"the held ball is in the shot's track (>= {HELD_MIN_FRAMES} frames before release) on "
          f"{overall.get('held_tracked', 0)} of {overall['n']} matched shots)")
    print("\nthe engine's fitted flight at the TRUE release time (its fit without the release time's error), "
          "mean |error|:\n")
    print("| subset | speed (m/s) | elevation (deg) | azimuth (deg) |")
    print("|---|---|---|---|")
    for name, rows_sel, _n, _f in totals:
        s = summary(rows_sel)
        if s["n"]:
            print(f"| {name} | {_cell(s['at_true_speed_mps'], 3)} | {_cell(s['at_true_elevation_deg'], 2)} | "
                  f"{_cell(s['at_true_azimuth_deg'], 2)} |")
    if overall["n"]:
        checks = [f"{k} {overall[k]:.3f} {'<=' if overall[k] <= v else '>'} {v}" for k, v in TARGETS.items()]
        print("targets: " + "; ".join(checks))
    if show_shots:
        print("\n| scene | shot | push | hand | cover | two-hand | follow | true frame | engine frame | error (frames) "
              "| method | held frames | speed err | elev err |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for row in all_rows:
            print(f"| {row['scene']} | {row['truth_index']} | {row['push']} | {row['hand']} | {row['finger_cover']:.2f} | "
                  f"{'yes' if row['two_hand'] else 'no'} | {row['follow_through']} | {row['true_frame']} | "
                  f"{row['engine_frame']} | {row['frames']:+.2f} | {row['method']} | "
                  f"{row['held_frames']} | "
                  f"{row['speed_mps']:+.3f} | "
                  f"{row['elevation_deg']:+.2f} |")
    render = sum(r["render_s"] for r in results)
    analyze = sum(r["analyze_s"] for r in results)
    print(f"\nrender {render:.0f} s (0 when cached), analyze {analyze:.0f} s")
    return overall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=str(ROOT / "bench" / "scenes_hard"))
    ap.add_argument("--only", nargs="*", help="scene names (file stems) to run")
    ap.add_argument("--jobs", type=int, default=1, help="scenes in parallel (processes)")
    ap.add_argument("--options", default="{}", help="engine options as JSON (as `monoshot analyze` takes them)")
    ap.add_argument("--json", type=Path, help="write the per-scene figures and every matched shot here")
    ap.add_argument("--shots", action="store_true", help="print every matched shot")
    ap.add_argument("--no-hand", action="store_true",
                    help="the control: the same scenes without finger_cover, two_hand and follow_through")
    args = ap.parse_args(argv)
    json.loads(args.options)
    scenes = sorted(Path(args.scenes).glob("*.json"))
    if args.only:
        scenes = [s for s in scenes if s.stem in set(args.only)]
    if not scenes:
        print(f"no scenes under {args.scenes}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if args.jobs > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            results = list(pool.map(run_scene, [str(s) for s in scenes], [args.options] * len(scenes),
                                    [args.no_hand] * len(scenes)))
    else:
        results = [run_scene(str(s), args.options, args.no_hand) for s in scenes]
    overall = print_tables(results, time.perf_counter() - t0, args.options, args.shots)
    if args.json:
        args.json.write_text(json.dumps({"overall": overall, "scenes": results}, indent=1, default=float) + "\n",
                             encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
