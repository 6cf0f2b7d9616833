"""release.py: the change point between the hand phase and free flight in the 2D track."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tests.pipeline import fit_helpers as fh
from worker.pipeline.release import change_point as release
from worker.pipeline.release.change_point import find_release, noise_from_differences
from worker.pipeline.types import Flight, Observation, WristTrack


def _errors_frames(geom: fh.Geometry, seeds: range, **kw: object) -> tuple[np.ndarray, np.ndarray]:
    err, conf = [], []
    for seed in seeds:
        shot = fh.make_shot(geom, np.random.default_rng(seed), **kw)  # type: ignore[arg-type]
        r = find_release(shot.flight, geom.fps)
        err.append((r.time_s - shot.t_release) * geom.fps)
        conf.append(r.confidence)
        # frame / index are consistent with the time
        o = shot.flight.observations[r.first_flight_index]
        assert o.frame == r.frame and o.time_s >= r.time_s - 1e-9
        if r.first_flight_index > 0:
            assert shot.flight.observations[r.first_flight_index - 1].time_s < r.time_s
    return np.array(err), np.array(conf)


@pytest.mark.parametrize("geom", [fh.lab_geometry(), fh.court_geometry(fps=60.0)], ids=["lab-120fps", "court-60fps"])
def test_abrupt_release_is_found_within_one_frame(geom: fh.Geometry) -> None:
    err, conf = _errors_frames(geom, range(10), noise_px=1.0)
    print(geom.name, f"release error (frames): median |e| {np.median(np.abs(err)):.2f}, mean {err.mean():.2f}, worst {np.abs(err).max():.2f}")
    assert np.median(np.abs(err)) < 1.0
    assert np.mean(np.abs(err) < 2.0) >= 0.8


@pytest.mark.parametrize("fps", [120000 / 1001, 60.0], ids=["120fps", "60fps"])
def test_a_ball_held_still_before_the_push_is_not_taken_for_free_flight(fps: float) -> None:
    """Held at the set point, the ball's track is also "a cubic within noise": the flight comes later."""
    g = fh.lab_geometry()
    geom = fh.Geometry("lab-hold", g.pose, fps, g.p0, g.speed_mps, g.elevation_deg, g.azimuth_deg, g.flight_s)
    for noise in (0.05, 1.0):
        err, _ = _errors_frames(geom, range(4), noise_px=noise, noise_r_px=0.3 * noise, hold_s=0.3)
        assert np.median(np.abs(err)) < 1.0, (noise, err)


def test_noise_free_release_is_sub_frame() -> None:
    geom = fh.lab_geometry()
    for phase in (0.1, 0.5, 0.9):
        shot = fh.make_shot(geom, np.random.default_rng(0), noise_px=0.0, noise_r_px=0.0, release_phase=phase)
        r = find_release(shot.flight, geom.fps)
        assert abs(r.time_s - shot.t_release) < 0.15 / geom.fps    # a fraction of a frame
        assert r.confidence > 0.9


def test_fading_push_gets_a_lower_confidence_than_an_abrupt_release() -> None:
    geom = fh.lab_geometry()
    _, conf_abrupt = _errors_frames(geom, range(8), noise_px=1.0)
    err_fade, conf_fade = _errors_frames(geom, range(8), noise_px=1.0, fading=True)
    print(f"confidence abrupt {conf_abrupt.mean():.2f} fading {conf_fade.mean():.2f}; fading error median {np.median(np.abs(err_fade)):.1f} frames")
    assert conf_fade.mean() < conf_abrupt.mean()
    assert conf_fade.max() <= 0.5


def test_track_that_starts_in_free_flight() -> None:
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(3), noise_px=1.0, hand=False)
    r = find_release(shot.flight, geom.fps)
    assert r.first_flight_index == 0
    assert r.method.startswith("kinematic:track-start")
    assert r.confidence <= 0.5


