"""Video probing and streaming decode (OpenCV's FFmpeg backend; no ffprobe at run time).

Time base (docs/coordinates.md): ``time_s = frame_index / fps``, frame 0 being the first decoded frame,
for every constant-rate file. ``fps`` is exact (a Fraction): for MP4/MOV it is read from the
container's sample table (``timescale / sample delta``, so 119.88 is 120000/1001 exactly); otherwise
OpenCV's float is turned into the nearest simple rational and snapped to the common NTSC rates
``k * 1000 / 1001``. The first ~30 decoded frame timestamps are then checked: when their median
spacing disagrees with that rate (phone clips whose AVERAGE rate, e.g. 64200/1067, is not the real
frame spacing of 1/60 s) the spacing wins. When the spacing itself is irregular (a variable-rate file)
``iter_frames`` yields the decoded timestamps instead, measured from the first frame's. An irregular
FIRST step only (also seen in phone clips) does not make a file variable-rate.

Decode errors are never taken for the end of the file: a file that stops decoding before the frame
count its container announced raises ``VideoTruncated``; one that decodes nothing, ``VideoError``.
"""

from __future__ import annotations

import collections
import functools
import logging
import math
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from worker.pipeline.errors import VideoError, VideoLimitsExceeded, VideoTruncated
from worker.pipeline.types import VideoInfo

log = logging.getLogger(__name__)

DEFAULT_MAX_SIDE_PX = 4096
DEFAULT_MAX_DURATION_S = 30 * 60.0
DEFAULT_MIN_FPS = 1.0  # exclusive
DEFAULT_MAX_FPS = 1000.0  # inclusive
# Frames whose timestamps are sampled by probe (enough for a robust median, cheap to decode).
TIMESTAMP_PROBE_FRAMES = 30
# Frames fewer than announced that still count as complete. Containers without a stored frame count
# (MKV, some AVI) make OpenCV estimate it as round(duration * fps); the duration includes the last
# frame's display time or not depending on the muxer, and rounding adds up to half a frame, so the
# estimate can be one or two frames high for a complete file. A truncated upload loses far more.
FRAME_COUNT_TOLERANCE = 2
# Relative disagreement between the container's rate and the timestamps' spacing that makes the
# spacing win (0.5 %: NTSC vs integer rates differ by 0.1 %, phone averages by 0.3 % and more).
_RATE_DISAGREE = 5e-3
_MAX_MOOV_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class _Timing:
    """How frame times are derived for one file."""

    variable: bool  # True: time_s comes from decoded timestamps
    first_pts_ms: float  # timestamp of frame 0
    # OpenCV numbers frames by its own (average) rate; seeking by frame number is exact only when
    # that rate is the true spacing of a constant-rate file.
    seek_exact: bool


@dataclass(frozen=True)
class _Mp4Track:
    width: int
    height: int
    timescale: int
    duration: int
    n_samples: int  # samples the player shows: those inside the edit list when there is one
    dominant_delta: int
    single_delta: bool
    codec: str
    # Sample-weighted mean delta of the deltas within 5 % of the dominant one (jittery phone clocks
    # write 1499/1500/1501 at 90 kHz: the mean, not the most frequent value, is the rate).
    mean_delta: float = 0.0

    def rate(self) -> Fraction | None:
        """The exact frame rate the sample table stands for (None when it has none)."""
        if self.dominant_delta <= 0 or self.timescale <= 0:
            return None
        exact = Fraction(self.timescale, self.dominant_delta)
        if self.single_delta or self.mean_delta <= 0:
            return exact
        measured = self.timescale / self.mean_delta
        snapped = snap_rate(measured, rel_tol=1e-3)
        return snapped if abs(float(snapped) - measured) <= 1e-3 * measured else exact


# --------------------------------------------------------------------------------------------------
# MP4/MOV header (exact rates and sizes without decoding)


