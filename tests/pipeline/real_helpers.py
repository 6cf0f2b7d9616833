"""The real phone clips (``../shared/real``, never committed) and what a person judged on them.

Shared by tests/pipeline/test_real_clips.py (the engine with default options) and
tests/pipeline/test_real_pose.py (the same with the BlazePose backend): one place for where the clips
and our calibrations are, the judged release frames, the skip without the clips, and the engine's
result per clip and pose backend, computed once per test session.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "real"
CALIB = ROOT / "bench" / "real_calibrations"
INDOOR = "freethrow-indoor-side-1080p60.mp4"
OUTDOOR = "freethrow-outdoor-side-480p30.mp4"
CLIPS = [INDOOR, OUTDOOR]
#: first free-flight frame judged on the frames (fingertips on the ball in the frame before, clear of
#: it in this one), and the tolerance: 2 frames at 60 fps, 1 at 30 fps (33 ms, what a change-point
#: release should meet, docs/physics.md, P13)
RELEASE_BY_EYE = {INDOOR: (4, 2), OUTDOOR: (97, 1)}

SKIP_WITHOUT_CLIPS = pytest.mark.skipif(
    not REAL.is_dir(), reason=f"real clips not available: {REAL} does not exist "
    "(they are never committed; see docs/real-footage.md)")

_cache: dict[tuple[str, str | None], dict[str, Any]] = {}


def result(name: str, pose_model: str | None = None) -> dict[str, Any]:
    """The ``monoshot.result/1`` document of ``monoshot analyze`` on one clip with our calibration
    (default options, plus ``--pose-model`` when given)."""
    clip = REAL / name
    if not clip.is_file():
        pytest.skip(f"real clip {clip} is missing")
    key = (name, pose_model)
    if key not in _cache:
        from worker.pipeline.analyze import analyze_video
        from worker.pipeline.types import PipelineConfig

        _cache[key] = analyze_video(clip, str(CALIB / (Path(name).stem + ".json")),
                                    PipelineConfig(pose_model=pose_model))
    return _cache[key]


def the_shot(doc: dict[str, Any], name: str) -> dict[str, Any]:
    """The clip's one shot (each real clip holds exactly one free throw)."""
    assert len(doc["shots"]) == 1, (f"{name}: expected exactly one shot, the engine found "
                                    f"{len(doc['shots'])}; warnings: {doc['warnings']}")
    return doc["shots"][0]