def test_release_frame_is_the_first_frame_at_or_after_the_release_time_observed_or_not() -> None:
    fps = 30.0
    # observed frames 100-104 and 108-110 (an unbridged gap), times from frame 0 at 0 s
    obs = [Observation(f, f / fps, 10.0 * f, 5.0, 8.0) for f in [*range(100, 105), *range(108, 111)]]
    at = release.frame_at_or_after
    assert at(obs, 96.5 / fps, fps) == 97        # before the track: frames nobody measured
    assert at(obs, 97.0 / fps, fps) == 97        # on a frame: that frame
    assert at(obs, 102.2 / fps, fps) == 103
    assert at(obs, 105.4 / fps, fps) == 106      # inside the gap
    assert at(obs, 108.0 / fps, fps) == 108
    # find_release: the frame holds the time, and the fit starts at the first observation after it
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(4), noise_px=1.0)
    obs = shot.flight.observations
    r = find_release(shot.flight, geom.fps)
    frame_time = obs[0].time_s + (r.frame - obs[0].frame) / geom.fps
    assert frame_time - 1.0 / geom.fps < r.time_s <= frame_time + 1e-9
    assert obs[r.first_flight_index].time_s >= r.time_s - 1e-9 > obs[r.first_flight_index - 1].time_s


def test_predicted_samples_are_ignored() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(4), noise_px=1.0)
    obs = list(shot.flight.observations)
    k = shot.first_flight_index
    for i in (k - 2, k - 1, k + 3):   # wrong bridged positions around the release
        o = obs[i]
        obs[i] = Observation(o.frame, o.time_s, o.u + 40.0, o.v - 40.0, float("nan"), "predicted")
    r = find_release(Flight(tuple(obs)), geom.fps)
    assert abs(r.time_s - shot.t_release) * geom.fps < 2.0


def test_threshold_test_fires_early_the_change_point_does_not() -> None:
    """docs/physics.md, P13: a residual threshold test fires early; the change-point fit is unbiased."""
    geom = fh.lab_geometry()
    early, cp = [], []
    for seed in range(8):
        shot = fh.make_shot(geom, np.random.default_rng(20 + seed), noise_px=1.0)
        obs = shot.flight.observations
        t = np.array([o.time_s for o in obs])
        uv = np.array([[o.u, o.v] for o in obs])
        sigma = noise_from_differences(np.array([o.frame for o in obs]), uv, 3, 0.05, 1.0)
        early.append(t[release._coarse_start(t, uv, sigma)] - shot.t_release)
        cp.append(find_release(shot.flight, geom.fps).time_s - shot.t_release)
    assert np.median(early) < -0.01                  # more than 10 ms early
    assert abs(np.median(cp)) < 0.5 / geom.fps


def _wrist_for(shot: fh.Shot, lag_frames: int) -> WristTrack:
    """A wrist that stays on the ball until lag_frames after release, then falls away from it."""
    obs = shot.flight.observations
    frames, uv = [], []
    k = shot.first_flight_index
    for i, o in enumerate(obs):
        off = i >= k + lag_frames
        d = (3.5 if off else 0.8) * o.radius_px
        frames.append(o.frame)
        uv.append((o.u - d * 0.6, o.v + d * 0.8))
    return WristTrack(np.array(frames), np.array(uv), np.ones(len(frames)))


def test_wrist_bounds_a_fading_release() -> None:
    geom = fh.lab_geometry()
    e_ball, e_wrist = [], []
    for seed in range(6):
        shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=1.0, fading=True)
        r0 = find_release(shot.flight, geom.fps)
        r1 = find_release(shot.flight, geom.fps, wrist=_wrist_for(shot, lag_frames=2))
        assert "wrist" in r1.method
        wrist_t = shot.flight.observations[shot.first_flight_index + 2].time_s
        assert r1.time_s <= wrist_t + 1e-9           # never after the wrist is seen off the ball
        e_ball.append(abs(r0.time_s - shot.t_release))
        e_wrist.append(abs(r1.time_s - shot.t_release))
    print(f"fading: median error ball only {1e3 * np.median(e_ball):.1f} ms, with wrist {1e3 * np.median(e_wrist):.1f} ms")
    # the wrist is an upper bound and a tie-break, never a loss of more than half a frame
    assert np.median(e_wrist) <= np.median(e_ball) + 0.5 / geom.fps


