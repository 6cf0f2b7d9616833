"""Court templates: rule-book geometry, names the engine relies on, and the study's mirrored lab points."""

from __future__ import annotations

import math

import numpy as np
import pytest

from web import court_templates as ct
from worker.pipeline.camera.calibration_file import RIM_NAME


@pytest.mark.parametrize(("template", "rim_x", "rim_y"), [
    (ct.FIBA, 4.225, 3.05),          # FIBA free-throw distance 4.225 m (5.80 - 1.575)
    (ct.NBA, 13.75 * ct.FT, 10 * ct.FT),  # 15 ft to the board + 9 in to the rim centre... = 13.75 ft
    (ct.NCAA, 13.75 * ct.FT, 10 * ct.FT),
    (ct.NFHS, 13.75 * ct.FT, 10 * ct.FT),
], ids=["fiba", "nba", "ncaa", "nfhs"])
def test_rim_centre_is_the_free_throw_distance(template: ct.CourtTemplate, rim_x: float, rim_y: float) -> None:
    rim = template.point("rim centre").world_m
    assert rim == pytest.approx((rim_x, rim_y, 0.0), abs=1e-9)
    assert template.rim_center_m == rim


@pytest.mark.parametrize("template", list(ct.TEMPLATES.values()), ids=list(ct.TEMPLATES))
def test_names_unique_and_only_the_rim_looks_like_a_rim(template: ct.CourtTemplate) -> None:
    names = [p.name for p in template.points]
    assert len(set(names)) == len(names)
    rim_like = [n for n in names if re_rim(n)]
    assert rim_like == (["rim centre"] if template.rim_center_m else [])
    for p in template.points:
        assert all(math.isfinite(v) for v in p.world_m)
        assert p.world_m[1] >= 0.0, "no point below the floor"


def re_rim(name: str) -> bool:
    # the pattern the engine uses to find the rim among calibration points
    return RIM_NAME.search(name) is not None


def test_lane_and_board_geometry_fiba() -> None:
    t = ct.FIBA
    left, right = t.point("FT line left end").world_m, t.point("FT line right end").world_m
    assert right[2] - left[2] == pytest.approx(4.90)
    assert left[2] < 0 < right[2], "Z is to the shooter's right"
    base = t.point("lane corner left (baseline)").world_m
    assert base[0] == pytest.approx(5.80)
    bl, tr = t.point("backboard bottom left").world_m, t.point("backboard top right").world_m
    assert (tr[1] - bl[1], tr[2] - bl[2]) == pytest.approx((1.05, 1.80))
    assert bl[0] == pytest.approx(5.80 - 1.20)
    # Three-point corner lines meet the arc 2.99 m from the end line (FIBA drawing).
    three = t.lines[3]
    assert three[1][0] == pytest.approx(5.80 - 2.99, abs=0.005)
    radii = [math.hypot(p[0] - 4.225, p[2]) for p in three[1:-1]]
    assert radii == pytest.approx([6.75] * len(radii))


def test_frame_is_right_handed_with_y_up() -> None:
    # X toward the basket, Y up, Z = X cross Y: the shooter's right.
    x = np.array(ct.FIBA.point("rim centre").world_m) * np.array([1, 0, 0])
    y = np.array([0.0, 1.0, 0.0])
    right = np.array(ct.FIBA.point("FT line right end").world_m)
    assert np.dot(np.cross(x, y), right) > 0


def test_study_lab_points_are_mirrored_in_z() -> None:
    raw = dict(ct.STUDY_LAB_RAW)
    for p in ct.STUDY_LAB.points:
        rx, ry, rz = raw[p.name]
        assert p.world_m == (rx, ry, -rz)
    # Appendix C: P2 left back is about 1.96 m from P1 along the study's +Z (away from the camera),
    # so in our right-handed frame it lies toward -Z.
    assert ct.STUDY_LAB.point("P2 left back").world_m[2] == pytest.approx(-1.955751)
    assert ct.mirror_z(ct.mirror_z((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)


def test_templates_json_round_trip() -> None:
    data = ct.templates_json()
    assert [t["id"] for t in data] == list(ct.TEMPLATES)
    fiba = data[0]
    assert {p["name"] for p in fiba["points"]} == {p.name for p in ct.FIBA.points}
    assert all(len(v) == 3 for line in fiba["lines"] for v in line)
    with pytest.raises(KeyError, match="known"):
        ct.get_template("wnba")