def _boxes(data: bytes, start: int, end: int) -> Iterator[tuple[bytes, int, int]]:
    pos = start
    while pos + 8 <= end:
        size, typ = struct.unpack(">I4s", data[pos:pos + 8])
        head = 8
        if size == 1:
            if pos + 16 > end:
                return
            size = struct.unpack(">Q", data[pos + 8:pos + 16])[0]
            head = 16
        elif size == 0:
            size = end - pos
        if size < head or pos + size > end:
            return
        yield typ, pos + head, pos + size
        pos += size


def _child(data: bytes, start: int, end: int, name: bytes) -> tuple[int, int] | None:
    for typ, b, e in _boxes(data, start, end):
        if typ == name:
            return b, e
    return None


def _table(data: bytes, box: tuple[int, int] | None, row: int, fmt: str) -> list[tuple[int, ...]]:
    """The rows of a full box holding ``version/flags, entry count, rows`` (stts, ctts, elst v0)."""
    if box is None or box[1] - box[0] < 8:
        return []
    n = struct.unpack(">I", data[box[0] + 4:box[0] + 8])[0]
    n = min(n, (box[1] - box[0] - 8) // row)
    return [struct.unpack(fmt, data[box[0] + 8 + row * i:box[0] + 8 + row * (i + 1)]) for i in range(n)]


def _edit_window(data: bytes, start: int, end: int, timescale: int, movie_timescale: int
                 ) -> tuple[float, float] | None:
    """The media-time span ``[t0, t1)`` (track timescale) a track's edit list shows, or None.

    Phones write an edit list that trims leading samples (their composition times are negative or
    before ``media_time``): players and FFmpeg decode but never show them, so the count of frames a
    clip really has is the count inside this window, not the sample table's. Only the first
    non-empty edit is used (one segment is what cameras write); a dwell or an empty edit at the
    start shifts nothing a viewer counts as a frame.
    """
    edts = _child(data, start, end, b"edts")
    elst = _child(data, *edts, b"elst") if edts else None
    if elst is None or movie_timescale <= 0:
        return None
    version = data[elst[0]]
    rows = _table(data, elst, 20, ">QqHH") if version == 1 else _table(data, elst, 12, ">IiHH")
    for seg_duration, media_time, _rate_int, _rate_frac in rows:
        if media_time < 0:
            continue  # an empty edit (a pause before the media starts)
        t0 = float(media_time)
        span = seg_duration * timescale / movie_timescale
        return (t0, t0 + span) if span > 0 else (t0, math.inf)
    return None


def _samples_in_window(stts: list[tuple[int, ...]], ctts: list[tuple[int, ...]], window: tuple[float, float]
                       ) -> int:
    """How many samples have a composition time (decode time + ctts offset) inside ``window``."""
    offsets = [off for count, off in ctts for _ in range(count)]
    dts = 0
    shown = 0
    index = 0
    for count, delta in stts:
        for _ in range(count):
            pts = dts + (offsets[index] if index < len(offsets) else 0)
            if window[0] <= pts < window[1]:
                shown += 1
            dts += delta
            index += 1
    return shown


def _parse_trak(data: bytes, start: int, end: int, movie_timescale: int = 0) -> _Mp4Track | None:
    mdia = _child(data, start, end, b"mdia")
    if mdia is None:
        return None
    hdlr = _child(data, *mdia, b"hdlr")
    if hdlr is None or data[hdlr[0] + 8:hdlr[0] + 12] != b"vide":
        return None
    mdhd = _child(data, *mdia, b"mdhd")
    if mdhd is None:
        return None
    b = mdhd[0]
    if data[b] == 1:
        timescale, duration = struct.unpack(">IQ", data[b + 20:b + 32])
    else:
        timescale, duration = struct.unpack(">II", data[b + 12:b + 20])
    minf = _child(data, *mdia, b"minf")
    stbl = _child(data, *minf, b"stbl") if minf else None
    if stbl is None or timescale <= 0:
        return None
    stts = _child(data, *stbl, b"stts")
    if stts is None:
        return None
    runs = _table(data, stts, 8, ">II")
    counts: dict[int, int] = {}
    n_samples = 0
    for count, delta in runs:
        counts[delta] = counts.get(delta, 0) + count
        n_samples += count
    if not counts:
        return None
    window = _edit_window(data, start, end, timescale, movie_timescale)
    if window is not None:
        shown = _samples_in_window(runs, _table(data, _child(data, *stbl, b"ctts"), 8, ">Ii"), window)
        if 0 < shown < n_samples:
            duration = int(round(window[1] - window[0]))
            n_samples = shown
    dominant = max(counts, key=lambda d: counts[d])
    near = {d: c for d, c in counts.items() if abs(d - dominant) <= 0.05 * dominant}
    mean_delta = sum(d * c for d, c in near.items()) / sum(near.values())
    width = height = 0
    codec = ""
    stsd = _child(data, *stbl, b"stsd")
    if stsd is not None:
        for typ, eb, _ in _boxes(data, stsd[0] + 8, stsd[1]):
            codec = typ.decode("latin-1").strip()
            width, height = struct.unpack(">HH", data[eb + 24:eb + 28])
            break
    tkhd = _child(data, start, end, b"tkhd")
    if tkhd is not None and tkhd[1] - tkhd[0] >= 8:
        tw, th = struct.unpack(">II", data[tkhd[1] - 8:tkhd[1]])
        width, height = max(width, tw >> 16), max(height, th >> 16)
    return _Mp4Track(width, height, timescale, duration, n_samples, dominant, len(counts) == 1, codec,
                     mean_delta)


def _mp4_video_track(path: Path) -> _Mp4Track | None:
    """The first video track's header of an MP4/MOV file, or None (not MP4, or no moov box)."""
    try:
        with path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            pos = 0
            while pos + 8 <= size:
                f.seek(pos)
                head = f.read(16)
                if len(head) < 8:
                    return None
                box, typ = struct.unpack(">I4s", head[:8])
                hl = 8
                if box == 1 and len(head) == 16:
                    box, hl = struct.unpack(">Q", head[8:16])[0], 16
                elif box == 0:
                    box = size - pos
                if box < hl or not typ.isalnum() and typ not in (b"free", b"skip", b"wide"):
                    return None
                if typ == b"moov":
                    if box > _MAX_MOOV_BYTES or pos + box > size:
                        return None
                    f.seek(pos + hl)
                    data = f.read(box - hl)
                    mvhd = _child(data, 0, len(data), b"mvhd")
                    movie_timescale = 0
                    if mvhd is not None and mvhd[1] - mvhd[0] >= 24:
                        at = mvhd[0] + (20 if data[mvhd[0]] == 1 else 12)
                        movie_timescale = struct.unpack(">I", data[at:at + 4])[0]
                    for t, b, e in _boxes(data, 0, len(data)):
                        if t == b"trak":
                            trk = _parse_trak(data, b, e, movie_timescale)
                            if trk is not None:
                                return trk
                    return None
                pos += box
    except (OSError, struct.error):
        return None
    return None


# --------------------------------------------------------------------------------------------------
# rates


def snap_rate(fps: float, rel_tol: float = 1e-4) -> Fraction:
    """An exact rate for a float: the nearest integer or NTSC rate ``k * 1000 / 1001`` within
    ``rel_tol``, else the simplest fraction (denominator up to 100000) equal to the float within
    float precision.

    Args:
        fps: frames per second (> 0).
        rel_tol: relative tolerance of the snap (1e-4 for container floats; larger for rates measured
            from millisecond timestamps).
    """
    if not math.isfinite(fps) or fps <= 0:
        raise ValueError(f"not a frame rate: {fps!r}")
    cands = [Fraction(round(fps)), Fraction(round(fps * 1.001) * 1000, 1001)]
    best = min(cands, key=lambda c: abs(float(c) - fps))
    if best > 0 and abs(float(best) - fps) <= rel_tol * fps:
        return best
    # Otherwise the simplest fraction the float stands for exactly (64200/1067 stays 64200/1067).
    for max_den in (1001, 100000):
        simple = Fraction(fps).limit_denominator(max_den)
        if abs(float(simple) - fps) <= 1e-9 * fps:
            return simple
    return Fraction(fps).limit_denominator(100000)


def _sample_timestamps(cap: cv2.VideoCapture, n: int) -> list[float]:
    ts: list[float] = []
    for _ in range(n):
        if not cap.grab():
            break
        ts.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)))
    return ts


