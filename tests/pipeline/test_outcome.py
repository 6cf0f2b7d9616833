"""Make or miss (worker/pipeline/outcome, docs/outcome.md) on clips drawn at test time.

The image decider: a red ring with a white net under a sky, an orange ball drawn on a path, encoded
with ffmpeg (H.264) and read back by the engine's reader (``decide_clip``): a ball that falls through
the ring's interior and swings the net is a make, one that bounces off the ring and leaves, or falls
past beside the ring, is a miss, one that never comes near the ring is unknown, and so is a ball that
drops below the ring while the net stays still. The same scene with rotation metadata, and drifting
as a hand-held phone does, decides the same. The 3D decider on analytic flights: a centre through
the ring clear of it is a swish, a flight that passes the ring is an airball, one that touches the
ring is for the image to tell. ``combine`` joins the two.
"""

from __future__ import annotations

import math
import subprocess
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.factories import FFMPEG
from tests.pipeline import video_helpers as vh
from worker.pipeline.outcome import (
    RIM_INNER_RADIUS_M,
    BallTrack,
    Board,
    Outcome,
    RimEllipse,
    RimGeometry,
    combine,
    decide_clip,
    decide_flight,
    decide_image,
    flight_crossing,
    rim_from_pose,
    sample_state,
)
from worker.pipeline.outcome.model import BALL_TO_RING
from worker.pipeline.types import BALL_RADIUS_M, CameraPose, Intrinsics, PhysicsParams

W, H = 320, 320
RING = (160.0, 150.0, 60.0, 20.0)  # cx, cy, half-width, half-height (pixels)
BALL_R = 27
N_FRAMES = 36
Path2D = Callable[[int], tuple[float, float] | None]


def _sky(rng: np.random.Generator) -> np.ndarray:
    """A blue sky with soft clouds (texture for the phase correlation), BGR."""
    v = np.linspace(0.0, 1.0, H)[:, None]
    img = np.zeros((H, W, 3), np.float32)
    img[..., 0] = 200 - 40 * v
    img[..., 1] = 140 - 20 * v
    img[..., 2] = 70 + 10 * v
    for _ in range(14):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        cv2.circle(img, c, int(rng.integers(8, 26)), (235, 235, 235), -1)
    out = np.clip(cv2.GaussianBlur(img, (0, 0), 6), 0, 255).astype(np.uint8)
    cv2.rectangle(out, (0, 118), (40, 132), (170, 170, 170), -1)  # the arm that holds the ring
    return out


def _net(img: np.ndarray, swing_px: float) -> None:
    cx, cy, a, b = RING
    for th in np.linspace(0.15, math.pi - 0.15, 9):
        top = (cx + a * math.cos(th), cy + b * math.sin(th))
        bottom = (cx + 0.6 * a * math.cos(th) + swing_px, cy + 80 + 0.6 * b * math.sin(th))
        cv2.line(img, (int(top[0]), int(top[1])), (int(bottom[0]), int(bottom[1])), (245, 245, 245), 2)
    cv2.ellipse(img, ((cx + swing_px, cy + 80), (1.2 * a, 1.2 * b), 0), (245, 245, 245), 2)


def _frame(sky: np.ndarray, ball: tuple[float, float] | None, in_net: bool, swing_px: float) -> np.ndarray:
    img = sky.copy()
    cx, cy, a, b = RING
    if ball is not None and not in_net:
        _net(img, swing_px)
    if ball is not None:
        u, v = ball
        cv2.circle(img, (int(round(u)), int(round(v))), BALL_R, (30, 120, 235), -1)
        cv2.line(img, (int(u - BALL_R), int(v)), (int(u + BALL_R), int(v)), (30, 60, 120), 2)
    if ball is None or in_net:
        _net(img, swing_px)
    cv2.ellipse(img, ((cx, cy), (2 * a + 8, 2 * b + 8), 0), (40, 40, 215), 5)
    return img


