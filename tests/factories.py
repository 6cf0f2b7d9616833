"""Builders for test data: tiny videos made with ffmpeg at test time, solvable calibrations, rows.

No binaries are committed: every clip is rendered on demand (64x64, ~1 s) and cached per session by
the fixtures that call these.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from worker.synth.clip import FFMPEG

FFPROBE = shutil.which("ffprobe") or "/usr/bin/ffprobe"


def make_video(path: Path, *, seconds: float = 1.0, size: tuple[int, int] = (64, 64), fps: str | int = 30,
               source: str = "testsrc", codec: str = "libx264", extra: tuple[str, ...] = ()) -> Path:
    """Render a small test clip with ffmpeg.

    Args:
        path: output file (its extension picks the container: .mp4, .mov, .mkv, .webm, .avi).
        seconds: duration in seconds.
        size: (width, height) pixels.
        fps: frame rate (``"120000/1001"`` works).
        source: an ffmpeg lavfi source: ``testsrc`` (moving pattern), ``color=c=black``, ...
        codec: video encoder.
        extra: extra output arguments.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    w, h = size
    src = f"{source}=size={w}x{h}:rate={fps}" if "=" not in source else f"{source}:size={w}x{h}:rate={fps}"
    cmd = [FFMPEG, "-v", "error", "-y", "-f", "lavfi", "-i", src, "-t", str(seconds),
           "-c:v", codec, "-pix_fmt", "yuv420p"]
    if codec == "libx264":
        cmd += ["-preset", "ultrafast", "-g", "10"]
    if path.suffix in (".mp4", ".mov"):
        cmd += ["-movflags", "+faststart"]
    cmd += [*extra, str(path)]
    subprocess.run(cmd, check=True, timeout=120, capture_output=True)
    return path


def make_mp4(path: Path, **kwargs: Any) -> Path:
    """A 64x64, 1 s, 30 fps H.264 MP4 of ffmpeg's ``testsrc`` (override with ``make_video`` kwargs)."""
    return make_video(path, **kwargs)


def frame_count_of(path: Path) -> int:
    """Frames in a clip, counted by decoding with OpenCV (for assertions; tests only)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.read()[0]:
            n += 1
    finally:
        cap.release()
    return n


# Points on a basketball half court (metres; world frame right-handed, Y up; floor is Y=0) plus two
# off the floor (the rim and the backboard's top corner) so the solve is well conditioned.
COURT_POINTS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("lane corner near left", (-2.45, 0.0, 0.0)),
    ("lane corner near right", (2.45, 0.0, 0.0)),
    ("lane corner far left", (-2.45, 0.0, -5.8)),
    ("lane corner far right", (2.45, 0.0, -5.8)),
    ("free-throw centre", (0.0, 0.0, -5.8)),
    ("baseline centre", (0.0, 0.0, 0.0)),
    ("rim centre", (0.0, 3.05, -1.575)),
    ("backboard top left", (-0.9, 3.95, -1.2)),
)


def make_calibration_doc(*, image_size: tuple[int, int] = (1920, 1080), noise_px: float = 0.0,
                         rng: np.random.Generator | None = None, n_points: int | None = None) -> dict[str, Any]:
    """A solvable engine calibration JSON: court points projected through a known camera.

    Args:
        image_size: (width, height) pixels.
        noise_px: Gaussian noise (pixels, 1 sigma) added to the clicks; needs ``rng``.
        rng: random generator for the noise.
        n_points: use only the first n court points (fewer than 4 makes the solve fail).

    Returns:
        ``{"image_size", "intrinsics", "points"}`` as the engine expects.
    """
    import cv2

    w, h = image_size
    f = 0.9 * w
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    # Camera 8 m out on the +Z side, 2.5 m high, looking at the lane (OpenCV camera frame).
    cam = np.array([1.0, 2.5, 8.0])
    target = np.array([0.0, 1.0, -2.5])
    fwd = target - cam
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    t = -R @ cam
    pts = COURT_POINTS[: n_points or len(COURT_POINTS)]
    world = np.array([p for _, p in pts], dtype=np.float64)
    uv, _ = cv2.projectPoints(world, cv2.Rodrigues(R)[0], t, K, np.zeros(5))
    uv = uv.reshape(-1, 2)
    if noise_px:
        assert rng is not None, "noise needs an rng"
        uv = uv + rng.normal(0.0, noise_px, uv.shape)
    return {
        "image_size": [w, h],
        "intrinsics": {"model": "pinhole", "fx": f, "fy": f, "cx": (w - 1) / 2, "cy": (h - 1) / 2,
                       "dist": [0.0, 0.0, 0.0, 0.0, 0.0]},
        "points": [{"name": name, "world": list(p), "image": [float(u), float(v)]}
                   for (name, p), (u, v) in zip(pts, uv, strict=True)],
    }


def calibration_body(name: str = "camera A", *, video_id: str | None = None, **kwargs: Any) -> dict[str, Any]:
    """A POST /api/calibrations body."""
    body = make_calibration_doc(**kwargs)
    body["name"] = name
    if video_id is not None:
        body["video_id"] = video_id
    return body


def insert_video_row(session_factory: Any, *, sha256: str | None = None, **fields: Any) -> str:
    """Insert a videos row directly (no file; for API tests that never read the bytes). Returns its id."""
    import uuid

    from app.models import Video, new_id

    vid = new_id()
    row: dict[str, Any] = dict(
        id=vid, sha256=sha256 or uuid.uuid4().hex * 2, original_name="clip.mp4", stored_name=f"{vid}.mp4",
        size_bytes=1000, fps=30.0, fps_num=30, fps_den=1, frame_count=30, width=64, height=64,
        duration_s=1.0, codec="h264", notes="",
    )
    row.update(fields)
    with session_factory() as session, session.begin():
        session.add(Video(**row))
    return vid


def insert_calibration_row(session_factory: Any, *, data: Mapping[str, Any] | None = None,
                           video_id: str | None = None, name: str = "camera A") -> str:
    """Insert a calibrations row directly (not solved; for job/batch tests). Returns its id."""
    from app.models import Calibration, new_id

    cid = new_id()
    with session_factory() as session, session.begin():
        session.add(Calibration(
            id=cid, lineage_id=cid, version=1, name=name, video_id=video_id,
            data=dict(data or make_calibration_doc()), reprojection_error_px=0.0,
            camera_position=[1.0, 2.5, 8.0], point_errors=[], warnings=[],
        ))
    return cid


def multipart_body(content: bytes, *, filename: str = "clip.mp4", content_type: str = "video/mp4",
                   boundary: str = "monoshotboundary7MA4YWxk") -> tuple[bytes, str]:
    """A multipart/form-data body with one ``file`` part; returns (body, Content-Type header)."""
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"{filename}\"\r\n"
            f"Content-Type: {content_type}\r\n\r\n").encode("utf-8", "surrogateescape")
    tail = f"\r\n--{boundary}--\r\n".encode()
    return head + content + tail, f"multipart/form-data; boundary={boundary}"
