"""Scene files of the synthetic renderer: parsing and validation (see docs/scenes.md).

A scene is a JSON document describing one fixed camera, the calibration a coach would click, the
shots, the ball and air, and optional nuisances. ``load_scene`` turns it into frozen dataclasses and
raises ``SceneError`` with the offending field's path for anything malformed, so a typo in a
benchmark scene fails loudly instead of rendering something else.

Frames (docs/coordinates.md): world right-handed, metres, Y up. Camera orientation (yaw, pitch,
roll in degrees) is defined in ``synth_camera.camera_rotation``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from worker.pipeline.errors import SceneError
from worker.pipeline.types import BALL_RADIUS_M

BACKGROUNDS = ("lab", "court", "plain")
# Court geometry overrides (metres), see synth_background.COURT for the defaults (NBA).
COURT_KEYS = ("rim_x", "rim_y", "board_x", "board_bottom", "board_top", "board_half_width", "baseline_x",
              "lane_half_width", "ft_circle_r")


@dataclass(frozen=True)
class CameraSpec:
    """The true camera.

    Attributes:
        fx, fy, cx, cy: pixels (true intrinsics). model: ``pinhole`` or ``fisheye``.
        dist: OpenCV distortion coefficients for the model (5 for pinhole, 4 for fisheye).
        position_m: (3,) camera centre in the world, metres.
        yaw_deg, pitch_deg, roll_deg: orientation (see ``synth_camera.camera_rotation``).
        fps: exact frame rate. width, height: pixels (even numbers, for yuv420p).
        exposure_s: shutter time (motion blur). rolling_shutter_readout_s: time from the first row
            to the last row starting its exposure (0 = global shutter).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    model: str
    dist: tuple[float, ...]
    position_m: tuple[float, float, float]
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    fps: Fraction
    width: int
    height: int
    exposure_s: float
    rolling_shutter_readout_s: float


@dataclass(frozen=True)
class CalibPointSpec:
    """A world point a coach would click (``world`` metres); ``marker``: draw a small target there
    (false for points that are not on a surface, such as the rim's centre)."""

    name: str
    world: tuple[float, float, float]
    marker: bool = True


@dataclass(frozen=True)
class CalibrationSpec:
    """What goes into calibration.json.

    Attributes:
        points: the world points (only those that project inside the image are written).
        click_noise_px: standard deviation of the click error per image axis, pixels.
        intrinsics_rel_error: relative error applied to fx and fy in the written file (0.01 = +1 %).
        principal_offset_px: (du, dv) error added to cx, cy in the written file, pixels.
    """

    points: tuple[CalibPointSpec, ...]
    click_noise_px: float = 1.0
    intrinsics_rel_error: float = 0.0
    principal_offset_px: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class ShotSpec:
    """One shot: the exact release state and the style of the push.

    Attributes:
        release_time_s: on the video time base (time 0 = frame 0).
        release_position_m: (3,) ball centre at release, world metres.
        speed_mps, elevation_deg, azimuth_deg: release velocity; v = speed (cos el cos az, sin el,
            cos el sin az) (azimuth = atan2(vz, vx), the study's definition).
        backspin_rps: revolutions per second about the horizontal axis perpendicular to the flight.
        push: ``abrupt`` (the hand's extra acceleration stops at release) or ``fade`` (it fades to
            zero smoothly, so the ball's acceleration is continuous at release).
        hand: shooting hand, ``right`` or ``left``.
        push_duration_s: set point to release (the strongly accelerating carry).
        finger_cover: fraction (0..0.6) of the ball's image disc hidden by the hands' fingers, drawn
            over the ball while it is held and lifted off at release (0: no fingers over the ball).
        two_hand: a two-hand set shot: the second hand stays on the ball's side until release and
            follows through with it (instead of coming off 0.1 s before release).
        follow_through: ``away`` (the hand stops 35 ms after release, see shooter.py) or ``near``
            (the arm extends two ball radii along the release velocity after release, the fingers
            pointing at the ball 1 cm off its surface, so the hand stays within about 1 to 2 ball
            radii of the ball for a few tens of milliseconds without touching it).
    """

    release_time_s: float
    release_position_m: tuple[float, float, float]
    speed_mps: float
    elevation_deg: float
    azimuth_deg: float
    backspin_rps: float = 2.0
    push: str = "abrupt"
    hand: str = "right"
    push_duration_s: float = 0.28
    finger_cover: float = 0.0
    two_hand: bool = False
    follow_through: str = "away"