def _spacing(ts: list[float]) -> tuple[float | None, bool]:
    """(nominal frame spacing in ms or None, irregular?) from sampled timestamps.

    The first step is ignored (phone clips start with an odd one). Steps within a quarter period
    plus 1 ms (millisecond-rounded MKV timestamps) of the median are regular; the nominal spacing is
    their mean, which averages the rounding out.
    """
    steps = np.diff(np.asarray(ts[1:], dtype=np.float64))
    if steps.size < 2:
        return None, False
    med = float(np.median(steps))
    if med <= 0:
        return None, False
    tol = 0.25 * med + 1.0
    ok = np.abs(steps - med) <= tol
    nominal = float(steps[ok].mean())
    return nominal, bool((~ok).any())


# --------------------------------------------------------------------------------------------------
# opening


def _open(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise VideoError(f"video not found: {path}")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise VideoError(f"cannot open {path.name}: not a video FFmpeg can read, or the file is incomplete "
                         f"(an MP4 cut short before its index); re-export or re-upload it")
    # Honour rotation metadata (OpenCV's default, made explicit so a changed default cannot flip us).
    cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    return cap


def _fourcc(cap: cv2.VideoCapture) -> str:
    code = int(cap.get(cv2.CAP_PROP_FOURCC)) & 0xFFFFFFFF
    text = code.to_bytes(4, "little").decode("latin-1")
    return "".join(ch for ch in text if ch.isprintable()).strip()


def _probe(path: str | Path, *, max_side_px: int, max_duration_s: float, min_fps: float, max_fps: float
           ) -> tuple[VideoInfo, _Timing]:
    path = Path(path)
    if not path.is_file():
        raise VideoError(f"video not found: {path}")
    mp4 = _mp4_video_track(path)
    # Size and duration from the container header first, so an oversized file is refused before
    # FFmpeg allocates or decodes anything.
    if mp4 is not None:
        _check_size(mp4.width, mp4.height, max_side_px)
        if mp4.timescale > 0:
            _check_duration(mp4.duration / mp4.timescale, max_duration_s)
    st = path.stat()
    # Cached per file version: read_frame is called once per reviewed frame and must not re-decode
    # the probe's frames each time. Errors are not cached (lru_cache does not store exceptions).
    info, timing = _probe_cached(str(path.resolve()), st.st_size, st.st_mtime_ns, mp4)
    _check_size(info.width, info.height, max_side_px)
    _check_rate(float(info.fps), min_fps, max_fps)
    _check_duration(info.duration_s, max_duration_s)
    return info, timing


def _check_size(width: int, height: int, max_side_px: int) -> None:
    if max(width, height) > max_side_px:
        raise VideoLimitsExceeded(f"video is {width}x{height}; at most {max_side_px} pixels per side are "
                                  f"accepted: downscale it")


def _check_duration(duration_s: float, max_duration_s: float) -> None:
    if math.isfinite(duration_s) and duration_s > max_duration_s:
        raise VideoLimitsExceeded(f"video lasts {duration_s / 60:.1f} min; at most {max_duration_s / 60:g} min "
                                  f"are accepted: cut it into shorter clips")


@functools.lru_cache(maxsize=32)
def _probe_cached(path_str: str, size: int, mtime_ns: int, mp4: _Mp4Track | None) -> tuple[VideoInfo, _Timing]:
    """Everything probe measures, without the limits (``size``/``mtime_ns`` key the file version)."""
    path = Path(path_str)
    cap = _open(path)
    try:
        width = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
        height = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        if width <= 0 or height <= 0:
            raise VideoError(f"{path.name} has no video stream with a frame size")
        fps_cv = float(cap.get(cv2.CAP_PROP_FPS))
        count = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        rotation = int(round(cap.get(cv2.CAP_PROP_ORIENTATION_META))) % 360
        codec = _fourcc(cap)
        if mp4 is not None:
            fps = mp4.rate()
            if mp4.n_samples > 0:
                count = mp4.n_samples
            codec = codec or mp4.codec
        else:
            fps = snap_rate(fps_cv) if math.isfinite(fps_cv) and fps_cv > 0 else None
        if fps is None or fps <= 0:
            raise VideoError(f"{path.name} declares no frame rate")
        if count <= 0:
            count = -1
        # Average rate: frames over the container's duration (what OpenCV numbers frames by).
        avg = fps_cv if math.isfinite(fps_cv) and fps_cv > 0 else float(fps)
        duration_s = (mp4.duration / mp4.timescale if mp4 is not None and mp4.duration > 0
                      else (count / avg if count > 0 else float("nan")))

        ts = _sample_timestamps(cap, TIMESTAMP_PROBE_FRAMES)
        if not ts:
            raise VideoError(f"{path.name}: no frame could be decoded (corrupt or unsupported codec {codec!r})")
        if len(ts) < 2 and count <= 1:
            # FFmpeg opens a still picture as a one-frame "video"; nothing can be measured from it.
            raise VideoError(f"{path.name} holds a single picture, not a video")
        nominal_ms, irregular = _spacing(ts)
        if nominal_ms is not None:
            measured = 1000.0 / nominal_ms
            if abs(measured - float(fps)) > _RATE_DISAGREE * float(fps):
                new = snap_rate(measured, rel_tol=_RATE_DISAGREE)
                log.info("%s: container rate %s (%.4f fps) disagrees with the frame spacing %.4f ms; "
                         "using %s from the timestamps", path.name, fps, float(fps), nominal_ms, new)
                fps = new
        seek_exact = not irregular and abs(avg - float(fps)) <= 1e-3 * float(fps)
        timing = _Timing(variable=irregular, first_pts_ms=ts[0], seek_exact=seek_exact)
        if irregular:
            log.info("%s: variable frame spacing; frame times come from the decoded timestamps", path.name)
        info = VideoInfo(fps=fps, frame_count=count, width=width, height=height,
                         duration_s=float(duration_s) if math.isfinite(duration_s) else 0.0,
                         rotation_deg=rotation, codec=codec)
        return info, timing
    finally:
        cap.release()


def _probe_unlimited(path: Path) -> tuple[VideoInfo, _Timing]:
    """Probe for decoding: limits are ``probe``'s gate (the service applies its own settings there);
    decoding a file that passed it must not fail on a stricter default."""
    return _probe(path, max_side_px=2**31 - 1, max_duration_s=math.inf, min_fps=0.0, max_fps=math.inf)


def _check_rate(fps: float, min_fps: float, max_fps: float) -> None:
    if not (min_fps < fps <= max_fps):
        raise VideoLimitsExceeded(f"frame rate {fps:.3f} fps is outside the accepted range "
                                  f"({min_fps:g}, {max_fps:g}]")


def probe(path: str | Path, *, max_side_px: int = DEFAULT_MAX_SIDE_PX,
          max_duration_s: float = DEFAULT_MAX_DURATION_S, min_fps: float = DEFAULT_MIN_FPS,
          max_fps: float = DEFAULT_MAX_FPS) -> VideoInfo:
    """What a video is: exact rate, frame count, display size, duration, rotation, codec.

    Decodes at most ``TIMESTAMP_PROBE_FRAMES`` frames (to check the rate against real timestamps),
    and none when the container header already breaks a limit.

    Args:
        path: the video file.
        max_side_px: largest accepted width or height (after rotation), pixels.
        max_duration_s: longest accepted clip, seconds.
        min_fps: the rate must be above this (exclusive).
        max_fps: ... and at most this (inclusive).

    Returns:
        VideoInfo with ``fps`` a Fraction, ``width``/``height`` after rotation metadata.

    Raises:
        VideoError: missing, unreadable or undecodable file.
        VideoLimitsExceeded: size, duration or rate outside the limits.
    """
    return _probe(path, max_side_px=max_side_px, max_duration_s=max_duration_s, min_fps=min_fps,
                  max_fps=max_fps)[0]


# --------------------------------------------------------------------------------------------------
# decoding


def _seek(cap: cv2.VideoCapture, index: int, info: VideoInfo, timing: _Timing) -> bool:
    """Position ``cap`` so its next read returns frame ``index``; True when verified exact."""
    if index == 0:
        return True
    if timing.seek_exact:
        cap.set(cv2.CAP_PROP_POS_FRAMES, float(index))
        if int(round(cap.get(cv2.CAP_PROP_POS_FRAMES))) == index:
            return True
    return False


def _decode_to(path: Path, index: int) -> cv2.VideoCapture:
    """A fresh capture advanced by decoding ``index`` frames (exact, O(index))."""
    cap = _open(path)
    for i in range(index):
        if not cap.grab():
            cap.release()
            raise VideoTruncated(f"decoded {i} frames of {path.name} while looking for frame {index}")
    return cap


def _expected_pts_ms(index: int, info: VideoInfo, timing: _Timing) -> float:
    return timing.first_pts_ms + 1000.0 * index / float(info.fps)


def iter_frames(path: str | Path, start: int = 0, stop: int | None = None
                ) -> Iterator[tuple[int, float, np.ndarray]]:
    """Stream decoded frames (bounded memory: one frame at a time).

    Args:
        path: the video file.
        start: first frame index to yield.
        stop: one past the last index to yield (None: to the end).

    Yields:
        ``(frame_index, time_s, frame)``: frame is BGR uint8 (H, W, 3) after rotation metadata;
        ``time_s = frame_index / fps`` for constant-rate files, the decoded timestamp minus frame 0's
        for variable-rate ones (see the module docstring).

    Raises:
        VideoError: unreadable, or no frame decodes.
        VideoTruncated: decoding stopped more than ``FRAME_COUNT_TOLERANCE`` frames before the count
            the container announced (message ``decoded N of M frames``).

    Limits (size, duration, rate) are ``probe``'s to enforce; call it first.
    """
    path = Path(path)
    info, timing = _probe_unlimited(path)
    if start < 0:
        raise ValueError(f"start must be >= 0, got {start}")
    if stop is not None and stop <= start:
        return
    fps = float(info.fps)
    cap = _open(path)
    pending: np.ndarray | None = None
    try:
        if start > 0 and not _seek(cap, start, info, timing):
            cap.release()
            found = _position_by_pts(path, start, info) if not timing.seek_exact else None
            if found is not None:
                cap, pending = found
            else:
                cap = _decode_to(path, start)
        index = start
        warned_drift = False
        while stop is None or index < stop:
            if pending is not None:
                ok, frame, pending = True, pending, None
            else:
                try:
                    ok, frame = cap.read()
                except cv2.error as exc:
                    raise VideoError(f"{path.name}: decoding failed at frame {index}: {exc}") from exc
            if not ok or frame is None:
                break
            pts_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            if index == start and start > 0 and timing.seek_exact:
                # Verify the seek landed where asked; otherwise decode forward from the start instead.
                if abs(pts_ms - _expected_pts_ms(start, info, timing)) > 500.0 / fps:
                    log.info("%s: seek to frame %d landed at %.3f ms; decoding forward", path.name, start, pts_ms)
                    cap.release()
                    cap = _decode_to(path, start)
                    ok, frame = cap.read()
                    if not ok or frame is None:
                        break
                    pts_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            if timing.variable:
                time_s = (pts_ms - timing.first_pts_ms) / 1000.0
            else:
                time_s = index / fps
                if not warned_drift and index > 1 and \
                        abs(pts_ms - _expected_pts_ms(index, info, timing)) > 1000.0 / fps * 1.5:
                    warned_drift = True
                    log.warning("%s: frame %d's timestamp %.1f ms is off the %s fps grid; the file's rate "
                                "varies after the probed frames (times assume a constant rate)",
                                path.name, index, pts_ms, info.fps)
            yield index, time_s, frame
            index += 1
        announced = info.frame_count
        want = announced if stop is None or announced < 0 else min(stop, announced)
        if index == 0 and start == 0:
            raise VideoError(f"{path.name}: no frame could be decoded")
        if announced > 0 and index < want - FRAME_COUNT_TOLERANCE:
            raise VideoTruncated(f"decoded {index} of {announced} frames of {path.name}: the file is "
                                 f"truncated or corrupt after frame {index - 1}; re-export or re-upload it")
        if announced < 0:
            log.warning("%s: the container announces no frame count; decoded %d frames", path.name, index)
    finally:
        cap.release()


@functools.lru_cache(maxsize=8)
def _pts_table(path_str: str, size: int, mtime_ns: int) -> np.ndarray:
    """float64 (N,) timestamp in ms of every frame in decode-output order (one grab pass, cached).

    ``size`` and ``mtime_ns`` are part of the cache key so a replaced file is indexed again.
    """
    cap = _open(Path(path_str))
    try:
        out: list[float] = []
        while cap.grab():
            out.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)))
        return np.asarray(out, dtype=np.float64)
    finally:
        cap.release()


