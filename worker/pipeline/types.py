"""Value types shared by every stage of the pure engine.

Conventions (see docs/coordinates.md):
- World frame: right-handed, metres, Y up; X along the shot toward the basket is recommended.
- Camera frame: OpenCV's (x right, y down, z forward along the optical axis), metres.
- Extrinsics map world to camera: ``X_cam = R @ X_world + t`` with ``R = cv2.Rodrigues(rvec)``.
- Pixels: (u, v) with u to the right, v down, origin at the top-left pixel's centre as in OpenCV.
- Time: ``time_s = frame_index / fps`` unless a video's own timestamps say otherwise.

All arrays are numpy float64 unless stated; shapes are given in docstrings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import numpy as np

LensModel = Literal["pinhole", "fisheye"]
ObservationSource = Literal["detected", "predicted"]
FitMethod = Literal["reprojection", "fixed-depth"]

#: Radius of a size-7 basketball, metres (the default of PhysicsParams.radius_m; twice it is
#: PipelineConfig.ball_diameter_m).
BALL_RADIUS_M = 0.12


@dataclass(frozen=True)
class Intrinsics:
    """Camera intrinsics.

    Attributes:
        model: ``pinhole`` (OpenCV k1 k2 p1 p2 [k3 [k4 k5 k6]]) or ``fisheye`` (OpenCV k1..k4).
        fx, fy, cx, cy: pixels.
        dist: distortion coefficients in OpenCV's order for the model.
        image_size: (width, height) in pixels the values refer to.
    """

    model: LensModel
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...]
    image_size: tuple[int, int]

    @property
    def K(self) -> np.ndarray:
        """float64 (3, 3) camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        """float64 (n,) distortion coefficients (n = 4 for fisheye, 4..8 for pinhole)."""
        return np.asarray(self.dist, dtype=np.float64)

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same lens at another resolution with the same aspect ratio (distortion unchanged)."""
        sx = width / self.image_size[0]
        sy = height / self.image_size[1]
        return Intrinsics(self.model, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, self.dist,
                          (width, height))


@dataclass(frozen=True)
class CalibrationPoint:
    """One clicked correspondence. ``world``: (3,) metres in the user's frame; ``image``: (2,) pixels."""

    name: str
    world: tuple[float, float, float]
    image: tuple[float, float]


@dataclass(frozen=True)
class CalibrationInput:
    """A calibration file as parsed (nothing solved yet).

    ``handedness`` is ``right`` (the default, our convention) or ``left`` (the study's frame): a left
    handed point set has Z mirrored internally and results are reported back in the user's frame.
    """

    image_size: tuple[int, int]
    intrinsics: Intrinsics
    points: tuple[CalibrationPoint, ...]
    handedness: Literal["right", "left"] = "right"
    rolling_shutter_readout_s: float = 0.0
    # Relative 1-sigma of the focal length (fx and fy together) and where the value came from
    # (``preset``, ``given``, ``gyroflow``, ``estimated``; docs/calibration.md, "How well the focal
    # length is known"). The default is the engine's for a focal length typed in by the user.
    focal_sigma_rel: float = 0.02
    focal_source: str = "given"


@dataclass(frozen=True)
class CameraPose:
    """A solved camera: intrinsics plus world-to-camera extrinsics.

    Attributes:
        intrinsics: the lens.
        rvec: float64 (3,) Rodrigues rotation, world to camera.
        tvec: float64 (3,) translation, metres, world to camera.
    """

    intrinsics: Intrinsics
    rvec: np.ndarray
    tvec: np.ndarray

    @property
    def R(self) -> np.ndarray:
        """float64 (3, 3) rotation world to camera."""
        import cv2

        return cv2.Rodrigues(np.asarray(self.rvec, dtype=np.float64).reshape(3, 1))[0]

    @property
    def position_m(self) -> np.ndarray:
        """float64 (3,) camera centre in world coordinates, metres."""
        return -self.R.T @ np.asarray(self.tvec, dtype=np.float64).reshape(3)

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """float64 (N, 3) world points -> (N, 3) camera-frame points, metres."""
        p = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        return p @ self.R.T + np.asarray(self.tvec, dtype=np.float64).reshape(1, 3)


