"""The engine's entry point: one video + one calibration -> a ``monoshot.result/1`` document.

Stages (each in its own pure module): probe and decode (video), calibration solve (calibration),
ball detection and tracking (detect, track), flight splitting (track), release (release), 3D fit
(fit), the per-shot document (result.build.shot_document), the join of a shot's later part and the shot decision
(shots). The CLI, the worker and notebooks all call
``analyze_video``; it never touches HTTP or a database.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from worker.pipeline import camera as calib_mod
from worker.pipeline import outcome
from worker.pipeline.body import pose as body_pose
from worker.pipeline.camera.calibration_file import RIM_NAME
from worker.pipeline.detect import detectors as detect
from worker.pipeline.errors import PipelineError
from worker.pipeline.fit import uncertainty
from worker.pipeline.options import config_from_options
from worker.pipeline.release import change_point as release
from worker.pipeline.release import net as release_net
from worker.pipeline.result.build import shot_document
from worker.pipeline.result.schema import SCHEMA
from worker.pipeline.shots import decide, join
from worker.pipeline.shots.flight_fit import fit_flight
from worker.pipeline.track import time_scale
from worker.pipeline.track import tracker as track
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationReport,
    Flight,
    Observation,
    PhysicsParams,
    PipelineConfig,
    Release,
    ShotFit,
    VideoInfo,
    WristTrack,
)
from worker.pipeline.video import decode as video

log = logging.getLogger(__name__)

Progress = Callable[[float, str], None]

# Share of the progress bar given to decoding + detection; the rest is per-shot fitting.
_DETECT_SHARE = 0.9


def _scaled_progress(progress: Progress | None, lo: float, hi: float) -> Progress:
    def cb(fraction: float, stage: str = "") -> None:
        if progress is not None:
            progress(lo + (hi - lo) * max(0.0, min(1.0, fraction)), stage)
    return cb


def _rim_point(ci: CalibrationInput) -> np.ndarray | None:
    """The rim centre (internal right-handed frame) when the calibration names one, else None."""
    for p in ci.points:
        if RIM_NAME.search(p.name):
            return calib_mod.from_user_frame(np.asarray(p.world, dtype=np.float64), ci.handedness)
    return None


def _rim_height(rim: np.ndarray | None) -> float | None:
    """The rim centre's height (Y, metres) when the calibration names the rim."""
    return None if rim is None else float(rim[1])


def _mirror_z(doc_shot: dict[str, Any]) -> None:
    """Report a shot in a left-handed user frame: flip Z of every position/velocity, negate azimuth."""

    def flip(v: Any) -> Any:
        return [v[0], v[1], -v[2]] if isinstance(v, list) and len(v) == 3 else v

    rel = doc_shot.get("release", {})
    for key in ("position_m", "velocity_mps"):
        if key in rel:
            rel[key] = flip(rel[key])
    for sample in doc_shot.get("trajectory", []):
        sample["position_m"] = flip(sample["position_m"])
    if "azimuth_deg" in doc_shot and doc_shot["azimuth_deg"] is not None:
        doc_shot["azimuth_deg"] = -doc_shot["azimuth_deg"]
    rim = doc_shot.get("rim")
    if isinstance(rim, dict):
        for key in ("position_m", "velocity_mps"):
            if key in rim:
                rim[key] = flip(rim[key])
        if rim.get("left_right_m") is not None:
            rim["left_right_m"] = -rim["left_right_m"]


def _observations_doc(flight: Flight, joined: Sequence[Observation] = ()) -> list[dict[str, Any]]:
    """The flight's observations for the document; those in ``joined`` (later tracks added by
    join.join_later_observations) carry ``"joined": true``."""
    later = {(o.frame, o.track_id) for o in joined}
    out = []
    for o in flight.observations:
        doc = {"frame": o.frame, "time_s": round(o.time_s, 6), "u": round(o.u, 3), "v": round(o.v, 3),
               "radius_px": None if not math.isfinite(o.radius_px) else round(o.radius_px, 3),
               "source": o.source}
        if (o.frame, o.track_id) in later:
            doc["joined"] = True
        out.append(doc)
    return out