@dataclass(frozen=True)
class PhysicsSpec:
    """Truth physics of the ball and air (deliberately richer than the engine's model).

    ``lift_model``: ``sawicki`` (C_L = 1.5 S for S < 0.1, else 0.09 + 0.6 S, capped at
    ``cl_max``; S = r omega / |v|), ``linear`` (C_L = ``cl_per_spin`` * S, capped) or ``none``.
    """

    mass_kg: float = 0.6
    radius_m: float = BALL_RADIUS_M
    cd: float = 0.54
    rho_kgm3: float = 1.204
    g_mps2: float = 9.81
    lift_model: str = "sawicki"
    cl_per_spin: float = 1.0
    cl_max: float = 0.35
    restitution_floor: float = 0.75
    restitution_board: float = 0.6
    restitution_rim: float = 0.5


@dataclass(frozen=True)
class DistractorSpec:
    """A static orange sphere (a ball on a shelf, a cone): ``position_m`` (3,), ``radius_m``."""

    position_m: tuple[float, float, float]
    radius_m: float = 0.12
    colour_bgr: tuple[float, float, float] = (40.0, 110.0, 235.0)


@dataclass(frozen=True)
class RollingBallSpec:
    """A second ball rolling on the floor: start ``start_m`` (x, z) at ``start_time_s`` with ``velocity_mps`` (vx, vz),
    slowing with ``deceleration_mps2``, visible until ``end_time_s``."""

    start_m: tuple[float, float]
    velocity_mps: tuple[float, float]
    start_time_s: float = 0.0
    end_time_s: float = 1e9
    deceleration_mps2: float = 0.3


@dataclass(frozen=True)
class OccluderSpec:
    """A box (a person, a pole) crossing the view: centre starts at ``start_m`` at ``start_time_s``
    and moves with ``velocity_mps``; ``size_m`` (dx, dy, dz); visible until ``end_time_s``."""

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    size_m: tuple[float, float, float] = (0.4, 1.8, 0.3)
    start_time_s: float = 0.0
    end_time_s: float = 1e9
    colour_bgr: tuple[float, float, float] = (60.0, 50.0, 45.0)


@dataclass(frozen=True)
class LightingSpec:
    """The whole image's brightness goes to ``gain`` from ``time_s`` over ``ramp_s`` seconds."""

    time_s: float
    gain: float = 0.75
    ramp_s: float = 0.1


@dataclass(frozen=True)
class ExtrasSpec:
    """Nuisances and the sensor/codec.

    Attributes:
        distractor_orange, second_ball_rolling, occluder, lighting_change: optional nuisances.
        noise_sigma: sensor noise standard deviation, grey levels (0..255).
        crf: x264 constant rate factor. preset: x264 preset.
        shooter: draw the shooter figure (hand carrying the ball).
        after_s: how long a ball stays in the scene after its flight ends (then it is taken away).
        truth_noise_m: Gaussian noise on truth.csv positions (a mocap's jitter), metres.
        gather_s: the ball appears in the hands this long before the set point.
        stance: ``seated`` or ``standing`` shooter (default: seated in the lab, standing elsewhere).
    """

    distractor_orange: DistractorSpec | None = None
    second_ball_rolling: RollingBallSpec | None = None
    occluder: OccluderSpec | None = None
    lighting_change: LightingSpec | None = None
    noise_sigma: float = 2.0
    crf: int = 20
    preset: str = "ultrafast"
    shooter: bool = True
    after_s: float = 1.2
    truth_noise_m: float = 0.0
    gather_s: float = 0.6
    stance: str | None = None


@dataclass(frozen=True)
class Scene:
    """A parsed scene (see docs/scenes.md for every field)."""

    name: str
    camera: CameraSpec
    duration_s: float
    seed: int
    calibration: CalibrationSpec
    shots: tuple[ShotSpec, ...]
    physics: PhysicsSpec = field(default_factory=PhysicsSpec)
    extras: ExtrasSpec = field(default_factory=ExtrasSpec)
    background: str = "lab"
    court: dict = field(default_factory=dict)
    source: dict = field(default_factory=dict)

    @property
    def frame_count(self) -> int:
        """Number of frames: floor(duration_s * fps)."""
        return int(math.floor(Fraction(self.duration_s).limit_denominator(10**6) * self.camera.fps))

    def with_seed(self, seed: int) -> Scene:
        """The same scene with another seed."""
        from dataclasses import replace

        return replace(self, seed=int(seed))


