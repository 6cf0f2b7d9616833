"""Ball tracking in image space and the split of tracks into candidate flights (shots).

``track_video`` runs the per-frame loop: a constant-acceleration Kalman filter per ball (a projectile's
image track is close to a parabola), Mahalanobis gating, bridging of at most
``config.max_bridge_frames`` missed frames with predictions (``source="predicted"``, radius NaN), then
the track is lost. The detector searches a window around each track's prediction first; a full-frame
scan runs every few frames (it also feeds the classic detector's background model) and whenever no
ball is tracked. Decoding runs in a thread so it overlaps the detection (cv2 releases the GIL).

``split_flights`` cuts every track into free flights that look like shots: a segment that follows a
parabola with a gravity-like downward image acceleration (``g * r_px / R`` px/s^2: the apparent radius
gives the scale, so no calibration is needed), that starts moving up with a velocity continuous with
the ball's motion before it (a hand's release; an impact with the floor or rim makes the velocity jump)
and rises. Held, dribbled and rolling balls fail those tests and are ignored. Each flight keeps
``PRE_ROLL_S`` of track before the ballistic part for the release change-point finder and ends at an
impact (a sharp deviation from the local parabola) or where the ball leaves the frame. A ball that
comes back into view (or is found again after being lost) starts a new track, which is never a flight
of its own when it only comes down; the engine joins it to the shot after the 3D fit, where the fitted
flight predicts it (``shots.join.join_later_observations``).
"""

from __future__ import annotations

import inspect
import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
from filterpy.kalman import KalmanFilter

from worker.pipeline.detect.detectors import BallDetector
from worker.pipeline.track import backfill
from worker.pipeline.types import Detection, Flight, Observation, PipelineConfig

log = logging.getLogger(__name__)

Frame = tuple[int, float, np.ndarray]
Progress = Callable[[float, str], None]

#: seconds of track kept before the ballistic part of a flight (the release finder needs 0.2-0.4 s)
PRE_ROLL_S = 0.45


@dataclass(frozen=True)
class TrackerParams:
    """Tuning of the tracker. Units are pixels and seconds; ``r`` is the ball's apparent radius.

    Attributes:
        gate_chi2: Mahalanobis gate (2 dof; 16 keeps 99.97% of true matches).
        gate_min_radii: a detection this close (in radii) to the prediction always passes the gate.
        jerk_radii: white-jerk spectral density of the motion model, as radii^2/s^5 (a hand's push
            changes the acceleration by a few g within 0.1 s).
        init_speed_radii: prior velocity spread of a new track, radii/s (about 7 m/s for a ball).
        init_accel_radii: prior acceleration spread of a new track, radii/s^2.
        meas_sigma_px, meas_sigma_radii: measurement noise sigma = px + radii * r.
        full_scan_every: frames between full-frame scans while balls are tracked.
        idle_scan_every: frames between full-frame scans while nothing is tracked.
        confirm_hits: detections before a track is reported.
        min_score: detections below this score never start a track.
        tentative_max_hits: a track that has not moved a quarter radius after this many detections
            is dropped (and its place is not tried again).
        max_tracks: balls followed at once (new candidates wait while this many are followed).
        roi_radii: search window half-size around a prediction, radii (plus 3 sigma).
        backfill_frames: when a track is confirmed, the frames before its first detection that are
            searched again where its motion carried back puts the ball (0: off). A ball is often
            found only once it flies clear (a colourless one against the sky, motion-blurred, or
            in the hands); the frames before that hold the start of its flight and its hand phase.
        backfill_max_bytes: memory the kept frames may take (fewer frames for 4K).
        backfill_max_misses: consecutive frames without the ball that end the search back.
    """

    gate_chi2: float = 16.0
    gate_min_radii: float = 0.35
    jerk_radii: float = 6.0e5
    init_speed_radii: float = 70.0
    init_accel_radii: float = 250.0
    meas_sigma_px: float = 0.4
    meas_sigma_radii: float = 0.02
    full_scan_every: int = 8
    idle_scan_every: int = 2
    confirm_hits: int = 3
    min_score: float = 0.3
    roi_radii: float = 2.0
    tentative_max_hits: int = 30
    max_tracks: int = 8
    backfill_frames: int = 12
    backfill_max_bytes: int = 400_000_000
    backfill_max_misses: int = 2


def _f_matrix(dt: float) -> np.ndarray:
    blk = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    f = np.zeros((6, 6))
    f[:3, :3] = blk
    f[3:, 3:] = blk
    return f