def _hybrid_release(flight: Flight, kinematic: Release, fps: float, estimator: body_pose.PoseEstimator,
                    read_frame: Callable[[int], np.ndarray], config: PipelineConfig,
                    held_ball: tuple[float, float, float] | None = None
                    ) -> tuple[Release, WristTrack | None, dict[str, Any]]:
    """The study's hybrid release: kinematic change point, wrist trigger, ReleaseRelationNet.

    Pose runs only on the frames around the kinematic candidate (20 before, 15 after); see
    docs/release-model.md for the rule that keeps the hybrid no worse than the ball alone. The third
    value is what it cost on this shot: ``frames`` (pose runs), ``pose_ms``, ``decode_ms``, ``total_ms``.
    """
    t_start = time.perf_counter()
    cost: dict[str, Any] = {}
    wrist = body_pose.shooter_wrist_track(flight, kinematic.frame, read_frame, estimator, before=20, after=15,
                                          cost=cost, held_ball=held_ball)
    if wrist is None:
        cost["total_ms"] = round((time.perf_counter() - t_start) * 1e3, 1)
        return kinematic, None, cost
    candidate = release.find_release(flight, fps, wrist=wrist)
    refined = release_net.refine_release(flight, candidate, wrist, read_frame, model_path=config.release_model,
                                         fps=fps, kinematic=kinematic)
    cost["total_ms"] = round((time.perf_counter() - t_start) * 1e3, 1)
    return refined, wrist, cost


def make_body_pose_estimator(config: PipelineConfig) -> body_pose.PoseEstimator | None:
    """The pose backend the options ask for (None: no pose)."""
    if not config.pose_model:
        return None
    return body_pose.open_estimator(config.pose_model, config.conf_threshold, config.nms_iou)


def analyze_flights(flights: list[Flight], report: CalibrationReport, ci: CalibrationInput,
                    config: PipelineConfig, fps: float, progress: Progress | None = None,
                    pose_estimator: body_pose.PoseEstimator | None = None,
                    read_frame: Callable[[int], np.ndarray] | None = None,
                    observations: Sequence[Observation] | None = None
                    ) -> tuple[list[dict[str, Any]], list[str]]:
    """Release + fit + metrics for each candidate flight. Returns (shots, warnings).

    With a pose estimator (and frame access), the shooting wrist around the kinematic candidate
    refines the release (see release.find_release). With ``observations`` (every tracked one), a
    shot's later part that other tracks followed (the ball left the frame or was lost) is joined to
    it and the flight refitted (join.join_later_observations); observations of other candidate
    flights are never joined. Per flight: release, the reprojection fit and the shot decision, the
    later part, the reported numbers, the shot's document.
    """
    shots: list[dict[str, Any]] = []
    warnings: list[str] = []
    rim = _rim_point(ci)
    in_flights = {(o.frame, o.track_id) for f in flights for o in f.observations}
    pool = [o for o in (observations or ()) if (o.frame, o.track_id) not in in_flights]
    for i, flight in enumerate(flights):
        if progress:
            progress(i / max(1, len(flights)), "fit")
        rel, wrist, body_pose_cost = _flight_release(flight, flights, pool, fps, config, pose_estimator, read_frame,
                                                     bool(observations), warnings)
        decided = _decided_fit(flight, rel, report, ci, config, fps, rim, warnings)
        if decided is None:
            continue
        shot_fit, shot = decided
        own_obs = flight.observations
        frames = np.arange(rel.frame, flight.end_frame + 1)
        joined: list[Observation] = []
        if pool:
            flight, shot_fit, shot, frames, joined = _with_later_part(flight, rel, shot_fit, shot, frames, pool,
                                                                      report, ci, config, fps, rim)
        reported = _reported_numbers(flight, rel, shot_fit, shot, frames, report, ci, config, fps, rim, warnings)
        if reported is None:
            continue
        shots.append(_shot_document(reported, rel, own_obs, joined, body_pose_cost, wrist, config, ci))
        if joined:
            # one ball's later part belongs to one shot: what this shot joined is no other's to join
            taken = {(o.frame, o.track_id) for o in joined}
            pool = [o for o in pool if (o.frame, o.track_id) not in taken]
    shots = decide.drop_overlapping(shots, warnings)
    for n, shot in enumerate(shots):
        shot["index"] = n
    if progress:
        progress(1.0, "fit")
    return shots, warnings


