"""The one reader of ``monoshot.result/1``: a document the engine built reads back as the same figures,
and a wrong schema or a shot without a required key is a ``ResultError`` that names the key.

The document is the engine's own: a free throw of tests/pipeline/fit_helpers.py (truth integrated with
solve_ivp, imaged through OpenCV) tracked as observations, calibrated from court points clicked through
the true camera (the rim named, so the shot has its rim crossing) and run through
``analyze.build_document`` (release, fit, uncertainty, shot decision; no video decoding).
"""

from __future__ import annotations

import copy
import json
from fractions import Fraction
from typing import Any

import cv2
import numpy as np
import pytest

from tests.pipeline import fit_helpers as fh
from worker.pipeline.errors import PipelineError, ResultError, TruthError
from worker.pipeline.result import (
    HEADLINE,
    SCHEMA,
    ResultDocument,
    ShotDocument,
    read_document,
    read_shot,
    require,
    shot_numbers,
    trajectory,
)
from worker.pipeline.result.schema import ReleaseDocument
from worker.pipeline.types import PipelineConfig, VideoInfo
from worker.results import ResultFormatError, shot_rows
from worker.validation.validate import parse_result

# Court marks, the rim and the backboard (metres; X toward the basket, Y up).
COURT = [("baseline centre", (0, 0, 0)), ("lane near left", (0, 0, -2.45)), ("lane near right", (0, 0, 2.45)),
         ("lane far left", (5.8, 0, -2.45)), ("lane far right", (5.8, 0, 2.45)), ("rim centre", (4.19, 3.05, 0)),
         ("board bottom left", (5.0, 2.9, -0.9)), ("board bottom right", (5.0, 2.9, 0.9)),
         ("board top left", (5.0, 3.95, -0.9)), ("board top right", (5.0, 3.95, 0.9)),
         ("mid left", (2.9, 0, -2.45)), ("mid right", (2.9, 0, 2.45))]


@pytest.fixture(scope="module")
def doc() -> dict[str, Any]:
    from worker.pipeline import analyze

    geom = fh.court_geometry()
    shot = fh.make_shot(geom, np.random.default_rng(9), noise_px=0.5)
    intr = geom.pose.intrinsics
    world = np.array([p for _, p in COURT], dtype=float)
    uv = cv2.projectPoints(world, geom.pose.rvec, geom.pose.tvec, intr.K, intr.dist_array)[0].reshape(-1, 2)
    w, h = intr.image_size
    calib = {"image_size": [w, h],
             "intrinsics": {"model": "pinhole", "fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy,
                            "dist": list(intr.dist)},
             "points": [{"name": name, "world": [float(c) for c in p], "image": [float(c) for c in q]}
                        for (name, p), q in zip(COURT, uv, strict=True) if 0 < q[0] < w - 1 and 0 < q[1] < h - 1]}
    ci, report = analyze.prepare_calibration(calib, None)
    info = VideoInfo(fps=Fraction(60), frame_count=200, width=w, height=h, duration_s=200 / 60)
    out = analyze.build_document(info, ci, report, list(shot.flight.observations), PipelineConfig())
    assert len(out["shots"]) == 1 and out["shots"][0]["rim"] is not None, out["warnings"]
    # what the service stores and serves: the document through JSON
    return json.loads(json.dumps(out))


def test_the_schema_describes_what_the_engine_writes(doc: dict[str, Any]) -> None:
    for typed, got in ((ResultDocument, doc), (ShotDocument, doc["shots"][0]),
                       (ReleaseDocument, doc["shots"][0]["release"])):
        keys = set(typed.__required_keys__) | set(typed.__optional_keys__)
        assert set(typed.__required_keys__) <= set(got), (typed.__name__, set(typed.__required_keys__) - set(got))
        assert set(got) <= keys, (typed.__name__, set(got) - keys)
    assert doc["schema"] == SCHEMA == "monoshot.result/1"


