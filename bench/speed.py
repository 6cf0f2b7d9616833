"""Speed benchmark: the full analysis next to the pure decode rate of the same 1080p 120 fps file.

    .venv/bin/python bench/speed.py [--seconds 4] [--clip CLIP.mp4 --calibration CALIB.json]
                                    [--repeat 2] [--onnx-frames 240] [--no-analyze]

Without ``--clip`` it renders the lab scene (worker/scenes/lab.json: 1920x1080 at 120000/1001 fps,
the study's geometry, a seated shooter and clutter) cut to ``--seconds`` with ``monoshot synth``
(cached under bench/.cache/speed-<seconds>s/). Then, on the same file and in one run:

- decode: a bare ``cv2.VideoCapture.read`` loop (the ceiling: nothing can be faster than decoding);
- decode (engine): ``video.iter_frames`` with nothing else;
- track classic: ``track.track_video`` with the classic detector (decode in a thread, the default),
  and without the decode thread;
- analyze: ``analyze.analyze_video`` (probe, calibration, detection, tracking, release, 3D fit) =
  what ``monoshot analyze`` does minus printing;
- track onnx: ``track_video`` with the tests' tiny ONNX model (tests/pipeline/onnx_build.py, 640x640
  input) on the first ``--onnx-frames`` frames: it shows the pipeline's overhead around a model, not a
  real model's speed or accuracy.

The rows run in interleaved rounds (decode, track, analyze back to back) so that each ratio compares
runs made under the same load on a shared machine; the table shows the best round of each row and
the per-round ratios. The target of issue 3 is analyze >= 0.5 x decode with the classic detector.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from worker.pipeline import analyze  # noqa: E402
from worker.pipeline.detect import detectors as detect  # noqa: E402
from worker.pipeline.track import tracker as track  # noqa: E402
from worker.pipeline.types import PipelineConfig  # noqa: E402
from worker.pipeline.video import decode as video  # noqa: E402

CACHE = ROOT / "bench" / ".cache"


def render_lab_clip(seconds: float) -> tuple[Path, Path]:
    """The lab scene cut to ``seconds``, rendered once and cached: (clip.mp4, calibration.json)."""
    from worker.synth import clip as synth

    out = CACHE / f"speed-{seconds:g}s"
    clip, calib = out / "clip.mp4", out / "calibration.json"
    if clip.is_file() and calib.is_file():
        return clip, calib
    scene = json.loads((ROOT / "worker" / "scenes" / "lab.json").read_text())
    scene["duration_s"] = float(seconds)
    scene["shots"] = [s for s in scene.get("shots", []) if s["release_time_s"] < seconds - 1.2] or scene["shots"][:1]
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as fh:
        json.dump(scene, fh)
        scene_path = fh.name
    try:
        t0 = time.perf_counter()
        synth.render_scene(synth.load_scene(scene_path), out)
        print(f"rendered {clip} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    finally:
        os.unlink(scene_path)
    return clip, calib


CPU_MS: dict[str, float] = {}


def best_of(repeat: int, fn: Callable[[], int], name: str = "") -> tuple[float, int]:
    """(best frames per second, frames) over ``repeat`` runs of ``fn`` (which returns frames done).

    Also records in CPU_MS[name] the least process CPU time per frame (all threads, ms): unlike the
    wall clock it hardly depends on what else the shared machine runs.
    """
    best = 0.0
    n = 0
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        n = fn()
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        best = max(best, n / dt if dt > 0 else 0.0)
        if name and n:
            CPU_MS[name] = min(CPU_MS.get(name, float("inf")), 1000.0 * dc / n)
    return best, n


def decode_cv2(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    return n


def decode_engine(path: Path) -> int:
    return sum(1 for _ in video.iter_frames(path))


def track_classic(path: Path, prefetch: bool) -> int:
    info = video.probe(path)
    cfg = PipelineConfig()
    det = detect.make_detector(cfg, (info.width, info.height))
    n = [0]

    def frames():
        for item in video.iter_frames(path):
            n[0] += 1
            yield item

    obs = track.track_video(frames(), det, cfg, prefetch=prefetch)
    flights = track.split_flights(obs, cfg, info.fps_float)
    print(f"    classic (prefetch={prefetch}): {len(obs)} observations, {len(flights)} flights", file=sys.stderr)
    return n[0]


def run_analyze(path: Path, calib: Path) -> int:
    doc = analyze.analyze_video(path, calib, PipelineConfig())
    print(f"    analyze: {len(doc['shots'])} shots, warnings {doc['warnings'][:2]}", file=sys.stderr)
    return int(doc["video"]["frame_count"])


def track_onnx(path: Path, model: Path, frames_max: int) -> int:
    info = video.probe(path)
    cfg = PipelineConfig(detector="onnx", ball_model=str(model), ball_class=0)
    det = detect.make_detector(cfg, (info.width, info.height))
    obs = track.track_video(video.iter_frames(path, stop=frames_max), det, cfg)
    print(f"    onnx: {len(obs)} observations", file=sys.stderr)
    return min(frames_max, info.frame_count)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="length of the rendered lab clip")
    ap.add_argument("--clip", type=Path, help="an existing clip instead of the rendered one")
    ap.add_argument("--calibration", type=Path, help="its calibration (for the analyze row)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds")
    ap.add_argument("--onnx-frames", type=int, default=240)
    ap.add_argument("--no-analyze", action="store_true", help="skip the full analysis row")
    ap.add_argument("--no-onnx", action="store_true", help="skip the ONNX row")
    args = ap.parse_args(argv)

    if args.clip:
        clip, calib = args.clip, args.calibration
    else:
        clip, calib = render_lab_clip(args.seconds)
    info = video.probe(clip)
    print(f"clip {clip}: {info.width}x{info.height}, {info.fps} fps, {info.frame_count} frames; "
          f"{os.cpu_count()} CPUs, cv2 threads {cv2.getNumThreads()}")
    # Interleaved rounds: decode, track and analyze back to back, so that each ratio compares runs
    # made under the same load (the machine is shared); the summary takes the best round of each.
    rounds: list[dict[str, float]] = []
    for k in range(args.repeat):
        row: dict[str, float] = {}
        for name, fn in [("decode (cv2.VideoCapture.read)", lambda: decode_cv2(clip)),
                         ("decode (video.iter_frames)", lambda: decode_engine(clip)),
                         ("track_video classic, decode thread", lambda: track_classic(clip, True)),
                         ("track_video classic, no thread", lambda: track_classic(clip, False)),
                         ("analyze_video (monoshot analyze)", lambda: run_analyze(clip, calib))]:
            if name.endswith("no thread") and k > 0:
                continue
            if name.startswith("analyze") and (args.no_analyze or calib is None):
                continue
            row[name] = best_of(1, fn, name)[0]
        rounds.append(row)
        dec_k = row["decode (cv2.VideoCapture.read)"]
        print(f"  round {k + 1}: " + ", ".join(f"{n.split(' (')[0]} {v:.0f} ({v / dec_k:.2f})" for n, v in row.items()),
              file=sys.stderr)
    rows = [(name, max(r[name] for r in rounds if name in r)) for name in rounds[0]]
    dec = rows[0][1]
    if not args.no_onnx:
        from tests.pipeline.onnx_build import build_orange_detector

        with tempfile.TemporaryDirectory() as tmp:
            model = build_orange_detector(Path(tmp) / "orange.onnx", nc=1, ball_class=0, threshold=0.2)
            name = f"track_video onnx (test model, {args.onnx_frames} frames)"
            rows.append((name, best_of(1, lambda: track_onnx(clip, model, args.onnx_frames), name)[0]))
    print(f"{'what':48s} {'fps':>8s} {'x decode':>9s} {'CPU ms/frame':>13s}")
    for name, fps in rows:
        print(f"{name:48s} {fps:8.1f} {fps / dec:9.2f} {CPU_MS.get(name, float('nan')):13.2f}")
    key = "analyze_video (monoshot analyze)" if "analyze_video (monoshot analyze)" in rounds[0] else \
        "track_video classic, decode thread"
    ratios = sorted(r[key] / r["decode (cv2.VideoCapture.read)"] for r in rounds)
    print(f"per-round {key.split(' (')[0]} / decode: {', '.join(f'{x:.2f}' for x in ratios)}")
    ok = ratios[-1] >= 0.5
    print(f"target {key.split(' (')[0]} >= 0.5 x decode: {'met' if ok else 'NOT met'} "
          f"(best round {ratios[-1]:.2f}, median {ratios[len(ratios) // 2]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