def _flight_release(flight: Flight, flights: Sequence[Flight], pool: Sequence[Observation], fps: float,
                    config: PipelineConfig, pose_estimator: body_pose.PoseEstimator | None,
                    read_frame: Callable[[int], np.ndarray] | None, tracked: bool, warnings: list[str]
                    ) -> tuple[Release, WristTrack | None, dict[str, Any] | None]:
    """The flight's release: kinematic, refined by the wrist when pose runs, bracketed by the held
    ball's tail when the track starts in flight. Returns (release, wrist, pose cost)."""
    rel = release.find_release(flight, fps)
    wrist = None
    body_pose_cost: dict[str, Any] | None = None
    blocked = [(f.observations[0].time_s, f.observations[-1].time_s) for f in flights if f is not flight]
    if pose_estimator is not None and read_frame is not None:
        # where the tracker last saw the ball in the hands, when another track held it just before
        tail = release.held_tail(flight, pool, fps, blocked) if tracked else None
        held = (tail[2].u, tail[2].v, tail[2].radius_px) if tail is not None else None
        rel, wrist, body_pose_cost = _hybrid_release(flight, rel, fps, pose_estimator, read_frame, config, held)
        if wrist is None:
            warnings.append(f"flight at frame {flight.start_frame}: no wrist near the ball; "
                            "release from the ball's motion alone")
    if rel.method == "kinematic:track-start" and tracked:
        # the track starts in flight: the held ball's last observations on the track that ended
        # just before bracket the release (release.release_from_held_tail)
        rel = release.release_from_held_tail(flight, rel, pool, fps, blocked=blocked) or rel
    return rel, wrist, body_pose_cost


def _decided_fit(flight: Flight, rel: Release, report: CalibrationReport, ci: CalibrationInput,
                 config: PipelineConfig, fps: float, rim: np.ndarray | None, warnings: list[str]
                 ) -> tuple[ShotFit, dict[str, Any]] | None:
    """The reprojection fit and its metrics when the flight is a shot (shots.decide), else None with
    a warning. Whether a flight is a shot must not depend on the 3D method chosen for the numbers: the
    reprojection fit (pixels against the camera model) decides, then the method reports."""
    frames = np.arange(rel.frame, flight.end_frame + 1)
    try:
        shot_fit = fit_flight(flight, rel, report, ci, config, "reprojection")
    except PipelineError as exc:
        warnings.append(f"flight at frame {flight.start_frame} skipped: {exc}")
        return None
    shot = shot_document(shot_fit, report.pose, frames, fps, rim=rim, release=rel)
    reason = decide.plausible(shot, _rim_height(rim)) or decide.starts_at_ring(shot, rim) \
        or decide.bounce_reason(flight, rel)
    if reason is not None:
        warnings.append(f"flight at frames {flight.start_frame}-{flight.end_frame} is not a shot: {reason}")
        return None
    return shot_fit, shot


def _with_later_part(flight: Flight, rel: Release, shot_fit: ShotFit, shot: dict[str, Any], frames: np.ndarray,
                     pool: Sequence[Observation], report: CalibrationReport, ci: CalibrationInput,
                     config: PipelineConfig, fps: float, rim: np.ndarray | None
                     ) -> tuple[Flight, ShotFit, dict[str, Any], np.ndarray, list[Observation]]:
    """The shot with its later part joined (shots.join) when the joined refit is still plausible, else
    as it was: (flight, fit, metrics, frames, joined observations)."""
    flight_j, fit_j, joined = join.join_later_observations(flight, rel, shot_fit, pool, report, ci, config,
                                                           rim=rim)
    if joined:
        frames_j = np.arange(rel.frame, flight_j.end_frame + 1)
        shot_j = shot_document(fit_j, report.pose, frames_j, fps, rim=rim, release=rel)
        if decide.plausible(shot_j, _rim_height(rim)) is None:
            return flight_j, fit_j, shot_j, frames_j, joined
    return flight, shot_fit, shot, frames, []


