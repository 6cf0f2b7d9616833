"""Offline pose (BlazePose) and the hybrid release on the real clips, end to end, with plots.

    .venv/bin/python bench/pose_real.py [CLIP.mp4 ...] [--real-dir DIR] [--diagnose] [--out artifacts/real]

For each clip (default: both clips of ``../shared/real`` with a calibration in bench/real_calibrations)
it runs the engine's own stages as ``monoshot analyze --pose-model blazepose`` does: decode, detect,
track, split flights, then per flight the kinematic release, BlazePose on the frames around it
(``pose.shooter_wrist_track``, as analyze does), the wrist trigger, ReleaseRelationNet and the
hand-reach bound (``release_net.refine_release``). It prints, against the frame a person judged
(bench/real.py's table): the kinematic, ``+wrist`` and hybrid release frames, the net's own score step
(what the net alone would say), the frame the wrist is beyond the hand's reach, and the pose cost per
shot; and saves ``<clip>_wrists.png`` under ``--out``: the shooting wrist's u and v over the frames,
its distance to the ball in ball radii (with the 2-radii trigger margin and the 3-radii reach), and the
net's scores. Plots of coordinates only: no picture of the clips (they are not ours to publish).

``--diagnose``: track with bench/real.py's diagnostic colour gate (NOT the shipped detector; the
outdoor clip's backlit ball is not tracked by the shipped one yet). Exits 0 with a message when the
clips or the pose model are absent.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from real import CLIPS, real_dir  # noqa: E402

from worker.pipeline import analyze  # noqa: E402
from worker.pipeline.body import blazepose as bp  # noqa: E402
from worker.pipeline.body import pose  # noqa: E402
from worker.pipeline.detect import classic  # noqa: E402
from worker.pipeline.release import change_point as release  # noqa: E402
from worker.pipeline.release import net as release_net  # noqa: E402
from worker.pipeline.track import tracker as track  # noqa: E402
from worker.pipeline.types import Flight, Observation, PipelineConfig, WristTrack  # noqa: E402
from worker.pipeline.video import decode as video  # noqa: E402


def _observations(clip: Path, info: Any, config: PipelineConfig, diagnose: dict[str, Any] | None) -> list:
    if diagnose is None:
        return analyze.track_clip(clip, config, info=info)[1]
    det = classic.ClassicBallDetector((info.width, info.height), classic.ClassicParams(**diagnose))
    return track.track_video(video.iter_frames(clip), det, config, frame_count=info.frame_count)


def time_shot(flight: Flight, fps: float, read_frame: Any, estimator: bp.BlazePoseEstimator) -> dict[str, Any]:
    """The engine's release stages on one flight (the same calls and windows as analyze's hybrid)."""
    kin = release.find_release(flight, fps)
    held = [o for o in flight.observations if o.frame <= kin.frame - 5 and math.isfinite(o.radius_px)]
    ref = held[-1] if held else flight.observations[0]
    estimator.start_from_ball((ref.u, ref.v), ref.radius_px if math.isfinite(ref.radius_px) else 10.0)
    cost: dict[str, float] = {}
    t0 = time.perf_counter()
    wrist = pose.shooter_wrist_track(flight, kin.frame, read_frame, estimator, before=20, after=15, cost=cost)
    out: dict[str, Any] = {"kinematic": kin, "wrist": wrist, "cost": cost}
    if wrist is None:
        return out
    cand = release.find_release(flight, fps, wrist=wrist)
    hyb = release_net.refine_release(flight, cand, wrist, read_frame, fps=fps, kinematic=kin)
    cost["total_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
    # the net alone over the hybrid's window (what its score step says, before the reach bound)
    start = flight.observations[0].frame
    lo = min(kin.frame, cand.frame, start) - release_net.WINDOW_BEFORE
    hi = max(kin.frame, cand.frame) + release_net.WINDOW_AFTER
    frames, scores = release_net.window_scores(flight, wrist, read_frame, release_net.load_release_net(), lo,
                                               before=0, after=hi - lo)
    out.update(candidate=cand, hybrid=hyb, net=release_net.score_step(frames, scores), net_frames=frames,
               net_scores=scores, reach=release_net.reach_frame(flight, wrist))
    return out


def _plot(path: Path, name: str, res: dict[str, Any], flight: Flight, judged: int | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w: WristTrack = res["wrist"]
    bf, bv = release_net.ball_track(flight, first_frame=int(w.frames.min()))
    ball = {int(f): b for f, b in zip(bf, bv, strict=True)}
    keep = bf <= w.frames.max()
    bf, bv = bf[keep], bv[keep]
    d = np.array([[f, math.hypot(p[0] - ball[int(f)][0], p[1] - ball[int(f)][1]) / ball[int(f)][2]]
                  for f, p in zip(w.frames, w.uv, strict=True) if int(f) in ball]).reshape(-1, 2)
    fig, axes = plt.subplots(4, 1, figsize=(7, 10), sharex=True)
    side = "right" if w.keypoint == pose.COCO_RIGHT_WRIST else "left"
    for ax, col, label in ((axes[0], 0, "u (px)"), (axes[1], 1, "v (px, down)")):
        ax.plot(w.frames, w.uv[:, col], "r.-", label=f"{side} wrist (shooting)")
        ax.plot(bf, bv[:, col], "k.", ms=3, label="ball (tracked; extrapolated before the track)")
        ax.set_ylabel(label)
    axes[1].invert_yaxis()
    axes[2].plot(d[:, 0], d[:, 1], "r.-", label="wrist to ball centre")
    axes[2].axhline(1.0 + release.WRIST_MARGIN, color="grey", lw=0.8, ls="--", label="trigger margin")
    axes[2].axhline(release_net.HAND_REACH_R, color="grey", lw=0.8, label="hand's reach")
    axes[2].set_ylabel("ball radii")
    axes[2].set_ylim(0, min(12.0, float(np.nanmax(d[:, 1])) + 1) if d.size else 12.0)
    axes[3].plot(res["net_frames"], res["net_scores"], "b.-", label="ReleaseRelationNet score")
    axes[3].set_ylabel("score")
    axes[3].set_xlabel("frame")
    marks = [("kinematic", res["kinematic"].frame, "g"), ("hybrid", res["hybrid"].frame, "m")]
    if judged is not None:
        marks.append(("judged", judged, "k"))
    for ax in axes:
        for label, f, c in marks:
            ax.axvline(f, color=c, lw=0.9, ls=":" if label != "judged" else "-",
                       label=f"{label} {f}" if ax is axes[0] else None)
        ax.legend(fontsize=7)
    axes[0].set_title(f"{name}\nBlazePose shooting wrist, ball and release ({res['cost'].get('frames')} "
                      f"pose frames, {res['cost'].get('pose_ms', 0) / 1e3:.1f} s)", fontsize=9)
    axes[3].set_xlim(float(w.frames.min()) - 1, float(w.frames.max()) + 1)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("clips", nargs="*", type=Path)
    ap.add_argument("--real-dir", default=None)
    ap.add_argument("--diagnose", action="store_true",
                    help="track with bench/real.py's diagnostic colour gate (not the shipped detector)")
    ap.add_argument("--out", type=Path, default=ROOT / "artifacts" / "real")
    args = ap.parse_args(argv)
    if not bp.DEFAULT_MODEL.is_file():
        print(f"bench/pose_real.py: skipped: {bp.DEFAULT_MODEL} missing (monoshot models install --pose)")
        return 0
    clips = list(args.clips)
    if not clips:
        where, why = real_dir(args.real_dir)
        if where is None:
            print(f"bench/pose_real.py: skipped: {why}")
            return 0
        clips = [where / n for n in CLIPS]
    estimator = bp.BlazePoseEstimator()
    config = PipelineConfig()
    args.out.mkdir(parents=True, exist_ok=True)
    for clip in clips:
        if not clip.is_file():
            print(f"{clip.name}: skipped (no clip)")
            continue
        known = CLIPS.get(clip.name, {})
        judged = known.get("release_frame")
        info = video.probe(clip)
        fps = info.fps_float
        obs = _observations(clip, info, config, known.get("diagnose") if args.diagnose else None)
        flights = track.split_flights(obs, config, fps)
        cache: dict[int, np.ndarray] = {}

        def read_frame(i: int, clip: Path = clip, cache: dict[int, np.ndarray] = cache) -> np.ndarray:
            if i not in cache:
                cache[i] = video.read_frame(clip, i)
            return cache[i]

        tag = " (diagnostic detector)" if args.diagnose else ""
        print(f"{clip.name}{tag}: {len(flights)} candidate flights, judged release {judged}")
        for n, fl in enumerate(flights):
            res = time_shot(Flight(tuple(o for o in fl.observations if isinstance(o, Observation))), fps,
                            read_frame, estimator)
            kin = res["kinematic"]

            def err(f: int, judged: int | None = judged) -> str:
                return "" if judged is None else f" ({f - judged:+d})"
            line = f"  flight {n} (frames {fl.start_frame}-{fl.end_frame}): kinematic {kin.frame}{err(kin.frame)} {kin.method}"
            if res["wrist"] is None:
                print(line + "; no wrist near the ball")
                continue
            cand, hyb, net = res["candidate"], res["hybrid"], res["net"]
            print(line)
            print(f"    +wrist {cand.frame}{err(cand.frame)} {cand.method}; hybrid {hyb.frame}{err(hyb.frame)} "
                  f"{hyb.method}")
            print(f"    net alone: step {net.step:.2f} at {net.frame} (sure: {net.sure}); wrist beyond reach "
                  f"from {res['reach']}; scores " + " ".join(f"{f}:{s:.2f}" for f, s in
                                                          zip(res["net_frames"], res["net_scores"], strict=True)))
            w = res["wrist"]
            bf, bv = release_net.ball_track(fl, first_frame=int(w.frames.min()))
            ball = {int(f): b for f, b in zip(bf, bv, strict=True)}
            near = [f"{int(f)}:{math.hypot(p[0] - ball[int(f)][0], p[1] - ball[int(f)][1]) / ball[int(f)][2]:.2f}"
                    for f, p in zip(w.frames, w.uv, strict=True) if int(f) in ball and int(f) <= hyb.frame + 4]
            side = "right" if w.keypoint == pose.COCO_RIGHT_WRIST else "left"
            print(f"    {side} wrist to ball (ball radii): " + " ".join(near))
            c = res["cost"]
            print(f"    pose cost: {c['frames']} frames, {c['pose_ms']:.0f} ms pose ({c['pose_ms'] / c['frames']:.0f} "
                  f"ms/frame), {c['decode_ms']:.0f} ms decoding, {c['total_ms']:.0f} ms with the net")
            out = args.out / f"{clip.stem}{'-diagnose' if args.diagnose else ''}{'' if n == 0 else f'-{n}'}_wrists.png"
            _plot(out, clip.name + tag, res, fl, judged)
            print(f"    plot: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
