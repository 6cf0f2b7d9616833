"""BlazePose backend: model checks, crop geometry and ROI tracking, COCO mapping (with a stand-in model
of the converted model's layout: the real one is fetched by ``monoshot models install --pose``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from worker.pipeline.body import blazepose as bp
from worker.pipeline.errors import ModelError


def _constant_landmarks_model(path: Path, crop_xy: np.ndarray, presence: float = 0.9) -> Path:
    """ONNX with BlazePose's converted layout whose landmarks sit at fixed crop pixels (33, 2)."""
    lm = np.zeros((39, 5), np.float32)
    lm[:33, :2] = crop_xy
    lm[:, 3] = 5.0   # visibility logit -> 0.993
    inp = helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, 256, 256])
    outs = [helper.make_tensor_value_info("Identity", TensorProto.FLOAT, [1, 195]),
            helper.make_tensor_value_info("Identity_1", TensorProto.FLOAT, [1, 1])]
    inits = [numpy_helper.from_array(lm.reshape(1, 195), "lm"),
             numpy_helper.from_array(np.array([[presence]], np.float32), "pres"),
             numpy_helper.from_array(np.array([1, 2, 3], np.int64), "axes")]
    # the image enters the graph (zero-weighted) so the session really runs on it
    nodes = [helper.make_node("ReduceMean", ["input", "axes"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["z"]),
             helper.make_node("Add", ["lm", "z"], ["Identity"]),
             helper.make_node("Add", ["pres", "z"], ["Identity_1"])]
    inits.append(numpy_helper.from_array(np.zeros((1, 1), np.float32), "zero"))
    g = helper.make_graph(nodes, "fake_blazepose", [inp], outs, initializer=inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def test_missing_or_wrong_model_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="models install --pose"):
        bp.BlazePoseEstimator(tmp_path / "none.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"xx")
    with pytest.raises(ModelError, match="not a loadable"):
        bp.BlazePoseEstimator(bad)


def test_coco_mapping_takes_wrists_elbows_shoulders() -> None:
    m = bp.COCO_FROM_BLAZEPOSE
    assert len(m) == 17
    assert (m[5], m[6], m[7], m[8], m[9], m[10]) == (11, 12, 13, 14, 15, 16)


def test_crop_maps_back_to_image_pixels_and_roi_follows_the_person(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    crop_xy = np.column_stack([rng.uniform(96, 160, 33), rng.uniform(60, 200, 33)])
    est = bp.BlazePoseEstimator(_constant_landmarks_model(tmp_path / "m.onnx", crop_xy))
    frame = np.zeros((360, 640, 3), np.uint8)
    est.start_from_ball((300.0, 100.0), 10.0)
    cu, cv, side = est.roi
    assert side == pytest.approx(bp.BODY_SIDE_R * 10.0) and cv == pytest.approx(100.0 + bp.BODY_DROP_R * 10.0)
    (person,) = est(frame)
    s = side / 256
    expect_u = cu + (crop_xy[:, 0] - 128) * s
    expect_v = cv + (crop_xy[:, 1] - 128) * s
    kp = person.keypoints
    assert kp.shape == (17, 3)
    assert np.allclose(kp[10, :2], [expect_u[16], expect_v[16]], atol=1e-3)   # right wrist
    assert np.allclose(kp[5, :2], [expect_u[11], expect_v[11]], atol=1e-3)    # left shoulder
    assert np.all(kp[:, 2] > 0.99)
    # next crop: the landmarks' box with a margin
    lo = np.array([expect_u.min(), expect_v.min()])
    hi = np.array([expect_u.max(), expect_v.max()])
    cu2, cv2_, side2 = est.roi
    assert (cu2, cv2_) == pytest.approx(tuple((lo + hi) / 2), abs=1e-2)
    assert side2 == pytest.approx(bp.ROI_MARGIN * float(max(hi - lo)), abs=1e-2)


def test_no_person_when_presence_is_low(tmp_path: Path) -> None:
    crop_xy = np.full((33, 2), 128.0)
    est = bp.BlazePoseEstimator(_constant_landmarks_model(tmp_path / "m.onnx", crop_xy, presence=0.1))
    est.start_from_ball((100.0, 100.0), 8.0)
    assert est(np.zeros((200, 200, 3), np.uint8)) == []