def _reported_numbers(flight: Flight, rel: Release, shot_fit: ShotFit, shot: dict[str, Any], frames: np.ndarray,
                      report: CalibrationReport, ci: CalibrationInput, config: PipelineConfig, fps: float,
                      rim: np.ndarray | None, warnings: list[str]) -> dict[str, Any] | None:
    """The metrics the chosen method reports: the reprojection fit with the focal length's
    uncertainty, or the fixed-depth fit (None with a warning when it fails)."""
    if config.method != "fixed-depth":
        # the focal length's uncertainty (docs/method.md, Uncertainty): once, on the shot's final fit
        shot_fit = uncertainty.with_focal_uncertainty(flight, rel, report, ci, config, shot_fit)
        shot = shot_document(shot_fit, report.pose, frames, fps, rim=rim, release=rel)
    if config.method == "fixed-depth":
        try:
            shot = shot_document(fit_flight(flight, rel, report, ci, config, "fixed-depth"),
                                 report.pose, frames, fps, rim=rim, release=rel)
        except PipelineError as exc:
            warnings.append(f"flight at frame {flight.start_frame}: fixed-depth fit failed: {exc}")
            return None
    return shot


def _shot_document(shot: dict[str, Any], rel: Release, own_obs: tuple[Observation, ...],
                   joined: Sequence[Observation], body_pose_cost: dict[str, Any] | None, wrist: WristTrack | None,
                   config: PipelineConfig, ci: CalibrationInput) -> dict[str, Any]:
    """The shot's metrics completed into its document: release, observations, pose, wrist, frame."""
    shot["release"]["frame"] = int(rel.frame)
    shot["release"].setdefault("time_s", float(rel.time_s))
    shot["release"]["confidence"] = round(float(rel.confidence), 3)
    shot["release"]["method"] = rel.method
    shot["observations"] = _observations_doc(Flight(own_obs + tuple(joined)), joined)
    shot["fit"]["n_joined"] = len(joined)
    if body_pose_cost is not None:
        shot["pose"] = {"model": str(config.pose_model), **body_pose_cost}
    if wrist is not None:
        shot["wrist"] = [{"frame": int(f), "u": round(float(p[0]), 2), "v": round(float(p[1]), 2),
                          "conf": round(float(c), 3), "keypoint": wrist.keypoint}
                         for f, p, c in zip(wrist.frames, wrist.uv, wrist.conf, strict=True)]
    if ci.handedness == "left":
        _mirror_z(shot)
    return shot

def ball_radius_at_rim_px(ci: CalibrationInput, report: CalibrationReport, config: PipelineConfig) -> float | None:
    """The apparent radius (pixels) a ball has at the rim centre, when the calibration names the rim.

    A shot flies toward the rim, so its ball is about this size for much of its flight (within the
    detector's 0.75-1.33 size band while its distance to the camera is within a third of the rim's).
    None when the calibration has no rim point or the rim is behind the camera.
    """
    rim = _rim_point(ci)
    if rim is None:
        return None
    depth = float(report.pose.to_camera(rim.reshape(1, 3))[0, 2])
    if not depth > 0.0:
        return None
    return float(report.pose.intrinsics.fx) * 0.5 * config.ball_diameter_m / depth


def track_clip(video_path: str | Path, config: PipelineConfig, progress: Progress | None = None,
               info: VideoInfo | None = None, radius_prior_px: float | None = None
               ) -> tuple[VideoInfo, list[Observation]]:
    """Probe (unless ``info`` is that probe already), decode and track the ball through a whole clip.

    ``radius_prior_px``: the ball's apparent radius the calibration expects (``ball_radius_at_rim_px``),
    handed to a detector that can use it (the classic detector's colourless path); None: none.
    """
    path = Path(video_path)
    if info is None:
        if not path.is_file():
            raise PipelineError(f"video not found: {path}", code="source_missing")
        info = video.probe(path)
    forced = config.time_scale
    factor = 1.0 if forced is None else float(forced)
    observations = _track_pass(path, info, config, factor, progress, radius_prior_px)
    if forced is None:
        # A clip that plays faster or slower than life (edited: its balls fall at 4 g when sped up 2x)
        # is tracked again in real time: the tracker's motion model and the splitter expect g.
        ts = time_scale.estimate_time_scale(observations, config, info.fps_float)
        log.info("%s: time scale ratio %.2f over %d windows on %d tracks -> x%g", path.name, ts.ratio,
                 ts.n_windows, ts.n_tracks, ts.factor)
        if ts.corrected:
            factor = ts.factor
            observations = _track_pass(path, info, config, factor, None, radius_prior_px)
    if factor != 1.0:
        info, _ = time_scale.rescaled(info, [], factor)
    return info, observations


