"""Truth readers: monoshot truth.csv, OptiTrack Motive CSV exports, axis remaps, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from tests.pipeline.validate_helpers import Session, ShotSpec, motive_csv_text
from worker.pipeline.errors import TruthError
from worker.validation import gt_release
from worker.validation.truth_io import load_truth, parse_axis_remap, write_truth_csv


@pytest.fixture(scope="module")
def session() -> Session:
    return Session([ShotSpec(0.8013)], 2.4)


def test_monoshot_csv_round_trip(tmp_path, session):
    truth = session.truth()
    path = tmp_path / "truth.csv"
    write_truth_csv(path, truth)
    assert path.read_text().splitlines()[0] == "time_s,x,y,z,phase"
    back = load_truth(path)
    assert back.fmt == "monoshot"
    assert back.times_s.shape == truth.times_s.shape
    np.testing.assert_allclose(back.xyz, truth.xyz, atol=1e-6)
    assert list(back.phase[:3]) == ["hand"] * 3 and "flight" in set(back.phase)
    assert back.rate_hz == pytest.approx(240.0)


def test_monoshot_csv_without_phase(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("time_s,x,y,z\n" + "".join(f"{i / 240:.6f},0,{1 + i * 0.001:.6f},0\n" for i in range(50)))
    t = load_truth(path)
    assert t.phase is None and len(t) == 50


@pytest.mark.parametrize("spec,expected", [
    ("x,y,-z", [[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
    ("z, y, x", [[0, 0, 1], [0, 1, 0], [1, 0, 0]]),
    ("-x,z,y", [[-1, 0, 0], [0, 0, 1], [0, 1, 0]]),
    ("1,0,0;0,0,1;0,-1,0", [[1, 0, 0], [0, 0, 1], [0, -1, 0]]),
    ("1 0 0 0 1 0 0 0 1", np.eye(3)),
], ids=["flip-z", "swap-xz", "z-up-file", "rows", "spaces"])
def test_axis_remap_specs(spec, expected):
    np.testing.assert_array_equal(parse_axis_remap(spec), np.asarray(expected, dtype=float))


@pytest.mark.parametrize("spec", ["x,x,z", "x,y", "a,b,c", "1,0,0;0,1,0", "0,0,0,0,0,0,0,0,0"],
                         ids=["repeated-axis", "two-axes", "letters", "six-numbers", "zero"])
def test_axis_remap_rejects(spec):
    with pytest.raises(TruthError, match="axis remap"):
        parse_axis_remap(spec)


def test_motive_csv_with_remap_mm_and_lost_frames(tmp_path, session):
    """A Motive take in mm whose Z points the other way and two other bodies; one frame lost."""
    truth = session.truth(with_phase=False)
    flip = np.diag([1.0, 1.0, -1.0])
    path = tmp_path / "Take 2026-12-13 10.15.02 AM.csv"
    path.write_text(motive_csv_text(truth, body="Ball", units="Millimeters", to_file=flip, lost_frames=(300,)))
    t = load_truth(path, axis_remap="x,y,-z", rigid_body="Ball")
    assert t.fmt == "motive" and t.rigid_body == "Ball"
    assert t.phase is None
    assert np.isnan(t.xyz[300]).all()
    ok = np.isfinite(t.xyz).all(axis=1)
    np.testing.assert_allclose(t.xyz[ok], truth.xyz[ok], atol=2e-6)
    np.testing.assert_allclose(t.times_s, truth.times_s, atol=1e-6)
    # The lost frame is bridged and the study's heuristic still finds the one shot.
    shots = gt_release.find_gt_releases(t)
    assert len(shots) == 1
    assert shots[0].t_gt_s == pytest.approx(0.8013, abs=12 / 240)
    # Without the remap the Z axis comes back mirrored.
    raw = load_truth(path, rigid_body="ball")  # names match case-insensitively
    np.testing.assert_allclose(raw.xyz[ok, 2], -truth.xyz[ok, 2], atol=2e-6)


def test_motive_metres_and_marker_pick(tmp_path, session):
    truth = session.truth(with_phase=False)
    path = tmp_path / "take_m.csv"
    path.write_text(motive_csv_text(truth, body="Ball", units="Meters"))
    t = load_truth(path, fmt="motive", rigid_body="Ball")
    np.testing.assert_allclose(t.xyz, truth.xyz, atol=2e-6)
    # A rigid body's marker can be picked by its name too (Motive calls them "Ball:Marker1").
    mk = load_truth(path, rigid_body="Ball:Marker2")
    np.testing.assert_allclose(mk.xyz - truth.xyz, np.tile([0.03, 0.095, -0.04], (len(truth), 1)), atol=2e-6)


def test_motive_units_guessed_when_header_is_missing(tmp_path, session):
    truth = session.truth(with_phase=False)
    text = motive_csv_text(truth, units="Millimeters")
    lines = text.splitlines()
    path = tmp_path / "no_meta.csv"
    path.write_text("\n".join(lines[2:]) + "\n")  # metadata line and blank line cut off
    t = load_truth(path, rigid_body="Ball")
    np.testing.assert_allclose(t.xyz, truth.xyz, atol=2e-6)


def test_motive_body_choice_errors(tmp_path, session):
    truth = session.truth(with_phase=False)
    path = tmp_path / "two.csv"
    path.write_text(motive_csv_text(truth))
    with pytest.raises(TruthError, match=r"2 rigid bodies; pick one with --rigid-body \(Hand, Ball\)"):
        load_truth(path)
    with pytest.raises(TruthError, match="no rigid body or marker named 'Basketball'; available: .*Ball"):
        load_truth(path, rigid_body="Basketball")


BAD_FILES = {
    "empty": ("", "the file is empty"),
    "unknown-header": ("t,a,b,c\n0,1,2,3\n", "unknown truth layout"),
    "not-a-number": ("time_s,x,y,z\n0,1,2,3\n0.004,1,two,3\n0.008,1,2,3\n", "line 3: not a number"),
    "short-row": ("time_s,x,y,z\n0,1,2,3\n0.004,1,2\n0.008,1,2,3\n", "line 3 has 3 fields"),
    "bad-phase": ("time_s,x,y,z,phase\n0,1,2,3,hand\n0.004,1,2,3,fly\n0.008,1,2,3,after\n", "phase 'fly'"),
    "duplicate-time": ("time_s,x,y,z\n0,1,2,3\n0.004,1,2,3\n0.004,1,2,3\n", "duplicate time"),
    "too-short": ("time_s,x,y,z\n0,1,2,3\n", "only 1 data rows"),
    "motive-no-columns": ("Format Version,1.23,Length Units,Meters\n\n,Type,Rigid Body\n", "column row"),
}


@pytest.mark.parametrize("name", list(BAD_FILES), ids=list(BAD_FILES))
def test_bad_truth_files(tmp_path, name):
    text, message = BAD_FILES[name]
    path = tmp_path / f"{name}.csv"
    path.write_text(text)
    with pytest.raises(TruthError, match=message):
        load_truth(path)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(TruthError, match="truth file not found"):
        load_truth(tmp_path / "nope.csv")
    path = tmp_path / "clip.mp4"
    path.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(TruthError, match="not a text CSV"):
        load_truth(path)


def test_uneven_sampling_is_refused(tmp_path):
    times = np.concatenate([np.arange(100) / 240, 100 / 240 + 0.02 + np.arange(100) / 240])
    path = tmp_path / "uneven.csv"
    path.write_text("time_s,x,y,z\n" + "".join(f"{t:.6f},0,1,0\n" for t in times))
    with pytest.raises(TruthError, match="not evenly spaced"):
        gt_release.find_gt_releases(load_truth(path))


def test_missing_rows_become_gaps():
    """The renderer writes rows only while a ball is in the scene: missing rows are gaps, not errors."""
    from worker.validation.truth_io import Truth, regrid

    session = Session([ShotSpec(1.0013), ShotSpec(3.7021)], 5.0)
    full = session.truth()
    keep = (full.times_s < 2.2) | (full.times_s >= 2.6)
    cut = Truth(full.times_s[keep], full.xyz[keep], full.phase[keep], "cut")
    assert cut.rate_hz == pytest.approx(240.0, rel=1e-9)
    grid = regrid(cut)
    assert len(grid) == len(full)
    assert np.isnan(grid.xyz[~keep]).all() and np.isfinite(grid.xyz[keep]).all()
    np.testing.assert_allclose(grid.times_s, full.times_s, atol=1e-9)
    assert [round(g.t_gt_s, 6) for g in gt_release.find_gt_releases(cut)] == \
        [round(g.t_gt_s, 6) for g in gt_release.find_gt_releases(full)]