def _position_by_pts(path: Path, index: int, info: VideoInfo) -> tuple[cv2.VideoCapture, np.ndarray] | None:
    """Frame ``index`` of a file whose frame numbering OpenCV gets wrong, found by its timestamp.

    The timestamps of all frames are indexed once; then OpenCV seeks near the target (its numbering
    is only approximately right), and we step forward until the decoded timestamp is the target's.
    Returns the open capture (its next read is frame ``index + 1``) and the frame, or None when that
    does not land (the caller then decodes forward from the start).
    """
    st = path.stat()
    table = _pts_table(str(path.resolve()), st.st_size, st.st_mtime_ns)
    if index >= table.size:
        return None
    target = float(table[index])
    # Timestamps must identify frames uniquely for this to be exact.
    if np.unique(table).size != table.size:
        return None
    gaps = np.diff(np.sort(table))
    eps = 0.25 * float(gaps.min()) if gaps.size else 1.0
    cap = _open(path)
    avg = float(cap.get(cv2.CAP_PROP_FPS)) or float(info.fps)
    guess = max(0, int(round((target - float(table[0])) / 1000.0 * avg)) - 2)
    for back in (0, 8, 32):
        start = max(0, guess - back)
        if start > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, float(start))
        else:
            cap.release()
            cap = _open(path)
        ok, frame = cap.read()
        pts = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        if not ok or pts > target + eps:
            if start == 0:
                break
            continue
        steps = 0
        while ok and pts < target - eps and steps < 4 * (back + 8):
            ok, frame = cap.read()
            pts = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            steps += 1
        if ok and abs(pts - target) <= eps:
            return cap, frame
    cap.release()
    return None


