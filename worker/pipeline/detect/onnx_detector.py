"""The ONNX ball detector: Ultralytics YOLOv8 / YOLO11 detection exports on onnxruntime (CPU), with
Ultralytics' letterbox preprocessing (:func:`letterbox`, also used by the pose models).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from worker.pipeline.detect.roi import Roi, clip_roi
from worker.pipeline.errors import ModelError
from worker.pipeline.onnx_session import open_session
from worker.pipeline.types import Detection


def letterbox(image_bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping the aspect ratio and pad with grey 114 (Ultralytics' preprocessing).

    Args:
        image_bgr: uint8 (H, W, 3).
        size: (width, height) of the model input.

    Returns:
        (float32 (1, 3, h, w) RGB 0..1, scale, (pad_x, pad_y)); model px = image px * scale + pad.
    """
    h, w = image_bgr.shape[:2]
    tw, th = size
    scale = min(tw / w, th / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    resized = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    left, top = (tw - nw) // 2, (th - nh) // 2
    canvas = np.full((th, tw, 3), 114, dtype=np.uint8)
    canvas[top : top + nh, left : left + nw] = resized
    blob = cv2.dnn.blobFromImage(canvas, 1.0 / 255.0, swapRB=True)  # (1, 3, th, tw) float32 RGB
    # the scale actually applied per axis differs from ``scale`` by rounding; use the mean
    eff = 0.5 * (nw / w + nh / h)
    return blob, eff, (float(left), float(top))


class OnnxBallDetector:
    """A YOLO detection export on onnxruntime CPU; checks the model's layout when it loads."""

    needs_full_frames = False

    def __init__(self, model_path: str | Path, *, ball_class: int = 32, conf_threshold: float = 0.25,
                 nms_iou: float = 0.45, default_size: int = 640, threads: int | None = None) -> None:
        path = Path(model_path)
        self.session = open_session(path, "ball model", "give the path of a YOLOv8/YOLO11 detection export "
                                    "(.onnx), or leave --ball-model out for the classic detector",
                                    threads=threads)
        inputs, outputs = self.session.get_inputs(), self.session.get_outputs()
        if len(inputs) != 1:
            raise ModelError(f"ball model {path.name} has {len(inputs)} inputs; a YOLO export has one "
                             "('images', [1, 3, H, W])")
        shape = list(inputs[0].shape)
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
            raise ModelError(f"ball model {path.name}: input '{inputs[0].name}' has shape {shape}; "
                             "expected [1, 3, H, W] (an Ultralytics detection export)")
        if "float" not in inputs[0].type:
            raise ModelError(f"ball model {path.name}: input type {inputs[0].type}, expected float32")
        hh = shape[2] if isinstance(shape[2], int) and shape[2] > 0 else default_size
        ww = shape[3] if isinstance(shape[3], int) and shape[3] > 0 else default_size
        self.input_name = inputs[0].name
        self.input_size = (int(ww), int(hh))
        if len(outputs) < 1:
            raise ModelError(f"ball model {path.name} has no outputs")
        out_shape = list(outputs[0].shape)
        self.output_name = outputs[0].name
        if len(out_shape) != 3:
            raise ModelError(f"ball model {path.name}: output '{outputs[0].name}' has shape {out_shape}; "
                             "expected [1, 4 + classes, N] (cx, cy, w, h, class scores)")
        self.ball_class = int(ball_class)
        self.conf_threshold = float(conf_threshold)
        self.nms_iou = float(nms_iou)
        self.model_name = path.name
        if isinstance(out_shape[1], int):
            self._check_channels(out_shape[1], out_shape[2] if isinstance(out_shape[2], int) else None)

    def _check_channels(self, channels: int, n: int | None) -> None:
        if channels < 5 or (n is not None and n < channels):
            raise ModelError(f"ball model {self.model_name}: output has {channels} channels and {n} boxes; "
                             "expected [1, 4 + classes, N] with N boxes last (transposed or not a "
                             "detection export?)")
        nc = channels - 4
        if not 0 <= self.ball_class < nc:
            raise ModelError(f"ball model {self.model_name} has {nc} classes; ball class {self.ball_class} "
                             "does not exist (use --ball-class 0 for a one-class ball model)")

    def detect(self, frame_bgr: np.ndarray, roi: Roi | None = None) -> list[Detection]:
        """Detections of the ball class, best first (boxes to circles: radius = mean half side)."""
        h, w = frame_bgr.shape[:2]
        if roi is not None:
            # never blow a window up beyond the model's input: a ball several times larger than the
            # objects it was trained on is missed. Grow the window to the input size instead (the
            # inference costs the same) so the ball is seen at full resolution.
            tw, th = self.input_size
            cx, cy = 0.5 * (roi[0] + roi[2]), 0.5 * (roi[1] + roi[3])
            gw, gh = max(roi[2] - roi[0], min(tw, w)), max(roi[3] - roi[1], min(th, h))
            rx0 = int(round(min(max(cx - gw / 2, 0), w - gw)))
            ry0 = int(round(min(max(cy - gh / 2, 0), h - gh)))
            roi = (rx0, ry0, rx0 + int(gw), ry0 + int(gh))
        x0, y0, x1, y1 = clip_roi(roi, w, h)
        if x1 - x0 < 4 or y1 - y0 < 4:
            return []
        crop = frame_bgr[y0:y1, x0:x1]
        blob, scale, (px, py) = letterbox(crop, self.input_size)
        out = self.session.run([self.output_name], {self.input_name: blob})[0]
        if out.ndim != 3 or out.shape[0] != 1:
            raise ModelError(f"ball model {self.model_name} returned shape {list(out.shape)}; "
                             "expected [1, 4 + classes, N]")
        self._check_channels(int(out.shape[1]), int(out.shape[2]))
        pred = out[0]  # (4 + nc, N)
        scores = pred[4:]
        cls = np.argmax(scores, axis=0)
        conf = scores[cls, np.arange(scores.shape[1])]
        keep = (conf >= self.conf_threshold) & (cls == self.ball_class)
        if not keep.any():
            return []
        cx, cy, bw, bh = pred[0, keep], pred[1, keep], pred[2, keep], pred[3, keep]
        conf = conf[keep]
        # undo the letterbox (model px -> crop px -> frame px). Box coordinates are continuous (pixel i
        # spans [i, i+1]) while ours put pixel centres on integers (OpenCV): hence the half pixel.
        cx = (cx - px) / scale - 0.5 + x0
        cy = (cy - py) / scale - 0.5 + y0
        bw, bh = bw / scale, bh / scale
        boxes = np.column_stack([cx - bw / 2, cy - bh / 2, bw, bh])
        kept = cv2.dnn.NMSBoxes(boxes.tolist(), conf.astype(float).tolist(), self.conf_threshold, self.nms_iou)
        idx = np.asarray(kept, dtype=int).reshape(-1)
        dets = [Detection(u=float(cx[i]), v=float(cy[i]), radius_px=float(0.25 * (bw[i] + bh[i])),
                          score=float(min(1.0, max(0.0, conf[i])))) for i in idx]
        dets.sort(key=lambda d: -d.score)
        return dets
