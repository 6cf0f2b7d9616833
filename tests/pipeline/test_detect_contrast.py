"""The classic detector's colour-independent path: a ball the orange gate cannot pass (backlit against
a bright sky, washed out against a dark wall) is still measured next to the tracker's prediction, and
a lone moving disk of the tracked ball's size is a full-frame candidate; dark moving things that are
not a disk (an arm, a head on its shoulders, a walking person) and disks that do not move are not.

Frames are real images drawn with cv2 (tests/pipeline/detect_helpers.draw_ball: anti-aliased,
shaded, seams) and, for the tracking test, a real H.264 clip encoded by ffmpeg.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.pipeline.detect_helpers import BALL_BGR, draw_ball, encode_clip, read_clip, shot_states
from worker.pipeline.detect.classic import ClassicBallDetector, ClassicParams
from worker.pipeline.track.tracker import track_video
from worker.pipeline.types import PipelineConfig

W, H = 640, 360
HORIZON = 200  # rows above it are sky, below it a house wall
#: a backlit ball: the phone exposes for the sky, the ball is a dark purple-grey disk (the real
#: outdoor clip's ball: HSV about (126, 45, 62))
BACKLIT_BGR = np.array([72.0, 56.0, 64.0])
WASHED_BGR = np.array([196.0, 204.0, 214.0])  # a ball washed out by the sun, nearly white
OLD = ClassicParams(contrast_path=False)


def _sky(rng: np.random.Generator) -> np.ndarray:
    """A bright sky with soft clouds above HORIZON, a beige wall with a dark window below."""
    y = np.linspace(0.0, 1.0, H)[:, None, None]
    img = (np.array([228.0, 206.0, 184.0]) * (1.0 - 0.12 * y) + np.zeros((1, W, 1))).astype(np.float32)
    clouds = cv2.GaussianBlur(rng.normal(0.0, 1.0, (H, W)).astype(np.float32), (0, 0), 18.0)
    img += (clouds / (np.abs(clouds).max() + 1e-6) * 14.0)[..., None]
    img[HORIZON:] = np.array([150.0, 178.0, 190.0])
    cv2.rectangle(img, (420, HORIZON + 40), (520, HORIZON + 120), (60.0, 55.0, 50.0), -1)
    img += rng.normal(0.0, 2.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _dark_wall(rng: np.random.Generator) -> np.ndarray:
    img = np.full((H, W, 3), (52.0, 46.0, 44.0), np.float32)
    for x in range(0, W, 90):
        img[:, x : x + 6] = (30.0, 28.0, 27.0)
    img += rng.normal(0.0, 2.0, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _noisy(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.clip(img.astype(np.int16) + rng.normal(0, 2.0, img.shape).astype(np.int16), 0, 255).astype(np.uint8)


def _warm(det: ClassicBallDetector, bg: np.ndarray, rng: np.random.Generator) -> None:
    for _ in range(3):
        det.detect(_noisy(bg, rng))


def _window(u: float, v: float, r: float) -> tuple[int, int, int, int]:
    e = 3.0 * r + 6.0
    return int(u - e), int(v - e), int(u + e) + 1, int(v + e) + 1


@pytest.mark.parametrize("scene", ["backlit-on-sky", "washed-out-on-dark-wall"])
def test_a_ball_the_colour_gate_misses_is_measured_next_to_the_prediction(scene: str) -> None:
    rng = np.random.default_rng(31)
    bg, colour = (_sky(rng), BACKLIT_BGR) if scene == "backlit-on-sky" else (_dark_wall(rng), WASHED_BGR)
    u, v, r = 300.4, 110.7, 12.0
    img = bg.copy()
    draw_ball(img, u, v, r, colour=colour)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    yy, xx = np.mgrid[:H, :W]
    inside = (xx - u) ** 2 + (yy - v) ** 2 < (0.8 * r) ** 2
    assert np.median(hsv[..., 1][inside]) < 70  # no orange gate passes this ball
    frame = _noisy(img, rng)
    hint = (u + 4.0, v - 3.0, 12.5)  # the tracker's prediction: a few pixels off, radius 4 % off
    old = ClassicBallDetector((W, H), OLD)
    new = ClassicBallDetector((W, H))
    _warm(old, bg, rng)
    _warm(new, bg, rng)
    # no ball followed yet (the tracker sets radius_hint_px from its confirmed tracks): nothing
    # says what size a grey disk must have to be the ball
    assert new.detect(frame, roi=_window(u, v, r), hint=hint) == []
    old.radius_hint_px = new.radius_hint_px = 12.5
    assert old.detect(frame, roi=_window(u, v, r), hint=hint) == []
    found = new.detect(frame, roi=_window(u, v, r), hint=hint)
    assert found, "the colour-independent path did not see the ball"
    assert math.hypot(found[0].u - u, found[0].v - v) < 0.5, found[0]
    assert abs(found[0].radius_px - r) < 0.5
    # without a prediction a window is no reason to take a grey disk: the path needs the hint
    assert new.detect(frame, roi=_window(u, v, r)) == []
    # a prediction 3.5 radii away does not reach it either
    assert new.detect(frame, roi=(u - 80, v - 40, u + 80, v + 40), hint=(u + 42.0, v, 12.0)) == []


def test_a_lone_moving_disk_of_the_tracked_size_is_a_full_frame_candidate() -> None:
    rng = np.random.default_rng(32)
    bg = _sky(rng)
    u, v, r = 250.3, 90.6, 11.0
    img = bg.copy()
    draw_ball(img, u, v, r, colour=BACKLIT_BGR)
    frame = _noisy(img, rng)
    for radius_hint, expect in [(None, False), (11.5, True), (25.0, False), (5.0, False)]:
        det = ClassicBallDetector((W, H))
        _warm(det, bg, rng)
        det.radius_hint_px = radius_hint
        found = det.detect(frame)
        hit = [d for d in found if math.hypot(d.u - u, d.v - v) < 1.0]
        assert bool(hit) == expect, (radius_hint, found)
        if expect:
            assert abs(hit[0].radius_px - r) < 0.5
            # strong enough for the tracker to start a track on it (TrackerParams.min_score 0.3)
            assert hit[0].score >= 0.3
    old = ClassicBallDetector((W, H), OLD)
    _warm(old, bg, rng)
    old.radius_hint_px = 11.5
    assert old.detect(frame) == []


def _orange_and_lone(n_orange: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list, list]:
    """Sky background; n_orange orange balls (every other one half hidden by a grey band: a weaker
    colour candidate, score about 0.5) and four backlit lone disks (score about 0.8), radius 11."""
    bg = _sky(rng)
    img = bg.copy()
    orange = [(80.3, 60.2), (200.7, 70.4), (330.1, 150.6), (470.5, 60.9), (560.2, 140.3)][:n_orange]
    for i, (u, v) in enumerate(orange):
        draw_ball(img, u, v, 11.0)
        if i % 2 == 0:
            cv2.rectangle(img, (int(u - 13), int(v - 2)), (int(u + 13), int(v + 3)), (90, 95, 100), -1)
    lone = [(140.4, 130.5), (270.6, 40.3), (400.2, 110.8), (600.3, 60.2)]
    for u, v in lone:
        draw_ball(img, u, v, 11.0, colour=BACKLIT_BGR)
    return bg, _noisy(img, rng), orange, lone


@pytest.mark.parametrize("n_orange", [5, 2])
def test_lone_disks_never_push_out_a_colour_candidate(n_orange: int) -> None:
    """Every colour detection of contrast_path=False comes back unchanged with the colourless path
    on; lone disks (scoring up to 0.8, above a half-hidden orange ball's 0.5) only take the slots
    the colour path left free."""
    bg, frame, _orange, lone = _orange_and_lone(n_orange, np.random.default_rng(41))
    results = {}
    for label, params in (("off", OLD), ("on", ClassicParams())):
        det = ClassicBallDetector((W, H), params)
        _warm(det, bg, np.random.default_rng(5))
        det.radius_hint_px = 11.5
        results[label] = det.detect(frame)
    off, on = results["off"], results["on"]
    assert off, "the colour path found nothing: the test frame is broken"
    assert min(d.score for d in off) < 0.7 < max(d.score for d in off)   # weak colour candidates present
    assert [d for d in on if d in off] == off, (off, on)                   # all of them, in their order
    extra = [d for d in on if d not in off]
    cap = ClassicParams().max_candidates
    assert len(on) <= cap
    assert len(extra) == max(0, cap - len(off)), (off, on)
    for d in extra:                                                         # and those are the lone disks
        assert min(math.hypot(d.u - u, d.v - v) for u, v in lone) < 1.0, d
    if n_orange == 2:
        assert extra                                                        # the lone path still works here


def _arm(img: np.ndarray, u: float, v: float, r: float) -> None:
    """A dark forearm: a long, thick, slanted bar ending near (u, v)."""
    p1 = (int(u - 2.6 * r), int(v + 1.8 * r))
    p2 = (int(u + 0.6 * r), int(v - 0.2 * r))
    cv2.line(img, p1, p2, (58, 50, 56), int(1.3 * r), cv2.LINE_AA)


def _person(img: np.ndarray, u: float, v: float, r: float) -> None:
    """A head on a neck and shoulders, one dark silhouette (a person walking past)."""
    cv2.circle(img, (int(u), int(v)), int(r), (58, 50, 56), -1, cv2.LINE_AA)
    cv2.rectangle(img, (int(u - 0.45 * r), int(v + 0.5 * r)), (int(u + 0.45 * r), int(v + 1.6 * r)),
                  (58, 50, 56), -1)
    cv2.ellipse(img, (int(u), int(v + 3.2 * r)), (int(2.4 * r), int(1.8 * r)), 0, 0, 360, (58, 50, 56), -1,
                cv2.LINE_AA)


def _blob(img: np.ndarray, u: float, v: float, r: float) -> None:
    """A ragged dark blob of about a ball's size: three overlapping disks (a fist, a tuft of hair)."""
    for du, dv, rr in [(-0.5, 0.2, 0.7), (0.45, -0.1, 0.65), (0.0, 0.6, 0.55)]:
        cv2.circle(img, (int(u + du * r), int(v + dv * r)), int(rr * r), (58, 50, 56), -1, cv2.LINE_AA)


@pytest.mark.parametrize("shape", ["arm", "ragged-blob"])
def test_a_dark_moving_thing_that_is_no_disk_is_not_taken_next_to_the_prediction(shape: str) -> None:
    rng = np.random.default_rng(33)
    bg = _sky(rng)
    u, v, r = 320.0, 120.0, 12.0
    img = bg.copy()
    {"arm": _arm, "ragged-blob": _blob}[shape](img, u, v, r)
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    det.radius_hint_px = r
    frame = _noisy(img, rng)
    # right where the tracker expects its ball, at the ball's size
    found = det.detect(frame, roi=_window(u, v, r), hint=(u, v, r))
    assert [d for d in found if 0.6 * r <= d.radius_px <= 1.6 * r] == [], found
    assert det.detect(frame) == []
    # the same place with a real backlit ball is measured (the test is not simply blind)
    img2 = bg.copy()
    draw_ball(img2, u, v, r, colour=BACKLIT_BGR)
    found = det.detect(_noisy(img2, rng), roi=_window(u, v, r), hint=(u, v, r))
    assert found and math.hypot(found[0].u - u, found[0].v - v) < 0.5


def test_a_person_is_no_lone_disk_and_a_static_dark_disk_is_never_taken() -> None:
    rng = np.random.default_rng(34)
    bg = _sky(rng)
    r = 12.0
    # a person walking across the sky region: the head is round, but it sits on a body
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    det.radius_hint_px = r
    for k in range(12):
        img = bg.copy()
        _person(img, 120.0 + 9.0 * k, 60.0, r)
        assert det.detect(_noisy(img, rng)) == [], k
    # a dark disk that never moves (a lamp, a knot in the roof) is absorbed by the background: a
    # prediction on it does not make it a ball
    still = bg.copy()
    draw_ball(still, 400.2, 100.4, r, colour=BACKLIT_BGR, seams=False)
    det = ClassicBallDetector((W, H))
    det.radius_hint_px = r
    for _ in range(120):
        det.detect(_noisy(still, rng))
    found = det.detect(_noisy(still, rng), roi=_window(400.2, 100.4, r), hint=(401.0, 101.0, r))
    assert [d for d in found if 0.6 * r <= d.radius_px <= 1.6 * r] == [], found
    assert det.detect(_noisy(still, rng)) == []


def _sky_shot_frames(rng: np.random.Generator, n: int, fps: float):
    """A shot filmed against the sky: held and pushed up in front of the wall (orange), released,
    and dark once it is in front of the sky (the exposure is the sky's)."""
    bg = _sky(rng)
    states = shot_states(n, fps, width=W, height=H, release_frame=30, r=11.0, vx_pps=300.0,
                         vy_pps=-520.0, g_pps2=9.67 * 11.0 / 0.12, u_release=140.0, v_release=250.0)
    frames = []
    for st in states:
        img = bg.copy()
        if st is not None and st.visible:
            draw_ball(img, st.u, st.v, st.r, colour=BALL_BGR if st.v > HORIZON else BACKLIT_BGR)
        frames.append(_noisy(img, rng))
    return states, frames


@pytest.mark.parametrize("params", [OLD, None], ids=["old", "new"])
def test_a_shot_into_the_sky_stays_tracked_on_an_h264_clip(tmp_path: Path, params: ClassicParams | None) -> None:
    fps = 60.0
    rng = np.random.default_rng(35)
    states, frames = _sky_shot_frames(rng, 100, fps)
    clip = encode_clip(tmp_path / "sky.mp4", frames, "60")
    det = ClassicBallDetector((W, H), params)
    obs = track_video(read_clip(clip), det, PipelineConfig(), prefetch=False)
    sky = [i for i, st in enumerate(states) if st is not None and st.v < HORIZON - st.r - 2
           and st.r < st.u < W - st.r and st.v > st.r]
    assert len(sky) > 30
    seen = {}
    for o in obs:
        st = states[o.frame]
        if o.source == "detected" and st is not None and math.hypot(o.u - st.u, o.v - st.v) < 1.0:
            seen[o.frame] = o
    frac = sum(i in seen for i in sky) / len(sky)
    if params is OLD:
        assert frac < 0.1, frac  # the orange gate loses the ball once it is against the sky
        return
    assert frac > 0.9, frac
    # one track from the hands into the sky, not a new one started in the sky
    tracks = {seen[i].track_id for i in sky if i in seen}
    assert len(tracks) == 1
    tid = tracks.pop()
    first = min(o.frame for o in obs if o.track_id == tid)
    assert first < 30  # the track began while the ball was held (orange), before the release
    errs = np.array([math.hypot(seen[i].u - states[i].u, seen[i].v - states[i].v) for i in sky if i in seen])
    assert np.median(errs) < 0.3 and errs.max() < 0.8, errs