def _track_pass(path: Path, info: VideoInfo, config: PipelineConfig, factor: float,
                progress: Progress | None, radius_prior_px: float | None) -> list[Observation]:
    """One decode + tracking pass with frame times multiplied by ``factor`` (real time)."""
    detector = detect.make_detector(config, (info.width, info.height))
    if radius_prior_px is not None and hasattr(detector, "radius_prior_px"):
        detector.radius_prior_px = float(radius_prior_px)
    frames = video.iter_frames(path)
    if factor != 1.0:
        frames = ((i, t * factor, f) for i, t, f in frames)
    return track.track_video(frames, detector, config, progress=progress,
                             frame_count=info.frame_count if info.frame_count > 0 else None)


def build_document(info: VideoInfo, ci: CalibrationInput, report: CalibrationReport,
                   observations: list[Observation], config: PipelineConfig,
                   progress: Progress | None = None, pose_estimator: body_pose.PoseEstimator | None = None,
                   read_frame: Callable[[int], np.ndarray] | None = None) -> dict[str, Any]:
    """From tracked observations to the result document (cheap: the fit stage only).

    ``info`` and ``observations`` in real time (``track_clip`` puts a clip that plays faster or slower
    than life back in real time and says so in ``info.time_scale``).
    """
    file_fps = time_scale.file_rate(info)
    scale_warning = (time_scale.warning(info.time_scale, measured=config.time_scale is None)
                     if info.time_scale != 1.0 else None)
    fps = info.fps_float
    flights = track.split_flights(observations, config, fps)
    log.info("%d observations, %d candidate flights", len(observations), len(flights))
    shots, warnings = analyze_flights(flights, report, ci, config, fps, progress=progress,
                                      pose_estimator=pose_estimator, read_frame=read_frame,
                                      observations=observations)
    if scale_warning:
        warnings.insert(0, scale_warning)
    if not shots:
        warnings.append("no shot found: check that the ball is visible and the camera is fixed")
    calib_doc = calib_mod.report_to_dict(report)
    intr = report.pose.intrinsics
    calib_doc["intrinsics"] = {"model": intr.model, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                               "dist": list(intr.dist), "image_size": list(intr.image_size)}
    return {
        "schema": SCHEMA,
        "video": {"fps": round(float(file_fps), 6), "fps_fraction": f"{file_fps.numerator}/{file_fps.denominator}",
                  "frame_count": info.frame_count, "width": info.width, "height": info.height,
                  "duration_s": round(info.duration_s / info.time_scale, 6), "time_scale": info.time_scale},
        "calibration": calib_doc,
        "options": options_doc(config),
        "shots": shots,
        "warnings": list(report.warnings) + warnings,
    }


def options_doc(config: PipelineConfig) -> dict[str, Any]:
    """The options a result was computed with (enough to re-fit a shot the same way)."""
    return {"method": config.method, "detector": config.detector, "ball_model": config.ball_model,
            "ball_class": config.ball_class, "rolling_shutter_readout_s": config.rolling_shutter_readout_s,
            "physics": {f.name: getattr(config.physics, f.name) for f in fields(PhysicsParams)}}


def prepare_calibration(calibration: Mapping[str, Any] | str | Path | CalibrationInput,
                        video_size: tuple[int, int] | None) -> tuple[CalibrationInput, CalibrationReport]:
    """Parse (scaling to the video size) and solve a calibration."""
    ci = calibration if isinstance(calibration, CalibrationInput) else \
        calib_mod.load_calibration(calibration, video_size=video_size)
    return ci, calib_mod.solve_calibration(ci)