def _q_matrix(dt: float, q: float) -> np.ndarray:
    """Discretised continuous white jerk (spectral density q, px^2/s^5) for [p, p', p''] x 2."""
    blk = q * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                        [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                        [dt**3 / 6, dt**2 / 2, dt]])
    out = np.zeros((6, 6))
    out[:3, :3] = blk
    out[3:, 3:] = blk
    return out


_H = np.array([[1.0, 0, 0, 0, 0, 0], [0, 0, 0, 1.0, 0, 0]])


@dataclass
class _Track:
    """One ball being followed: its filter and what it has recorded so far."""

    tid: int
    kf: KalmanFilter
    radius: float
    obs: list[Observation] = field(default_factory=list)
    hits: int = 1
    misses: int = 0
    last_time: float = 0.0
    confirmed: bool = False

    def position(self) -> tuple[float, float]:
        return float(self.kf.x[0, 0]), float(self.kf.x[3, 0])


class _Tracker:
    def __init__(self, detector: BallDetector, config: PipelineConfig, params: TrackerParams) -> None:
        self.detector = detector
        self.config = config
        self.p = params
        self.tracks: list[_Track] = []
        self.finished: list[_Track] = []
        self.next_id = 0
        self.static: list[tuple[float, float, float]] = []  # (u, v, r) of things that never moved
        self.frame_no = 0
        self.size: tuple[int, int] | None = None
        # the classic detector refines faster from the tracker's prediction
        self._hints = "hint" in inspect.signature(detector.detect).parameters
        #: the last frames seen (index, time, image), for the search back from a new track
        self.recent: deque[Frame] = deque()

    # -- filter helpers ---------------------------------------------------------------------------

    def _meas_r(self, radius: float) -> np.ndarray:
        s = self.p.meas_sigma_px + self.p.meas_sigma_radii * radius
        return np.eye(2) * s * s

    def _new_track(self, det: Detection, frame: int, time_s: float) -> _Track:
        kf = KalmanFilter(dim_x=6, dim_z=2)
        kf.x = np.array([[det.u], [0.0], [0.0], [det.v], [0.0], [0.0]])
        r = det.radius_px
        sp, ac = self.p.init_speed_radii * r, self.p.init_accel_radii * r
        m = self._meas_r(r)[0, 0]
        kf.P = np.diag([m, sp * sp, ac * ac, m, sp * sp, ac * ac])
        kf.H = _H.copy()
        kf.R = self._meas_r(r)
        tr = _Track(self.next_id, kf, r, last_time=time_s)
        self.next_id += 1
        tr.obs.append(Observation(frame, time_s, det.u, det.v, det.radius_px, "detected", det.score, tr.tid))
        return tr

    def _predict(self, tr: _Track, time_s: float) -> None:
        dt = time_s - tr.last_time
        if dt <= 0:
            return
        tr.kf.F = _f_matrix(dt)
        tr.kf.Q = _q_matrix(dt, self.p.jerk_radii * tr.radius * tr.radius)
        tr.kf.predict()
        tr.last_time = time_s

    def _gate(self, tr: _Track, det: Detection) -> float:
        """Squared Mahalanobis distance of a detection to the track's prediction (inf = no match)."""
        if not (0.6 * tr.radius <= det.radius_px <= 1.6 * tr.radius):
            return math.inf
        y = np.array([det.u - tr.kf.x[0, 0], det.v - tr.kf.x[3, 0]])
        s = _H @ tr.kf.P @ _H.T + self._meas_r(tr.radius)
        d2 = float(y @ np.linalg.solve(s, y))
        if d2 <= self.p.gate_chi2 or math.hypot(y[0], y[1]) <= self.p.gate_min_radii * tr.radius:
            return d2
        return math.inf

    def _roi(self, tr: _Track) -> tuple[int, int, int, int]:
        assert self.size is not None
        u, v = tr.position()
        s = _H @ tr.kf.P @ _H.T
        ex = 3.0 * math.sqrt(max(s[0, 0], 0.0)) + self.p.roi_radii * tr.radius + 4.0
        ey = 3.0 * math.sqrt(max(s[1, 1], 0.0)) + self.p.roi_radii * tr.radius + 4.0
        # a lost-looking filter must not make the "window" the whole frame every time
        ex, ey = min(ex, 0.25 * self.size[0] + 2 * tr.radius), min(ey, 0.25 * self.size[1] + 2 * tr.radius)
        return (int(u - ex), int(v - ey), int(u + ex) + 1, int(v + ey) + 1)

    # -- per frame --------------------------------------------------------------------------------

    def step(self, frame_idx: int, time_s: float, frame: np.ndarray) -> None:
        if self.size is None:
            self.size = (frame.shape[1], frame.shape[0])
        keep = min(self.p.backfill_frames, self.p.backfill_max_bytes // max(1, frame.nbytes))
        if keep > 0:
            self.recent.append((frame_idx, time_s, frame))
            while len(self.recent) > keep + 1:
                self.recent.popleft()
        for tr in self.tracks:
            self._predict(tr, time_s)
        confirmed = [t.radius for t in self.tracks if t.confirmed]
        if confirmed and hasattr(self.detector, "radius_hint_px"):
            self.detector.radius_hint_px = float(min(confirmed))
        # Full-frame scans are spaced out only while a confirmed ball was seen in the last frame:
        # a tentative track (a static speck, a shoe) or a confirmed one coasting on its prediction
        # follows nothing in play, and the ball may be anywhere (a colourless one is found only by
        # a full scan), so the scans run as when idle.
        following = any(t.confirmed and t.misses == 0 for t in self.tracks)
        every = self.p.full_scan_every if following else self.p.idle_scan_every
        full_scan = self.frame_no % max(1, every) == 0
        # A track born at the last scan has a place but no velocity yet: its window is searched
        # around where it was, and a fast ball is already several radii further (a colourless ball
        # is looked for only near the prediction). The next full-frame scan measures its second
        # position wherever it is, and two positions give the filter its velocity.
        if any(not t.confirmed and t.hits < 2 for t in self.tracks):
            full_scan = True
        # a model without a background costs one inference per call whatever the window: with
        # several balls to look for, one full-frame call is cheaper than a window per ball
        if not getattr(self.detector, "needs_full_frames", True) and len(self.tracks) > 1:
            full_scan = True
        self.frame_no += 1
        unmatched = list(self.tracks)
        assigned: dict[int, Detection] = {}
        full_dets: list[Detection] = []
        doubtful: dict[int, Detection] = {}
        if full_scan:
            full_dets = self.detector.detect(frame, None)
            self._assign(unmatched, full_dets, assigned)
            if getattr(self.detector, "needs_full_frames", True):
                # a full-frame measurement of a followed ball whose size is off the track's (a
                # blurred ball's blob measured at two thirds of its size is still inside the gate)
                # is measured again in the window, from the prediction (the hint's relaxed colour,
                # the colourless path); it stands only when the window finds nothing
                for tr in unmatched:
                    d = assigned.get(tr.tid)
                    if d is not None and abs(d.radius_px - tr.radius) > 0.15 * tr.radius:
                        doubtful[tr.tid] = assigned.pop(tr.tid)
            unmatched = [t for t in unmatched if t.tid not in assigned]
        for tr in unmatched:
            if self._hints:
                u, v = tr.position()
                dets = self.detector.detect(frame, self._roi(tr), hint=(u, v, tr.radius))  # type: ignore[call-arg]
            else:
                dets = self.detector.detect(frame, self._roi(tr))
            taken = [d for d in assigned.values()]
            dets = [d for d in dets if all(math.hypot(d.u - a.u, d.v - a.v) > 0.5 * a.radius_px for a in taken)]
            self._assign([tr], dets, assigned)
            if tr.tid not in assigned and tr.tid in doubtful:
                assigned[tr.tid] = doubtful[tr.tid]
        survivors: list[_Track] = []
        for tr in self.tracks:
            det = assigned.get(tr.tid)
            if not tr.confirmed and tr.hits > self.p.tentative_max_hits:
                # never moved: not a ball in play; remember the spot so that it is not retried
                # at every scan (a detector without a background model sees it every time)
                u, v = tr.position()
                self.static.append((u, v, tr.radius))
                del self.static[:-32]
                self._finish(tr)
                continue
            if det is not None:
                self._update(tr, det, frame_idx, time_s)
                survivors.append(tr)
                continue
            tr.misses += 1
            limit = self.config.max_bridge_frames if tr.confirmed else 1
            if tr.misses > limit:
                self._finish(tr)
                continue
            u, v = tr.position()
            tr.obs.append(Observation(frame_idx, time_s, u, v, math.nan, "predicted", 0.0, tr.tid))
            survivors.append(tr)
        self.tracks = survivors
        # new balls: strong full-frame detections that no track explains
        for det in full_dets:
            if det.score < self.p.min_score or any(d is det for d in assigned.values()):
                continue
            near = any(math.hypot(det.u - t.position()[0], det.v - t.position()[1]) < 2.0 * max(t.radius, det.radius_px)
                       for t in self.tracks)
            near = near or any(math.hypot(det.u - su, det.v - sv) < 0.5 * sr for su, sv, sr in self.static)
            if not near and len(self.tracks) < self.p.max_tracks:
                self.tracks.append(self._new_track(det, frame_idx, time_s))

    def _assign(self, tracks: list[_Track], dets: list[Detection], assigned: dict[int, Detection]) -> None:
        """Greedy nearest-first matching of detections to tracks inside their gates."""
        pairs = []
        for tr in tracks:
            for j, d in enumerate(dets):
                d2 = self._gate(tr, d)
                if math.isfinite(d2):
                    # prefer confirmed tracks and confident detections at equal distance
                    pairs.append((d2 - 2.0 * d.score - (1.0 if tr.confirmed else 0.0), tr.tid, j))
        pairs.sort()
        used_t = set(assigned)
        used_d: set[int] = set()
        for _, tid, j in pairs:
            if tid in used_t or j in used_d:
                continue
            assigned[tid] = dets[j]
            used_t.add(tid)
            used_d.add(j)

    def _update(self, tr: _Track, det: Detection, frame_idx: int, time_s: float) -> None:
        tr.kf.R = self._meas_r(tr.radius)
        tr.kf.update(np.array([[det.u], [det.v]]))
        # the apparent radius changes slowly with depth: follow it smoothly
        tr.radius = 0.8 * tr.radius + 0.2 * det.radius_px
        if tr.misses:
            self._refill_gap(tr, det, frame_idx, time_s)
        tr.misses = 0
        tr.hits += 1
        if not tr.confirmed and tr.hits >= self.p.confirm_hits:
            # a ball is reported once it has moved: a static orange thing that flickered into a
            # full-frame scan never becomes a track
            first = tr.obs[0]
            if math.hypot(det.u - first.u, det.v - first.v) >= 0.25 * tr.radius:
                tr.confirmed = True
        tr.obs.append(Observation(frame_idx, time_s, det.u, det.v, det.radius_px, "detected", det.score, tr.tid))
        if tr.confirmed and tr.hits == self.p.confirm_hits:
            self._search_back(tr)

    def _search_back(self, tr: _Track) -> None:
        """Extend a just-confirmed track back over the kept frames (``backfill.search_back``)."""
        others = [t for t in (*self.tracks, *self.finished) if t is not tr]

        def taken(frame: int, u: float, v: float, r: float) -> bool:
            return any(o.frame == frame and o.source == "detected" and math.hypot(o.u - u, o.v - v) < r
                       for t in others for o in t.obs[-(len(self.recent) + 8):])

        found = backfill.search_back(tr.obs, self.recent, self.detector, self._hints, roi_radii=self.p.roi_radii,
                                     max_misses=self.p.backfill_max_misses, taken=taken)
        if found:  # already this track's (the track id of its observations)
            log.debug("track %d: %d frames found back from frame %d", tr.tid, len(found), tr.obs[0].frame)
            tr.obs[:0] = found

    def _refill_gap(self, tr: _Track, det: Detection, frame_idx: int, time_s: float) -> None:
        """Replace a bridged gap's one-sided predictions by a quadratic through both sides."""
        n_gap = tr.misses
        before = [o for o in tr.obs[:-n_gap] if o.source == "detected"][-6:]
        if len(before) < 3:
            return
        t = np.array([o.time_s for o in before] + [time_s])
        u = np.array([o.u for o in before] + [det.u])
        v = np.array([o.v for o in before] + [det.v])
        t0 = t[-1]
        cu, cv = np.polyfit(t - t0, u, 2), np.polyfit(t - t0, v, 2)
        gap = tr.obs[-n_gap:]
        tr.obs[-n_gap:] = [Observation(o.frame, o.time_s, float(np.polyval(cu, o.time_s - t0)),
                                       float(np.polyval(cv, o.time_s - t0)), math.nan, "predicted", 0.0,
                                       tr.tid) for o in gap]

    def _finish(self, tr: _Track) -> None:
        # predictions after the last detection bridge nothing: drop them
        while tr.obs and tr.obs[-1].source == "predicted":
            tr.obs.pop()
        if tr.confirmed:
            self.finished.append(tr)

    def close(self) -> list[Observation]:
        for tr in self.tracks:
            self._finish(tr)
        self.tracks = []
        out = [o for tr in self.finished for o in tr.obs]
        out.sort(key=lambda o: (o.frame, o.track_id))
        return out


class _Prefetch:
    """Decode in a thread (bounded queue) so decoding overlaps detection; errors re-raise here."""

    _END = object()

    def __init__(self, frames: Iterable[Frame], depth: int = 6) -> None:
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._it = iter(frames)
        self._thread = threading.Thread(target=self._run, name="monoshot-decode", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for item in self._it:
                while not self._stop.is_set():
                    try:
                        self._q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    break
            self._put_final(self._END)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, which re-raises it
            self._put_final(exc)
        finally:
            close = getattr(self._it, "close", None)
            if close is not None:
                close()

    def _put_final(self, item: object) -> None:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return
            except queue.Full:
                continue

    def __iter__(self) -> Iterator[Frame]:
        try:
            while True:
                item = self._q.get()
                if item is self._END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            self._stop.set()
            self._thread.join(timeout=5.0)


def track_video(frames: Iterable[Frame], detector: BallDetector, config: PipelineConfig,
                progress: Progress | None = None, frame_count: int | None = None,
                params: TrackerParams | None = None, prefetch: bool = True) -> list[Observation]:
    """Detect and track the ball(s) through a clip.

    Args:
        frames: (frame_index, time_s, BGR uint8 (H, W, 3)) in order, e.g. ``video.iter_frames``.
        detector: from ``detect.make_detector``.
        config: ``max_bridge_frames`` is used here.
        progress: called with (fraction 0..1, "detect") about every 1% when ``frame_count`` is known.
        frame_count: frames expected (for progress only).
        params: tracker tuning.
        prefetch: decode in a background thread.

    Returns:
        Observations of every confirmed track, sorted by (frame, track_id); ``track_id`` separates
        balls. Bridged gaps are ``predicted`` with NaN radius; a track ends after more than
        ``config.max_bridge_frames`` consecutive misses.
    """
    tracker = _Tracker(detector, config, params or TrackerParams())
    source: Iterable[Frame] = _Prefetch(frames) if prefetch else frames
    every = max(1, (frame_count or 0) // 100)
    n = 0
    # OpenCV's own worker threads only add synchronisation on the small windows processed here
    # (about 1 ms of CPU per 1080p frame, measured) and take the core the decoder runs on; the
    # decoder's threads are FFmpeg's, not OpenCV's, so they are not affected. Restored afterwards.
    cv_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for frame_idx, time_s, frame in source:
            tracker.step(frame_idx, time_s, frame)
            n += 1
            if progress is not None and frame_count and n % every == 0:
                progress(min(1.0, n / frame_count), "detect")
    finally:
        cv2.setNumThreads(cv_threads)
    if progress is not None:
        progress(1.0, "detect")
    obs = tracker.close()
    log.info("tracked %d frames: %d observations in %d tracks", n, len(obs), len({o.track_id for o in obs}))
    return obs


# --------------------------------------------------------------------------------------------------
# flights
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FlightParams:
    """Tuning of the flight splitter.

    Attributes:
        seed_s: length of the window that must look ballistic to start a flight, seconds.
        local_s: window of the local parabola that predicts the next point while growing, seconds.
        accel_range: accepted downward image acceleration as a multiple of g * r_px / R.
        tol_px, tol_radii: prediction tolerance while growing (px + radii * r), doubled for one
            isolated miss.
        min_rise_radii: a shot rises at least this much (radii) above its start.
        max_velocity_jump: relative velocity change at the start that counts as an impact (the
            test uses 0.7 of it: 35% by default).
        clip_start_s: a track that starts this close to frame 0 needs no history before its flight.
        rebound_window_s: a flight with no track before it is a rebound (not passed on) when a ball
            of its size fell out of track this recently; otherwise the ball was lost in the hands
            (a held ball against a floor of its colour) and the flight goes on to the engine, whose
            own checks (bounce, overlap, elevation) judge it.
        rebound_apex_radii: slack, radii, of "a rebound rises no higher than its fall's apex" (the
            apparent scale changes with depth).
    """

    seed_s: float = 0.1
    local_s: float = 0.2
    accel_range: tuple[float, float] = (0.5, 1.8)
    tol_px: float = 1.5
    tol_radii: float = 0.06
    min_rise_radii: float = 1.5
    max_velocity_jump: float = 0.5
    clip_start_s: float = 0.3
    rebound_window_s: float = 1.0
    rebound_apex_radii: float = 3.0


@dataclass(frozen=True)
class _TrackEnd:
    """Where a track was last detected: ``obs`` and its image velocity there (px/s, (2,); zero when
    too few detections) and its median apparent radius (px)."""

    obs: Observation
    velocity: tuple[float, float]
    radius_px: float


def _track_end(obs: list[Observation]) -> _TrackEnd:
    det = [o for o in obs if o.source == "detected" and math.isfinite(o.radius_px)]
    last = det[-1] if det else obs[-1]
    tail = det[-4:]
    vel = (0.0, 0.0)
    if len(tail) >= 2 and tail[-1].time_s > tail[0].time_s:
        dt = tail[-1].time_s - tail[0].time_s
        vel = ((tail[-1].u - tail[0].u) / dt, (tail[-1].v - tail[0].v) / dt)
    radius = float(np.median([o.radius_px for o in det])) if det else float("nan")
    return _TrackEnd(last, vel, radius)


def _fit_quad(t: np.ndarray, y: np.ndarray, t0: float) -> np.ndarray:
    return np.polyfit(t - t0, y, 2) if len(t) >= 3 else np.polyfit(t - t0, y, max(0, len(t) - 1))


def split_flights(observations: Iterable[Observation], config: PipelineConfig, fps: float,
                  params: FlightParams | None = None) -> list[Flight]:
    """Candidate shot flights in tracked observations.

    Args:
        observations: from ``track_video`` (any order; grouped by ``track_id``).
        config: ``min_flight_frames``, ``physics`` (g) and ``ball_diameter_m`` are used.
        fps: frames per second of the clip (sets the window lengths).
        params: splitter tuning.

    Returns:
        Flights in time order, each with ``PRE_ROLL_S`` of track before its ballistic part and ending
        at an impact or where the track ends.
    """
    p = params or FlightParams()
    by_track: dict[int, list[Observation]] = {}
    for o in observations:
        by_track.setdefault(o.track_id, []).append(o)
    for obs in by_track.values():
        obs.sort(key=lambda o: o.frame)
    # where and when each track was last seen: a track that starts right where another one was
    # just lost continues a ball through an impact (the tracker's gate broke at the jump)
    ends = {tid: _track_end(obs) for tid, obs in by_track.items()}
    flights: list[Flight] = []
    for tid, obs in by_track.items():
        others = [e for k, e in ends.items() if k != tid]
        flights.extend(_track_flights(obs, config, fps, p, tid, others))
    flights.sort(key=lambda f: f.start_frame)
    return flights


def _track_flights(obs: list[Observation], config: PipelineConfig, fps: float, p: FlightParams,
                   tid: int, other_ends: list[_TrackEnd]) -> list[Flight]:
    det = [o for o in obs if o.source == "detected" and math.isfinite(o.radius_px)]
    if len(det) < max(5, config.min_flight_frames):
        return []
    t = np.array([o.time_s for o in det])
    u = np.array([o.u for o in det])
    v = np.array([o.v for o in det])
    r = np.array([o.radius_px for o in det])
    ball_r_m = 0.5 * config.ball_diameter_m
    g = config.physics.g_eff
    seed_n = max(5, int(round(p.seed_s * fps)))
    local_n = max(6, int(round(p.local_s * fps)))
    n = len(det)
    flights: list[Flight] = []
    i = 0
    prev_end = 0  # det index: a ballistic run never reaches back into the previous one
    prev_kind = ""  # "flight" or "rejected": what the previous run was
    while i + seed_n <= n:
        j = i + seed_n
        seg_t, seg_u, seg_v = t[i:j], u[i:j], v[i:j]
        if seg_t[-1] - seg_t[0] > 2.0 * seed_n / fps:  # a long gap inside: not one motion
            i += 1
            continue
        rr = float(np.median(r[i:j]))
        g_px = g * rr / ball_r_m
        tol = p.tol_px + p.tol_radii * rr
        cu, cv = _fit_quad(seg_t, seg_u, seg_t[0]), _fit_quad(seg_t, seg_v, seg_t[0])
        res = np.hypot(np.polyval(cu, seg_t - seg_t[0]) - seg_u, np.polyval(cv, seg_t - seg_t[0]) - seg_v)
        av, au = 2.0 * cv[0], 2.0 * cu[0]
        ok = (float(np.sqrt(np.mean(res**2))) <= tol and p.accel_range[0] * g_px <= av <= p.accel_range[1] * g_px
              and abs(au) <= 0.8 * g_px)
        if not ok:
            i += 1
            continue
        a, b = _grow(t, u, v, r, i, j, local_n, p, g * rr / ball_r_m, floor=prev_end)
        contiguous = bool(prev_kind) and a <= prev_end and t[a] - t[prev_end - 1] <= 3.5 / fps
        reason = _shot_reason(t, u, v, r, a, b, det, fps, p, config, other_ends) if contiguous else None
        if contiguous and (_continues(t, u, v, max(0, prev_end - local_n), prev_end, a, min(b, a + 3), tol)
                           or (prev_kind == "flight" and reason is None)):
            # the same motion resumes after a glitch (two bad detections in a row, fingers still on
            # the ball just after release): it keeps the verdict of the run it continues, or it
            # would count one shot twice
            if prev_kind == "flight":
                first = flights[-1].observations[0]
                end_frame = det[b - 1].frame
                flights[-1] = Flight(tuple(o for o in obs if first.frame <= o.frame <= end_frame),
                                     flights[-1].ballistic_start_frame)
                log.info("track %d: flight continues to frame %d", tid, end_frame)
            else:
                log.debug("track %d: ballistic frames %d-%d ignored: continues an ignored run", tid,
                          det[a].frame, det[b - 1].frame)
            prev_end = b
            i = max(b, i + 1)
            continue
        reason = _shot_reason(t, u, v, r, a, b, det, fps, p, config, other_ends)
        prev_kind = "rejected"
        if reason is None:
            start_time = t[a] - PRE_ROLL_S
            end_frame = det[b - 1].frame
            sel = tuple(o for o in obs if o.time_s >= start_time - 1e-9 and o.frame <= end_frame)
            # a flight never starts or ends on a bridged prediction
            lst = list(sel)
            while lst and lst[0].source == "predicted":
                lst.pop(0)
            if len(lst) >= config.min_flight_frames:
                prev_kind = "flight"
                flights.append(Flight(tuple(lst), det[a].frame))
                log.info("track %d: flight frames %d-%d (ballistic from %d)", tid, lst[0].frame,
                         lst[-1].frame, det[a].frame)
        else:
            log.debug("track %d: ballistic frames %d-%d ignored: %s", tid, det[a].frame, det[b - 1].frame,
                      reason)
        prev_end = b
        i = max(b, i + 1)
    return flights


def _pushed_on(end: _TrackEnd, vel_start: np.ndarray) -> bool:
    """Whether a track that ended just before a flight's start was the hand's push of that flight:
    it was moving up (a ball coming down to a rim or the floor is not) and within 60 deg of the
    direction the flight leaves in (an impact reverses it)."""
    ve = np.array(end.velocity)
    ne, ns = float(np.linalg.norm(ve)), float(np.linalg.norm(vel_start))
    if ve[1] >= 0.0 or ne <= 0.0 or ns <= 0.0:
        return False
    return float(ve @ vel_start) / (ne * ns) >= 0.5


def _continues(t: np.ndarray, u: np.ndarray, v: np.ndarray, lo: int, hi: int, a: int, b: int,
               tol: float) -> bool:
    """Whether points [a, b) lie on the parabola of the run's points [lo, hi) (same motion)."""
    if hi - lo < 3:
        return False
    cu, cv = _fit_quad(t[lo:hi], u[lo:hi], t[hi - 1]), _fit_quad(t[lo:hi], v[lo:hi], t[hi - 1])
    for k in range(a, b):
        du = float(np.polyval(cu, t[k] - t[hi - 1])) - u[k]
        dv = float(np.polyval(cv, t[k] - t[hi - 1])) - v[k]
        if math.hypot(du, dv) > tol * (2.0 + 0.5 * max(0, k - hi)):
            return False
    return True


def _grow(t: np.ndarray, u: np.ndarray, v: np.ndarray, r: np.ndarray, i: int, j: int, local_n: int,
          p: FlightParams, g_px: float, floor: int = 0) -> tuple[int, int]:
    """Extend a ballistic seed [i, j) forward and backward while a local parabola predicts each point
    and the local parabola's acceleration stays gravity-like (a hand's smooth carry is predictable
    too, but it does not fall at g)."""
    n = len(t)

    def predicts(lo: int, hi: int, k: int) -> bool:
        tt = t[lo:hi]
        cu, cv = _fit_quad(tt, u[lo:hi], t[k]), _fit_quad(tt, v[lo:hi], t[k])
        if len(tt) >= 6:
            av, au = 2.0 * cv[0], 2.0 * cu[0]
            if not (p.accel_range[0] * g_px <= av <= p.accel_range[1] * g_px and abs(au) <= 0.8 * g_px):
                return False
        tol = p.tol_px + p.tol_radii * float(np.median(r[lo:hi]))
        err = math.hypot(float(cu[-1]) - u[k], float(cv[-1]) - v[k])
        # the gate widens with the extrapolation distance (one frame ahead: 1x)
        span = abs(t[k] - (tt[-1] if k >= hi else tt[0]))
        step = max(1e-9, float(np.median(np.diff(tt)))) if len(tt) > 1 else span
        return err <= tol * max(1.0, span / step)

    b = j
    while b < n:
        if predicts(max(i, b - local_n), b, b):
            b += 1
            continue
        # one outlier is forgiven if the point after it fits
        if b + 1 < n and predicts(max(i, b - local_n), b, b + 1):
            b += 2
            continue
        break
    a = i
    while a > floor:
        if predicts(a, min(b, a + local_n), a - 1):
            a -= 1
            continue
        break
    return a, b


def _shot_reason(t: np.ndarray, u: np.ndarray, v: np.ndarray, r: np.ndarray, a: int, b: int,
                 det: list[Observation], fps: float, p: FlightParams, config: PipelineConfig,
                 other_ends: list[_TrackEnd]) -> str | None:
    """None when the ballistic run det[a:b] looks like a shot, else why not."""
    if b - a < config.min_flight_frames:
        return f"too short ({b - a} frames)"
    rr = float(np.median(r[a:b]))
    k = min(b, a + max(4, int(round(0.06 * fps))))
    cv = np.polyfit(t[a:k] - t[a], v[a:k], 2 if k - a >= 4 else 1)
    cu = np.polyfit(t[a:k] - t[a], u[a:k], 1)
    vel_start = np.array([cu[0], cv[-2]])
    ball_r_m = 0.5 * config.ball_diameter_m
    g = config.physics.g_eff
    if vel_start[1] >= 0:
        return "moves down from its start (a drop, a dribble or a rebound)"
    rise = v[a] - float(v[a:b].min())
    if rise < p.min_rise_radii * rr:
        return f"rises only {rise / rr:.1f} radii"
    # what the ball did just before: a release keeps the velocity, an impact reverses it
    pre = [i for i in range(a) if t[a] - 0.1 - 1e-9 <= t[i] < t[a]]
    if len(pre) < 3:
        if det[a].time_s - det[0].time_s < 0.05:
            t0 = det[0].time_s
            for e in other_ends:
                o = e.obs
                # the ball itself: a track of another size (a speck, a head) lost there is not it
                if 0.0 <= t0 - o.time_s <= 0.15 and math.hypot(det[0].u - o.u, det[0].v - o.v) < 8.0 * rr \
                        and 0.6 * rr <= e.radius_px <= 1.6 * rr:
                    if _pushed_on(e, vel_start):
                        # the hand's push went on (the ball was lost in the hands) and the flight
                        # leaves the way the ball was being pushed: a release
                        return None
                    return "starts where another track was just lost (an impact, not a release)"
            if t0 > p.clip_start_s:
                # a bounce gives back less than the fall's energy: a rebound rises no higher than
                # the apex of the fall it follows (the image apex of a ballistic state at v, vy is
                # v - vy^2 / 2g_px, upward is -v); a flight headed higher is not that fall's rebound
                apex = v[a] - vel_start[1] ** 2 / (2.0 * g * rr / ball_r_m)
                for e in other_ends:
                    if not (0.0 <= t0 - e.obs.time_s <= p.rebound_window_s and e.velocity[1] > 0.0
                            and 0.6 * rr <= e.radius_px <= 1.6 * rr):
                        continue
                    apex_fall = e.obs.v - e.velocity[1] ** 2 / (2.0 * g * e.radius_px / ball_r_m)
                    if apex >= apex_fall - p.rebound_apex_radii * rr:
                        return ("no track before the flight and a ball fell out of track "
                                f"{t0 - e.obs.time_s:.2f} s before from no lower (a rebound)")
                # nothing fell just before: the ball was lost while held (its colour against the
                # floor), so the flight goes on; the engine rejects bounces, overlaps and falls
        return None
    # a release keeps the velocity (only the hand's extra acceleration stops: the track leaves the
    # flight's parabola as t^2 going back), an impact changes it (it leaves as t): extrapolate the
    # start of the flight back and compare with a 35% velocity jump
    kk = min(b, a + max(6, int(round(0.15 * fps))))
    cu2, cv2 = np.polyfit(t[a:kk] - t[a], u[a:kk], 2), np.polyfit(t[a:kk] - t[a], v[a:kk], 2)
    speed = float(np.linalg.norm(vel_start))
    tol = p.tol_px + p.tol_radii * rr
    # only the last frames before the start: there a jump's t dominates a push's t^2
    near = [i for i in pre if t[a] - t[i] <= max(1.5 / fps, 0.02)]
    for i in near:
        tau = t[i] - t[a]
        dev = math.hypot(float(np.polyval(cu2, tau)) - u[i], float(np.polyval(cv2, tau)) - v[i])
        if dev > max(3.0 * tol, p.max_velocity_jump * 0.7 * speed * abs(tau)):
            return f"the track jumps {dev:.1f} px from the flight's start {abs(tau) * 1000:.0f} ms before it (an impact, not a release)"
    return None