def test_an_engine_document_reads_back_as_its_own_figures(doc: dict[str, Any]) -> None:
    assert read_document(doc) is doc
    s = doc["shots"][0]
    assert read_shot(s, 0) is s
    n = require(shot_numbers(s, 0), *HEADLINE)
    rel, unc = s["release"], s["uncertainty"]
    assert n.index == 0
    assert n.release_frame == rel["frame"] and isinstance(n.release_frame, int)
    assert n.release_time_s == rel["time_s"]
    assert n.release_position_m == tuple(rel["position_m"])
    assert n.release_velocity_mps == tuple(rel["velocity_mps"])
    assert n.release_height_m == rel["height_m"] == rel["position_m"][1]
    assert n.release_confidence == rel["confidence"] and n.release_method == rel["method"]
    assert (n.speed_mps, n.elevation_deg, n.azimuth_deg) == (s["speed_mps"], s["elevation_deg"], s["azimuth_deg"])
    assert (n.speed_sigma_mps, n.elevation_sigma_deg, n.azimuth_sigma_deg) == (
        unc["speed_mps"], unc["elevation_deg"], unc["azimuth_deg"])
    assert n.speed_sigma_mps is not None and n.speed_sigma_mps > 0
    assert n.position_sigma_m == tuple(unc["position_m"])
    assert n.entry_angle_deg == s["rim"]["entry_angle_deg"]
    assert n.apex_height_m == s["apex_height_m"]
    assert n.rmse_px == s["fit"]["rmse_px"] and n.fit_method == s["fit"]["method"] == "reprojection"
    flight = trajectory(s, 0)
    assert list(flight.frames) == [p["frame"] for p in s["trajectory"]]
    assert flight.time_s.tolist() == [p["time_s"] for p in s["trajectory"]]
    assert flight.position_m.tolist() == [p["position_m"] for p in s["trajectory"]]
    # the fitted flight peaks where the document says it does (to the frame's sampling)
    assert n.apex_height_m == pytest.approx(float(flight.position_m[:, 1].max()), abs=0.01)


def test_the_three_readers_agree_with_the_document(doc: dict[str, Any]) -> None:
    s = doc["shots"][0]
    row = shot_rows(doc, job_id="j", video_id="v", calibration_id="c")[0]
    assert (row["release_frame"], row["release_time_s"]) == (s["release"]["frame"], s["release"]["time_s"])
    assert [row["release_x_m"], row["release_y_m"], row["release_z_m"]] == s["release"]["position_m"]
    assert row["release_height_m"] == s["release"]["height_m"]
    assert (row["speed_mps"], row["elevation_deg"], row["azimuth_deg"]) == (
        s["speed_mps"], s["elevation_deg"], s["azimuth_deg"])
    assert row["speed_unc_mps"] == s["uncertainty"]["speed_mps"]
    assert row["entry_angle_deg"] == s["rim"]["entry_angle_deg"] and row["apex_height_m"] == s["apex_height_m"]
    assert row["rmse_px"] == s["fit"]["rmse_px"] and row["method"] == "reprojection"
    (mono,) = parse_result(doc, offset_s=0.25)
    assert mono.t_release_s == s["release"]["time_s"] + 0.25
    assert mono.p0_m is not None and mono.p0_m.tolist() == s["release"]["position_m"]
    assert mono.v0_mps is not None and mono.v0_mps.tolist() == s["release"]["velocity_mps"]
    assert mono.speed_mps == s["speed_mps"]
    assert mono.traj_xyz.tolist() == [p["position_m"] for p in s["trajectory"]]
    assert mono.traj_t_s.tolist() == [p["time_s"] + 0.25 for p in s["trajectory"]]


@pytest.mark.parametrize("schema", ["monoshot.result/2", "other/1", None])
def test_a_wrong_schema_is_a_result_error(doc: dict[str, Any], schema: str | None) -> None:
    bad = {**doc, "schema": schema}
    with pytest.raises(ResultError, match=rf"schema {schema!r} is not monoshot\.result/1") as info:
        read_document(bad)
    assert isinstance(info.value, PipelineError) and info.value.code == "result_invalid"
    with pytest.raises(ResultFormatError, match="is not monoshot.result/1"):
        shot_rows(bad, job_id="j", video_id="v", calibration_id="c")


def test_validation_reads_any_version_of_the_schema(doc: dict[str, Any]) -> None:
    assert read_document({**doc, "schema": "monoshot.result/2"}, any_version=True)["shots"] == doc["shots"]
    assert read_document({"shots": []}, any_version=True) == {"shots": []}
    with pytest.raises(ResultError, match="'other/1' is not a monoshot result"):
        read_document({**doc, "schema": "other/1"}, any_version=True)
    with pytest.raises(ResultError, match="no 'shots' list"):
        read_document({"schema": SCHEMA})
    with pytest.raises(ResultError, match="not a JSON object"):
        read_document([doc])