def analyze_video(video_path: str | Path, calibration: Mapping[str, Any] | str | Path | CalibrationInput,
                  config: PipelineConfig | None = None, progress: Progress | None = None) -> dict[str, Any]:
    """Analyse one clip.

    Args:
        video_path: any file OpenCV/FFmpeg decodes.
        calibration: the engine calibration JSON (dict or path) or a parsed CalibrationInput.
        config: engine options (default PipelineConfig()).
        progress: ``(fraction 0..1, stage)`` callback; stages probe, calibrate, detect, fit, done.

    Returns:
        The ``monoshot.result/1`` document (see docs/result-format.md).

    Raises:
        PipelineError: bad video, calibration or model (a user's problem, with a message).
    """
    config = config or PipelineConfig()
    path = Path(video_path)
    if not path.is_file():
        raise PipelineError(f"video not found: {path}", code="source_missing")
    if progress:
        progress(0.0, "probe")
    info = video.probe(path)
    if progress:
        progress(0.01, "calibrate")
    # Solve before decoding so a bad calibration fails in milliseconds, not after the whole clip.
    ci, report = prepare_calibration(calibration, (info.width, info.height))
    pose_estimator = make_body_pose_estimator(config)
    if pose_estimator is not None:
        # Fail before decoding the whole clip when the release model is missing or broken.
        release_net.load_release_net(config.release_model)
    info, observations = track_clip(path, config, progress=_scaled_progress(progress, 0.02, _DETECT_SHARE),
                                 info=info, radius_prior_px=ball_radius_at_rim_px(ci, report, config))
    doc = build_document(info, ci, report, observations, config,
                         progress=_scaled_progress(progress, _DETECT_SHARE, 1.0), pose_estimator=pose_estimator,
                         read_frame=video.FrameWindow(path) if pose_estimator else None)
    if progress:
        progress(1.0, "outcome")
    add_outcomes(doc, path, ci, report, config)
    if progress:
        progress(1.0, "done")
    return doc


#: the frames the image decider reads around a shot's arrival at the ring (seconds before, after)
OUTCOME_WINDOW_S = (0.3, 1.0)


def add_outcomes(doc: dict[str, Any], path: str | Path, ci: CalibrationInput, report: CalibrationReport,
                 config: PipelineConfig) -> None:
    """``shots[].outcome`` (make, miss or unknown; docs/outcome.md) for every shot of ``doc``, in place.

    Where the calibration names the rim: the fitted flight's crossing of the ring (``outcome.decide_flight``,
    its margin judged against the crossing's 1-sigma) combined with what the video shows at the ring
    around the shot's arrival there (``outcome.decide_clip`` on the ring the camera model projects).
    Without a rim: unknown, with the reason.
    """
    rim_internal = _rim_point(ci)
    rim_user = next((np.asarray(p.world, dtype=np.float64) for p in ci.points if RIM_NAME.search(p.name)), None)
    ellipse = None
    if rim_internal is not None:
        try:
            ellipse = outcome.rim_from_pose(report.pose, rim_internal)
        except ValueError:
            ellipse = None
    for shot in doc["shots"]:
        if rim_user is None:
            shot["outcome"] = outcome.combine(None, None).as_dict() | {
                "reason": "the calibration names no rim: add the rim centre to decide make or miss"}
            continue
        rel = shot["release"]
        rim_doc = shot.get("rim") or {}
        centre = np.asarray(rim_doc.get("rim_centre_m") or rim_user, dtype=np.float64)
        sig = rim_doc.get("uncertainty") or {}
        crossing_sigma = max([float(v) for v in (sig.get("depth_m"), sig.get("left_right_m")) if v is not None] or [0.0])
        obs = shot["observations"]
        frames = np.array([o["frame"] for o in obs], dtype=np.float64)
        times = np.array([o["time_s"] for o in obs], dtype=np.float64)
        # the clip's frame for a time on the shot's own time base (the clip may be re-timed)
        slope, icpt = np.polyfit(times, frames, 1) if len(obs) >= 2 and times[-1] > times[0] else (_info_fps(doc), 0.0)
        t_s, pos = outcome.sample_state(np.asarray(rel["position_m"], float), np.asarray(rel["velocity_mps"], float),
                                        float(rel["time_s"]), config.physics)
        flight = outcome.decide_flight(t_s, pos, outcome.RimGeometry(centre_m=centre), crossing_sigma_m=crossing_sigma,
                                       frame_times_s=times, frames=frames.astype(np.int64))
        image = None
        t_ring = rim_doc.get("time_s")
        if ellipse is not None:
            t_mid = float(t_ring) if t_ring is not None else float(times[-1])
            start = max(0, int(math.floor(slope * (t_mid - OUTCOME_WINDOW_S[0]) + icpt)))
            stop = int(math.ceil(slope * (t_mid + OUTCOME_WINDOW_S[1]) + icpt))
            try:
                image = outcome.decide_clip(path, rim=ellipse, start=start, stop=stop).outcome
            except (PipelineError, ValueError) as exc:
                log.warning("outcome from the video skipped: %s", exc)
        shot["outcome"] = outcome.combine(image, flight).as_dict()