# ---------------------------------------------------------------- parsing helpers

class _Reader:
    """Reads typed values out of a dict, naming the JSON path in every error."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise SceneError(f"scene: {path or 'the document'} must be a JSON object, got {type(data).__name__}")
        self.data = data
        self.path = path
        self.used: set[str] = set()

    def _p(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.data or self.data[key] is None:
            if default is ...:
                raise SceneError(f"scene: missing required field '{self._p(key)}'")
            return default
        return self.data[key]

    def num(self, key: str, default: Any = ..., *, lo: float | None = None, hi: float | None = None,
            lo_open: bool = False) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SceneError(f"scene: '{self._p(key)}' must be a finite number, got {value!r}")
        value = float(value)
        if lo is not None and (value < lo or (lo_open and value <= lo)):
            raise SceneError(f"scene: '{self._p(key)}' must be {'>' if lo_open else '>='} {lo}, got {value}")
        if hi is not None and value > hi:
            raise SceneError(f"scene: '{self._p(key)}' must be <= {hi}, got {value}")
        return value

    def integer(self, key: str, default: Any = ..., *, lo: int | None = None, hi: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise SceneError(f"scene: '{self._p(key)}' must be an integer, got {value!r}")
        if lo is not None and value < lo:
            raise SceneError(f"scene: '{self._p(key)}' must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            raise SceneError(f"scene: '{self._p(key)}' must be <= {hi}, got {value}")
        return int(value)

    def vec(self, key: str, n: int, default: Any = ...) -> tuple[float, ...]:
        value = self.raw(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != n
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                       for x in value)):
            raise SceneError(f"scene: '{self._p(key)}' must be a list of {n} numbers, got {value!r}")
        return tuple(float(x) for x in value)

    def choice(self, key: str, options: tuple[str, ...], default: Any = ...) -> str:
        value = self.raw(key, default)
        if value not in options:
            raise SceneError(f"scene: '{self._p(key)}' must be one of {', '.join(options)}; got {value!r}")
        return str(value)

    def flag(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise SceneError(f"scene: '{self._p(key)}' must be true or false, got {value!r}")
        return value

    def sub(self, key: str) -> _Reader:
        self.used.add(key)
        return _Reader(self.data[key], self._p(key))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used - {"comment", "_comment", "notes"})
        if unknown:
            raise SceneError(f"scene: unknown field(s) {', '.join(self._p(k) for k in unknown)} "
                             f"(see docs/scenes.md for the fields)")


def parse_fps(value: Any, path: str = "camera.fps") -> Fraction:
    """An exact frame rate from ``"120000/1001"``, ``"30"``, ``30`` or ``59.94`` (NTSC-snapped)."""
    try:
        if isinstance(value, bool):
            raise ValueError
        if isinstance(value, str):
            fps = Fraction(value.strip())
        elif isinstance(value, int):
            fps = Fraction(value)
        elif isinstance(value, float):
            # 119.88, 59.94 and 29.97 mean the NTSC rates N*1000/1001: keep them exact.
            ntsc = Fraction(round(value * 1.001) * 1000, 1001)
            if not value.is_integer() and abs(float(ntsc) - value) < 0.006:
                fps = ntsc
            else:
                fps = Fraction(value).limit_denominator(1001)
        else:
            raise ValueError
    except (ValueError, ZeroDivisionError):
        raise SceneError(f"scene: '{path}' must be a frame rate like \"120000/1001\" or 60, got {value!r}") \
            from None
    if not (1 <= fps <= 1000):
        raise SceneError(f"scene: '{path}' must be between 1 and 1000 fps, got {value!r}")
    return fps


def _camera(r: _Reader) -> CameraSpec:
    width = r.integer("width", 1920, lo=64, hi=7680)
    height = r.integer("height", 1080, lo=64, hi=4320)
    if width % 2 or height % 2:
        raise SceneError(f"scene: camera.width and camera.height must be even (H.264 4:2:0), got {width}x{height}")
    intr = r.sub("intrinsics") if r.has("intrinsics") else _Reader({}, r._p("intrinsics"))
    fx = intr.num("fx", lo=1.0, lo_open=True)
    fy = intr.num("fy", fx, lo=1.0, lo_open=True)
    cx = intr.num("cx", (width - 1) / 2.0)
    cy = intr.num("cy", (height - 1) / 2.0)
    intr.done()
    model = r.choice("model", ("pinhole", "fisheye"), "pinhole")
    dist_raw = r.raw("dist", [0.0] * (4 if model == "fisheye" else 5))
    n = len(dist_raw) if isinstance(dist_raw, list) else -1
    if model == "fisheye" and n != 4:
        raise SceneError(f"scene: 'camera.dist' must have 4 coefficients (k1..k4) for a fisheye, got {dist_raw!r}")
    if model == "pinhole" and n not in (4, 5, 8):
        raise SceneError(f"scene: 'camera.dist' must have 4, 5 or 8 coefficients for a pinhole, got {dist_raw!r}")
    dist = r.vec("dist", n)
    position = r.vec("position_m", 3)
    if r.has("look_at_m"):
        if r.has("yaw_deg") or r.has("pitch_deg"):
            raise SceneError("scene: give either camera.look_at_m or camera.yaw_deg/pitch_deg, not both")
        from worker.synth.camera import yaw_pitch_towards

        target = r.vec("look_at_m", 3)
        if math.dist(target, position) < 1e-6:
            raise SceneError("scene: camera.look_at_m must differ from camera.position_m")
        yaw, pitch = yaw_pitch_towards(position, target)
    else:
        yaw = r.num("yaw_deg", 0.0, lo=-360, hi=360)
        pitch = r.num("pitch_deg", 0.0, lo=-89.0, hi=89.0)
    roll = r.num("roll_deg", 0.0, lo=-180, hi=180)
    fps = parse_fps(r.raw("fps", "120000/1001"))
    exposure = r.num("exposure_s", 1.0 / 480.0, lo=0.0)
    if exposure > 1.0 / float(fps) + 1e-12:
        raise SceneError(f"scene: camera.exposure_s ({exposure}) cannot exceed the frame interval 1/fps ({1 / float(fps):.6f})")
    readout = r.num("rolling_shutter_readout_s", 0.0, lo=0.0)
    if readout > 1.0 / float(fps) + 1e-12:
        raise SceneError(f"scene: camera.rolling_shutter_readout_s ({readout}) cannot exceed 1/fps")
    r.done()
    return CameraSpec(fx, fy, cx, cy, model, dist, position, yaw, pitch, roll, fps, width, height,  # type: ignore[arg-type]
                      exposure, readout)


def _calibration(r: _Reader) -> CalibrationSpec:
    pts_raw = r.raw("points")
    if not isinstance(pts_raw, list) or not pts_raw:
        raise SceneError("scene: 'calibration.points' must be a non-empty list of {name, world}")
    points = []
    for i, p in enumerate(pts_raw):
        pr = _Reader(p, f"calibration.points[{i}]")
        name = pr.raw("name", f"P{i + 1}")
        if not isinstance(name, str) or not name.strip():
            raise SceneError(f"scene: 'calibration.points[{i}].name' must be a non-empty string")
        marker = pr.raw("marker", True)
        if not isinstance(marker, bool):
            raise SceneError(f"scene: 'calibration.points[{i}].marker' must be true or false")
        points.append(CalibPointSpec(name, pr.vec("world", 3), marker))  # type: ignore[arg-type]
        pr.done()
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        raise SceneError("scene: calibration point names must be unique")
    spec = CalibrationSpec(
        points=tuple(points),
        click_noise_px=r.num("click_noise_px", 1.0, lo=0.0, hi=50.0),
        intrinsics_rel_error=r.num("intrinsics_rel_error", 0.0, lo=-0.5, hi=0.5),
        principal_offset_px=r.vec("principal_offset_px", 2, [0.0, 0.0]),  # type: ignore[arg-type]
    )
    r.done()
    return spec


def _shot(r: _Reader) -> ShotSpec:
    spec = ShotSpec(
        release_time_s=r.num("release_time_s", lo=0.0),
        release_position_m=r.vec("release_position_m", 3),  # type: ignore[arg-type]
        speed_mps=r.num("speed_mps", lo=0.0, hi=30.0),
        elevation_deg=r.num("elevation_deg", lo=-30.0, hi=89.0),
        azimuth_deg=r.num("azimuth_deg", 0.0, lo=-180.0, hi=180.0),
        backspin_rps=r.num("backspin_rps", 2.0, lo=-10.0, hi=10.0),
        push=r.choice("push", ("abrupt", "fade"), "abrupt"),
        hand=r.choice("hand", ("right", "left"), "right"),
        push_duration_s=r.num("push_duration_s", 0.28, lo=0.12, hi=0.6),
        finger_cover=r.num("finger_cover", 0.0, lo=0.0, hi=0.6),
        two_hand=r.flag("two_hand", False),
        follow_through=r.choice("follow_through", ("away", "near"), "away"),
    )
    r.done()
    if spec.release_position_m[1] < 0.3:
        raise SceneError(f"scene: {r.path}.release_position_m must be at least 0.3 m above the floor")
    return spec


def _physics(r: _Reader) -> PhysicsSpec:
    spec = PhysicsSpec(
        mass_kg=r.num("mass", 0.6, lo=0.05, hi=5.0),
        radius_m=r.num("radius", BALL_RADIUS_M, lo=0.02, hi=0.5),
        cd=r.num("cd", 0.54, lo=0.0, hi=2.0),
        rho_kgm3=r.num("rho", 1.204, lo=0.0, hi=2.0),
        g_mps2=r.num("g", 9.81, lo=0.0, hi=30.0),
        lift_model=r.choice("lift_model", ("sawicki", "linear", "none"), "sawicki"),
        cl_per_spin=r.num("cl_per_spin", 1.0, lo=0.0, hi=5.0),
        cl_max=r.num("cl_max", 0.35, lo=0.0, hi=1.0),
        restitution_floor=r.num("restitution_floor", 0.75, lo=0.0, hi=1.0),
        restitution_board=r.num("restitution_board", 0.6, lo=0.0, hi=1.0),
        restitution_rim=r.num("restitution_rim", 0.5, lo=0.0, hi=1.0),
    )
    r.done()
    return spec


def _extras(r: _Reader) -> ExtrasSpec:
    kw: dict[str, Any] = {}
    if r.has("distractor_orange"):
        d = r.sub("distractor_orange")
        kw["distractor_orange"] = DistractorSpec(d.vec("position_m", 3), d.num("radius_m", 0.12, lo=0.01, hi=1.0),  # type: ignore[arg-type]
                                                 d.vec("colour_bgr", 3, [40.0, 110.0, 235.0]))  # type: ignore[arg-type]
        d.done()
    if r.has("second_ball_rolling"):
        d = r.sub("second_ball_rolling")
        kw["second_ball_rolling"] = RollingBallSpec(
            d.vec("start_m", 2), d.vec("velocity_mps", 2), d.num("start_time_s", 0.0, lo=0.0),  # type: ignore[arg-type]
            d.num("end_time_s", 1e9, lo=0.0), d.num("deceleration_mps2", 0.3, lo=0.0))
        d.done()
    if r.has("occluder"):
        d = r.sub("occluder")
        kw["occluder"] = OccluderSpec(
            d.vec("start_m", 3), d.vec("velocity_mps", 3), d.vec("size_m", 3, [0.4, 1.8, 0.3]),  # type: ignore[arg-type]
            d.num("start_time_s", 0.0, lo=0.0), d.num("end_time_s", 1e9, lo=0.0),
            d.vec("colour_bgr", 3, [60.0, 50.0, 45.0]))  # type: ignore[arg-type]
        d.done()
    if r.has("lighting_change"):
        d = r.sub("lighting_change")
        kw["lighting_change"] = LightingSpec(d.num("time_s", lo=0.0), d.num("gain", 0.75, lo=0.05, hi=4.0),
                                             d.num("ramp_s", 0.1, lo=0.0))
        d.done()
    kw["noise_sigma"] = r.num("noise_sigma", 2.0, lo=0.0, hi=60.0)
    kw["crf"] = r.integer("crf", 20, lo=0, hi=51)
    kw["preset"] = r.choice("preset", ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium"), "ultrafast")
    shooter = r.raw("shooter", True)
    if not isinstance(shooter, bool):
        raise SceneError("scene: 'extras.shooter' must be true or false")
    kw["shooter"] = shooter
    kw["after_s"] = r.num("after_s", 1.2, lo=0.0, hi=10.0)
    kw["truth_noise_m"] = r.num("truth_noise_m", 0.0, lo=0.0, hi=0.05)
    kw["gather_s"] = r.num("gather_s", 0.6, lo=0.0, hi=3.0)
    kw["stance"] = r.choice("stance", ("seated", "standing"), None) if r.has("stance") else None
    r.done()
    return ExtrasSpec(**kw)


def scene_from_dict(data: Any, *, name: str = "scene") -> Scene:
    """Validate a scene document and build a ``Scene``.

    Raises:
        SceneError: a missing, unknown or out-of-range field (the message names it).
    """
    r = _Reader(data, "")
    schema = r.raw("schema", "monoshot.scene/1")
    if schema != "monoshot.scene/1":
        raise SceneError(f"scene: unsupported schema {schema!r} (expected 'monoshot.scene/1')")
    scene_name = r.raw("name", name)
    if not isinstance(scene_name, str):
        raise SceneError("scene: 'name' must be a string")
    r.raw("description", "")
    camera = _camera(r.sub("camera")) if r.has("camera") else _camera(_Reader({}, "camera"))
    duration = r.num("duration_s", lo=0.05, hi=600.0, lo_open=True)
    seed = r.integer("seed", 0, lo=0)
    calibration = _calibration(r.sub("calibration")) if r.has("calibration") else None
    if calibration is None:
        raise SceneError("scene: missing required field 'calibration' (the points a coach would click)")
    shots_raw = r.raw("shots", [])
    if not isinstance(shots_raw, list):
        raise SceneError("scene: 'shots' must be a list")
    shots = tuple(_shot(_Reader(s, f"shots[{i}]")) for i, s in enumerate(shots_raw))
    physics = _physics(r.sub("physics")) if r.has("physics") else PhysicsSpec()
    extras = _extras(r.sub("extras")) if r.has("extras") else ExtrasSpec()
    background = r.choice("background", BACKGROUNDS, "lab")
    court = r.raw("court", {})
    if not isinstance(court, dict):
        raise SceneError("scene: 'court' must be an object")
    for key, value in court.items():
        if key not in COURT_KEYS:
            raise SceneError(f"scene: unknown field 'court.{key}' (court geometry keys: {', '.join(COURT_KEYS)})")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise SceneError(f"scene: 'court.{key}' must be a finite number (metres), got {value!r}")
    validation = r.raw("validation", {})
    if not isinstance(validation, dict):
        raise SceneError("scene: 'validation' must be an object (hints for validators, e.g. x_end_m)")
    r.done()
    times = sorted(s.release_time_s for s in shots)
    for s in shots:
        if s.release_time_s > duration:
            raise SceneError(f"scene: a shot's release_time_s ({s.release_time_s}) is after the end of the clip "
                             f"(duration_s {duration})")
        if s.release_time_s - s.push_duration_s < 0:
            raise SceneError(f"scene: the shot released at {s.release_time_s} s starts its push before time 0; "
                             f"release it at least push_duration_s ({s.push_duration_s}) after the start")
    for a, b in zip(times, times[1:], strict=False):
        if b - a < 1.0:
            raise SceneError(f"scene: shots released at {a} s and {b} s are less than 1 s apart")
    return Scene(name=scene_name, camera=camera, duration_s=duration, seed=seed, calibration=calibration,
                 shots=shots, physics=physics, extras=extras, background=background, court=court,
                 source=data)


def load_scene(src: str | Path | dict) -> Scene:
    """Load a scene from a JSON file path or an already parsed dict.

    Raises:
        SceneError: unreadable file, invalid JSON, or an invalid field.
    """
    if isinstance(src, dict):
        return scene_from_dict(src)
    path = Path(src)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"scene file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(f"cannot read scene file {path}: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(f"scene file {path} is not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") \
            from None
    return scene_from_dict(data, name=path.stem)