@dataclass(frozen=True)
class CalibrationReport:
    """The result of solving a calibration, with its quality figures.

    Attributes:
        pose: the solved camera.
        rms_px: RMS reprojection error over the inlier points, pixels.
        point_errors_px: one reprojection error per input point (same order), pixels.
        inliers: one flag per input point (RANSAC), True when used in the final refinement.
        warnings: human-readable warnings about weak geometry.
        handedness: the frame the user's points were given in.
    """

    pose: CameraPose
    rms_px: float
    point_errors_px: tuple[float, ...]
    inliers: tuple[bool, ...]
    warnings: tuple[str, ...]
    point_names: tuple[str, ...] = ()
    handedness: Literal["right", "left"] = "right"
    # float64 (6, 6) covariance of (rvec, tvec) from the LM Jacobian, or None when unknown. It holds
    # the intrinsics FIXED: the focal length's own uncertainty is the two fields below, propagated
    # into a shot by uncertainty.with_focal_uncertainty (the pose re-solved at fx (1 +/- sigma)).
    pose_covariance: np.ndarray | None = None
    # Relative 1-sigma of the focal length and where it came from (CalibrationInput's).
    focal_sigma_rel: float = 0.0
    focal_source: str = "unknown"

    @property
    def camera_position_m(self) -> np.ndarray:
        return self.pose.position_m


@dataclass(frozen=True)
class VideoInfo:
    """What a probe of a container tells.

    Attributes:
        fps: exact frame rate as a fraction (120000/1001 stays exact).
        frame_count: number of frames (from the container; -1 when unknown).
        width, height: display size in pixels after rotation metadata is honoured.
        duration_s: seconds.
        rotation_deg: rotation metadata (0, 90, 180, 270) applied when decoding.
        codec: codec name as reported by the decoder.
        time_scale: real seconds per second of the file (1: it plays at the speed of life). An
            analysis of a clip that plays 2x fast carries 2 here, with ``fps`` and ``duration_s`` in
            real time (half and twice the file's), so that ``time_s = frame / fps`` stays true.
    """

    fps: Fraction
    frame_count: int
    width: int
    height: int
    duration_s: float
    rotation_deg: int = 0
    codec: str = ""
    time_scale: float = 1.0

    @property
    def fps_float(self) -> float:
        return float(self.fps)


@dataclass(frozen=True)
class Detection:
    """One ball candidate in one frame.

    Attributes:
        u, v: sub-pixel centre, pixels (distorted image, as seen).
        radius_px: apparent radius, pixels.
        score: detector confidence in [0, 1].
    """

    u: float
    v: float
    radius_px: float
    score: float


@dataclass(frozen=True)
class Observation:
    """A tracked ball position in one frame.

    ``source`` is ``detected`` for a measurement or ``predicted`` for a Kalman bridge over a gap.
    ``radius_px`` is NaN when unknown (predicted frames). ``track_id`` tells balls apart when several
    are in view (track_video numbers its tracks from 0; one id per continuous track).
    """

    frame: int
    time_s: float
    u: float
    v: float
    radius_px: float
    source: ObservationSource = "detected"
    score: float = 1.0
    track_id: int = 0