def _info_fps(doc: dict[str, Any]) -> float:
    """The clip's frame rate from its document (frames per second of the shots' time base)."""
    v = doc.get("video", {})
    return float(v.get("fps") or 30.0) / float(v.get("time_scale") or 1.0)


def refit_shot(shot: Mapping[str, Any], calibration: Mapping[str, Any] | CalibrationInput,
               options: Mapping[str, Any] | None = None, release_frame: int | None = None,
               excluded_frames: Sequence[int] = (), video_size: tuple[int, int] | None = None
               ) -> dict[str, Any]:
    """Re-fit one shot of a result after a coach's correction (no video decoding).

    Args:
        shot: a shot of a ``monoshot.result/1`` document (its ``observations`` are re-used).
        calibration: the calibration the job used.
        options: the job's options (``result["options"]`` works).
        release_frame: the coach's release frame (None: find it again).
        excluded_frames: frames whose detections the coach rejected.
        video_size: (width, height) of the clip, to scale the calibration like the job did.

    Returns:
        A new shot dict in the result schema, with ``"correction"`` recording what changed.
    """
    opts = dict(options or {})
    opts.pop("fps", None)
    config = config_from_options(opts)
    ci, report = prepare_calibration(calibration, video_size)
    excluded = {int(f) for f in excluded_frames}
    kept = [o for o in shot.get("observations", []) if int(o["frame"]) not in excluded]
    # the shot's own track first, then the later part joined to it (join.join_later_observations)
    kept = [o for o in kept if not o.get("joined")] + [o for o in kept if o.get("joined")]
    # a joined observation's radius is left out of the fit, as the engine did (join.JoinParams)
    fit_radius = join.JoinParams().fit_joined_radius
    obs = [Observation(frame=int(o["frame"]), time_s=float(o["time_s"]), u=float(o["u"]), v=float(o["v"]),
                       radius_px=float("nan") if o.get("radius_px") is None or (o.get("joined") and not fit_radius)
                       else float(o["radius_px"]),
                       source=o.get("source", "detected"))
           for o in kept]
    n_own = sum(1 for o in kept if not o.get("joined"))
    if len(obs) < 4 or n_own < 4:
        raise PipelineError("too few observations left to fit this shot; include more frames")
    frames = np.array([o.frame for o in obs], dtype=float)
    times = np.array([o.time_s for o in obs])
    fps = float((frames[-1] - frames[0]) / (times[-1] - times[0])) if times[-1] > times[0] else 30.0
    flight = Flight(tuple(obs))
    if release_frame is None:
        # the release is where the shot's own track leaves the hand: its joined descent is no part of it
        rel = release.find_release(Flight(tuple(obs[:n_own])), fps)
    else:
        idx = int(np.searchsorted(frames[:n_own], release_frame))
        if idx >= n_own - 3:
            raise PipelineError(f"release frame {release_frame} leaves too few frames of flight to fit")
        t_rel = float(times[0] + (release_frame - frames[0]) / fps)
        rel = Release(frame=int(release_frame), time_s=t_rel, confidence=1.0, method="manual",
                      first_flight_index=idx)
    shot_fit = fit_flight(flight, rel, report, ci, config, config.method)
    shot_fit = uncertainty.with_focal_uncertainty(flight, rel, report, ci, config, shot_fit)
    new = shot_document(shot_fit, report.pose, np.arange(rel.frame, flight.end_frame + 1), fps,
                        rim=_rim_point(ci), release=rel)
    new["release"]["frame"] = int(rel.frame)
    new["release"]["confidence"] = round(float(rel.confidence), 3)
    new["release"]["method"] = rel.method
    new["fit"]["n_joined"] = len(obs) - n_own
    new["observations"] = [dict(o) for o in shot.get("observations", [])]
    for o in new["observations"]:
        if int(o["frame"]) in excluded:
            o["excluded"] = True
    new["index"] = shot.get("index", 0)
    new["correction"] = {"release_frame": release_frame, "excluded_frames": sorted(excluded)}
    if ci.handedness == "left":
        _mirror_z(new)
    return new
