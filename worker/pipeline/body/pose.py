"""Shooter pose: the shooting wrist around the release, from a pose model.

Backend here: Ultralytics YOLOv8-pose ONNX exports run on onnxruntime (input ``images`` [1, 3, H, W],
output [1, 56, N]: cx, cy, w, h, person score, then 17 COCO keypoints as x, y, conf). A built-in
offline backend comes later behind the same ``PoseEstimator`` protocol.

Pose runs only where it pays: the frames around a flight's candidate release, not the whole clip.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from worker.pipeline.detect.onnx_detector import letterbox
from worker.pipeline.errors import ModelError
from worker.pipeline.onnx_session import open_session
from worker.pipeline.types import Flight, WristTrack

log = logging.getLogger(__name__)

COCO_LEFT_WRIST = 9
COCO_RIGHT_WRIST = 10
N_KEYPOINTS = 17
EXTEND_BACK = 10   # frames of pose before a flight that starts inside the window (see shooter_wrist_track)


@dataclass(frozen=True)
class PersonPose:
    """One person: ``box`` (4,) x0 y0 x1 y1 pixels, ``score`` in [0, 1], ``keypoints`` (17, 3) x y conf."""

    box: np.ndarray
    score: float
    keypoints: np.ndarray


class PoseEstimator(Protocol):
    def __call__(self, frame_bgr: np.ndarray, /) -> list[PersonPose]: ...


class YoloPoseEstimator:
    """YOLOv8-pose ONNX on onnxruntime CPU.

    Raises:
        ModelError: the file is missing, not ONNX, or has the wrong input/output layout.
    """

    def __init__(self, model_path: str | Path, conf_threshold: float = 0.25, nms_iou: float = 0.45,
                 session: Any = None) -> None:
        path = Path(model_path)
        self._session = session if session is not None else open_session(
            path, "pose model", "give the path of a YOLOv8-pose .onnx export")
        inputs = self._session.get_inputs()
        outputs = self._session.get_outputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise ModelError(f"pose model '{path}': expected one input [1, 3, H, W], got "
                             f"{[i.shape for i in inputs]}")
        shape = inputs[0].shape
        self._input_name = inputs[0].name
        self._size = (int(shape[3]) if isinstance(shape[3], int) else 640,
                      int(shape[2]) if isinstance(shape[2], int) else 640)
        out_shape = outputs[0].shape
        if len(out_shape) != 3 or (isinstance(out_shape[1], int) and out_shape[1] != 5 + 3 * N_KEYPOINTS):
            raise ModelError(f"pose model '{path}': expected output [1, 56, N] (YOLOv8-pose), got {out_shape}")
        self.conf_threshold = conf_threshold
        self.nms_iou = nms_iou

    def __call__(self, frame_bgr: np.ndarray) -> list[PersonPose]:
        blob, scale, (px, py) = letterbox(frame_bgr, self._size)
        raw = self._session.run(None, {self._input_name: blob})[0]
        if raw.ndim != 3 or raw.shape[1] != 5 + 3 * N_KEYPOINTS:
            raise ModelError(f"pose model produced {raw.shape}, expected [1, 56, N]")
        pred = raw[0].T  # (N, 56)
        keep = pred[:, 4] >= self.conf_threshold
        pred = pred[keep]
        if pred.size == 0:
            return []
        cx, cy, w, h = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
        boxes = np.stack([(cx - w / 2 - px) / scale, (cy - h / 2 - py) / scale, w / scale, h / scale], axis=1)
        idx = cv2.dnn.NMSBoxes(boxes.tolist(), pred[:, 4].tolist(), self.conf_threshold, self.nms_iou)
        people = []
        for i in np.asarray(idx).reshape(-1):
            kp = pred[i, 5:].reshape(N_KEYPOINTS, 3).astype(np.float64).copy()
            kp[:, 0] = (kp[:, 0] - px) / scale
            kp[:, 1] = (kp[:, 1] - py) / scale
            b = boxes[i]
            people.append(PersonPose(np.array([b[0], b[1], b[0] + b[2], b[1] + b[3]], dtype=np.float64),
                                     float(pred[i, 4]), kp))
        return people


def open_estimator(spec: str | Path, conf_threshold: float = 0.25, nms_iou: float = 0.45) -> PoseEstimator:
    """The pose backend for a ``--pose-model`` value: ``blazepose`` (the installed BlazePose model),
    a BlazePose landmark ONNX as ``monoshot models install --pose`` converts it (recognised by its
    layout: one input [1, 3, 256, 256], outputs ``Identity`` and ``Identity_1``), or a YOLOv8-pose
    export.

    Raises:
        ModelError: the file is missing or neither layout.
    """
    from worker.pipeline.body import blazepose as pose_blazepose

    if str(spec) == "blazepose":
        return pose_blazepose.BlazePoseEstimator()
    path = Path(spec)
    session = open_session(path, "pose model", "give a YOLOv8-pose .onnx export, or 'blazepose' after "
                           "'monoshot models install --pose'")
    # one session, handed to the backend its layout names (not opened again)
    if pose_blazepose.is_landmark_model(session):
        return pose_blazepose.BlazePoseEstimator(path, session=session)
    return YoloPoseEstimator(path, conf_threshold, nms_iou, session=session)


def shooter_wrist_track(flight: Flight, candidate_frame: int, read_frame: Callable[[int], np.ndarray],
                        estimator: PoseEstimator, before: int = 10, after: int = 5,
                        min_conf: float = 0.3, near_radii: float = 4.0,
                        extend_back: int = EXTEND_BACK, cost: dict[str, float] | None = None,
                        held_ball: tuple[float, float, float] | None = None) -> WristTrack | None:
    """The shooting wrist over frames [candidate - before, candidate + after].

    The shooter is the person whose wrist is nearest the ball in the first frames of the window
    (before the flight); the shooting wrist (9 or 10) is the one that holds the ball there.

    When the tracker picked the ball up only as it left the hand (the flight starts inside the
    window), pose also runs on up to ``extend_back`` frames before the flight's first observation,
    with the ball's position there extrapolated back from the flight (``release_net.ball_track``):
    those are the frames where the hand still holds the ball, which both the wrist trigger and the
    release net need to see. A backend that tracks one person from a first crop (``start_from_ball``,
    BlazePose) is seeded from the ball in the first frame pose runs on.

    Args:
        flight: the tracked ball (for its position per frame).
        candidate_frame: the kinematic release candidate.
        read_frame: frame index -> BGR image (frame-accurate).
        estimator: a pose backend.
        cost: when given, filled with what pose cost on this shot: ``frames`` (pose runs),
            ``pose_ms`` (the estimator's time) and ``decode_ms`` (reading the frames).
        held_ball: (u, v, r) where another track last saw the ball in the hands before the flight:
            a tracking backend is seeded there rather than from the flight carried back (a parabola
            through the first samples says little about where the hands were ten frames earlier:
            one real clip, 150 px off and no person in the crop).

    Returns:
        WristTrack, or None when no person's wrist comes near the ball.
    """
    from worker.pipeline.release.net import ball_track

    lo = max(0, candidate_frame - before)
    first_obs = min((o.frame for o in flight.observations), default=lo)
    track_f, track_v = ball_track(flight, first_frame=max(lo, first_obs - extend_back))
    ball = {int(f): (float(r[0]), float(r[1]), float(r[2])) for f, r in zip(track_f, track_v, strict=True)}
    frames = [f for f in range(lo, candidate_frame + after + 1) if f in ball]
    if not frames:
        return None
    seed = getattr(estimator, "start_from_ball", None)
    if callable(seed):
        # a tracking backend (BlazePose) starts from the ball where its first frame has it
        start = held_ball if held_ball is not None and frames[0] < first_obs else ball[frames[0]]
        seed(start[:2], start[2])
    poses: dict[int, list[PersonPose]] = {}
    t_decode = t_pose = 0.0
    for f in frames:
        t0 = time.perf_counter()
        img = read_frame(f)
        t1 = time.perf_counter()
        poses[f] = estimator(img)
        t_decode += t1 - t0
        t_pose += time.perf_counter() - t1
    if cost is not None:
        cost.update(frames=len(frames), pose_ms=round(t_pose * 1e3, 1), decode_ms=round(t_decode * 1e3, 1))
    # The shooting wrist is the one that leaves the ball LAST: on a real shot both hands touch the
    # ball and the guide hand's wrist can sit closer to its centre while it is held, but the guide
    # hand comes off first and the shooting hand pushes the ball until the release. For each wrist:
    # the frame where it is first seen beyond ``near_radii`` after having been near; the later one
    # wins, ties (both leave in the same frame) go to the one nearer the ball in the frame before.
    def dist_r(f: int, k: int) -> float:
        bu, bv, br = ball[f]
        r = br if np.isfinite(br) and br > 0 else 10.0
        ds = [float(np.hypot(p.keypoints[k, 0] - bu, p.keypoints[k, 1] - bv)) / r for p in poses[f]
              if p.keypoints[k, 2] >= min_conf]
        return min(ds) if ds else float("nan")

    best: tuple[int, float, int] | None = None     # (leave frame, -distance before it, keypoint)
    for k in (COCO_LEFT_WRIST, COCO_RIGHT_WRIST):
        leave, last_near, last_d = None, None, float("nan")
        for f in frames:
            d = dist_r(f, k)
            if not np.isfinite(d):
                continue
            if d <= near_radii:
                last_near, last_d = f, d
            elif last_near is not None:
                leave = f
                break
        if last_near is None:
            continue
        key = (leave if leave is not None else frames[-1] + 1, -last_d, k)
        if best is None or key[:2] > best[:2]:
            best = key
    if best is None:
        return None
    k = best[2]
    out_f, out_uv, out_c = [], [], []
    for f in frames:
        bu, bv, _ = ball[f]
        cand = [(float(np.hypot(p.keypoints[k, 0] - bu, p.keypoints[k, 1] - bv)), p) for p in poses[f]
                if p.keypoints[k, 2] >= min_conf]
        if not cand:
            continue
        # The shooter is the person whose chosen wrist stays nearest the ball's track.
        _, person = min(cand, key=lambda t: t[0])
        out_f.append(f)
        out_uv.append(person.keypoints[k, :2])
        out_c.append(person.keypoints[k, 2])
    if not out_f:
        return None
    return WristTrack(frames=np.array(out_f, dtype=np.int64), uv=np.array(out_uv, dtype=np.float64),
                      conf=np.array(out_c, dtype=np.float64), keypoint=k)
