"""Tracking: Kalman bridging and loss, several balls, and the split of a clip into shot flights
(held, dribbled and rolling balls ignored). Frames are drawn by tests/pipeline/detect_helpers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.detect_helpers import (
    BallState,
    dribble_states,
    encode_clip,
    hide,
    make_background,
    merge_states,
    read_clip,
    render_frames,
    rolling_states,
    shot_states,
    with_impact,
)
from worker.pipeline.detect.classic import ClassicBallDetector
from worker.pipeline.track.tracker import split_flights, track_video
from worker.pipeline.types import Observation, PipelineConfig

W, H = 640, 360
R_PX = 8.0
G_PX = 9.67 * R_PX / 0.12  # image gravity of a ball whose radius is R_PX (see track.py)


def _shot(n: int, fps: float, release: int, **kw: float) -> list[BallState | None]:
    args = dict(r=R_PX, vx_pps=420.0, vy_pps=-560.0, g_pps2=G_PX, u_release=100.0, v_release=280.0)
    args.update(kw)
    return shot_states(n, fps, width=W, height=H, release_frame=release, **args)  # type: ignore[arg-type]


def _frames(states: list, fps: float, seed: int):
    rng = np.random.default_rng(seed)
    bg = make_background(W, H, rng)
    for i, img in enumerate(render_frames(states, bg, rng)):
        yield i, i / fps, img


def _track(states: list, fps: float, seed: int = 0, config: PipelineConfig | None = None, **kw):
    cfg = config or PipelineConfig()
    det = ClassicBallDetector((W, H))
    return track_video(_frames(states, fps, seed), det, cfg, **kw), cfg


def _truth(st: BallState | list | None) -> BallState | None:
    return st if isinstance(st, BallState) else None


def test_a_four_frame_occlusion_is_bridged_with_predictions() -> None:
    fps = 120.0
    states = hide(_shot(200, fps, 70), range(110, 114))
    obs, _ = _track(states, fps, seed=1)
    by_frame = {o.frame: o for o in obs}
    assert len({o.track_id for o in obs if 80 <= o.frame <= 150}) == 1
    for f in range(110, 114):
        o = by_frame[f]
        st = states[f]
        assert o.source == "predicted" and math.isnan(o.radius_px)
        assert math.hypot(o.u - st.u, o.v - st.v) < 2.0
    for f in (108, 109, 114, 115):
        assert by_frame[f].source == "detected"
        assert math.hypot(by_frame[f].u - states[f].u, by_frame[f].v - states[f].v) < 0.5


def test_a_track_is_lost_after_more_than_max_bridge_frames() -> None:
    fps = 120.0
    cfg = PipelineConfig()
    gap = range(110, 110 + cfg.max_bridge_frames + 3)
    states = hide(_shot(200, fps, 70), gap)
    obs, _ = _track(states, fps, seed=2, config=cfg)
    assert not [o for o in obs if o.frame in gap]
    before = {o.track_id for o in obs if o.frame == gap.start - 1}
    after = {o.track_id for o in obs if o.frame == gap.stop + 5}
    assert before and after and before.isdisjoint(after)
    # one frame more than allowed is already a loss
    states = hide(_shot(200, fps, 70), range(110, 110 + cfg.max_bridge_frames + 1))
    obs, _ = _track(states, fps, seed=2, config=cfg)
    assert not [o for o in obs if o.source == "predicted" and 110 <= o.frame < 116]


def test_three_shots_in_one_clip_make_three_flights() -> None:
    fps = 60.0
    releases = [48, 180, 312]
    n = 400
    shots = [_shot(n, fps, rel) for rel in releases]
    # each ball exists from its hand phase until it leaves the frame (the next one is another ball)
    cut = []
    for k, s in enumerate(shots):
        lo = releases[k] - int(0.55 * fps)
        hi = releases[k + 1] - int(0.55 * fps) if k + 1 < len(releases) else n
        cut.append([st if lo <= i < hi and st is not None and -st.r < st.u < W + st.r and st.v < H + st.r
                    else None for i, st in enumerate(s)])
    states = merge_states(*cut)
    progress: list[tuple[float, str]] = []
    obs, cfg = _track(states, fps, seed=3, progress=lambda f, s: progress.append((f, s)), frame_count=n)
    flights = split_flights(obs, cfg, fps)
    assert len(flights) == 3, [(f.start_frame, f.end_frame) for f in flights]
    for fl, rel, s in zip(flights, releases, cut, strict=True):
        assert fl.start_frame <= rel - int(0.2 * fps), "not enough of the pre-release track"
        assert fl.start_frame >= rel - int(0.6 * fps)
        last_visible = max(i for i, st in enumerate(s) if st is not None)
        assert last_visible - 3 <= fl.end_frame <= last_visible
        frames, _, uv, _ = fl.arrays()
        assert np.all(np.diff(frames) == 1)
        for f, (u, v) in zip(frames, uv, strict=True):
            st = s[f]
            assert st is not None and math.hypot(u - st.u, v - st.v) < 1.0
    assert progress and progress[-1] == (1.0, "detect") and all(st == "detect" for _, st in progress)
    assert all(b >= a for (a, _), (b, _) in zip(progress, progress[1:], strict=False))


def test_dribbling_rolling_and_held_balls_are_not_shots() -> None:
    fps = 120.0
    n = 300
    dribble = dribble_states(n, fps, u=420.0, v_top=190.0, v_floor=330.0, r=R_PX, g_pps2=G_PX)
    rolling = rolling_states(n, fps, u0=40.0, v_floor=345.0, r=R_PX, speed_pps=150.0, start_frame=20)
    held = [BallState(250.0, 200.0, R_PX, hand=True)] * n
    states = merge_states(dribble, rolling, held)
    obs, cfg = _track(states, fps, seed=4)
    # the tracker did see the dribble and the rolling ball ...
    assert any(abs(o.u - 420.0) < 3 and o.v > 300 for o in obs)
    assert any(o.v > 330 and o.u > 100 for o in obs)
    # ... and none of it is a shot
    assert split_flights(obs, cfg, fps) == []


def test_a_shot_next_to_a_rolling_ball_is_the_only_flight() -> None:
    fps = 120.0
    n = 260
    shot = _shot(n, fps, 80)
    rolling = rolling_states(n, fps, u0=600.0, v_floor=350.0, r=R_PX, speed_pps=-120.0)
    obs, cfg = _track(merge_states(shot, rolling), fps, seed=5)
    assert len({o.track_id for o in obs}) >= 2
    flights = split_flights(obs, cfg, fps)
    assert len(flights) == 1
    assert flights[0].start_frame <= 80 - 24 and flights[0].end_frame > 150


def test_a_flight_ends_at_an_impact() -> None:
    fps = 120.0
    n = 220
    impact = 150
    states = with_impact(_shot(n, fps, 70), impact, fps)
    obs, cfg = _track(states, fps, seed=6)
    flights = split_flights(obs, cfg, fps)
    assert len(flights) == 1
    assert impact - 2 <= flights[0].end_frame <= impact + 1


def test_split_flights_on_synthetic_observations_is_deterministic() -> None:
    # a clean parabola sampled at 120 fps with the hand's push before release, as observations
    fps = 120.0
    states = _shot(200, fps, 70)
    obs = [Observation(i, i / fps, s.u, s.v, s.r) for i, s in enumerate(states) if s is not None and s.v < H]
    cfg = PipelineConfig()
    a = split_flights(obs, cfg, fps)
    b = split_flights(list(reversed(obs)), cfg, fps)
    assert len(a) == 1 and a == b
    assert a[0].start_frame <= 70 - int(0.2 * fps)


def _obs(states: list, fps: float, frames: range, track_id: int) -> list[Observation]:
    return [Observation(i, i / fps, states[i].u, states[i].v, states[i].r, track_id=track_id)
            for i in frames if states[i] is not None and states[i].v < H]


def test_a_flight_whose_ball_was_lost_in_the_hands_is_still_a_shot() -> None:
    # the held ball is lost against a floor of its colour (real: court_phone60_b): the hand's track
    # ends a few frames before release, or there is none at all; the flight leaves upward, the way
    # the ball was being pushed, and nothing fell just before it: a shot, not a rebound
    fps, release = 60.0, 70
    states = _shot(160, fps, release)
    cfg = PipelineConfig()
    lost = _obs(states, fps, range(0, release - 3), 0) + _obs(states, fps, range(release + 4, 160), 1)
    none_before = _obs(states, fps, range(release + 2, 160), 1)
    for obs in (lost, none_before):
        flights = split_flights(obs, cfg, fps)
        assert len(flights) == 1
        assert flights[0].start_frame <= release + 4 and flights[0].end_frame >= 150


def test_a_rebound_off_the_floor_is_not_a_shot_even_with_its_fall_tracked_apart() -> None:
    # a ball falls (one track), bounces and flies up like a shot (a second track) but less high than
    # it fell from: right after the fall's end and next to it, or a while later after an untracked
    # bit, it is no shot
    fps = 60.0
    n = 160
    fall = [BallState(200.0 + 150.0 * (i / fps), 40.0 + 0.5 * G_PX * (i / fps) ** 2, R_PX) for i in range(n)]
    t_hit = 0.8
    for delay_s in (0.05, 0.5):
        k0 = int(round((t_hit + delay_s) * fps))
        up = _shot(n, fps, k0, u_release=fall[int(t_hit * fps)].u + 150.0 * delay_s,
                   v_release=fall[int(t_hit * fps)].v, vx_pps=150.0, vy_pps=-420.0)
        assert up[k0].v - 420.0**2 / (2 * G_PX) > 40.0  # it rises less high than it fell from
        obs = _obs(fall, fps, range(0, int(t_hit * fps) + 1), 0) + _obs(up, fps, range(k0, n), 1)
        assert fall[int(t_hit * fps)].v < H
        assert split_flights(obs, PipelineConfig(), fps) == []


@pytest.mark.slow
def test_tracking_an_encoded_clip_matches_the_truth(tmp_path: Path) -> None:
    fps = 120.0
    states = _shot(220, fps, 80)
    rng = np.random.default_rng(7)
    bg = make_background(W, H, rng)
    clip = encode_clip(tmp_path / "shot.mp4", render_frames(states, bg, rng), "120000/1001")
    cfg = PipelineConfig()
    obs = track_video(read_clip(clip), ClassicBallDetector((W, H)), cfg)
    flights = split_flights(obs, cfg, 120000 / 1001)
    assert len(flights) == 1
    frames, _, uv, rad = flights[0].arrays()
    err = [math.hypot(u - states[f].u, v - states[f].v) for f, (u, v) in zip(frames, uv, strict=True)]
    # a few frames where the 8 px ball crosses a dark rectangle's edge lose some rays
    assert np.median(err) < 0.3 and np.percentile(err, 95) < 0.8 and max(err) < 2.0


# -- on the project's renderer (worker/pipeline/synth.py) ----------------------------------------

def _render(name: str, out: Path) -> tuple[Path, dict, dict]:
    import json

    from worker.synth import clip as synth

    synth.render_scene(synth.load_scene(Path(__file__).resolve().parents[2] / "worker" / "scenes" / f"{name}.json"),
                       out)
    return out / "clip.mp4", json.loads((out / "shots.json").read_text()), \
        json.loads((out / "scene_truth.json").read_text())


def _truth_uv(out: Path, truth: dict, times_s: np.ndarray) -> np.ndarray:
    """The ball centre's projection (pixels, distortion applied) at ``times_s``, from truth.csv."""
    import csv

    import cv2

    rows = list(csv.DictReader((out / "truth.csv").open()))
    t = np.array([float(r["time_s"]) for r in rows])
    xyz = np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])
    p = np.column_stack([np.interp(times_s, t, xyz[:, k]) for k in range(3)])
    uv, _ = cv2.projectPoints(p, np.array(truth["rvec"], float), np.array(truth["tvec"], float),
                              np.array(truth["K"], float), np.array(truth["dist"], float))
    return uv.reshape(-1, 2)


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["test_small", "test_small_court", "robust_distractor", "robust_lighting",
                                   "robust_second_ball", "robust_occluder", "robust_leaves_frame",
                                   "robust_no_ball"])
