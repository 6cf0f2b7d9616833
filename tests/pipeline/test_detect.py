"""Ball detection: the classic detector's sub-pixel accuracy and robustness, the ONNX backend's
letterbox, NMS, class filter and layout checks (with tiny models built by tests/pipeline/onnx_build)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.pipeline.detect_helpers import (
    draw_ball,
    draw_hand,
    encode_clip,
    make_background,
    read_clip,
    render_frames,
    shot_states,
)
from tests.pipeline.onnx_build import (
    build_constant_detector,
    build_orange_detector,
    build_wrong_input,
    build_wrong_layout,
)
from worker.pipeline.detect.circle import fit_circle_robust
from worker.pipeline.detect.classic import ClassicBallDetector
from worker.pipeline.detect.detectors import make_detector
from worker.pipeline.detect.onnx_detector import OnnxBallDetector, letterbox
from worker.pipeline.errors import ModelError
from worker.pipeline.types import PipelineConfig

W, H = 640, 360


def _noisy(img: np.ndarray, rng: np.random.Generator, sigma: float = 2.0) -> np.ndarray:
    return np.clip(img.astype(np.int16) + rng.normal(0, sigma, img.shape).astype(np.int16), 0, 255).astype(np.uint8)


def _warm(det: ClassicBallDetector, bg: np.ndarray, rng: np.random.Generator, n: int = 3) -> None:
    for _ in range(n):
        assert det.detect(_noisy(bg, rng)) == []


@pytest.mark.parametrize("hand", [False, True], ids=["free", "hand-touching"])
def test_classic_centre_and_radius_are_sub_pixel_on_clean_renders(hand: bool) -> None:
    rng = np.random.default_rng(11 + hand)
    bg = make_background(W, H, rng)
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    errs = []
    for _ in range(25):
        u, v, r = rng.uniform(60, W - 60), rng.uniform(40, H * 0.5), rng.uniform(5.0, 28.0)
        img = bg.copy()
        draw_ball(img, u, v, r)
        if hand:
            draw_hand(img, u, v, r)
        found = det.detect(_noisy(img, rng))
        assert found, f"ball at ({u:.1f}, {v:.1f}) r={r:.1f} not found"
        best = found[0]
        errs.append((math.hypot(best.u - u, best.v - v), best.radius_px - r))
        assert 0.0 <= best.score <= 1.0
    e = np.array(errs)
    assert e[:, 0].max() < 0.5, e[:, 0]
    assert np.abs(e[:, 1]).max() < 0.5, e[:, 1]
    assert e[:, 0].mean() < 0.2 and np.abs(e[:, 1]).mean() < 0.2


def test_classic_handles_motion_blur() -> None:
    rng = np.random.default_rng(3)
    bg = make_background(W, H, rng)
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    # 4 px is a 2 ms exposure of a 4.7 m/s ball at 3 m (the lab); 15 px on a 16 px ball is extreme
    for blur in [(4.0, -2.0), (0.0, 8.0), (14.0, 6.0)]:
        img = bg.copy()
        draw_ball(img, 300.3, 140.6, 16.0, blur_px=blur)
        found = det.detect(_noisy(img, rng))
        assert found
        # a smear of L pixels blurs the edge over L: the centre stays within about a tenth of L
        assert math.hypot(found[0].u - 300.3, found[0].v - 140.6) < 0.5 + 0.12 * math.hypot(*blur), (blur, found[0])
        assert abs(found[0].radius_px - 16.0) < 1.5 + 0.1 * math.hypot(*blur)


def test_classic_ignores_a_static_orange_object_and_a_lighting_change() -> None:
    rng = np.random.default_rng(5)
    bg = make_background(W, H, rng)
    static = (480, 120, 14)
    states = shot_states(90, 120.0, width=W, height=H, release_frame=30, r=10.0, vx_pps=250.0,
                         vy_pps=-500.0, g_pps2=800.0, u_release=120.0, v_release=250.0)
    det = ClassicBallDetector((W, H))
    near_static = 0
    ball_found = 0
    for i, img in enumerate(render_frames(states, bg, rng, static_orange=static)):
        if i >= 45:
            # the lights dim by a fifth: the whole frame changes, the static object must still hide
            img = np.clip(img.astype(np.float32) * 0.8, 0, 255).astype(np.uint8)
        for d in det.detect(img):
            if math.hypot(d.u - static[0], d.v - static[1]) < 2 * static[2]:
                near_static += 1
            st = states[i]
            if st is not None and math.hypot(d.u - st.u, d.v - st.v) < 1.0:
                ball_found += 1
    assert near_static == 0
    assert ball_found > 40  # the detector is not simply blind


def test_classic_reports_several_candidates() -> None:
    rng = np.random.default_rng(8)
    bg = make_background(W, H, rng)
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    img = bg.copy()
    balls = [(150.2, 100.4, 12.0), (420.7, 160.1, 9.0), (300.0, 60.0, 15.0)]
    for u, v, r in balls:
        draw_ball(img, u, v, r)
    found = det.detect(_noisy(img, rng))
    assert len(found) == 3
    for u, v, _r in balls:
        assert min(math.hypot(d.u - u, d.v - v) for d in found) < 0.5


def test_classic_roi_sees_a_ball_that_stopped_but_full_scan_does_not() -> None:
    rng = np.random.default_rng(9)
    bg = make_background(W, H, rng)
    img = bg.copy()
    draw_ball(img, 200.4, 150.2, 12.0)
    det = ClassicBallDetector((W, H))
    for _ in range(120):  # long enough for the background to absorb the ball
        det.detect(_noisy(img, rng))
    assert det.detect(_noisy(img, rng)) == []
    found = det.detect(_noisy(img, rng), roi=(150, 100, 260, 200))
    assert found and math.hypot(found[0].u - 200.4, found[0].v - 150.2) < 0.5


def test_classic_dull_ball_is_measured_only_next_to_the_tracked_prediction() -> None:
    # a dull ball (HSV saturation about 81, under the global floor of 90: the real indoor clip's
    # blurred ball) is no new ball for a full scan or a plain window, but the tracker's window with
    # its prediction (hint) measures it; a prediction 3.5 radii away does not widen the colour gate
    # to it
    rng = np.random.default_rng(4)
    bg = make_background(W, H, rng)
    det = ClassicBallDetector((W, H))
    _warm(det, bg, rng)
    img = bg.copy()
    draw_ball(img, 300.3, 160.6, 16.0, colour=np.array([140.0, 165.0, 205.0]))
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    yy, xx = np.mgrid[:H, :W]
    inside = (xx - 300.3) ** 2 + (yy - 160.6) ** 2 < 12.0**2
    assert det.params.sat_min_near_hint < np.median(hsv[..., 1][inside]) < det.params.sat_min
    frame = _noisy(img, rng)
    assert det.detect(frame) == []
    assert det.detect(frame, roi=(250, 110, 350, 210)) == []
    found = det.detect(frame, roi=(250, 110, 350, 210), hint=(303.0, 158.0, 15.0))
    assert found and math.hypot(found[0].u - 300.3, found[0].v - 160.6) < 0.5
    assert abs(found[0].radius_px - 16.0) < 0.5
    assert det.detect(frame, roi=(250, 110, 400, 210), hint=(356.0, 160.0, 15.0)) == []


def test_classic_accuracy_on_an_h264_clip(tmp_path: Path) -> None:
    rng = np.random.default_rng(21)
    bg = make_background(W, H, rng)
    states = shot_states(150, 120.0, width=W, height=H, release_frame=50, r=11.0, vx_pps=260.0,
                         vy_pps=-560.0, g_pps2=9.67 * 11.0 / 0.12, u_release=120.0, v_release=250.0)
    clip = encode_clip(tmp_path / "shot.mp4", render_frames(states, bg, rng), "120000/1001")
    det = ClassicBallDetector((W, H))
    errs = []
    for i, _, frame in read_clip(clip):
        found = det.detect(frame)
        st = states[i]
        if st is None or not found or i < 55:
            continue
        best = min(found, key=lambda d: math.hypot(d.u - st.u, d.v - st.v))
        errs.append((math.hypot(best.u - st.u, best.v - st.v), abs(best.radius_px - st.r)))
    e = np.array(errs)
    assert len(e) > 80
    assert np.median(e[:, 0]) < 0.3 and np.percentile(e[:, 0], 95) < 0.7
    assert np.median(e[:, 1]) < 0.3


def test_circle_fit_ignores_outliers() -> None:
    rng = np.random.default_rng(0)
    th = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    pts = np.column_stack([50.3 + 20.0 * np.cos(th), 40.7 + 20.0 * np.sin(th)]) + rng.normal(0, 0.1, (80, 2))
    pts[:15] *= 0.9  # a hand in front of a sixth of the rim pulls these points inward
    u, v, r, inl, rms = fit_circle_robust(pts)
    assert abs(u - 50.3) < 0.1 and abs(v - 40.7) < 0.1 and abs(r - 20.0) < 0.1
    assert not inl[:15].any() and inl[15:].mean() > 0.9


# -- ONNX ----------------------------------------------------------------------------------------

def test_letterbox_pads_grey_and_keeps_aspect() -> None:
    img = np.zeros((360, 640, 3), np.uint8)
    blob, scale, (px, py) = letterbox(img, (320, 320))
    assert blob.shape == (1, 3, 320, 320) and blob.dtype == np.float32
    assert scale == pytest.approx(0.5) and px == 0 and py == 70
    assert blob[0, :, 0, 0] == pytest.approx([114 / 255] * 3)
    assert blob[0, :, 160, 160] == pytest.approx([0.0] * 3)


def test_onnx_letterbox_undo_nms_and_class_filter(tmp_path: Path) -> None:
    # model input 640x640; a 1280x720 frame is scaled by 0.5 and padded by 140 rows at the top
    boxes = [
        (320.0, 300.0, 20.0, 20.0, 32, 0.90),   # the ball
        (322.0, 301.0, 21.0, 19.0, 32, 0.80),   # a duplicate of it: NMS removes it
        (100.0, 200.0, 16.0, 16.0, 0, 0.95),    # a person: another class
        (500.0, 400.0, 12.0, 12.0, 32, 0.10),   # below the confidence threshold
        (450.0, 250.0, 10.0, 14.0, 32, 0.60),   # a second ball
    ]
    model = build_constant_detector(tmp_path / "const.onnx", boxes, nc=80)
    det = OnnxBallDetector(model, ball_class=32, conf_threshold=0.25, nms_iou=0.45)
    frame = np.zeros((720, 1280, 3), np.uint8)
    found = det.detect(frame)
    assert len(found) == 2
    assert found[0].score == pytest.approx(0.9)
    # pixel centres on integers: the box centre 320 (continuous) is pixel 639.5 of the frame
    assert found[0].u == pytest.approx((320.0 - 0) / 0.5 - 0.5)
    assert found[0].v == pytest.approx((300.0 - 140) / 0.5 - 0.5)
    assert found[0].radius_px == pytest.approx(20.0)
    assert found[1].u == pytest.approx(899.5) and found[1].radius_px == pytest.approx(12.0)
    # the other class is the ball for a one-class model numbering (class 0)
    person = OnnxBallDetector(model, ball_class=0).detect(frame)
    assert len(person) == 1 and person[0].u == pytest.approx(199.5)


def test_onnx_roi_maps_back_to_the_frame(tmp_path: Path) -> None:
    model = build_constant_detector(tmp_path / "const.onnx", [(160.0, 160.0, 32.0, 32.0, 0, 0.9)], nc=1,
                                    input_size=(320, 320))
    det = OnnxBallDetector(model, ball_class=0)
    frame = np.zeros((720, 1280, 3), np.uint8)
    # a 640x320 window: scale 0.5 into the 320x320 input, 80 rows of padding above
    found = det.detect(frame, roi=(100, 200, 740, 520))
    assert len(found) == 1
    assert found[0].u == pytest.approx(100 + 160 / 0.5 - 0.5) and found[0].v == pytest.approx(200 + 80 / 0.5 - 0.5)
    assert found[0].radius_px == pytest.approx(32.0)
    # a window smaller than the input is grown around its centre, never blown up
    found = det.detect(frame, roi=(100, 200, 260, 360))
    assert len(found) == 1
    assert found[0].u == pytest.approx(20 + 160 - 0.5) and found[0].v == pytest.approx(120 + 160 - 0.5)
    assert found[0].radius_px == pytest.approx(16.0)


def test_onnx_orange_model_finds_the_ball(tmp_path: Path) -> None:
    model = build_orange_detector(tmp_path / "orange.onnx", nc=80, ball_class=32)
    det = make_detector(PipelineConfig(detector="onnx", ball_model=str(model), ball_class=32), (1280, 720))
    rng = np.random.default_rng(4)
    bg = make_background(1280, 720, rng)
    img = bg.copy()
    draw_ball(img, 700.3, 260.7, 18.0, seams=False)
    found = det.detect(img)
    assert found
    best = found[0]
    assert math.hypot(best.u - 700.3, best.v - 260.7) < 4.0
    assert 0.7 * 18.0 < best.radius_px < 1.3 * 18.0
    # nothing orange: no ball
    assert det.detect(bg) == [] or det.detect(bg)[0].score < found[0].score


@pytest.mark.parametrize("builder", ["transposed", "flat-input", "garbage", "missing"])
def test_onnx_wrong_models_raise_model_error(tmp_path: Path, builder: str) -> None:
    path = tmp_path / "m.onnx"
    if builder == "transposed":
        build_wrong_layout(path)
    elif builder == "flat-input":
        build_wrong_input(path)
    elif builder == "garbage":
        path.write_bytes(b"this is not a model")
    with pytest.raises(ModelError) as info:
        OnnxBallDetector(path)
    assert "m.onnx" in str(info.value)
    assert info.value.code == "model_invalid"


def test_onnx_missing_class_is_refused(tmp_path: Path) -> None:
    model = build_constant_detector(tmp_path / "one.onnx", [(320.0, 320.0, 20.0, 20.0, 0, 0.9)], nc=1)
    with pytest.raises(ModelError, match="--ball-class 0"):
        OnnxBallDetector(model, ball_class=32)


def test_make_detector_backends(tmp_path: Path) -> None:
    assert isinstance(make_detector(PipelineConfig(), (W, H)), ClassicBallDetector)
    with pytest.raises(ModelError):
        make_detector(PipelineConfig(detector="onnx", ball_model=None), (W, H))
    with pytest.raises(ModelError, match="not found"):
        make_detector(PipelineConfig(detector="onnx", ball_model=str(tmp_path / "nope.onnx")), (W, H))