@dataclass(frozen=True)
class Flight:
    """A contiguous run of observations that looks like one ball in the air (candidate shot)."""

    observations: tuple[Observation, ...]
    #: the first frame of the part the splitter found ballistic (None: not known); the track before it
    #: is the hand phase or a part too rough to tell
    ballistic_start_frame: int | None = None

    @property
    def start_frame(self) -> int:
        return self.observations[0].frame

    @property
    def end_frame(self) -> int:
        return self.observations[-1].frame

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(frames int (N,), times_s (N,), uv (N, 2) pixels, radius_px (N,))."""
        obs = self.observations
        return (np.array([o.frame for o in obs], dtype=np.int64),
                np.array([o.time_s for o in obs]),
                np.array([[o.u, o.v] for o in obs]),
                np.array([o.radius_px for o in obs]))


@dataclass(frozen=True)
class WristTrack:
    """Shooting-wrist positions over frames (from a pose backend).

    ``frames`` int (N,); ``uv`` (N, 2) pixels; ``conf`` (N,) in [0, 1].
    """

    frames: np.ndarray
    uv: np.ndarray
    conf: np.ndarray
    keypoint: int = 10


@dataclass(frozen=True)
class Release:
    """The release instant of one flight.

    Attributes:
        frame: the first frame of free flight.
        time_s: release time, seconds (may be sub-frame).
        confidence: in [0, 1].
        method: how it was found (``kinematic``, ``kinematic+wrist``, ...).
        first_flight_index: index into the flight's observations of the first free-flight sample.
    """

    frame: int
    time_s: float
    confidence: float
    method: str
    first_flight_index: int = 0


@dataclass(frozen=True)
class PhysicsParams:
    """Ball and air. Defaults from the study and docs/physics.md (P3, P4); all configurable.

    ``buoyancy`` True makes the effective gravity g (1 - rho V / m) (about 9.67 m/s^2).
    ``lift_per_speed`` is an optional Magnus term: acceleration magnitude lift_per_speed * |v|^2
    perpendicular to v in the vertical plane of flight (0 disables it).
    """

    mass_kg: float = 0.6
    radius_m: float = BALL_RADIUS_M
    cd: float = 0.54
    rho_kgm3: float = 1.204
    g_mps2: float = 9.81
    buoyancy: bool = True
    lift_per_speed: float = 0.0

    @property
    def area_m2(self) -> float:
        return math.pi * self.radius_m**2

    @property
    def k_b(self) -> float:
        """Drag parameter Cd rho A / (2 m), 1/m."""
        return self.cd * self.rho_kgm3 * self.area_m2 / (2.0 * self.mass_kg)

    @property
    def g_eff(self) -> float:
        """Effective gravity magnitude, m/s^2 (buoyancy applied when enabled)."""
        if not self.buoyancy:
            return self.g_mps2
        volume = 4.0 / 3.0 * math.pi * self.radius_m**3
        return self.g_mps2 * (1.0 - self.rho_kgm3 * volume / self.mass_kg)

    @property
    def gravity_vec(self) -> np.ndarray:
        """float64 (3,) gravity in the world frame (Y up)."""
        return np.array([0.0, -self.g_eff, 0.0])


@dataclass(frozen=True)
class FitDiagnostics:
    """What a fit measured besides its state: noise, lift, timings, residuals, covariance terms.

    Every field is None where the fit that made it does not set it (``fixed-depth`` sets only
    ``depth_m``, ``rmse_3d_m``, ``residuals_px``, ``frames`` and ``times_s``; the optional terms of
    ``reprojection`` only when fitted; the focal fields only after ``fit.with_focal_uncertainty``).
    Covariances are of (p0 m, v0 m/s) unless stated. N below: the fitted observations.

    Attributes:
        sigma_uv_px: white-noise 1-sigma of the tracked centres, pixels.
        sigma_r_px: white-noise 1-sigma of the tracked radii, pixels.
        lift_linear_per_s: fitted lift K (1/s; 0 when not fitted).
        lift_mps2: the lift's acceleration at release, K |v0|, m/s^2.
        lift_fitted: whether the lift K was a fitted parameter.
        lift_sigma_per_s: 1-sigma of the fitted K, 1/s (only when fitted).
        covariance_state_lift: float64 (6,) cross-covariance of (p0, v0) with K (only when fitted).
        covariance_pose: float64 (6, 6) the camera pose's term of the covariance.
        covariance_radius_bias: float64 (6, 6) the detector's radius-bias (consider) term.
        covariance_fit_only: float64 (6, 6) the fit's own term (Jacobian and residual scatter).
        silhouette: whether the sphere's outline was modelled.
        use_radius: whether the apparent radius was an observation.
        release_time_sigma_s: 1-sigma of the release instant used in the covariance, s.
        readout_s: rolling-shutter readout assumed (first to last row), s.
        readout_fit_s: fitted readout, s (only when fitted).
        readout_sigma_s: 1-sigma of the fitted readout, s (only when fitted).
        radius_bias_px: fitted detector radius bias, pixels (only when fitted).
        radius_bias_sigma_px: its 1-sigma, pixels (only when fitted).
        residuals_px: float64 (N, 2) model minus tracked centre, pixels.
        radius_residuals_px: float64 (N,) model minus tracked radius, pixels.
        rmse_radius_px: RMS of the radius residuals where the radius is used, pixels (NaN: none).
        frames: int64 (N,) frame index of each fitted observation.
        times_s: float64 (N,) time of each fitted observation (rolling shutter applied), s.
        nfev: residual evaluations of the solve.
        elapsed_ms: the fit's wall time, milliseconds.
        start_p0_m: float64 (3,) the closed-form start's release position, m.
        start_v0_mps: float64 (3,) the closed-form start's release velocity, m/s.
        chi2_dof: whitened residual variance per degree of freedom.
        x_fit: float64 (n,) the solver's parameter vector (state at ``t0_fit_s``, then the optional terms).
        t0_fit_s: the time ``x_fit``'s state is at, s.
        fit_readout: whether the readout was a fitted parameter.
        fit_radius_bias: whether the radius bias was a fitted parameter.
        depth_m: the camera-frame depth every point was put at (fixed-depth), m.
        rmse_3d_m: RMS of the 3D fit to the unprojected points (fixed-depth), m.
        focal_sigma_rel: the focal length's relative 1-sigma propagated.
        focal_source: where that 1-sigma came from (``CalibrationReport.focal_source``).
        focal_ms: wall time of the focal term, milliseconds.
        focal_steps: Gauss-Newton steps of the two focal refits (summed).
        focal_evaluations: flight integrations of the two focal refits (summed).
        focal_error: why the focal term could not be computed.
        covariance_focal: float64 (6, 6) the focal length's term (added to ``ShotFit.covariance``).
        covariance_no_focal: float64 (6, 6) the covariance before the focal term.
    """

    sigma_uv_px: float | None = None
    sigma_r_px: float | None = None
    lift_linear_per_s: float | None = None
    lift_mps2: float | None = None
    lift_fitted: bool | None = None
    lift_sigma_per_s: float | None = None
    covariance_state_lift: np.ndarray | None = None
    covariance_pose: np.ndarray | None = None
    covariance_radius_bias: np.ndarray | None = None
    covariance_fit_only: np.ndarray | None = None
    silhouette: bool | None = None
    use_radius: bool | None = None
    release_time_sigma_s: float | None = None
    readout_s: float | None = None
    readout_fit_s: float | None = None
    readout_sigma_s: float | None = None
    radius_bias_px: float | None = None
    radius_bias_sigma_px: float | None = None
    residuals_px: np.ndarray | None = None
    radius_residuals_px: np.ndarray | None = None
    rmse_radius_px: float | None = None
    frames: np.ndarray | None = None
    times_s: np.ndarray | None = None
    nfev: int | None = None
    elapsed_ms: float | None = None
    start_p0_m: np.ndarray | None = None
    start_v0_mps: np.ndarray | None = None
    chi2_dof: float | None = None
    x_fit: np.ndarray | None = None
    t0_fit_s: float | None = None
    fit_readout: bool | None = None
    fit_radius_bias: bool | None = None
    depth_m: float | None = None
    rmse_3d_m: float | None = None
    focal_sigma_rel: float | None = None
    focal_source: str | None = None
    focal_ms: float | None = None
    focal_steps: int | None = None
    focal_evaluations: int | None = None
    focal_error: str | None = None
    covariance_focal: np.ndarray | None = None
    covariance_no_focal: np.ndarray | None = None


@dataclass(frozen=True)
class ShotFit:
    """A fitted free flight.

    Attributes:
        method: ``reprojection`` or ``fixed-depth``.
        release_time_s: t0 of the state below.
        p0_m: float64 (3,) world position at t0, metres.
        v0_mps: float64 (3,) world velocity at t0, m/s.
        covariance: float64 (6, 6) covariance of (p0, v0) (NaN when unknown).
        rmse_px: RMS reprojection residual of the fit, pixels.
        n_points: observations used.
        inlier_mask: bool (N,) which observations the robust fit kept.
        warnings: fit warnings.
        diagnostics: what else the fit measured (:class:`FitDiagnostics`).
    """

    method: FitMethod
    release_time_s: float
    p0_m: np.ndarray
    v0_mps: np.ndarray
    covariance: np.ndarray
    rmse_px: float
    n_points: int
    inlier_mask: np.ndarray
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    warnings: tuple[str, ...] = ()
    diagnostics: FitDiagnostics = field(default_factory=FitDiagnostics)


@dataclass(frozen=True)
class PipelineConfig:
    """Everything the engine needs besides the video and calibration. Frozen; built once.

    Attributes:
        method: 3D method.
        detector: ``classic`` or ``onnx``.
        ball_model: path to an ONNX detection model (detector ``onnx``).
        ball_class: class id of the ball in that model (32 = COCO sports ball).
        pose_model: optional YOLOv8-pose ONNX path.
        conf_threshold, nms_iou: ONNX post-processing.
        physics: ball and air.
        fixed_depth_m: camera-frame depth for ``fixed-depth`` (None = from size at release).
        max_bridge_frames: Kalman predictions allowed over a gap before the track is lost.
        min_flight_frames: shorter runs are not shots.
        rolling_shutter_readout_s: sensor readout time, first to last row (None: the calibration's
            value, 0 when it has none). Phones read rows over 5 to 30 ms (docs/physics.md, P6).
        pose_model: a YOLOv8-pose ONNX path, or ``blazepose`` for the built-in offline backend
            (``monoshot models install --pose``); None: no pose, release from the ball alone.
        release_model: ReleaseRelationNet ONNX used with pose (None: the shipped default).
        time_scale: real seconds per second of the clip (2: it plays twice as fast as life, 1: real
            time); None: measured from the ball's fall (``track.time_scale``).
    """

    method: FitMethod = "reprojection"
    detector: Literal["classic", "onnx"] = "classic"
    ball_model: str | None = None
    ball_class: int = 32
    pose_model: str | None = None
    conf_threshold: float = 0.25
    nms_iou: float = 0.45
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    fixed_depth_m: float | None = 3.0
    max_bridge_frames: int = 5
    min_flight_frames: int = 8
    ball_diameter_m: float = 2 * BALL_RADIUS_M
    rolling_shutter_readout_s: float | None = None
    release_model: str | None = None
    time_scale: float | None = None