def test_flights_of_the_renderers_scenes(tmp_path: Path, scene: str) -> None:
    from fractions import Fraction

    from worker.pipeline.video import decode as video

    clip, shots, truth = _render(scene, tmp_path)
    info = video.probe(clip)
    fps = float(Fraction(str(shots["fps"])))
    cfg = PipelineConfig()
    det = ClassicBallDetector((info.width, info.height))
    obs = track_video(video.iter_frames(clip), det, cfg)
    flights = split_flights(obs, cfg, fps)
    assert len(flights) == len(shots["shots"]), [(f.start_frame, f.end_frame) for f in flights]
    for fl, shot in zip(flights, shots["shots"], strict=True):
        rel = int(shot["release_frame"])
        appears = int(math.ceil(float(shot["ball_appears_s"]) * fps))
        # the release finder needs 0.2 s before release (or all there is, in a clip that starts late)
        assert fl.start_frame <= max(appears + 2, rel - int(0.2 * fps))
        assert fl.end_frame >= rel + int(0.3 * fps)
        end = shot.get("flight_end", {})
        if end.get("kind") in ("table", "board", "rim", "floor") and end.get("frame") is not None:
            assert fl.end_frame <= int(end["frame"]) + 2
        frames, times, uv, _ = fl.arrays()
        free = [i for i, o in enumerate(fl.observations) if o.source == "detected" and o.frame > rel + 1
                and (end.get("frame") is None or o.frame < int(end["frame"]) - 1)]
        # a rolling shutter reads row y at frame time + y / H * readout: compare at that time
        readout = float(truth.get("rolling_shutter_readout_s", 0.0))
        when = frames[free] / fps + uv[free, 1] / info.height * readout
        err = np.hypot(*(uv[free] - _truth_uv(tmp_path, truth, when)).T)
        # the silhouette's centre is not the projected centre by a fraction of a pixel (perspective)
        assert np.median(err) < 0.6, np.round(err, 2)