def _read_by_pts(path: Path, index: int, info: VideoInfo) -> np.ndarray | None:
    """Frame ``index`` by its timestamp (:func:`_position_by_pts`), or None."""
    found = _position_by_pts(path, index, info)
    if found is None:
        return None
    found[0].release()
    return found[1]


class FrameWindow:
    """Frame index -> BGR image for work that reads a few dozen frames around an instant (pose, the
    release net), in short sequential runs: one frame-accurate positioning per run, not per frame.

    Keeps at most ``keep`` decoded frames (least recently used dropped first; never the run just
    read). Frame-accurate as :func:`read_frame` is, also on phone clips whose frame numbering OpenCV
    gets wrong (positioned by timestamp).
    """

    def __init__(self, path: str | Path, run: int = 24, keep: int = 48) -> None:
        self._path, self._run, self._keep = Path(path), max(1, int(run)), max(1, int(run), int(keep))
        self._frames: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self.decoded = 0   # frames decoded so far (for cost reports and tests)

    def __call__(self, index: int) -> np.ndarray:
        index = int(index)
        frame = self._frames.get(index)
        if frame is not None:
            self._frames.move_to_end(index)
            return frame
        count = _probe_unlimited(self._path)[0].frame_count
        if index < 0 or (count > 0 and index >= count):
            raise VideoError(f"frame {index} is outside the video (frames 0 to {count - 1})",
                             code="frame_out_of_range")
        stop = index + self._run if count <= 0 else min(index + self._run, count)
        for i, _t, img in iter_frames(self._path, start=index, stop=stop):
            self._frames[i] = img
            self._frames.move_to_end(i)
            self.decoded += 1
        while len(self._frames) > self._keep:
            self._frames.popitem(last=False)
        frame = self._frames.get(index)
        if frame is None:
            raise VideoError(f"frame {index} is outside the video", code="frame_out_of_range")
        return frame


