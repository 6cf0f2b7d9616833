"""Hand-reach bound of the hybrid release, the shooter's wrist chosen as the one that leaves the ball
last, pose before a flight that starts at the release, the pose cost, and BlazePose's seed re-crop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from tests.pipeline.test_release_net import _constant_score_model
from worker.pipeline.body import blazepose as bp
from worker.pipeline.body.pose import COCO_LEFT_WRIST, COCO_RIGHT_WRIST, PersonPose, shooter_wrist_track
from worker.pipeline.release import net as rn
from worker.pipeline.types import Flight, Observation, Release, WristTrack

R = 8.0


def _flight(first: int = 0, n: int = 40) -> Flight:
    return Flight(tuple(Observation(frame=i, time_s=i / 60, u=100.0 + 2 * i, v=100.0, radius_px=R)
                        for i in range(first, first + n)))


def _wrist(flight: Flight, dist_r: list[float]) -> WristTrack:
    """A wrist straight below the ball at the given distances (ball radii), one per observation."""
    obs = flight.observations[: len(dist_r)]
    return WristTrack(frames=np.array([o.frame for o in obs]),
                      uv=np.array([[o.u, o.v + d * R] for o, d in zip(obs, dist_r, strict=True)]),
                      conf=np.ones(len(obs)))


def test_reach_frame_is_the_first_of_two_frames_beyond_the_hand_after_holding() -> None:
    fl = _flight()
    near, far = 1.8, rn.HAND_REACH_R + 0.5
    assert rn.reach_frame(fl, _wrist(fl, [near] * 10 + [far] * 10)) == 10
    # one frame beyond the reach (a pose glitch) is not a release
    assert rn.reach_frame(fl, _wrist(fl, [near] * 5 + [far] + [near] * 4 + [far] * 3)) == 10
    # nor two: the hand is seen on the ball again after them; after the release it never is
    assert rn.reach_frame(fl, _wrist(fl, [near] * 3 + [far] * 2 + [near] * 5 + [far] * 5)) == 10
    # a last stay of a single frame beyond the reach is not enough
    assert rn.reach_frame(fl, _wrist(fl, [near] * 10 + [far])) is None
    # never seen holding the ball, or never leaving it: no bound
    assert rn.reach_frame(fl, _wrist(fl, [far] * 20)) is None
    assert rn.reach_frame(fl, _wrist(fl, [near] * 20)) is None
    assert rn.reach_frame(fl, None) is None
    # a low-confidence wrist counts for nothing
    w = _wrist(fl, [near] * 10 + [far] * 10)
    w = WristTrack(frames=w.frames, uv=w.uv, conf=np.where(w.frames >= 10, 0.1, 1.0))
    assert rn.reach_frame(fl, w) is None


def test_reach_frame_sees_the_hand_before_a_track_that_starts_at_the_release() -> None:
    # the tracker picks the ball up at frame 10 only; the wrist holds it (extrapolated ball) before
    fl = _flight(first=10, n=30)
    frames = np.arange(4, 20)
    ball_u = 100.0 + 2 * frames
    dist = np.where(frames < 12, 1.8, 4.0)
    w = WristTrack(frames=frames, uv=np.column_stack([ball_u, 100.0 + dist * R]), conf=np.ones(frames.size))
    assert rn.reach_frame(fl, w) == 12


def test_hybrid_answer_later_than_the_reach_is_moved_to_it_but_a_sharp_change_point_stands(tmp_path: Path) -> None:
    model = _constant_score_model(tmp_path / "flat.onnx", 0.5)   # the net is never sure
    fl = _flight()
    wrist = _wrist(fl, [1.8] * 12 + [4.0] * 28)                   # off the ball from frame 12
    read = lambda i: np.zeros((200, 300, 3), np.uint8)  # noqa: E731
    fading = Release(frame=16, time_s=16 / 60, confidence=0.3, method="kinematic:fading", first_flight_index=16)
    out = rn.refine_release(fl, fading, wrist, read, model, fps=60.0, kinematic=fading)
    assert out.frame == 12 and out.method == "kinematic:fading+reach"
    # released between the last frame on the ball (11) and the first surely off it (12)
    assert out.time_s == pytest.approx(11.5 / 60) and out.confidence == pytest.approx(0.8)
    # a gap of 3 frames without a confident wrist: the middle of it, and less sure
    gappy = WristTrack(frames=wrist.frames, uv=wrist.uv, conf=np.where((wrist.frames >= 10) & (wrist.frames < 12), 0.1, 1.0))
    out3 = rn.refine_release(fl, fading, gappy, read, model, fps=60.0, kinematic=fading)
    assert out3.time_s == pytest.approx(10.5 / 60) and out3.confidence < 0.5
    # the release frame is the first frame at or after the release time (docs/result-format.md), and
    # the fit's first observation with it
    assert out3.frame == 11 and fl.observations[out3.first_flight_index].frame == 11
    # an earlier answer is within the bound: unchanged
    early = Release(frame=10, time_s=10 / 60, confidence=0.3, method="kinematic:fading", first_flight_index=10)
    assert rn.refine_release(fl, early, wrist, read, model, fps=60.0, kinematic=early) is early
    # rule 1: a sharp ball-only change point is sub-frame; nothing moves it
    sharp = Release(frame=16, time_s=16 / 60, confidence=0.9, method="kinematic", first_flight_index=16)
    assert rn.refine_release(fl, fading, wrist, read, model, fps=60.0, kinematic=sharp) is sharp


def _person(wrists: dict[int, tuple[float, float]]) -> PersonPose:
    k = np.zeros((17, 3))
    k[:, :2] = 500.0
    k[:, 2] = 0.9
    for i, xy in wrists.items():
        k[i, :2] = xy
    return PersonPose(np.array([0, 0, 600, 400.0]), 0.9, k)


def _frame_reader():
    def read_frame(f: int) -> np.ndarray:
        img = np.zeros((4, 4, 3), dtype=np.uint8)
        img[0, 0, 0] = f
        return img
    return read_frame


def test_the_shooting_wrist_is_the_one_that_leaves_the_ball_last() -> None:
    fl = _flight()

    # the guide hand (right wrist here) sits closer to the ball while both hold it but comes off at
    # frame 8; the shooting hand (left) pushes until frame 12
    def estimator(frame: np.ndarray) -> list[PersonPose]:
        f = int(frame[0, 0, 0])
        u = 100.0 + 2 * f
        guide = (u, 100.0 + (1.2 if f < 8 else 6.0) * R)
        shoot = (u, 100.0 + (2.2 if f < 12 else 6.0) * R)
        return [_person({COCO_RIGHT_WRIST: guide, COCO_LEFT_WRIST: shoot})]

    cost: dict[str, float] = {}
    track = shooter_wrist_track(fl, 10, _frame_reader(), estimator, before=10, after=5, cost=cost)
    assert track is not None and track.keypoint == COCO_LEFT_WRIST
    assert cost["frames"] == 16 and cost["pose_ms"] >= 0.0 and cost["decode_ms"] >= 0.0


def test_pose_also_runs_before_a_flight_that_starts_inside_the_window() -> None:
    fl = _flight(first=10, n=30)

    def estimator(frame: np.ndarray) -> list[PersonPose]:
        f = int(frame[0, 0, 0])
        u = 100.0 + 2 * f          # the ball's own (extrapolated) path
        return [_person({COCO_RIGHT_WRIST: (u, 100.0 + (2.0 if f < 10 else 6.0) * R)})]

    track = shooter_wrist_track(fl, 10, _frame_reader(), estimator, before=20, after=5, extend_back=6)
    assert track is not None and track.keypoint == COCO_RIGHT_WRIST
    assert list(track.frames) == list(range(4, 16))
    assert shooter_wrist_track(fl, 10, _frame_reader(), estimator, before=20, after=5,
                               extend_back=0) is None    # no frame of it holding the ball: no wrist


def _bright_presence_model(path: Path, crop_xy: np.ndarray) -> Path:
    """BlazePose's converted layout: fixed crop landmarks, presence = the crop's mean brightness."""
    lm = np.zeros((39, 5), np.float32)
    lm[:33, :2] = crop_xy
    lm[:, 3] = 5.0
    inp = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, 256, 256])
    outs = [helper.make_tensor_value_info("Identity", TensorProto.FLOAT, [1, 195]),
            helper.make_tensor_value_info("Identity_1", TensorProto.FLOAT, [1, 1])]
    inits = [numpy_helper.from_array(lm.reshape(1, 195), "lm"),
             numpy_helper.from_array(np.array([1, 2, 3], np.int64), "axes"),
             numpy_helper.from_array(np.array([1, 1], np.int64), "shape")]
    nodes = [helper.make_node("Identity", ["lm"], ["Identity"]),
             helper.make_node("ReduceMean", ["input", "axes"], ["m"], keepdims=1),
             helper.make_node("Reshape", ["m", "shape"], ["Identity_1"])]
    m = helper.make_model(helper.make_graph(nodes, "bright", [inp], outs, initializer=inits),
                          opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def test_a_seed_crop_that_misses_most_of_the_person_is_recropped_on_the_same_frame(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    crop_xy = np.column_stack([np.linspace(96, 160, 33), np.linspace(96, 160, 33)])
    model = _bright_presence_model(tmp_path / "m.onnx", crop_xy)
    # seed crop from a ball at (300, 100), radius 10: centre (300, 170), side 240 px; the landmarks
    # map to a 60 px box there, the next crop is 81 px: the "person" (bright) is that square only
    frame = np.zeros((480, 640, 3), np.uint8)
    frame[130:211, 260:341] = 255
    est = bp.BlazePoseEstimator(model)
    est.start_from_ball((300.0, 100.0), 10.0)
    (person,) = est(frame)
    assert person.score > 0.9 and est.calls >= 2 and est.seconds > 0.0
    # without the re-crop the seed's presence (about 0.11) says "nobody"
    monkeypatch.setattr(bp, "SEED_REFINES", 0)
    est2 = bp.BlazePoseEstimator(model)
    est2.start_from_ball((300.0, 100.0), 10.0)
    assert est2(frame) == []
    # once tracking, a frame without the person is not re-cropped into one
    monkeypatch.setattr(bp, "SEED_REFINES", 3)
    n = est.calls
    assert est(np.zeros_like(frame)) == [] and est.calls == n + 1


def test_a_pose_model_path_opens_the_backend_its_layout_says(tmp_path: Path) -> None:
    from tests.pipeline.onnx_build import build_pose_model
    from worker.pipeline.body.pose import YoloPoseEstimator, open_estimator
    from worker.pipeline.errors import ModelError

    blaze = open_estimator(_bright_presence_model(tmp_path / "b.onnx", np.full((33, 2), 128.0)))
    assert isinstance(blaze, bp.BlazePoseEstimator)
    yolo = open_estimator(build_pose_model(tmp_path / "y.onnx", [((320, 320, 100, 200), 0.9, np.zeros((17, 3)))]))
    assert isinstance(yolo, YoloPoseEstimator)
    with pytest.raises(ModelError, match="models install --pose"):
        open_estimator(tmp_path / "none.onnx")