def _shrunk(name: str, dest: Path, width: int = 640) -> Path:
    """A shipped scene at ``width`` pixels (intrinsics scaled about the image corner), all its shots."""
    import json

    doc = json.loads((Path(__file__).resolve().parents[2] / "worker" / "scenes" / f"{name}.json").read_text())
    cam = doc["camera"]
    s = width / int(cam["width"])
    cam["width"], cam["height"] = width, int(round(int(cam["height"]) * s / 2)) * 2
    for k in ("fx", "fy"):
        cam["intrinsics"][k] *= s
    for k in ("cx", "cy"):
        cam["intrinsics"][k] = (cam["intrinsics"][k] + 0.5) * s - 0.5
    dest.write_text(json.dumps(doc))
    return dest


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["lab", "court_phone30"], ids=["lab-120fps", "court-30fps"])
def test_every_shot_of_a_multi_shot_session_and_no_other(tmp_path: Path, scene: str) -> None:
    import json

    from worker.pipeline.video import decode as video
    from worker.synth import clip as synth

    scene_path = _shrunk(scene, tmp_path / "scene.json")
    synth.render_scene(synth.load_scene(scene_path), tmp_path / "out")
    clip = tmp_path / "out" / "clip.mp4"
    shots = json.loads((tmp_path / "out" / "shots.json").read_text())["shots"]
    info = video.probe(clip)
    cfg = PipelineConfig()
    obs = track_video(video.iter_frames(clip), ClassicBallDetector((info.width, info.height)), cfg)
    flights = split_flights(obs, cfg, info.fps_float)
    assert len(shots) >= 3
    assert len(flights) == len(shots), [(f.start_frame, f.end_frame) for f in flights]
    for fl, shot in zip(flights, shots, strict=True):
        rel = int(shot["release_frame"])
        assert fl.start_frame <= rel - int(0.2 * info.fps_float) and fl.end_frame > rel
        end = shot.get("flight_end", {}).get("frame")
        if end is not None:
            assert abs(fl.end_frame - int(end)) <= 3
