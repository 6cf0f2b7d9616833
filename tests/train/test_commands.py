"""train-release and export-release-labels commands, run through their run() functions."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from worker.commands import export_labels, train_release
from worker.commands import models as models_cmd


def _args(module, argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    module.add_arguments(p)
    return p.parse_args(argv)


def test_train_release_refuses_an_empty_folder(tmp_path: Path) -> None:
    from worker.cli import UsageError

    with pytest.raises(UsageError, match="no training clips"):
        train_release.run(_args(train_release, ["--data", str(tmp_path / "d"), "--out", str(tmp_path / "m.onnx"),
                                                "--no-progress"]))
    with pytest.raises(UsageError, match="epochs"):
        train_release.run(_args(train_release, ["--data", str(tmp_path), "--out", "x.onnx", "--epochs", "0"]))


def test_models_install_checks_the_shipped_release_model(capsys: pytest.CaptureFixture[str]) -> None:
    assert models_cmd.run(_args(models_cmd, ["install"])) == 0
    out = capsys.readouterr().out
    assert "release_net.onnx" in out and "ok" in out


def _make_service_db(tmp_path: Path) -> tuple[Path, str, str]:
    """A migrated SQLite data folder with one video, a job, a v1 shot and a coach's v2 correction."""
    from app.config import Settings
    from app.db import make_engine, make_session_factory, upgrade_head
    from app.models import Calibration, Job, JobState, Shot, Video

    data = tmp_path / "data"
    settings = Settings(data_dir=data)
    upgrade_head(settings)
    engine = make_engine(settings)
    factory = make_session_factory(engine)
    (data / "videos").mkdir(parents=True, exist_ok=True)
    (data / "videos" / "abc.mp4").write_bytes(b"")
    with factory() as s, s.begin():
        v = Video(sha256="0" * 64, original_name="a.mp4", stored_name="abc.mp4", size_bytes=0, fps=60.0,
                  fps_num=60, fps_den=1, frame_count=100, width=640, height=360, duration_s=1.6)
        s.add(v)
        s.flush()
        c = Calibration(lineage_id="l", name="c", video_id=v.id, data={}, reprojection_error_px=1.0,
                        camera_position=[0, 0, 0], point_errors=[])
        s.add(c)
        s.flush()
        j = Job(video_id=v.id, calibration_id=c.id, state=JobState.SUCCEEDED, result={"shots": []})
        s.add(j)
        s.flush()
        s1 = Shot(job_id=j.id, video_id=v.id, calibration_id=c.id, index=0, version=1, release_frame=40)
        s.add(s1)
        s.flush()
        s2 = Shot(job_id=j.id, video_id=v.id, calibration_id=c.id, index=0, version=2, parent_id=s1.id,
                  release_frame=43)
        s3 = Shot(job_id=j.id, video_id=v.id, calibration_id=c.id, index=1, version=2, parent_id=s1.id,
                  release_frame=70)  # a refit that only excluded frames: no release label
        s.add_all([s2, s3])
        s.flush()
        ids = (s2.id, s3.id, v.id)
    engine.dispose()
    (data / "refits").mkdir()
    obs = [{"frame": f, "u": 100.0 + f, "v": 80.0, "radius_px": 9.0} for f in range(30, 60)]
    (data / "refits" / f"{ids[0]}.json").write_text(json.dumps(
        {"release": {"frame": 43}, "observations": obs, "correction": {"release_frame": 43, "excluded_frames": []}}))
    (data / "refits" / f"{ids[1]}.json").write_text(json.dumps(
        {"release": {"frame": 70}, "observations": obs, "correction": {"release_frame": None,
                                                                        "excluded_frames": [31]}}))
    return data, ids[0], ids[2]


def test_export_release_labels_reads_corrected_versions(tmp_path: Path) -> None:
    data, shot_id, video_id = _make_service_db(tmp_path)
    out = tmp_path / "labels"
    assert export_labels.run(_args(export_labels, ["--data-dir", str(data), "--out", str(out)])) == 0
    doc = json.loads((out / "labels.json").read_text())
    assert doc["schema"] == "monoshot.release-labels/1"
    assert len(doc["shots"]) == 1
    lab = doc["shots"][0]
    assert lab["shot_id"] == shot_id and lab["release_frame"] == 43 and lab["version"] == 2
    assert lab["clip"] == f"{video_id}#s0"
    assert Path(lab["video"]).name == "abc.mp4" and len(lab["observations"]) == 30


def test_coach_labels_become_patches(tmp_path: Path) -> None:
    from worker.train.dataset import build_label_set, load_clips

    labels = tmp_path / "labels"
    labels.mkdir()
    obs = [{"frame": f, "u": 100.0 + 3 * f, "v": 120.0 - f, "radius_px": 9.0} for f in range(20, 60)]
    (labels / "labels.json").write_text(json.dumps({"shots": [
        {"clip": "vid#s0", "video": "clip.mp4", "release_frame": 40, "observations": obs}]}))
    frames = {i: np.full((240, 320, 3), i, np.uint8) for i in range(0, 80)}
    files = build_label_set(labels, tmp_path / "out", np.random.default_rng(0),
                            read_frame_factory=lambda p: (lambda i: frames[i]))
    assert len(files) == 1
    (clip,) = load_clips(tmp_path / "out")
    assert clip.clip == "coach_vid#s0"
    assert np.array_equal(clip.labels, (clip.offsets >= 0).astype(np.float32))
    assert clip.offsets.min() == -12 and clip.offsets.max() == 8
    # hand_t comes from frame t (grey level = frame index), hand_t-1 from t-1
    k = int(np.nonzero(clip.offsets == 0)[0][0])
    assert int(clip.patches[k, 0].mean()) == 40 and int(clip.patches[k, 1].mean()) == 39


@pytest.mark.slow
def test_train_release_command_renders_trains_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "m.onnx"
    rc = train_release.run(_args(train_release, ["--data", str(tmp_path / "d"), "--out", str(out), "--synthetic", "2",
                                                 "--size", "640x360", "--epochs", "1", "--seed", "3",
                                                 "--val-fraction", "0.5", "--no-progress"]))
    assert rc == 0
    assert out.is_file() and out.stat().st_size < 5 * 1024 * 1024
    printed = json.loads(capsys.readouterr().out)
    assert printed["clips"]["train"] >= 1 and printed["clips"]["validation"] >= 1
    assert len(list((tmp_path / "d" / "synthetic").glob("*.npz"))) >= 1
    from worker.pipeline.release.net import ReleaseNet

    s = ReleaseNet(out).scores(np.zeros((2, 12, 96, 96), np.float32))
    assert s.shape == (2,)
