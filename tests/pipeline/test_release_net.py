"""ReleaseRelationNet inference: patches, the score-step rule, model loading, refinement on a render."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.onnx_build import build_wrong_input, build_wrong_layout
from worker.pipeline.errors import ModelError
from worker.pipeline.release import change_point as release
from worker.pipeline.release import net as rn
from worker.pipeline.types import Flight, Observation, Release, WristTrack

# ------------------------------------------------------------------ score-step rule

@pytest.mark.parametrize("scores, frames, expected", [
    ([0.0, 0.05, 0.1, 0.9, 0.95, 1.0], range(10, 16), 13),
    ([0.1, 0.3, 0.55, 0.8, 0.9], range(0, 5), 2),          # a ramp: the steepest step wins (0.25 at 2)
    ([0.0, 0.1, 0.0, 0.2, 0.9], range(0, 5), 4),
], ids=["sharp", "ramp", "noisy-late"])
def test_score_step_picks_the_largest_positive_step(scores, frames, expected) -> None:
    res = rn.score_step(list(frames), scores)
    assert res.frame == expected
    d = np.diff(scores)
    assert res.step == pytest.approx(float(d.max()))


def test_score_step_ignores_steps_across_gaps_and_reports_none_without_a_rise() -> None:
    # the jump 0.1 -> 0.9 is across a missing frame (12): not a step between consecutive pairs
    res = rn.score_step([10, 11, 13, 14], [0.05, 0.08, 0.9, 0.97])
    assert res.frame == 14 and res.step == pytest.approx(0.07)
    assert not res.sure
    flat = rn.score_step([1, 2, 3, 4], [0.9, 0.8, 0.7, 0.6])
    assert flat.frame is None and flat.step == 0.0 and not flat.sure


def test_score_step_is_sure_only_for_a_clean_low_to_high_step() -> None:
    assert rn.score_step(range(6), [0.0, 0.02, 0.05, 0.95, 0.97, 0.99]).sure
    # a big step but high scores before it: the net is unsure where the release is
    assert not rn.score_step(range(6), [0.7, 0.8, 0.1, 0.95, 0.97, 0.99]).sure
    # no clear step: the score ramps up
    assert not rn.score_step(range(7), [0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9]).sure   # a slow ramp
    with pytest.raises(ValueError):
        rn.score_step([1, 2], [0.1])


# ------------------------------------------------------------------ patches

def test_crop_patch_is_centred_and_scaled() -> None:
    img = np.zeros((200, 300, 3), np.uint8)
    img[120:124, 200:204] = 255        # a 4x4 white square centred at (201.5, 121.5)
    p = rn.crop_patch(img, (201.5, 121.5), side_px=48.0)
    assert p.shape == (rn.PATCH_PX, rn.PATCH_PX, 3) and p.dtype == np.uint8
    ys, xs = np.nonzero(p[:, :, 0] > 60)
    # 4 source px at 2x magnification: an 8-px square in the middle of the 96-px patch
    assert abs(xs.mean() - 47.5) < 0.6 and abs(ys.mean() - 47.5) < 0.6
    assert 6 <= xs.max() - xs.min() + 1 <= 10
    # a point off the image is fine (borders replicate)
    edge = rn.crop_patch(img, (-10.0, -10.0), side_px=20.0)
    assert edge.shape == (rn.PATCH_PX, rn.PATCH_PX, 3)


def test_window_follows_the_ball_size_with_a_floor() -> None:
    assert rn.window_px(10.0) == pytest.approx(10.0 * rn.PATCH_SCALE)
    assert rn.window_px(1.0) == rn.MIN_WINDOW_PX
    assert rn.window_px(float("nan")) == rn.MIN_WINDOW_PX


def test_pair_patches_and_network_input_shapes() -> None:
    rng = np.random.default_rng(0)
    f0 = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    f1 = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    p = rn.pair_patches(f1, f0, (40.0, 50.0), (80.0, 60.0), 8.0)
    assert p.shape == (4, 96, 96, 3)
    # hand_t comes from frame t, hand_t-1 from frame t-1, around the same point
    assert np.array_equal(p[0], rn.crop_patch(f1, (40.0, 50.0), rn.window_px(8.0)))
    assert np.array_equal(p[1], rn.crop_patch(f0, (40.0, 50.0), rn.window_px(8.0)))
    assert np.array_equal(p[3], rn.crop_patch(f0, (80.0, 60.0), rn.window_px(8.0)))
    x = rn.to_input(np.stack([p, p]))
    assert x.shape == (2, 12, 96, 96) and x.dtype == np.float32
    # each patch normalised on its own: mean 0 per 3-channel block
    assert np.allclose(x[0].reshape(4, 3, -1).mean(axis=(1, 2)), 0.0, atol=1e-4)
    # a brighter picture gives (almost) the same input: lighting invariance
    bright = np.clip(p.astype(np.int32) // 2 + 60, 0, 255).astype(np.uint8)
    xb = rn.to_input(bright[None])
    assert np.corrcoef(xb.ravel(), x[0].ravel())[0, 1] > 0.99
    with pytest.raises(ValueError):
        rn.to_input(p)


# ------------------------------------------------------------------ model loading

def test_missing_model_is_a_clear_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found.*train-release"):
        rn.ReleaseNet(tmp_path / "absent.onnx")


def test_wrong_files_are_refused(tmp_path: Path) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelError, match="not a loadable ONNX"):
        rn.ReleaseNet(junk)
    with pytest.raises(ModelError, match="expected one input 'pairs'"):
        rn.ReleaseNet(build_wrong_input(tmp_path / "flat.onnx"))
    with pytest.raises(ModelError, match="expected one input 'pairs'"):
        rn.ReleaseNet(build_wrong_layout(tmp_path / "det.onnx", nc=1, input_size=(64, 64), n=4))


def test_shipped_model_is_small_and_scores_in_unit_interval() -> None:
    assert rn.DEFAULT_MODEL.is_file(), "worker/models/release_net.onnx must be shipped"
    assert rn.DEFAULT_MODEL.stat().st_size < 5 * 1024 * 1024
    net = rn.load_release_net()
    assert rn.load_release_net() is net      # cached session
    rng = np.random.default_rng(1)
    x = rn.to_input(rng.integers(0, 255, (5, 4, 96, 96, 3), dtype=np.uint8))
    s = net.scores(x)
    assert s.shape == (5,) and np.all((s >= 0) & (s <= 1))
    assert net.scores(x[:0]).shape == (0,)


def test_refine_release_without_model_raises_and_without_wrist_keeps_candidate(tmp_path: Path) -> None:
    obs = tuple(Observation(frame=i, time_s=i / 60, u=100.0 + i, v=100.0, radius_px=8.0) for i in range(30))
    flight = Flight(obs)
    cand = Release(frame=10, time_s=10 / 60, confidence=0.3, method="kinematic:fading", first_flight_index=10)
    with pytest.raises(ModelError):
        rn.refine_release(flight, cand, None, lambda i: np.zeros((10, 10, 3), np.uint8), tmp_path / "x.onnx")
    assert rn.refine_release(flight, cand, None, lambda i: np.zeros((10, 10, 3), np.uint8)) is cand


# ------------------------------------------------------------------ on a rendered fading shot

def _render_case(push: str):
    """A small lab scene: frames around the release, the true wrist, a flight of true ball centres."""
    from worker.synth.clip import SceneRender, load_scene, release_frame
    from worker.train.dataset import random_scene, wrist_and_ball_px

    rng = np.random.default_rng(7)
    scene = random_scene(rng, 3, size=(640, 360))
    for s in scene["shots"]:
        s["push"] = push
    scene["shots"] = scene["shots"][:1]
    scene["duration_s"] = 1.6
    scene["background"] = "lab"
    sr = SceneRender(load_scene(scene))
    path = sr.paths[0]
    r_true = release_frame(path.release_time_s, sr.fps)
    fps = float(sr.fps)
    frames = np.arange(r_true - 25, min(sr.n_frames, r_true + 40))
    times = np.array([sr.frame_time(int(i)) for i in frames])
    wrist, ball, radius = wrist_and_ball_px(sr, times)
    noise = np.random.default_rng(3).normal(0, 0.3, ball.shape)
    obs = tuple(Observation(frame=int(f), time_s=float(t), u=float(b[0] + n[0]), v=float(b[1] + n[1]),
                            radius_px=float(r))
                for f, t, b, n, r in zip(frames, times, ball, noise, radius, strict=True))
    wt = WristTrack(frames=frames, uv=wrist, conf=np.ones(len(frames)))
    cache: dict[int, np.ndarray] = {}

    def read_frame(i: int) -> np.ndarray:
        if i not in cache:
            cache[i] = sr.frame(i).copy()
        return cache[i]

    return Flight(obs), wt, read_frame, r_true, fps


@pytest.mark.slow
def test_refine_release_on_a_rendered_fading_push_is_near_the_truth() -> None:
    flight, wrist, read_frame, r_true, fps = _render_case("fade")
    cand = release.find_release(flight, fps, wrist=wrist)
    frames, scores = rn.window_scores(flight, wrist, read_frame, rn.load_release_net(), cand.frame)
    assert frames.size == rn.WINDOW_BEFORE + rn.WINDOW_AFTER + 1
    # this render's fading push fools the ball alone by 3 frames; the net finds the release
    kin = release.find_release(flight, fps)
    assert "fading" in kin.method
    refined = rn.refine_release(flight, cand, wrist, read_frame, fps=fps, kinematic=kin)
    assert abs(refined.frame - r_true) <= max(1, abs(kin.frame - r_true)), (kin, cand, refined, r_true)
    assert abs(refined.frame - r_true) <= 1
    assert refined.method.endswith("+net")
    assert rn.hybrid_release(flight, fps, wrist, read_frame).frame == refined.frame
    if refined.method.endswith("+net"):
        # the refined time lies in the interval before the refined frame
        assert (refined.frame - 1) / fps - 1e-9 <= refined.time_s <= refined.frame / fps + 1e-9
        assert math.isfinite(getattr(refined, "time_sigma_s", 0.0))


def _constant_score_model(path: Path, value: float) -> Path:
    """A model with the ReleaseRelationNet layout whose score is ``value`` whatever the input."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inp = helper.make_tensor_value_info("pairs", TensorProto.FLOAT, ["N", 12, 96, 96])
    out = helper.make_tensor_value_info("score", TensorProto.FLOAT, ["N", 1])
    inits = [numpy_helper.from_array(np.array([1, 2, 3], np.int64), "axes"),
             numpy_helper.from_array(np.array([[0.0]], np.float32), "zero"),
             numpy_helper.from_array(np.array([[value]], np.float32), "v")]
    nodes = [helper.make_node("ReduceMean", ["pairs", "axes"], ["m"], keepdims=1),   # (N, 1)
             helper.make_node("Mul", ["m", "zero"], ["z"]),
             helper.make_node("Add", ["z", "v"], ["score"])]
    model = helper.make_model(helper.make_graph(nodes, "const", [inp], [out], initializer=inits),
                              opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def test_hybrid_rule_sharp_kinematic_stands_and_unsure_net_falls_back(tmp_path: Path) -> None:
    model = _constant_score_model(tmp_path / "flat.onnx", 0.5)   # never a step: always unsure
    obs = tuple(Observation(frame=i, time_s=i / 60, u=100.0 + i, v=100.0, radius_px=8.0) for i in range(40))
    flight = Flight(obs)
    wrist = WristTrack(frames=np.arange(40), uv=np.column_stack([np.arange(40) + 95.0, np.full(40, 108.0)]),
                       conf=np.ones(40))
    frame = np.zeros((200, 200, 3), np.uint8)
    sharp = Release(frame=20, time_s=20 / 60, confidence=0.9, method="kinematic", first_flight_index=20)
    fading = Release(frame=20, time_s=20 / 60, confidence=0.3, method="kinematic:fading", first_flight_index=20)
    wristy = Release(frame=16, time_s=16 / 60, confidence=0.9, method="kinematic+wrist", first_flight_index=16)
    read = lambda i: frame  # noqa: E731
    assert rn.refine_release(flight, wristy, wrist, read, model, kinematic=sharp) is sharp
    # a "sharp-looking" wrist-bounded change point is not trusted on its own: the net decides, and
    # when it is unsure the ball-only release stands (or the candidate, if asked)
    assert rn.refine_release(flight, wristy, wrist, read, model, kinematic=fading) is fading
    assert rn.refine_release(flight, wristy, wrist, read, model, kinematic=fading, fallback="candidate") is wristy
    assert rn.refine_release(flight, fading, wrist, read, model) is fading
