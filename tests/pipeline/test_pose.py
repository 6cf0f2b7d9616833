"""The YOLOv8-pose backend (tiny ONNX models built by our own code) and the shooter-wrist choice."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.onnx_build import build_pose_model, build_wrong_layout
from worker.pipeline.body.pose import (
    COCO_LEFT_WRIST,
    COCO_RIGHT_WRIST,
    YoloPoseEstimator,
    shooter_wrist_track,
)
from worker.pipeline.errors import ModelError
from worker.pipeline.types import Flight, Observation


def _kps(wrist_xy: tuple[float, float], which: int, other_xy: tuple[float, float]) -> np.ndarray:
    k = np.zeros((17, 3))
    k[:, 2] = 0.9
    k[which, :2] = wrist_xy
    k[COCO_LEFT_WRIST if which == COCO_RIGHT_WRIST else COCO_RIGHT_WRIST, :2] = other_xy
    return k


def test_keypoints_are_mapped_back_through_the_letterbox(tmp_path: Path) -> None:
    # A 1280x720 frame letterboxed into 640x640: scale 0.5, 140 px of padding above and below.
    person = ((320.0, 320.0, 100.0, 200.0), 0.9, _kps((300.0, 240.0), COCO_RIGHT_WRIST, (340.0, 400.0)))
    model = build_pose_model(tmp_path / "pose.onnx", [person])
    people = YoloPoseEstimator(model)(np.zeros((720, 1280, 3), dtype=np.uint8))
    assert len(people) == 1
    wrist = people[0].keypoints[COCO_RIGHT_WRIST]
    assert wrist[0] == pytest.approx(600.0, abs=0.6) and wrist[1] == pytest.approx(200.0, abs=0.6)
    x0, y0, x1, y1 = people[0].box
    assert (x1 - x0) == pytest.approx(200.0, abs=1) and (y1 - y0) == pytest.approx(400.0, abs=1)


def test_low_scores_are_dropped(tmp_path: Path) -> None:
    person = ((320.0, 320.0, 100.0, 200.0), 0.1, _kps((300.0, 240.0), COCO_RIGHT_WRIST, (0.0, 0.0)))
    model = build_pose_model(tmp_path / "pose.onnx", [person])
    assert YoloPoseEstimator(model)(np.zeros((640, 640, 3), dtype=np.uint8)) == []


def test_missing_and_wrong_layout_models_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        YoloPoseEstimator(tmp_path / "absent.onnx")
    with pytest.raises(ModelError, match="56"):
        YoloPoseEstimator(build_wrong_layout(tmp_path / "det.onnx"))
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="loadable"):
        YoloPoseEstimator(junk)


def test_the_wrist_that_holds_the_ball_is_chosen_and_tracked() -> None:
    obs = tuple(Observation(frame=f, time_s=f / 60, u=100.0, v=100.0 - 3 * max(0, f - 10), radius_px=10.0)
                for f in range(0, 20))
    flight = Flight(obs)

    # Two people: the shooter's LEFT wrist holds the ball until frame 10, then stays behind;
    # a bystander's wrists are far away.
    def estimator(frame: np.ndarray):
        f = int(frame[0, 0, 0])
        ball_v = 100.0 - 3 * max(0, f - 10)
        wrist_v = ball_v + 5 if f <= 10 else 100.0
        from worker.pipeline.body.pose import PersonPose
        shooter = PersonPose(np.array([50, 50, 150, 300.0]), 0.9,
                             _kps((200.0, 250.0), COCO_RIGHT_WRIST, (102.0, wrist_v)))
        bystander = PersonPose(np.array([400, 50, 500, 300.0]), 0.9,
                               _kps((450.0, 100.0), COCO_RIGHT_WRIST, (460.0, 120.0)))
        return [bystander, shooter]

    def read_frame(f: int) -> np.ndarray:
        img = np.zeros((4, 4, 3), dtype=np.uint8)
        img[0, 0, 0] = f
        return img

    track = shooter_wrist_track(flight, 12, read_frame, estimator, before=8, after=5)
    assert track is not None
    assert track.keypoint == COCO_LEFT_WRIST
    assert list(track.frames) == list(range(4, 18))
    assert np.allclose(track.uv[:, 0], 102.0)
