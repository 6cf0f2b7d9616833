"""Offline shooter pose: MediaPipe BlazePose (landmark model, full) converted to ONNX, on onnxruntime.

``monoshot models install --pose`` fetches the ``mediapipe`` wheel through pip, extracts
``pose_landmark_full.tflite`` (Apache-2.0) and converts it to ``worker/models/pose_landmark_full.onnx``
(worker/commands/models.py); nothing of MediaPipe is imported at run time.

The landmark model needs a person crop (256 x 256, RGB in 0..1). The first crop comes from the ball
the shooter holds (:meth:`BlazePoseEstimator.start_from_ball`: a square of ``BODY_SIDE_R`` ball radii
whose centre lies ``BODY_DROP_R`` radii below the ball, where the body of a person holding a ball at
shoulder or head height is); after each frame the crop follows the landmarks found (the box of the
visible landmarks, enlarged by ``ROI_MARGIN``), as MediaPipe's own tracking does. Landmarks of the
crop map back to image pixels through the crop's affine transform.

BlazePose's 33 points map to the 17 COCO keypoints the rest of the engine uses (:data:`COCO_FROM_BLAZEPOSE`):
wrists 15/16 -> 9/10, elbows 13/14 -> 7/8, shoulders 11/12 -> 5/6, ...
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from worker.pipeline.body.pose import PersonPose
from worker.pipeline.errors import ModelError
from worker.pipeline.onnx_session import SHIPPED_MODELS_DIR, open_session

log = logging.getLogger(__name__)

INPUT_PX = 256
BODY_SIDE_R = 24.0      # first crop side, ball radii (a 2.9 m square for a 0.12 m ball)
BODY_DROP_R = 7.0       # first crop centre below the ball centre, ball radii
ROI_MARGIN = 1.35       # crop side = margin x the larger side of the visible landmarks' box
MIN_VISIBILITY = 0.5
MIN_PRESENCE = 0.5
SEED_REFINES = 3        # re-crops from the landmarks on the first frame after a seed crop
DEFAULT_MODEL = SHIPPED_MODELS_DIR / "pose_landmark_full.onnx"

# COCO keypoint index -> BlazePose landmark index
COCO_FROM_BLAZEPOSE = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def is_landmark_model(session: Any) -> bool:
    """Whether an onnxruntime session has the layout of BlazePose's landmark model as ``monoshot
    models install --pose`` converts it: one input [1, 3, 256, 256], outputs ``Identity`` (the
    landmarks) and ``Identity_1`` (person score)."""
    ins = session.get_inputs()
    outs = {o.name for o in session.get_outputs()}
    return len(ins) == 1 and list(ins[0].shape) == [1, 3, INPUT_PX, INPUT_PX] and {"Identity", "Identity_1"} <= outs


class BlazePoseEstimator:
    """BlazePose landmarks for one person, tracked from a ball-derived first crop.

    Implements ``pose.PoseEstimator``: ``estimator(frame_bgr) -> list[PersonPose]`` (zero or one person).
    Call :meth:`start_from_ball` (or :meth:`set_roi`) before the first frame of each shot.

    Raises:
        ModelError: the model file is missing or not the converted landmark model.
    """

    def __init__(self, model_path: str | Path | None = None, session: Any = None) -> None:
        path = Path(model_path) if model_path is not None else DEFAULT_MODEL
        self._session = session if session is not None else open_session(
            path, "pose model", "run 'monoshot models install --pose'")
        if not is_landmark_model(self._session):
            raise ModelError(f"pose model '{path}' is not BlazePose's landmark model as converted by "
                             "'monoshot models install --pose'")
        self.path = path
        self.roi: tuple[float, float, float] | None = None   # centre u, centre v, side (pixels)
        self._seeded = False    # the crop is a guess (from the ball), not yet a tracked person
        self.calls = 0          # landmark model runs (a cost counter: see seconds)
        self.seconds = 0.0      # time spent in landmarks(), crop and model

    def set_roi(self, centre_uv: tuple[float, float], side_px: float) -> None:
        """The square crop (image pixels) for the next frame."""
        self.roi = (float(centre_uv[0]), float(centre_uv[1]), float(side_px))

    def start_from_ball(self, ball_uv: tuple[float, float], radius_px: float) -> None:
        """First crop of a shot from the ball the shooter holds (see the module docstring)."""
        r = radius_px if math.isfinite(radius_px) and radius_px > 0 else 10.0
        self.set_roi((ball_uv[0], ball_uv[1] + BODY_DROP_R * r), BODY_SIDE_R * r)
        self._seeded = True

    def landmarks(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, float]:
        """BlazePose's 33 landmarks in image pixels for the current crop.

        Returns:
            (float64 (33, 3): u, v, visibility in [0, 1]; presence score in [0, 1]).
        """
        t0 = time.perf_counter()
        if self.roi is None:
            h, w = frame_bgr.shape[:2]
            self.set_roi((w / 2.0, h / 2.0), float(max(w, h)))
            self._seeded = True
        cu, cv, side = self.roi  # type: ignore[misc]
        s = side / INPUT_PX
        m = np.array([[s, 0.0, cu - s * INPUT_PX / 2.0], [0.0, s, cv - s * INPUT_PX / 2.0]])
        crop = cv2.warpAffine(frame_bgr, m, (INPUT_PX, INPUT_PX), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        x = cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        raw, presence = self._session.run(["Identity", "Identity_1"], {"input": x})
        lm = np.asarray(raw, dtype=np.float64).reshape(-1, 5)[:33]
        out = np.empty((33, 3))
        out[:, 0] = cu + (lm[:, 0] - INPUT_PX / 2.0) * s
        out[:, 1] = cv + (lm[:, 1] - INPUT_PX / 2.0) * s
        out[:, 2] = _sigmoid(lm[:, 3])
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return out, float(np.asarray(presence).reshape(-1)[0])

    def _follow(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Next crop = the box of the visible landmarks with a margin; returns the box (None: too few)."""
        vis = pts[:, 2] >= MIN_VISIBILITY
        if int(np.sum(vis)) < 4:
            return None
        lo, hi = pts[vis, :2].min(axis=0), pts[vis, :2].max(axis=0)
        self.set_roi(((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0), ROI_MARGIN * float(max(hi - lo)))
        return lo, hi

    def __call__(self, frame_bgr: np.ndarray) -> list[PersonPose]:
        pts, presence = self.landmarks(frame_bgr)
        # A seed crop (from the ball) rarely frames the whole body: the model then still places its
        # landmarks on the person but doubts its presence. Re-crop from those landmarks and run again
        # on the same frame, as MediaPipe's own detector-then-landmarks loop does on its first frame.
        tries = SEED_REFINES if self._seeded else 0
        while presence < MIN_PRESENCE and tries > 0 and self._follow(pts) is not None:
            pts, presence = self.landmarks(frame_bgr)
            tries -= 1
        if presence < MIN_PRESENCE:
            return []
        box = self._follow(pts)
        if box is None:
            return []
        self._seeded = False
        lo, hi = box
        kp = pts[list(COCO_FROM_BLAZEPOSE)]
        return [PersonPose(box=np.array([lo[0], lo[1], hi[0], hi[1]]), score=presence, keypoints=kp)]