def read_frame(path: str | Path, index: int) -> np.ndarray:
    """One frame, frame-accurately (the same picture ``iter_frames`` yields for ``index``).

    Constant-rate files whose average rate is the frame spacing: seek, then verify the position
    (frame number and timestamp). Others (variable rate, or an average rate off the spacing as in
    phone clips): every frame's timestamp is indexed once per process (one decode pass, cached),
    then the frame is found by its timestamp. When neither lands exactly, decode forward from the
    start (slow, exact).

    Args:
        path: the video file.
        index: frame index, 0-based.

    Returns:
        BGR uint8 (H, W, 3).

    Raises:
        VideoError: unreadable file, or ``index`` outside the video (code ``frame_out_of_range``).
        VideoTruncated: the file ends before ``index`` although it announces more frames.
    """
    path = Path(path)
    info, timing = _probe_unlimited(path)
    if index < 0 or (info.frame_count > 0 and index >= info.frame_count):
        raise VideoError(f"frame {index} is outside the video (frames 0 to {info.frame_count - 1})",
                         code="frame_out_of_range")
    fps = float(info.fps)
    if not timing.seek_exact and index > 0:
        frame = _read_by_pts(path, index, info)
        if frame is not None:
            return frame
        log.info("%s: frame %d not found by timestamp; decoding forward", path.name, index)
    cap = _open(path)
    try:
        if _seek(cap, index, info, timing):
            ok, frame = cap.read()
            if ok and frame is not None:
                pts_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
                if index == 0 or abs(pts_ms - _expected_pts_ms(index, info, timing)) <= 500.0 / fps:
                    return frame
                log.info("%s: seek to frame %d landed at %.3f ms; decoding forward", path.name, index, pts_ms)
        cap.release()
        cap = _decode_to(path, index)
        ok, frame = cap.read()
        if not ok or frame is None:
            raise VideoTruncated(f"decoded {index} of {info.frame_count} frames of {path.name}: frame {index} "
                                 f"cannot be decoded")
        return frame
    finally:
        cap.release()
