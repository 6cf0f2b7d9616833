"""Release timing benchmark: kinematic alone vs the hybrid (kinematic + wrist trigger + ReleaseRelationNet).

    .venv/bin/python bench/release.py [--clips 24] [--seed 1000] [--model worker/models/release_net.onnx]
                                      [--wrist-noise 0.3] [--json out.json]

Renders ``--clips`` random one-shot scenes with ``worker.train.dataset.random_scene`` (640x360, the
training recipe's variety, but seeds the default model never saw: training used recipe seed 0, scenes
0..N; the bench uses ``SeedSequence([seed, i])`` with seed 1000), caches them under
``bench/.cache/release/``, runs the engine's own decode, detection and tracking on the H.264 clip,
then times each shot's release three ways:

- ``kinematic``: ``release.find_release(flight, fps)`` (ball only);
- ``+wrist``: the same with the shooting wrist (the study's 4.4.1 trigger as an upper bound and tie-break);
- ``hybrid``: ``+wrist`` refined by ``release_net.refine_release`` (the study's 4.4.2).

The wrist comes from the renderer's true arm (the far end of its forearm capsule) plus Gaussian error of
``--wrist-noise`` ball radii per axis, a stand-in for a pose model (none is shipped to test against on
synthetic frames). Errors are in frames against ``shots.json``'s exact ``release_frame``; the table gives
mean, median and worst absolute error overall, on abrupt pushes and on fading pushes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from worker.pipeline.analyze import track_clip  # noqa: E402
from worker.pipeline.release import change_point as release  # noqa: E402
from worker.pipeline.release import net as release_net  # noqa: E402
from worker.pipeline.track import tracker as track  # noqa: E402
from worker.pipeline.types import PipelineConfig, WristTrack  # noqa: E402
from worker.pipeline.video import decode as video  # noqa: E402

CACHE = ROOT / "bench" / ".cache" / "release"
METHODS = ("kinematic", "+wrist", "hybrid")
EXTRA = ("hybrid:fallback-wrist", "hybrid:kinematic-window")   # variant kept in the JSON rows (the rule's fallback choice)


def bench_scene(i: int, seed: int) -> dict:
    """One-shot variant of the training recipe's random scene (shorter clip, fixed 640x360)."""
    from worker.train.dataset import random_scene

    rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
    scene = random_scene(rng, seed * 100 + i, size=(640, 360))
    scene["name"] = f"release_bench_{seed}_{i:03d}"
    scene["shots"] = scene["shots"][:1]
    scene["shots"][0]["push"] = "fade" if i % 2 else "abrupt"   # half the shots fade out
    scene["duration_s"] = 2.7
    # The whole flight in view (the tracker needs it; training crops only need the release): the
    # camera looks at a point ahead of the release, from far enough with a wide enough lens.
    cam = scene["camera"]
    rel = np.asarray(scene["shots"][0]["release_position_m"])
    court = scene["background"] == "court" or rel[1] > 1.8 and cam["position_m"][2] > 4.5
    dist = float(rng.uniform(6.5, 9.0) if court else rng.uniform(3.2, 4.2))
    look = rel + np.array([float(rng.uniform(1.0, 1.6)), float(rng.uniform(-0.2, 0.2)), 0.0])
    cam["look_at_m"] = [float(x) for x in look]
    cam["position_m"] = [float(look[0] + rng.uniform(-0.3, 0.3)), float(rel[1] - rng.uniform(0.2, 0.6)),
                         float(rel[2] + dist)]
    hfov = np.radians(rng.uniform(75, 90))
    cam["intrinsics"] = {"fx": float(320 / np.tan(hfov / 2)), "fy": float(320 / np.tan(hfov / 2))}
    return scene


def render(scene: dict) -> Path | None:
    """Render (cached) and return the output folder, or None when the scene does not render."""
    from worker.pipeline.errors import SceneError
    from worker.synth.clip import render_scene

    out = CACHE / scene["name"]
    if (out / "clip.mp4").is_file() and (out / "scene.json").is_file() and \
            json.loads((out / "scene.json").read_text()) == scene:
        return out
    try:
        render_scene(scene, out)
    except SceneError as exc:
        print(f"  {scene['name']}: not rendered ({exc})", file=sys.stderr)
        return None
    (out / "scene.json").write_text(json.dumps(scene), encoding="utf-8")
    return out


def true_wrist(scene: dict, frames: np.ndarray, noise_r: float, rng: np.random.Generator) -> WristTrack:
    from worker.synth.clip import SceneRender, load_scene
    from worker.train.dataset import wrist_and_ball_px

    sr = SceneRender(load_scene(scene))
    times = np.array([sr.frame_time(int(f)) for f in frames])
    wrist, _ball, radius = wrist_and_ball_px(sr, times)
    r = np.where(np.isfinite(radius), radius, np.nanmedian(radius))
    uv = wrist + rng.normal(0.0, 1.0, wrist.shape) * (noise_r * r)[:, None]
    return WristTrack(frames=frames.astype(np.int64), uv=uv, conf=np.full(len(frames), 0.9))


def frame_reader(path: Path, lo: int, hi: int):
    """read_frame over a decoded window [lo, hi] (one sequential decode, not a seek per frame)."""
    cache = {i: f.copy() for i, _t, f in video.iter_frames(path, start=max(0, lo), stop=hi + 1)}

    def read(i: int) -> np.ndarray:
        if i not in cache:
            cache[i] = video.read_frame(path, i)
        return cache[i]

    return read


