"""Test media made with ffmpeg at test time (no binaries in the repository).

Every frame of a ``counter`` clip carries its own index twice: drawn as digits (for a human looking
at a failing frame) and as a 12-bit barcode of black and white blocks along the top edge, large
enough to survive H.264/HEVC compression, which ``read_counter`` decodes. Frame-accuracy tests compare
the index a decoder returns with the index written into the picture.
"""

from __future__ import annotations

import subprocess
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from tests.factories import FFMPEG, FFPROBE

BITS = 12


def has_encoder(name: str) -> bool:
    """True when this ffmpeg build has the encoder ``name`` (libx265, mpeg4, ...)."""
    out = subprocess.run([FFMPEG, "-hide_banner", "-encoders"], capture_output=True, text=True, check=True)
    return any(line.split()[1:2] == [name] for line in out.stdout.splitlines() if line.strip())


def _run(args: list[str], stdin: bytes | None = None) -> None:
    proc = subprocess.run(args, input=stdin, capture_output=True, timeout=120)
    if proc.returncode != 0:
        raise RuntimeError(f"ffmpeg failed ({proc.returncode}): {' '.join(args)}\n"
                           f"{proc.stderr.decode(errors='replace')[-2000:]}")


def counter_frame(index: int, width: int, height: int) -> np.ndarray:
    """BGR uint8 (H, W, 3): grey background, the index as a barcode on top and as digits."""
    img = np.full((height, width, 3), 96, np.uint8)
    block = width // BITS
    bar_h = max(12, height // 6)
    for b in range(BITS):
        on = (index >> (BITS - 1 - b)) & 1
        img[:bar_h, b * block:(b + 1) * block] = 255 if on else 0
    # A moving square makes consecutive frames differ beyond the code, as in real footage.
    x = (index * 7) % max(1, width - 20)
    img[height - 30:height - 10, x:x + 20] = (0, 128, 255)
    cv2.putText(img, str(index), (10, bar_h + 40), cv2.FONT_HERSHEY_SIMPLEX, 1.2, (255, 255, 255), 2)
    return img


def read_counter(frame: np.ndarray) -> int:
    """The index written by ``counter_frame`` into a decoded frame (any size, BGR)."""
    h, w = frame.shape[:2]
    block = w // BITS
    bar_h = max(12, h // 6)
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    value = 0
    for b in range(BITS):
        patch = grey[bar_h // 4: 3 * bar_h // 4, b * block + block // 4: (b + 1) * block - block // 4]
        value = (value << 1) | int(patch.mean() > 128)
    return value


def make_counter_clip(path: Path, n_frames: int, fps: Fraction | str = Fraction(120000, 1001), *,
                      size: tuple[int, int] = (320, 192), codec: str = "libx264", gop: int = 12,
                      extra: list[str] | None = None, bframes: bool = True) -> Path:
    """Encode ``n_frames`` counter frames at exactly ``fps`` (a rational) with ffmpeg.

    Args:
        path: output file; its extension picks the container (.mp4, .mkv, .avi, .mov).
        fps: exact rate, e.g. Fraction(120000, 1001) or "240".
        size: (width, height).
        codec: ffmpeg encoder.
        gop: keyframe interval, small so seeking has to land between keyframes.
        extra: more output options (``-movflags +faststart`` ...).
        bframes: allow B-frames (reordering makes seeking harder, which is the point).
    """
    w, h = size
    rate = f"{Fraction(fps).numerator}/{Fraction(fps).denominator}"
    raw = b"".join(counter_frame(i, w, h).tobytes() for i in range(n_frames))
    args = [FFMPEG, "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{w}x{h}",
            "-framerate", rate, "-i", "-", "-r", rate, "-c:v", codec, "-g", str(gop)]
    if codec in ("libx264", "libx265"):
        args += ["-pix_fmt", "yuv420p", "-preset", "ultrafast" if codec == "libx264" else "fast",
                 "-crf", "18"]
        if codec == "libx264" and bframes:
            # ultrafast disables B-frames; ask for them explicitly.
            args += ["-x264-params", "bframes=2:b-adapt=0"]
        if codec == "libx265":
            args += ["-x265-params", "log-level=error"]
    elif codec == "mpeg4":
        args += ["-q:v", "3"]
    elif codec == "mjpeg":
        args += ["-q:v", "3", "-pix_fmt", "yuvj420p"]
    args += list(extra or []) + [str(path)]
    _run(args, stdin=raw)
    return path


def make_testsrc(path: Path, duration_s: float, rate: str, size: str = "320x180",
                 extra: list[str] | None = None) -> Path:
    """ffmpeg's testsrc2 pattern at the exact output rate ``rate`` (e.g. "120000/1001")."""
    _run([FFMPEG, "-v", "error", "-y", "-f", "lavfi", "-i", f"testsrc2=s={size}:d={duration_s}",
          "-r", rate, "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p",
          *(extra or []), str(path)])
    return path


def make_color_clip(path: Path, size: str, rate: str, duration_s: float, codec: str = "libx264") -> Path:
    """A flat clip (cheap to encode even when long or large)."""
    args = [FFMPEG, "-v", "error", "-y", "-f", "lavfi", "-i", f"color=c=gray:s={size}:r={rate}:d={duration_s}",
            "-c:v", codec]
    if codec == "libx264":
        args += ["-preset", "ultrafast", "-pix_fmt", "yuv420p"]
    _run(args + [str(path)])
    return path


def remux(src: Path, dst: Path, options: list[str]) -> Path:
    """Copy the streams of ``src`` into ``dst`` with extra options (rotation metadata, faststart)."""
    _run([FFMPEG, "-v", "error", "-y", "-i", str(src), "-c", "copy", *options, str(dst)])
    return dst


def set_rotation(src: Path, dst: Path, degrees: int) -> Path:
    """Rotation metadata (display matrix) without re-encoding."""
    # ffmpeg 6+ has -display_rotation (an input option); 5.x writes the display matrix from the
    # legacy "rotate" stream tag. Try the modern way first.
    try:
        _run([FFMPEG, "-v", "error", "-y", "-display_rotation", str(degrees), "-i", str(src), "-c", "copy",
              str(dst)])
    except RuntimeError:
        remux(src, dst, ["-metadata:s:v", f"rotate={degrees}"])
    return dst


def make_vfr_clip(path: Path, n_frames: int, size: tuple[int, int] = (320, 192)) -> tuple[Path, np.ndarray]:
    """A variable-rate clip: frame k shown at (k + floor(k / 3)) / 60 s (steps of 1, 1, 2 sixtieths).

    Returns:
        (path, times_s float64 (n_frames,)) the presentation time of every frame.
    """
    make_timed_clip(path, n_frames, "setpts='(N+floor(N/3))/(60*TB)'", size=size)
    k = np.arange(n_frames)
    return path, (k + k // 3) / 60.0


def make_timed_clip(path: Path, n_frames: int, vf: str, *, size: tuple[int, int] = (320, 192),
                    timescale: int = 600, extra: list[str] | None = None) -> Path:
    """Counter frames fed at 60 fps with presentation times set by the filter ``vf`` (a ``setpts``
    expression) and kept as they are (``-fps_mode passthrough``): the phone and variable-rate traps.

    Args:
        vf: the ffmpeg video filter that sets the timestamps.
        timescale: the mp4 track's timescale (ticks per second).
        extra: more output options before the encoder's (``-enc_time_base`` ...).
    """
    w, h = size
    raw = b"".join(counter_frame(i, w, h).tobytes() for i in range(n_frames))
    _run([FFMPEG, "-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{w}x{h}",
          "-framerate", "60", "-i", "-", "-vf", vf, "-fps_mode", "passthrough", *(extra or []),
          "-c:v", "libx264", "-preset", "ultrafast", "-pix_fmt", "yuv420p", "-video_track_timescale", str(timescale),
          str(path)], stdin=raw)
    return path


def truncate(src: Path, dst: Path, fraction: float) -> Path:
    """The first ``fraction`` of the bytes of ``src`` (a download or copy cut short)."""
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def ffprobe_frame_count(path: Path) -> int:
    """Frames ffprobe counts by decoding (ground truth for the decoded count)."""
    out = subprocess.run([FFPROBE, "-v", "error", "-count_frames", "-select_streams", "v:0",
                          "-show_entries", "stream=nb_read_frames", "-of", "csv=p=0", str(path)],
                         capture_output=True, text=True, timeout=120)
    return int(out.stdout.strip().splitlines()[0])