def _without(doc: dict[str, Any], *path: str) -> dict[str, Any]:
    bad = copy.deepcopy(doc)
    node = bad["shots"][0]
    for key in path[:-1]:
        node = node[key]
    del node[path[-1]]
    return bad


def test_a_shot_without_its_release_time_is_a_result_error(doc: dict[str, Any]) -> None:
    bad = _without(doc, "release", "time_s")
    with pytest.raises(ResultError, match=r"^shots\[0\]\.release\.time_s is missing$"):
        read_shot(bad["shots"][0], 0)
    with pytest.raises(ResultError, match=r"^shots\[0\]\.release\.time_s is missing or not a finite number$"):
        require(shot_numbers(bad["shots"][0], 0), *HEADLINE)
    with pytest.raises(ResultFormatError, match=r"shots\[0\]\.release\.time_s is missing"):
        shot_rows(bad, job_id="j", video_id="v", calibration_id="c")
    with pytest.raises(TruthError, match=r"^result: shots\[0\]\.release\.time_s is missing$"):
        parse_result(bad)


@pytest.mark.parametrize("path,message", [
    (("speed_mps",), r"^shots\[0\]\.speed_mps is missing or not a finite number$"),
    (("azimuth_deg",), r"^shots\[0\]\.azimuth_deg is missing or not a finite number$"),
    (("release", "position_m"), r"^shots\[0\]\.release\.position_m must be \[x, y, z\]: 3 finite numbers$"),
], ids=["speed", "azimuth", "position"])
def test_a_shot_without_a_headline_figure_is_a_result_error(doc: dict[str, Any], path: tuple[str, ...],
                                                             message: str) -> None:
    bad = _without(doc, *path)
    n = shot_numbers(bad["shots"][0], 0)
    assert getattr(n, {"position_m": "release_position_m"}.get(path[-1], path[-1])) is None
    with pytest.raises(ResultError, match=message):
        require(n, *HEADLINE)
    with pytest.raises(ResultFormatError, match=message.lstrip("^")):
        shot_rows(bad, job_id="j", video_id="v", calibration_id="c")


def test_a_non_finite_figure_reads_as_none_and_a_strict_read_names_it(doc: dict[str, Any]) -> None:
    bad = copy.deepcopy(doc)
    bad["shots"][0]["elevation_deg"] = float("nan")
    bad["shots"][0]["uncertainty"]["speed_mps"] = None
    n = shot_numbers(bad["shots"][0], 0)
    assert n.elevation_deg is None and n.speed_sigma_mps is None and n.speed_mps == doc["shots"][0]["speed_mps"]
    with pytest.raises(ResultError, match=r"shots\[0\]\.elevation_deg must be a finite number, got nan"):
        read_shot(bad["shots"][0], 0)
    with pytest.raises(ResultError, match=r"^shots\[3\] is not an object$"):
        shot_numbers([1, 2], 3)


def test_fallbacks_for_the_entry_angle_and_the_apex(doc: dict[str, Any]) -> None:
    s = copy.deepcopy(doc["shots"][0])
    top = max(p["position_m"][1] for p in s["trajectory"])
    del s["apex_height_m"]
    assert shot_numbers(s).apex_height_m == top
    s["rim"] = None
    assert shot_numbers(s).entry_angle_deg is None
    s["entry_angle_deg"] = -41.0          # an older document's own key, used only without a rim crossing
    assert shot_numbers(s).entry_angle_deg == -41.0
    s["rim"] = {"entry_angle_deg": -44.5}
    assert shot_numbers(s).entry_angle_deg == -44.5


def test_a_broken_trajectory_sample_is_named(doc: dict[str, Any]) -> None:
    s = copy.deepcopy(doc["shots"][0])
    s["trajectory"][2]["position_m"] = [1.0, 2.0]
    with pytest.raises(ResultError, match=r"shots\[5\]\.trajectory\[2\]\.position_m must be 3 finite numbers"):
        trajectory(s, 5)
    with pytest.raises(ResultError, match=r"shots\[5\]\.trajectory\[2\]\.position_m must be 3 finite numbers"):
        read_shot(s, 5)
