"""Video probing and decoding on real files made with ffmpeg at test time (see video_helpers)."""

from __future__ import annotations

import os
import re
import subprocess
import tracemalloc
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.pipeline import video_helpers as vh
from worker.pipeline.errors import VideoError, VideoLimitsExceeded, VideoTruncated
from worker.pipeline.video import decode as V

NTSC120 = Fraction(120000, 1001)
REAL_PHONE_CLIP = Path("/work/shared/real/freethrow-indoor-side-1080p60.mp4")


@pytest.fixture(scope="module")
def media(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("media")
    out = {
        "mp4": vh.make_counter_clip(d / "counter.mp4", 90, NTSC120),
        "faststart": vh.make_counter_clip(d / "counter_fs.mp4", 90, NTSC120, extra=["-movflags", "+faststart"]),
        "mkv": vh.make_counter_clip(d / "counter.mkv", 60, NTSC120),
        "avi": vh.make_counter_clip(d / "counter.avi", 45, Fraction(30000, 1001), codec="mpeg4"),
    }
    if vh.has_encoder("libx265"):
        out["hevc"] = vh.make_counter_clip(d / "counter_hevc.mp4", 48, Fraction(60000, 1001), codec="libx265")
    return out


def test_exact_ntsc_rate_and_metadata_from_mp4(media: dict[str, Path]) -> None:
    info = V.probe(media["mp4"])
    assert info.fps == NTSC120 and isinstance(info.fps, Fraction)
    assert info.frame_count == 90
    assert (info.width, info.height) == (320, 192)
    assert info.duration_s == pytest.approx(90 * 1001 / 120000, abs=1e-6)
    assert info.rotation_deg == 0
    assert info.codec in ("h264", "avc1")


def test_testsrc2_at_119_88(tmp_path: Path) -> None:
    path = vh.make_testsrc(tmp_path / "t.mp4", 1.0, "120000/1001")
    info = V.probe(path)
    assert info.fps == NTSC120
    n = sum(1 for _ in V.iter_frames(path))
    assert n == info.frame_count == vh.ffprobe_frame_count(path)


@pytest.mark.parametrize("kind, rate", [("mkv", NTSC120), ("avi", Fraction(30000, 1001)),
                                        ("hevc", Fraction(60000, 1001))], ids=["mkv-h264", "avi-mpeg4", "mp4-hevc"])
def test_other_containers_and_codecs(media: dict[str, Path], kind: str, rate: Fraction) -> None:
    if kind not in media:
        pytest.skip("this ffmpeg has no libx265 encoder")
    info = V.probe(media[kind])
    # MKV/AVI carry no sample table: the rate comes from OpenCV's float, snapped to k*1000/1001.
    assert info.fps == rate
    frames = list(V.iter_frames(media[kind]))
    assert [vh.read_counter(f) for _, _, f in frames] == list(range(len(frames)))
    assert len(frames) == vh.ffprobe_frame_count(media[kind])
    assert abs(len(frames) - info.frame_count) <= V.FRAME_COUNT_TOLERANCE
    times = np.array([t for _, t, _ in frames])
    assert np.allclose(times, np.arange(len(frames)) / float(rate))


def test_240_fps_admitted(tmp_path: Path) -> None:
    path = vh.make_counter_clip(tmp_path / "f240.mp4", 48, Fraction(240))
    info = V.probe(path)
    assert info.fps == 240
    times = [t for _, t, _ in V.iter_frames(path)]
    assert times[1] == pytest.approx(1 / 240)


def test_limits_refuse_size_duration_and_rate(tmp_path: Path) -> None:
    big = vh.make_color_clip(tmp_path / "big.mp4", "8192x8192", "2", 0.5)
    with pytest.raises(VideoLimitsExceeded, match="8192x8192"):
        V.probe(big)
    # Refused from the container header alone: with the index first and the picture data cut away
    # there is nothing to decode, and the refusal is still about the size.
    fs = vh.remux(big, tmp_path / "big_fs.mp4", ["-movflags", "+faststart"])
    headless = vh.truncate(fs, tmp_path / "big_header_only.mp4", 0.2)
    with pytest.raises(VideoLimitsExceeded, match="8192x8192"):
        V.probe(headless)
    long = vh.make_color_clip(tmp_path / "long.mp4", "64x64", "2", 3600)
    with pytest.raises(VideoLimitsExceeded, match="60.0 min"):
        V.probe(long)
    assert V.probe(long, max_duration_s=4000).frame_count == 7200
    slow = vh.make_color_clip(tmp_path / "slow.mp4", "64x64", "1", 4)
    with pytest.raises(VideoLimitsExceeded, match="frame rate"):
        V.probe(slow)
    fast = vh.make_color_clip(tmp_path / "fast.mkv", "64x64", "1200", 0.05)
    with pytest.raises(VideoLimitsExceeded, match="frame rate"):
        V.probe(fast)
    small = vh.make_color_clip(tmp_path / "small.mkv", "320x180", "30", 0.5)
    with pytest.raises(VideoLimitsExceeded, match="at most 256"):
        V.probe(small, max_side_px=256)
    # Limits are probe's gate: a file admitted with looser service limits still decodes.
    assert sum(1 for _ in V.iter_frames(long, start=7190)) == 10
    assert err_code(lambda: V.probe(big)) == "video_limits"


def err_code(fn) -> str:
    try:
        fn()
    except VideoError as exc:
        return exc.code
    raise AssertionError("no error raised")


def test_rotation_metadata_honoured(media: dict[str, Path], tmp_path: Path) -> None:
    rotated = vh.set_rotation(media["mp4"], tmp_path / "rot.mp4", 90)
    info = V.probe(rotated)
    assert (info.width, info.height) == (192, 320)
    assert info.rotation_deg in (90, 270)
    _, _, frame = next(iter(V.iter_frames(rotated)))
    assert frame.shape == (320, 192, 3)
    # The picture must be the one ffmpeg itself displays (auto-rotated).
    png = tmp_path / "ffmpeg0.png"
    subprocess.run([vh.FFMPEG, "-v", "error", "-y", "-i", str(rotated), "-frames:v", "1", str(png)], check=True)
    ref = cv2.imread(str(png))
    assert ref.shape == frame.shape
    assert np.abs(ref.astype(int) - frame.astype(int)).mean() < 3.0
    assert np.array_equal(V.read_frame(rotated, 17), [f for i, _, f in V.iter_frames(rotated, 17, 18)][0])


def test_truncated_non_faststart_file_is_unreadable(media: dict[str, Path], tmp_path: Path) -> None:
    cut = vh.truncate(media["mp4"], tmp_path / "cut.mp4", 0.5)  # index (moov) was at the end: lost
    with pytest.raises(VideoError) as err:
        V.probe(cut)
    assert err.value.code == "video_unreadable" and "cut.mp4" in str(err.value)
    with pytest.raises(VideoError):
        list(V.iter_frames(cut))


def test_truncated_faststart_file_reports_counts(media: dict[str, Path], tmp_path: Path) -> None:
    cut = vh.truncate(media["faststart"], tmp_path / "cut_fs.mp4", 0.5)
    assert V.probe(cut).frame_count == 90  # the index survives and still announces 90
    seen: list[int] = []
    with pytest.raises(VideoTruncated) as err:
        for idx, _, frame in V.iter_frames(cut):
            assert vh.read_counter(frame) == idx
            seen.append(idx)
    m = re.search(r"decoded (\d+) of 90 frames", str(err.value))
    assert m, str(err.value)
    assert int(m.group(1)) == len(seen) and 20 < len(seen) < 70
    assert err.value.code == "video_truncated"


@pytest.mark.parametrize("content", [os.urandom(50_000), b"", b"this is not a video\n" * 100],
                         ids=["random", "empty", "text"])
def test_garbage_is_video_error(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "clip.mp4"
    path.write_bytes(content)
    with pytest.raises(VideoError) as err:
        V.probe(path)
    assert err.value.code == "video_unreadable"
    with pytest.raises(VideoError):
        V.read_frame(path, 0)


def test_still_picture_is_not_a_video(tmp_path: Path) -> None:
    path = tmp_path / "photo.mp4"
    ok, png = cv2.imencode(".png", vh.counter_frame(3, 320, 192))
    path.write_bytes(png.tobytes())
    with pytest.raises(VideoError, match="single picture"):
        V.probe(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="not found"):
        V.probe(tmp_path / "nope.mp4")


@pytest.mark.parametrize("kind", ["mp4", "faststart", "mkv", "hevc"])
def test_read_frame_is_frame_accurate(media: dict[str, Path], kind: str) -> None:
    if kind not in media:
        pytest.skip("this ffmpeg has no libx265 encoder")
    path = media[kind]
    frames = {i: f for i, _, f in V.iter_frames(path)}
    n = len(frames)
    # Keyframes every 12 frames with B-frames in between: land on, before and after keyframes,
    # out of order.
    for index in [n - 1, 0, 13, 12, 11, 1, 25, 36, 37, n // 2, 2]:
        frame = V.read_frame(path, index)
        assert vh.read_counter(frame) == index
        assert np.array_equal(frame, frames[index])
    with pytest.raises(VideoError) as err:
        V.read_frame(path, n + 5)
    assert err.value.code == "frame_out_of_range"
    with pytest.raises(VideoError):
        V.read_frame(path, -1)


def test_iter_frames_start_stop(media: dict[str, Path]) -> None:
    got = [(i, t, vh.read_counter(f)) for i, t, f in V.iter_frames(media["mp4"], start=37, stop=44)]
    assert [g[0] for g in got] == list(range(37, 44)) == [g[2] for g in got]
    assert got[0][1] == pytest.approx(37 * 1001 / 120000)
    assert list(V.iter_frames(media["mp4"], start=10, stop=10)) == []
    # A stop past the end is the end, not a truncation.
    assert len(list(V.iter_frames(media["mp4"], start=85, stop=500))) == 5


def test_iter_frames_streams_with_bounded_memory(tmp_path: Path) -> None:
    path = vh.make_counter_clip(tmp_path / "long.mp4", 400, 60, size=(640, 360), gop=60)
    frame_bytes = 640 * 360 * 3
    tracemalloc.start()
    try:
        n = 0
        for idx, _, frame in V.iter_frames(path):
            assert idx == n and frame.shape == (360, 640, 3) and frame.dtype == np.uint8
            n += 1
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert n == 400
    # All 400 frames would be 276 MB; streaming holds a few at a time.
    assert peak < 8 * frame_bytes, peak / frame_bytes
    gen = V.iter_frames(path)
    assert next(gen)[:2] == (0, 0.0)
    gen.close()  # releases the decoder without reading the rest


def test_variable_rate_uses_timestamps(tmp_path: Path) -> None:
    path, truth = vh.make_vfr_clip(tmp_path / "vfr.mp4", 45)
    info = V.probe(path)
    assert info.fps == 60  # the frame spacing, not the average (45 frames over 60 sixtieths)
    frames = list(V.iter_frames(path))
    assert [vh.read_counter(f) for _, _, f in frames] == list(range(45))
    assert np.allclose([t for _, t, _ in frames], truth, atol=1e-6)
    for index in (44, 7, 30):
        assert vh.read_counter(V.read_frame(path, index)) == index


def test_average_rate_off_the_frame_spacing(tmp_path: Path) -> None:
    # The phone trap (docs/real-footage.md, "Frame timing"): frames 1/60 s apart after an odd first step, so the
    # container's average rate (frames / duration) is about 60.3 fps.
    path = vh.make_timed_clip(tmp_path / "phone.mp4", 60, "setpts='if(eq(N,0),0,(N-0.3)/(60*TB))'")
    cap = cv2.VideoCapture(str(path))
    avg = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    assert abs(avg - 60) > 0.1, "the clip must reproduce an average rate off 60"
    info = V.probe(path)
    assert info.fps == 60
    frames = list(V.iter_frames(path))
    assert np.allclose([t for _, t, _ in frames], np.arange(60) / 60)
    for index in (59, 3, 40):
        assert vh.read_counter(V.read_frame(path, index)) == index


@pytest.mark.skipif(not REAL_PHONE_CLIP.is_file(), reason="real phone clip not present on this machine")
def test_real_phone_clip_rate() -> None:
    info = V.probe(REAL_PHONE_CLIP)
    assert info.fps == 60 and info.frame_count == 107 and (info.width, info.height) == (1920, 1080)
    frames = {i: f for i, _, f in V.iter_frames(REAL_PHONE_CLIP) if i in (0, 53, 106)}
    for i, f in frames.items():
        assert np.array_equal(V.read_frame(REAL_PHONE_CLIP, i), f)


@pytest.mark.parametrize("value, expected", [
    (120000 / 1001, Fraction(120000, 1001)), (29.97002997, Fraction(30000, 1001)), (60.0, Fraction(60)),
    (23.976023976, Fraction(24000, 1001)), (64200 / 1067, Fraction(64200, 1067)), (240.0, Fraction(240)),
    (12.5, Fraction(25, 2)),
], ids=["119.88", "29.97", "60", "23.976", "phone-average", "240", "12.5"])
def test_snap_rate(value: float, expected: Fraction) -> None:
    assert V.snap_rate(value) == expected


def test_jittery_phone_clock_gives_the_nominal_rate(tmp_path: Path) -> None:
    # Presentation times jitter by a tick around 1/60 s at 90 kHz (deltas 1501, 1501, 1498, ...): the
    # most frequent delta (1501) would say 59.96 fps; the mean delta is 1500, i.e. 60.
    path = vh.make_timed_clip(tmp_path / "jitter.mp4", 90, "settb=1/90000,setpts='N*1500+mod(N,3)'",
                              timescale=90000, extra=["-enc_time_base", "1/90000"])
    track = V._mp4_video_track(path)
    assert track is not None and not track.single_delta, "the clip must carry jittered deltas"
    assert Fraction(track.timescale, track.dominant_delta) != 60
    info = V.probe(path)
    assert info.fps == 60
    assert [vh.read_counter(V.read_frame(path, i)) for i in (77, 5)] == [77, 5]


@pytest.mark.parametrize("kind", ["mp4", "vfr"])
def test_frame_window_reads_runs_frame_accurately(tmp_path: Path, kind: str,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Pose reads ~40 frames around a release: FrameWindow gives exactly read_frame's pictures, decoding
    each run once (a constant-rate file by frame number, a variable-rate one by timestamp: never by
    decoding from the start), and an earlier window after later ones does not re-decode what it just
    read."""
    from_start: list[int] = []
    real_decode_to = V._decode_to
    monkeypatch.setattr(V, "_decode_to", lambda p, i: from_start.append(i) or real_decode_to(p, i))
    if kind == "mp4":
        path = vh.make_counter_clip(tmp_path / "c.mp4", 120, 60, size=(320, 192), gop=12)
    else:
        path, _ = vh.make_vfr_clip(tmp_path / "v.mp4", 120)
    window = V.FrameWindow(path, run=24, keep=48)
    for index in list(range(60, 96)) + list(range(70, 80)):
        frame = window(index)
        assert vh.read_counter(frame) == index
    assert window.decoded <= 48, window.decoded      # two runs, the revisit is cached
    assert np.array_equal(window(61), V.read_frame(path, 61))
    before = window.decoded
    for index in range(10, 40):                         # an earlier window after later ones
        assert vh.read_counter(window(index)) == index
    assert window.decoded - before <= 48, window.decoded - before
    assert len(window._frames) <= 48
    assert from_start == [], from_start
    with pytest.raises(VideoError) as err:
        window(500)
    assert err.value.code == "frame_out_of_range"


def test_edit_list_trimmed_leading_frames_are_not_counted(tmp_path: Path) -> None:
    """A stream cut between keyframes without re-encoding keeps the samples back to the keyframe and
    an edit list that hides them (what phones and editors write: negative timestamps). Players show
    only the frames inside the edit; the probe must count those, or a complete clip reads as
    truncated ("decoded 45 of 60")."""
    src = vh.make_counter_clip(tmp_path / "c.mp4", 90, Fraction(30), gop=30)
    cut = vh.remux(src, tmp_path / "cut.mp4", [])
    subprocess.run([vh.FFMPEG, "-v", "error", "-y", "-ss", "1.5", "-i", str(src), "-c", "copy", str(cut)],
                   check=True, timeout=60)
    declared = subprocess.run([vh.FFPROBE, "-v", "error", "-select_streams", "v:0", "-show_entries",
                               "stream=nb_frames", "-of", "csv=p=0", str(cut)],
                              capture_output=True, text=True, check=True).stdout.strip()
    assert int(declared) > vh.ffprobe_frame_count(cut), "the clip must hold samples the edit list hides"
    info = V.probe(cut)
    assert info.frame_count == vh.ffprobe_frame_count(cut) == 45
    frames = [(i, t, vh.read_counter(f)) for i, t, f in V.iter_frames(cut)]
    assert len(frames) == 45
    assert [c for _, _, c in frames] == list(range(45, 90))
    assert frames[0][1] == 0.0 and abs(frames[-1][1] - 44 / 30) < 1e-6
    assert abs(info.duration_s - 1.5) < 0.05
