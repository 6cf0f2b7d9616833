"""The result document ``monoshot.result/1``, defined once (docs/result-format.md).

The engine writes it (``analyze.build_document``, the per-shot builder ``result.build.shot_document``, ``refit_shot``),
the service stores and returns it, and the readers in :mod:`worker.pipeline.result.read` turn it into
figures. These ``TypedDict`` classes describe what the engine writes today; a key the engine leaves out
in some documents is ``NotRequired``; ``X | None`` is a key that is always there but may be ``null``.

Positions are metres in the calibration's world frame (the user's handedness), times are seconds on the
video's time base, angles degrees.
"""

# No ``from __future__ import annotations`` here: TypedDict sees ``NotRequired`` only in evaluated
# annotations (Python 3.11), and the readers and tests use ``__required_keys__``.
from typing import Literal, NotRequired, TypedDict

#: The schema string of every result document the engine writes.
SCHEMA = "monoshot.result/1"
#: What every version of the result schema starts with (validation reads any of them).
SCHEMA_FAMILY = "monoshot.result/"


class VideoDocument(TypedDict):
    """``video``: the probe of the clip (the runner's stub document leaves it empty)."""

    fps: float
    fps_fraction: str
    frame_count: int
    width: int
    height: int
    duration_s: float


class CalibrationPointDocument(TypedDict):
    """One clicked point of ``calibration.points`` and how far the solve put it."""

    name: str
    error_px: float
    inlier: bool


class IntrinsicsDocument(TypedDict):
    """``calibration.intrinsics``: the camera model the shots were fitted with."""

    model: str
    fx: float
    fy: float
    cx: float
    cy: float
    dist: list[float]
    image_size: list[int]


class CalibrationDocument(TypedDict):
    """``calibration``: the solved camera (``camera.solve.report_to_dict`` plus the intrinsics)."""

    reprojection_error_px: float
    points: list[CalibrationPointDocument]
    camera_position_m: list[float]
    warnings: list[str]
    handedness: Literal["right", "left"]
    rvec: list[float]
    tvec: list[float]
    rotation_sigma_deg: float | None
    camera_position_sigma_m: list[float] | None
    focal_length_px: float
    focal_sigma_rel: float
    focal_source: str
    intrinsics: NotRequired[IntrinsicsDocument]


class PhysicsDocument(TypedDict):
    """``options.physics``: the fields of ``types.PhysicsParams``."""

    mass_kg: float
    radius_m: float
    cd: float
    rho_kgm3: float
    g_mps2: float
    buoyancy: bool
    lift_per_speed: float


class OptionsDocument(TypedDict):
    """``options``: what the result was computed with (enough to re-fit a shot the same way)."""

    method: str
    detector: str
    ball_model: str | None
    ball_class: int
    rolling_shutter_readout_s: float | None
    physics: PhysicsDocument


class ReleaseDocument(TypedDict):
    """``shots[].release``: the fitted free-flight state at the release instant."""

    frame: int
    time_s: float
    position_m: list[float]
    velocity_mps: list[float]
    height_m: float
    confidence: NotRequired[float]
    method: NotRequired[str]


class UncertaintyDocument(TypedDict):
    """``shots[].uncertainty``: 1-sigma of each figure (null where the covariance is unknown)."""

    speed_mps: float | None
    elevation_deg: float | None
    azimuth_deg: float | None
    position_m: list[float | None]
    velocity_mps: list[float | None]
    time_s: NotRequired[float | None]


class TrajectoryPoint(TypedDict):
    """One sample of ``shots[].trajectory``: the fitted flight at one video frame."""

    frame: int
    time_s: float
    position_m: list[float]


class ObservationDocument(TypedDict):
    """One entry of ``shots[].observations``: the 2D ball track the fit used."""

    frame: int
    time_s: float
    u: float
    v: float
    radius_px: float | None
    source: str                       # "detected" or "predicted"
    joined: NotRequired[bool]         # a later track joined to the shot's flight
    excluded: NotRequired[bool]       # a coach rejected it (re-fitted shots)


class FitDocument(TypedDict):
    """``shots[].fit``: how the 3D fit went."""

    method: str
    rmse_px: float | None
    n_points: int
    n_joined: NotRequired[int]
    sigma_uv_px: NotRequired[float | None]
    sigma_r_px: NotRequired[float | None]
    rmse_radius_px: NotRequired[float | None]
    lift_mps2: NotRequired[float | None]
    lift_linear_per_s: NotRequired[float | None]
    depth_m: NotRequired[float | None]
    release_time_sigma_s: NotRequired[float | None]
    readout_s: NotRequired[float | None]


class RimUncertaintyDocument(TypedDict):
    """``shots[].rim.uncertainty``: 1-sigma of the rim-plane figures."""

    entry_angle_deg: float
    depth_m: float
    left_right_m: float


class RimDocument(TypedDict):
    """``shots[].rim``: where the fitted flight comes down through the rim plane."""

    entry_angle_deg: float
    depth_m: float
    left_right_m: float
    time_s: float
    position_m: list[float]
    rim_centre_m: list[float]
    uncertainty: NotRequired[RimUncertaintyDocument]


class PoseCostDocument(TypedDict):
    """``shots[].pose``: which pose model ran and what it cost on this shot."""

    model: str
    frames: NotRequired[int]
    pose_ms: NotRequired[float]
    decode_ms: NotRequired[float]
    total_ms: NotRequired[float]


class WristPoint(TypedDict):
    """One entry of ``shots[].wrist``: the shooting wrist in one frame around the release."""

    frame: int
    u: float
    v: float
    conf: float
    keypoint: int


class CorrectionDocument(TypedDict):
    """``shots[].correction``: a coach's re-fit (release frame or null, excluded frames)."""

    release_frame: int | None
    excluded_frames: list[int]


class RefitDocument(TypedDict):
    """``refit`` of a stored re-fitted shot version (written by the review page)."""

    parent_version: int
    release_frame: int | None
    excluded_frames: list[int]


class OutcomeDocument(TypedDict):
    """``shots[].outcome``: make or miss (docs/outcome.md)."""

    result: str                 # make | miss | unknown
    kind: str | None            # swish | rim-in | rim-out | board-in | board-out | airball | None
    confidence: float           # 0..1, how much evidence (not a calibrated probability)
    frames: list[int]           # the frames that decided it
    method: str                 # flight | image | flight+image | none
    reason: str


class ShotDocument(TypedDict):
    """One entry of ``shots``."""

    index: int
    release: ReleaseDocument
    speed_mps: float
    elevation_deg: float
    azimuth_deg: float
    uncertainty: UncertaintyDocument
    apex_height_m: float
    apex_time_s: float
    trajectory: list[TrajectoryPoint]
    observations: list[ObservationDocument]
    fit: FitDocument
    rim: RimDocument | None
    warnings: list[str]
    pose: NotRequired[PoseCostDocument]
    wrist: NotRequired[list[WristPoint]]
    correction: NotRequired[CorrectionDocument]
    refit: NotRequired[RefitDocument]
    outcome: NotRequired[OutcomeDocument]


class ResultDocument(TypedDict):
    """The whole document ``monoshot.result/1``."""

    schema: str                       # always SCHEMA
    video: VideoDocument
    calibration: CalibrationDocument
    options: NotRequired[OptionsDocument]   # the runner's fault-injection stub has none
    shots: list[ShotDocument]
    warnings: list[str]