def _encode(frames: list[np.ndarray], path: Path) -> Path:
    proc = subprocess.run([FFMPEG, "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{W}x{H}",
                           "-r", "30", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "16",
                           str(path)], input=b"".join(f.tobytes() for f in frames), capture_output=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")
    return path


def _clip(path: Path, ball_at: Path2D, *, passes_at: int | None = None, drift_px: float = 0.0,
          seed: int = 3) -> Path:
    """Draw and encode a clip: ``ball_at(i)`` the ball's centre in frame i (None: not in view);
    from ``passes_at`` on the ball is behind the net and the net swings; ``drift_px`` moves the
    whole picture (a hand-held phone) by up to that much."""
    sky = _sky(np.random.default_rng(seed))
    frames = []
    for i in range(N_FRAMES):
        swinging = passes_at is not None and i >= passes_at
        swing = 6.0 * math.sin(0.9 * (i - passes_at)) if swinging and passes_at is not None else 0.0
        ball = ball_at(i)
        in_net = swinging and ball is not None and ball[1] > RING[1]
        img = _frame(sky, ball, in_net, swing)
        if drift_px:
            m = np.array([[1.0, 0.0, drift_px * math.sin(i / 9.0)], [0.0, 1.0, 0.6 * drift_px * (i / N_FRAMES)]])
            img = cv2.warpAffine(img, m, (W, H), borderMode=cv2.BORDER_REFLECT)
        frames.append(img)
    return _encode(frames, path)


def _make_path(i: int) -> tuple[float, float] | None:
    """A falling arc from the upper right, through the ring's middle (frame 15-16), out at the bottom."""
    return 230.0 - 4.5 * i, 5.0 + 4.0 * i + 0.25 * i * i


def _bounce_path(i: int) -> tuple[float, float] | None:
    """Down onto the ring's right end, then back up and away to the right."""
    if i < 14:
        t = i / 14.0
        return 120.0 + 90.0 * t, 10.0 + 100.0 * t
    t = i - 14
    return 210.0 + 7.0 * t, 110.0 - 9.0 * t + 0.4 * t * t


def _beside_path(i: int) -> tuple[float, float] | None:
    """Down past the ring's right, beside it."""
    return 275.0 - 0.5 * i, -10.0 + 11.0 * i


def _far_path(i: int) -> tuple[float, float] | None:
    """Across the top of the picture, never near the ring (a pass over it, 2 ring widths above)."""
    return 20.0 + 9.0 * i, 10.0 + 0.02 * (i - 18) ** 2


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("outcome")
    return {"make": _clip(d / "make.mp4", _make_path, passes_at=16),
            "bounce": _clip(d / "bounce.mp4", _bounce_path),
            "beside": _clip(d / "beside.mp4", _beside_path),
            "far": _clip(d / "far.mp4", _far_path),
            "still_net": _clip(d / "still.mp4", _make_path, passes_at=None),
            "drift": _clip(d / "drift.mp4", _make_path, passes_at=16, drift_px=14.0)}


def test_the_ring_is_found_in_the_frames(clips: dict[str, Path]) -> None:
    res = decide_clip(clips["make"])
    assert res.rim is not None and res.rim.source == "image"
    cx, cy, a, _ = RING
    assert abs(res.rim.cx - cx) < 6 and abs(res.rim.cy - cy) < 6
    assert 0.85 * a < res.rim.half_width_px < 1.1 * (a + 4)


def test_a_ball_falling_through_the_ring_is_a_make(clips: dict[str, Path]) -> None:
    res = decide_clip(clips["make"])
    o = res.outcome
    assert o.result == "make", o
    assert o.kind == "swish" and 0.6 <= o.confidence <= 1.0
    # decided by a frame at the ring and the first one below it inside its width
    assert o.frames and 10 <= min(o.frames) <= 17 and 16 <= max(o.frames) <= 22
    assert set(o.as_dict()) == {"result", "kind", "confidence", "frames", "method", "reason"}


@pytest.mark.parametrize("name", ["bounce", "beside"], ids=["bounces-off", "falls-beside"])
def test_a_ball_that_leaves_the_ring_is_a_miss(clips: dict[str, Path], name: str) -> None:
    o = decide_clip(clips[name]).outcome
    assert o.result == "miss", o
    assert o.kind in ("rim-out", "airball", "board-out")


def test_a_ball_that_never_comes_near_the_ring_is_unknown(clips: dict[str, Path]) -> None:
    o = decide_clip(clips["far"]).outcome
    assert o.result == "unknown" and o.kind is None and o.confidence == 0.0, o


def test_a_ball_below_the_ring_with_the_net_still_is_not_called_a_make(clips: dict[str, Path]) -> None:
    """The path of a make with a net that never moves: the ball may have dropped in front of it."""
    o = decide_clip(clips["still_net"]).outcome
    assert o.result == "unknown", o
    assert "net" in o.reason


def test_a_drifting_phone_is_stabilised_and_the_make_still_found(clips: dict[str, Path]) -> None:
    res = decide_clip(clips["drift"])
    assert res.stabilised
    assert float(np.max(np.abs(res.shifts_px))) > 5.0
    assert res.outcome.result == "make", res.outcome


def test_a_clip_with_rotation_metadata_is_decided_upright(clips: dict[str, Path], tmp_path: Path) -> None:
    """Stored on its side with a display rotation: the engine's reader shows it upright."""
    from worker.pipeline.video.decode import iter_frames

    sky = _sky(np.random.default_rng(3))
    frames = [_frame(sky, _make_path(i), i >= 16 and (_make_path(i) or (0, 0))[1] > RING[1],
                     6.0 * math.sin(0.9 * (i - 16)) if i >= 16 else 0.0) for i in range(N_FRAMES)]
    upright0 = frames[0]
    side = [np.ascontiguousarray(cv2.rotate(f, cv2.ROTATE_90_CLOCKWISE)) for f in frames]
    stored = _encode(side, tmp_path / "side.mp4")
    for deg in (90, 270):
        rotated = vh.set_rotation(stored, tmp_path / f"rot{deg}.mp4", deg)
        first = next(iter(iter_frames(rotated)))[2]
        if first.shape == upright0.shape and float(np.mean(cv2.absdiff(first, upright0))) < 12.0:
            break
    else:
        pytest.fail("neither display rotation shows the stored clip upright")
    assert decide_clip(rotated).outcome.result == "make"


def test_a_given_ring_in_a_wide_view_is_decided_on_a_crop_around_it(tmp_path: Path) -> None:
    """A calibration's projected ring in a 960x540 view: the frames are cropped around it (the ring
    keeps its pixels), and the outputs are in the video's full-frame pixels."""
    sky = _sky(np.random.default_rng(5))
    ox, oy = 560, 120
    frames = []
    for i in range(N_FRAMES):
        ball = _make_path(i)
        swing = 6.0 * math.sin(0.9 * (i - 16)) if i >= 16 else 0.0
        small = _frame(sky, ball, i >= 16 and ball is not None and ball[1] > RING[1], swing)
        big = np.full((540, 960, 3), (90, 120, 60), np.uint8)
        big[oy:oy + H, ox:ox + W] = small
        frames.append(big)
    proc = subprocess.run([FFMPEG, "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", "960x540",
                           "-r", "30", "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "16",
                           str(tmp_path / "wide.mp4")], input=b"".join(f.tobytes() for f in frames),
                          capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    cx, cy, a, b = RING
    given = RimEllipse(cx=ox + cx, cy=oy + cy, half_width_px=a + 4, half_height_px=b + 4, source="calibration")
    res = decide_clip(tmp_path / "wide.mp4", rim=given)
    assert res.outcome.result == "make", res.outcome
    assert res.rim is not None and res.rim.source == "calibration" and abs(res.rim.cx - given.cx) < 1e-6
    assert res.track.size and float(np.min(res.track.uv[:, 0])) > ox  # full-frame pixels


def test_the_image_decider_is_pure_on_a_track() -> None:
    """No frames: a track straight down through the ring's middle, and one that goes back up."""
    rim = RimEllipse(cx=100, cy=100, half_width_px=50, half_height_px=15)
    f = np.arange(12)
    down = np.stack([np.full(12, 100.0), 20.0 + 15.0 * f], axis=1)
    r = np.full(12, BALL_TO_RING * 50)
    track = BallTrack(frames=f, times_s=f / 30.0, uv=down, radius_px=r, score=np.ones(12))
    assert decide_image(track, rim).result == "make"
    up = np.stack([100.0 + 8.0 * f, np.where(f < 6, 20.0 + 13.0 * f, 98.0 - 14.0 * (f - 6))], axis=1)
    track_up = BallTrack(frames=f, times_s=f / 30.0, uv=up, radius_px=r, score=np.ones(12))
    o = decide_image(track_up, rim)
    assert o.result == "miss", o
    assert decide_image(track, None).result == "unknown"
    assert decide_image(BallTrack.empty(), rim).result == "unknown"


# -- the 3D decider ----------------------------------------------------------------------------------

RIM_C = np.array([0.0, 3.05, 0.0])
PHYS = PhysicsParams(cd=0.0, buoyancy=False)


def _flight_to(offset_m: tuple[float, float], entry_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """A drag-free flight from 4.6 m out that comes down through the rim plane at ``offset_m``
    (x, z) from the rim's centre, at ``entry_deg`` below the horizontal."""
    g = PHYS.g_eff
    target = RIM_C + np.array([offset_m[0], 0.0, offset_m[1]])
    p0 = np.array([-4.6, 2.1, offset_m[1]])
    dx = target[0] - p0[0]
    # solve for vx, vy: arrive at target with descent angle entry_deg
    # y(t) = y0 + vy t - g t^2 / 2 ; vy_end = vy - g t = -vx tan(entry)
    # x: dx = vx t. Unknowns vx, t with dy = target_y - y0.
    dy = target[1] - p0[1]
    tan_e = math.tan(math.radians(entry_deg))
    # dy = vy t - g t^2/2 with vy = g t - vx tan_e = g t - dx tan_e / t
    # -> dy = g t^2 - dx tan_e - g t^2 / 2 = g t^2 / 2 - dx tan_e
    t = math.sqrt(2 * (dy + dx * tan_e) / g)
    v0 = np.array([dx / t, g * t - dx * tan_e / t, 0.0])
    return sample_state(p0, v0, 0.0, PHYS, duration_s=t + 0.3, step_s=1 / 480)


def test_a_flight_through_the_middle_of_the_ring_is_a_swish() -> None:
    times, pos = _flight_to((0.02, -0.03))
    x = flight_crossing(times, pos, RimGeometry(RIM_C))
    assert abs(x.offset_m - math.hypot(0.02, 0.03)) < 2e-3
    assert x.clearance_m > 0 and math.isnan(x.ring_contact_time_s)
    assert 40 < x.entry_angle_deg < 50
    o = decide_flight(times, pos, RimGeometry(RIM_C), crossing_sigma_m=0.02, frame_times_s=np.arange(0, 2, 1 / 30),
                      frames=np.arange(60))
    assert (o.result, o.kind, o.method) == ("make", "swish", "flight")
    assert o.confidence > 0.9 and len(o.frames) >= 1


def test_a_flight_past_the_ring_is_an_airball() -> None:
    times, pos = _flight_to((0.0, 0.6))
    o = decide_flight(times, pos, RimGeometry(RIM_C))
    assert (o.result, o.kind) == ("miss", "airball")


def test_a_flight_short_of_the_rim_height_is_an_airball() -> None:
    times = np.linspace(0, 1.0, 200)
    pos = np.stack([times * 3 - 4, 2.0 + 3.0 * times - 4.9 * times**2, np.zeros_like(times)], axis=1)
    o = decide_flight(times, pos, RimGeometry(RIM_C))
    assert (o.result, o.kind) == ("miss", "airball"), o


@pytest.mark.parametrize("offset", [RIM_INNER_RADIUS_M - 0.02, RIM_INNER_RADIUS_M + 0.08],
                         ids=["inside-touching", "outside-touching"])
def test_a_flight_that_touches_the_ring_is_for_the_image_to_tell(offset: float) -> None:
    times, pos = _flight_to((offset, 0.0))
    x = flight_crossing(times, pos, RimGeometry(RIM_C))
    assert math.isfinite(x.ring_contact_time_s) and x.ring_contact_time_s <= x.time_s + 0.05
    o = decide_flight(times, pos, RimGeometry(RIM_C))
    assert o.result == "unknown" and o.evidence is not None and o.evidence["contact"] == 1.0


def test_a_flight_into_the_board_first_is_a_board_contact() -> None:
    board = Board.behind_rim(RIM_C, np.array([-1.0, 0.0, 0.0]))
    # aimed at a point behind the ring, at the board: it reaches the face before coming down
    times, pos = _flight_to((RIM_INNER_RADIUS_M + 0.15 + BALL_RADIUS_M, 0.0), entry_deg=30.0)
    o = decide_flight(times, pos, RimGeometry(RIM_C, board=board))
    assert o.result == "unknown" and o.evidence is not None and o.evidence["contact"] == 2.0, o


def test_a_close_swish_within_the_fit_uncertainty_is_unknown() -> None:
    clear = RIM_INNER_RADIUS_M - BALL_RADIUS_M - 0.008 - 0.03  # 3 cm of room at the plane
    times, pos = _flight_to((clear, 0.0), entry_deg=70.0)
    assert decide_flight(times, pos, RimGeometry(RIM_C)).result == "make"
    assert decide_flight(times, pos, RimGeometry(RIM_C), crossing_sigma_m=0.02).result == "unknown"


def test_room_at_the_plane_is_not_enough_for_a_flat_entry() -> None:
    """1 cm of room where the centre crosses the plane at 60 degrees: the ball still clips the far
    side of the ring just under the plane."""
    clear = RIM_INNER_RADIUS_M - BALL_RADIUS_M - 0.008 - 0.01
    times, pos = _flight_to((clear, 0.0), entry_deg=60.0)
    x = flight_crossing(times, pos, RimGeometry(RIM_C))
    assert x.clearance_m > 0 and x.ring_contact_time_s > x.time_s
    assert decide_flight(times, pos, RimGeometry(RIM_C)).result == "unknown"


def test_the_projected_rim_is_the_ring_seen_by_the_camera() -> None:
    intr = Intrinsics("pinhole", 800.0, 800.0, 320.0, 240.0, (0.0, 0.0, 0.0, 0.0), (640, 480))
    # a camera 5 m in front of the ring at 1.5 m height, looking at it (world Y up, OpenCV y down)
    R = np.array([[0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0]])
    cam = np.array([5.0, 1.5, 0.0])
    pose = CameraPose(intr, cv2.Rodrigues(R)[0].reshape(3), -R @ cam)
    e = rim_from_pose(pose, RIM_C)
    assert e.source == "calibration"
    assert abs(e.cx - 320.0) < 1.0 and e.cy < 240.0
    assert abs(e.half_width_px - 800.0 * RIM_INNER_RADIUS_M / 5.0) < 2.0
    # seen from 1.55 m below the rim plane, 5 m away: half-height / half-width = sin(atan(1.55 / 5))
    assert abs(e.aspect - math.sin(math.atan2(1.55, 5.0))) < 0.03


def test_combine_joins_the_flight_and_the_image() -> None:
    swish = Outcome("make", "swish", 0.95, (40,), "flight", "clear", {"contact": 0.0})
    touch = Outcome("unknown", None, 0.0, (38,), "flight", "touches the ring", {"contact": 1.0})
    img_make = Outcome("make", "swish", 0.8, (39, 42), "image", "seen below")
    img_miss = Outcome("miss", "rim-out", 0.9, (39, 44), "image", "left sideways")
    img_unknown = Outcome("unknown", None, 0.0, (), "image", "no ring")
    both = combine(img_make, swish)
    assert (both.result, both.kind, both.method) == ("make", "swish", "flight+image") and both.confidence > 0.95
    assert combine(img_make, touch).kind == "rim-in"
    assert combine(img_unknown, swish).result == "make"
    assert combine(img_miss, touch).result == "miss"
    assert combine(img_miss, swish).result == "unknown"  # they disagree and neither is much surer
    assert combine(None, swish) is swish and combine(img_make, None) is img_make
    assert combine(None, None).result == "unknown"