def run_clip(out: Path, scene: dict, model: Path, noise_r: float, rng: np.random.Generator) -> list[dict]:
    shots = json.loads((out / "shots.json").read_text())["shots"]
    config = PipelineConfig()
    info, observations = track_clip(out / "clip.mp4", config)
    fps = info.fps_float
    flights = track.split_flights(observations, config, fps)
    rows = []
    for s in shots:
        r_true = int(s["release_frame"])
        near = [f for f in flights if f.start_frame - 30 <= r_true <= f.end_frame]
        if not near:
            rows.append({"clip": scene["name"], "push": s["push"], "found": False})
            continue
        kin = [release.find_release(f, fps) for f in near]
        k = int(np.argmin([abs(r.frame - r_true) for r in kin]))
        flight, rel_k = near[k], kin[k]
        frames = np.arange(rel_k.frame - 20, rel_k.frame + 16)   # where pose would run
        wrist = true_wrist(scene, frames, noise_r, rng)
        rel_w = release.find_release(flight, fps, wrist=wrist)
        read = frame_reader(out / "clip.mp4", min(rel_w.frame, rel_k.frame) - release_net.WINDOW_BEFORE - 2,
                            max(rel_w.frame, rel_k.frame) + release_net.WINDOW_AFTER + 1)
        t0 = time.perf_counter()
        rel_h = release_net.refine_release(flight, rel_w, wrist, read, model, fps=fps, kinematic=rel_k)
        net_ms = (time.perf_counter() - t0) * 1e3
        rel_hc = release_net.refine_release(flight, rel_w, wrist, read, model, fps=fps, kinematic=rel_k,
                                            fallback="candidate")
        rel_hs = release_net.refine_release(flight, rel_w, wrist, read, model, fps=fps, kinematic=rel_k,
                                            trust_gap=release_net.WINDOW_BEFORE)
        rows.append({"clip": scene["name"], "push": s["push"], "found": True, "true": r_true,
                     "kinematic": rel_k.frame - r_true, "+wrist": rel_w.frame - r_true,
                     "hybrid": rel_h.frame - r_true, "hybrid:fallback-wrist": rel_hc.frame - r_true,
                     "hybrid:kinematic-window": rel_hs.frame - r_true,
                     "methods": [rel_k.method, rel_w.method, rel_h.method],
                     "net_ms": round(net_ms, 1)})
    return rows


GROSS_FRAMES = 15   # a kinematic candidate this far off is a tracking failure (wrong flight segment),
#                     outside the reach of any refinement window: counted, and left out of "timed"


def summarise(rows: list[dict]) -> dict[str, Any]:
    found = [r for r in rows if r.get("found")]
    timed = [r for r in found if abs(r["kinematic"]) <= GROSS_FRAMES]
    table: dict[str, Any] = {}
    for subset, sel in (("all", found), ("timed", timed),
                        ("abrupt", [r for r in timed if r["push"] == "abrupt"]),
                        ("fade", [r for r in timed if r["push"] == "fade"])):
        table[subset] = {"n": len(sel)}
        for m in METHODS + EXTRA:
            e = np.abs(np.array([r[m] for r in sel], dtype=np.float64))
            table[subset][m] = {"mean": round(float(e.mean()), 2), "median": float(np.median(e)),
                                "worst": float(e.max()), "exact": round(float(np.mean(e == 0)), 2)} if e.size else {}
    table["shots_not_found"] = len(rows) - len(found)
    table["gross_tracking_failures"] = len(found) - len(timed)
    table["net_ms_per_shot"] = round(float(np.mean([r["net_ms"] for r in found])), 1) if found else None
    return table


def print_table(table: dict[str, Any]) -> None:
    print(f"{'subset':8} {'n':>3} | " + " | ".join(f"{m:^22}" for m in METHODS))
    print(f"{'':8} {'':>3} | " + " | ".join(f"{'mean':>6} {'med':>5} {'worst':>6}  " for _ in METHODS))
    for subset in ("all", "timed", "abrupt", "fade"):
        row = table[subset]
        cells = []
        for m in METHODS:
            c = row.get(m) or {}
            cells.append(f"{c.get('mean', float('nan')):6.2f} {c.get('median', float('nan')):5.1f} "
                         f"{c.get('worst', float('nan')):6.1f}  ")
        print(f"{subset:8} {row['n']:>3} | " + " | ".join(cells))
    print(f"(absolute release error in frames against the exact release; 'timed': shots whose kinematic "
          f"candidate is within {GROSS_FRAMES} frames, abrupt/fade are subsets of it; shots not found by the "
          f"tracker: {table['shots_not_found']}; gross tracking failures: {table['gross_tracking_failures']}; "
          f"net cost {table['net_ms_per_shot']} ms per shot)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=24)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--model", type=Path, default=release_net.DEFAULT_MODEL)
    ap.add_argument("--wrist-noise", type=float, default=0.3, help="wrist error, ball radii per axis")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows: list[dict] = []
    t0 = time.perf_counter()
    for i in range(args.clips):
        scene = bench_scene(i, args.seed)
        out = render(scene)
        if out is None:
            continue
        rows += run_clip(out, scene, args.model, args.wrist_noise, rng)
        last = rows[-1] if rows else {}
        print(f"  {scene['name']} {last.get('push')}: "
              + " ".join(f"{m} {last.get(m)}" for m in METHODS) + f"  ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr)
    table = summarise(rows)
    print_table(table)
    if args.json:
        args.json.write_text(json.dumps({"table": table, "rows": rows}, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