def test_wrist_does_not_spoil_an_abrupt_release() -> None:
    geom = fh.lab_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(7), noise_px=1.0)
    r = find_release(shot.flight, geom.fps, wrist=_wrist_for(shot, lag_frames=3))
    assert abs(r.time_s - shot.t_release) * geom.fps < 1.5


def test_a_wrist_that_strays_off_the_ball_during_the_set_does_not_trigger_early() -> None:
    """The study's trigger on a noisy pose: the wrist reads off the ball for 2-3 frames well before the
    release (a pose error during the set and dip) and comes back; the separation that counts is the
    one that lasts, so the trigger and the release it bounds stay at the real separation."""
    geom = fh.lab_geometry()
    for seed in range(4):
        shot = fh.make_shot(geom, np.random.default_rng(40 + seed), noise_px=1.0, fading=True)
        clean = _wrist_for(shot, lag_frames=2)
        k = shot.first_flight_index
        stray = clean.uv.copy()
        obs = shot.flight.observations
        early = [i for i in range(max(0, k - 14), k - 10)]
        assert len(early) >= 3, "the shot needs a hand phase for this test"
        for i in early[:3]:                    # 3 frames well before the release read off the ball
            stray[i] = (obs[i].u + 3.0 * obs[i].radius_px, obs[i].v)
        t_clean = release._wrist_release_time(shot.flight, geom.fps, clean)
        t_stray = release._wrist_release_time(shot.flight, geom.fps, WristTrack(clean.frames, stray, clean.conf))
        assert t_clean is not None and t_stray == pytest.approx(t_clean)
        r_clean = find_release(shot.flight, geom.fps, wrist=clean)
        r_stray = find_release(shot.flight, geom.fps, wrist=WristTrack(clean.frames, stray, clean.conf))
        assert r_stray.frame == r_clean.frame and r_stray.time_s == pytest.approx(r_clean.time_s)


def test_noise_from_differences_measures_white_noise() -> None:
    rng = np.random.default_rng(0)
    frames = np.arange(300)
    t = frames / 120.0
    smooth = np.stack([400 * t + 900 * t**2, 300 - 500 * t + 1600 * t**2], axis=1)
    est = noise_from_differences(frames, smooth + rng.normal(0, 0.8, smooth.shape), 3, 0.01, 1.0)
    assert abs(est - 0.8) < 0.08
    # gaps are skipped, not differenced across
    keep = np.ones(300, dtype=bool)
    keep[100:140] = False
    est_gap = noise_from_differences(frames[keep], (smooth + rng.normal(0, 0.8, smooth.shape))[keep], 3, 0.01, 1.0)
    assert abs(est_gap - 0.8) < 0.1


# The engine's tracked flight (detected centres, px) of the indoor real clip
# freethrow-indoor-side-1080p60.mp4, which starts at the set point: a person judged the release at
# frame 4 (fingertips on the ball in frame 3, clear in frame 4). The whole track 4-26 is one free
# flight; the detector's errors are correlated from frame to frame and the image track bends off a
# cubic, so the chi^2 gain of a hinge is "significant" (320 at the 0.15 px the differences give).
_REAL_INDOOR_TRACK = (
    (2, 1451.2, 413.5), (3, 1438.4, 393.2), (4, 1424.4, 373.9), (5, 1409.4, 354.4), (6, 1394.1, 335.3),
    (7, 1378.6, 316.1), (8, 1363.7, 298.7), (9, 1348.6, 281.5), (10, 1334.1, 265.1), (11, 1319.5, 249.2),
    (12, 1304.8, 233.8), (13, 1289.8, 218.6), (14, 1274.2, 203.9), (15, 1258.9, 189.3), (16, 1243.9, 175.8),
    (17, 1229.3, 163.6), (18, 1214.7, 151.4), (19, 1200.1, 140.3), (20, 1185.2, 129.3), (21, 1170.5, 118.9),
    (22, 1155.6, 109.0), (23, 1140.6, 99.9), (24, 1125.1, 91.4), (25, 1108.5, 82.8), (26, 1092.6, 75.9),
)


def test_real_track_that_starts_already_flying_is_not_given_a_late_hand_phase() -> None:
    fps = 60.0
    obs = tuple(Observation(f, f / fps, u, v, 27.0, "detected") for f, u, v in _REAL_INDOOR_TRACK)
    r = find_release(Flight(obs), fps)
    assert abs(r.frame - obs[0].frame) <= 2, r           # the person's frame 4 is 2 after the start
    assert 2 <= r.frame <= 6
    assert r.confidence <= 0.5                            # the ball alone cannot time it here


def _correlated_noise(rng: np.random.Generator, n: int, sigma: float, length: int) -> np.ndarray:
    """(n, 2) Gaussian noise correlated over about ``length`` frames (a detector's blur, shading)."""
    w = rng.normal(0.0, 1.0, (n + 4 * length, 2))
    k = np.exp(-0.5 * (np.arange(-2 * length, 2 * length + 1) / length) ** 2)
    k /= np.sqrt(np.sum(k**2))
    return sigma * np.stack([np.convolve(w[:, c], k, mode="valid")[:n] for c in range(2)], axis=1)


@pytest.mark.parametrize("geom", [fh.lab_geometry(), fh.court_geometry(fps=60.0)], ids=["lab-120fps", "court-60fps"])
def test_free_flight_with_correlated_detector_errors_starts_at_the_track_start(geom: fh.Geometry) -> None:
    """Frame-to-frame correlated errors fool the differences' noise level, not the physics test."""
    late = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        shot = fh.make_shot(geom, rng, noise_px=0.1, hand=False)
        obs = shot.flight.observations[: int(0.4 * geom.fps)]
        noise = _correlated_noise(rng, len(obs), 0.6, 3)
        flight = Flight(tuple(Observation(o.frame, o.time_s, o.u + d[0], o.v + d[1], o.radius_px, o.source)
                              for o, d in zip(obs, noise, strict=True)))
        late.append(find_release(flight, geom.fps).frame - obs[0].frame)
    print(geom.name, "correlated-noise free flights, release frames after the track start:", late)
    assert np.median(late) <= 2
    assert np.mean(np.array(late) <= 2) >= 5 / 6


def _lost_in_the_hands(seed: int, lost: int, late: int) -> tuple[fh.Shot, list[Observation], Flight, float]:
    """A shot whose track ends ``lost`` frames before the release (the ball lost in the hands) and whose
    flight is picked up, as a new track, ``late`` frames after it."""
    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(seed), noise_px=1.0)
    f_rel = shot.t_release * geom.fps
    held = [replace(o, track_id=1) for o in shot.flight.observations if o.frame < f_rel - lost]
    flight = Flight(tuple(replace(o, track_id=2) for o in shot.flight.observations if o.frame >= f_rel + late))
    return shot, held, flight, geom.fps


@pytest.mark.parametrize("seed", range(5))
def test_release_bracketed_by_the_held_balls_last_observations(seed: int) -> None:
    """Lost in the hands 3 frames before the release, picked up 3 after: the flight's own track has no
    hand phase (track-start, 3 frames late); the held ball's tail times the release within 1 frame."""
    shot, held, flight, fps = _lost_in_the_hands(seed, lost=3, late=3)
    first_free = int(np.ceil(shot.t_release * fps - 1e-9))
    r = find_release(flight, fps)
    assert r.method == "kinematic:track-start" and r.frame - first_free >= 3
    h = release.release_from_held_tail(flight, r, held, fps)
    assert h is not None and h.method == "kinematic:held-tail"
    assert abs(h.frame - first_free) <= 1, (h, first_free)
    assert abs(h.time_s - shot.t_release) <= 1.0 / fps
    # honest: the truth within 1-sigma, which is the bracket's width (not a change point's precision)
    assert abs(h.time_s - shot.t_release) <= h.time_sigma_s and h.time_sigma_s > 1.0 / fps
    assert flight.observations[h.first_flight_index].frame == flight.observations[0].frame

    # another ball: the same tail 8 radii off the flight carried back is never used
    r_px = float(np.median([o.radius_px for o in flight.observations[:10]]))
    far = [replace(o, u=o.u + 8.0 * r_px) for o in held]
    assert release.release_from_held_tail(flight, r, far, fps) is None
    later_far = [replace(o, track_id=3, frame=o.frame + 1, time_s=o.time_s + 1.0 / fps) for o in far]
    assert release.release_from_held_tail(flight, r, [*held, *later_far], fps) == h
    # nor one that is still tracked when the flight is, one from too long before, nor across another flight
    still = [*held, replace(held[-1], frame=flight.observations[1].frame, time_s=flight.observations[1].time_s)]
    assert release.release_from_held_tail(flight, r, still, fps) is None
    early = [replace(o, time_s=o.time_s - 0.6) for o in held]
    assert release.release_from_held_tail(flight, r, early, fps) is None
    gap = (held[-1].time_s + 0.5 / fps, flight.observations[0].time_s - 0.5 / fps)
    assert release.release_from_held_tail(flight, r, held, fps, blocked=[gap]) is None
    # and a release the flight's own track timed is left alone
    assert release.release_from_held_tail(flight, replace(r, method="kinematic"), held, fps) is None


# A real track (chonyy ball.mp4, 30 fps, frames 280-307 as tracked: frame, u, v, radius px) that starts with the
# ball still in the shooter's hands: pushed up from near rest over frames 280-285, free from 286 (judged
# by eye, docs/real-judgements). The push builds up, so its MEAN extra acceleration stays under
# HAND_MIN_G, but the release is abrupt and the first samples lie 5-30 px (up to 2 ball radii) off the
# free flight carried back: a hand's push, not a detector's error.
_REAL_PUSH_TRACK = (
    (280, 279.12, 112.79, 13.61), (281, 278.83, 108.04, 13.84), (282, 279.38, 102.26, 13.81), (283, 281.07, 94.87, 13.62),
    (284, 283.84, 84.79, 13.42), (285, 288.45, 71.57, 13.10), (286, 295.18, 59.28, 12.64), (287, 301.79, 48.54, 12.30),
    (288, 308.25, 39.42, 12.08), (289, 313.90, 32.23, 11.70), (290, 319.51, 26.18, 11.43), (291, 324.98, 21.34, 11.05),
    (292, 330.03, 17.62, 10.88), (293, 335.06, 14.95, 10.68), (294, 339.85, 13.28, 10.34), (295, 344.44, 12.60, 10.11),
    (296, 349.13, 12.58, 9.92), (297, 353.58, 13.54, 9.67), (298, 357.73, 14.95, 9.55), (299, 361.80, 17.08, 9.45),
    (300, 366.01, 19.92, 9.28), (301, 369.98, 23.42, 9.05), (302, 373.76, 27.54, 8.98), (303, 377.46, 32.23, 8.89),
    (304, 381.25, 37.41, 8.72), (305, 385.03, 43.20, 8.58), (306, 388.61, 49.75, 8.36), (307, 392.05, 56.69, 8.38),
)


def test_a_push_from_rest_at_the_track_start_is_a_hand_phase() -> None:
    fps = 30.0
    obs = tuple(Observation(f, f / fps, float(u), float(v), r, "detected") for f, u, v, r in _REAL_PUSH_TRACK)
    r = find_release(Flight(obs), fps)
    assert r.method == "kinematic", r
    assert abs(r.frame - 286) <= 1, r
