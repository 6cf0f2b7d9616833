"""The renderer's hard hand (docs/scenes.md, "The hard hand"): fingers over the held ball, two-hand set
shots, a follow-through that stays near the ball; the truth stays exact."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from tests.pipeline.synth_helpers import small_lab_scene, variant
from worker.pipeline.errors import SceneError
from worker.synth.clip import SceneRender, load_scene, release_frame

REPO = Path(__file__).resolve().parents[2]
R_BALL = 0.12


def _scene(**shot: object) -> dict:
    """The small lab (640x360, 60 fps, one abrupt shot released at 0.9 s) with hand options on its shot."""
    base = small_lab_scene(duration_s=1.4)
    return variant(base, **{f"shots.0.{k}": v for k, v in shot.items()})


@pytest.fixture(scope="module")
def renders() -> dict[str, SceneRender]:
    return {
        "plain": SceneRender(load_scene(_scene())),
        "cover40": SceneRender(load_scene(_scene(finger_cover=0.4))),
        "cover25": SceneRender(load_scene(_scene(finger_cover=0.25))),
        "two_hand30": SceneRender(load_scene(_scene(finger_cover=0.3, two_hand=True))),
        "two_hand0": SceneRender(load_scene(_scene(two_hand=True))),
        "one_hand30": SceneRender(load_scene(_scene(finger_cover=0.3))),
        "near": SceneRender(load_scene(_scene(follow_through="near"))),
        "near_two_hand": SceneRender(load_scene(_scene(follow_through="near", two_hand=True))),
    }


def _disc(sr: SceneRender, i: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(pixel mask of the ball's image at the TRUTH position, the projected centre (2,), the image's
    equivalent radius px): the ball renderer's own coverage over 0.5, alone (off axis the image is an
    ellipse larger than f r / D)."""
    t = sr.frame_time(i)
    out = sr.ball.coverage_and_colour(sr.motions[0], t)
    assert out is not None
    (r0, r1, c0, c1), alpha, _colour = out
    mask = np.zeros(sr.background.shape[:2], dtype=bool)
    mask[r0:r1, c0:c1] = alpha > 0.5
    uv = sr.cam.project(sr.paths[0].position(np.array([t])))[0]
    return mask, uv, math.sqrt(float(mask.sum()) / math.pi)


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pixels that differ by about half the contrast of skin on the ball or more (anti-aliased edges count half)."""
    return np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2) > 25


def _orange(img: np.ndarray) -> np.ndarray:
    b, g, r = (img[..., k].astype(np.float32) for k in range(3))
    return (r > 60) & (b < 0.45 * r) & (g < 0.65 * r)


def _held_frames(sr: SceneRender) -> list[int]:
    """Frames at the set point and through the push (the ball is held), before the release frame."""
    p = sr.paths[0]
    rf = release_frame(p.release_time_s, sr.fps)
    first = int(math.ceil(p.set_time_s * float(sr.fps)))
    return [first, (first + rf) // 2, rf - 2]


@pytest.mark.parametrize("name, cover", [("cover40", 0.4), ("cover25", 0.25)], ids=["40pct", "25pct"])
def test_fingers_hide_the_asked_fraction_of_the_held_ball(renders: dict[str, SceneRender], name: str,
                                                           cover: float) -> None:
    sr, plain = renders[name], renders["plain"]
    for i in _held_frames(sr):
        a, b = sr.frame(i, noise=False), plain.frame(i, noise=False)
        disc, _uv, rho = _disc(sr, i)
        assert rho > 8, "the test needs a ball of some size"
        hidden = float(_changed(a, b)[disc].mean())
        assert hidden == pytest.approx(cover, abs=0.05), f"frame {i}: {hidden:.3f} of the disc hidden"
        visible = float(_orange(a)[disc].sum()) / float(_orange(b)[disc].sum())
        assert visible == pytest.approx(1.0 - cover, abs=0.07), f"frame {i}: {visible:.3f} of the orange visible"
        # the renderer's own figure is the asked one
        assert sr.shooter is not None
        assert sr.shooter.draw_fingers(b.copy(), sr.frame_time(i)) == pytest.approx(cover, abs=0.01)


def test_fingers_lift_off_at_release(renders: dict[str, SceneRender]) -> None:
    """From the release frame on, nothing differs from the same shot without fingers."""
    sr, plain = renders["cover40"], renders["plain"]
    rf = release_frame(sr.paths[0].release_time_s, sr.fps)
    assert _changed(sr.frame(rf - 1, noise=False), plain.frame(rf - 1, noise=False)).any()
    for i in (rf, rf + 1, rf + 3):
        assert np.array_equal(sr.frame(i, noise=False), plain.frame(i, noise=False)), f"frame {i - rf:+d} after release"


def test_hand_options_leave_the_truth_unchanged(renders: dict[str, SceneRender]) -> None:
    plain = renders["plain"]
    every = SceneRender(load_scene(_scene(finger_cover=0.5, two_hand=True, follow_through="near")))
    assert every.truth_rows() == plain.truth_rows()
    a, b = every.shots_doc(), plain.shots_doc()
    hard = a["shots"][0].pop("hard_hand")
    assert hard == {"finger_cover": 0.5, "two_hand": True, "follow_through": "near"}
    assert a == b  # release time, release frame, release state: all as without the options
    assert "hard_hand" not in b["shots"][0]
    assert b["shots"][0]["release_frame"] == release_frame(0.9, Fraction(60))
    # the defaults written out are the defaults
    explicit = SceneRender(load_scene(_scene(finger_cover=0.0, two_hand=False, follow_through="away")))
    rf = release_frame(0.9, Fraction(60))
    for i in (rf - 10, rf + 2):
        assert np.array_equal(explicit.frame(i), plain.frame(i))


def _hidden_angles(sr: SceneRender, plain: SceneRender, i: int) -> tuple[np.ndarray, float]:
    """Angles (rad) of the hidden disc pixels about the ball's image centre, and the hidden fraction."""
    disc, uv, _rho = _disc(sr, i)
    hid = _changed(sr.frame(i, noise=False), plain.frame(i, noise=False)) & disc
    yy, xx = np.nonzero(hid)
    return np.arctan2(yy - uv[1], xx - uv[0]), float(hid.sum()) / float(disc.sum())


def test_two_hand_shot_draws_a_second_hand(renders: dict[str, SceneRender]) -> None:
    two, one = renders["two_hand30"], renders["one_hand30"]
    i = _held_frames(two)[1]
    assert two.shooter is not None
    layout = two.shooter.finger_layout(two.frame_time(i))
    assert layout is not None and len(layout[2]) == 2
    d_a = layout[2][0][0]
    spread = {}
    for name, sr, bare in (("one", one, renders["plain"]), ("two", two, renders["two_hand0"])):
        ang, frac = _hidden_angles(sr, bare, i)
        assert frac == pytest.approx(0.3, abs=0.05)
        off = np.abs(np.angle(np.exp(1j * (ang - math.atan2(d_a[1], d_a[0])))))
        spread[name] = float(np.mean(off > math.radians(75)))
    assert spread["one"] < 0.05, "one hand: the fingers come from the shooting wrist's side only"
    assert spread["two"] > 0.25, "two hands: a second group of fingers on another side of the ball"
    # the second hand stays on the ball until release (a one-hand shot's guide hand comes off before)
    p = two.paths[0]
    for sr, lo, hi in ((two, 0.0, 0.05), (one, 0.075, 1.0)):
        t = p.release_time_s - 0.02
        parts = {n: a for a, _b, _r, _c, n in sr.shooter._pose(t)}  # type: ignore[union-attr]
        gap = float(np.linalg.norm(parts["hand_off"] - p.position(np.array([t]))[0])) - R_BALL
        assert lo <= gap <= hi, f"second wrist {gap:.3f} m off the ball's surface 20 ms before release"


def _segment_gap(a: np.ndarray, b: np.ndarray, radius: float, centre: np.ndarray) -> float:
    """Distance (m) from a capsule's surface to the ball's surface (negative: they overlap)."""
    ab = b - a
    u = float(np.clip((centre - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(a + u * ab - centre)) - radius - R_BALL


def _hand_gap(sr: SceneRender, t: float, names: tuple[str, ...]) -> float:
    c = sr.paths[0].position(np.array([t]))[0]
    assert sr.shooter is not None
    return min(_segment_gap(a, b, r, c) for a, b, r, _c, n in sr.shooter._pose(t) if n in names)


@pytest.mark.parametrize("name", ["near", "near_two_hand"])
def test_near_follow_through_stays_near_the_ball_without_touching_it(renders: dict[str, SceneRender],
                                                                      name: str) -> None:
    sr, away = renders[name], renders["plain"]
    t_rel = sr.paths[0].release_time_s
    hands = ("hand", "forearm", "hand_off", "forearm_off")
    taus = np.arange(0.001, 0.2, 0.002)
    gaps = np.array([_hand_gap(sr, t_rel + tau, hands) for tau in taus])
    assert np.all(gaps > 0.0), f"a hand touches the ball {taus[np.argmin(gaps)] * 1e3:.0f} ms after release"
    shooting = np.array([_hand_gap(sr, t_rel + tau, ("hand", "forearm")) for tau in taus])
    assert np.all(shooting[taus <= 0.07] < 0.25 * R_BALL)  # within a quarter radius for 70 ms (4 frames at 60 fps)
    assert np.all(shooting[taus <= 0.1] < 2 * R_BALL)
    assert shooting[-1] > 2 * R_BALL  # and then the ball gets away
    # the default follow-through lets the ball go: over a radius away after 40 ms
    assert _hand_gap(away, t_rel + 0.04, ("hand", "forearm")) > R_BALL
    # in the image: the hand right next to the ball three frames after release (pixels that differ from
    # the same frame without a shooter, in the ring out to 1.5 image radii), far fewer without it
    rf = release_frame(t_rel, sr.fps)
    alone = SceneRender(load_scene(variant(_scene(), **{"extras.shooter": False})))
    empty = alone.frame(rf + 3, noise=False)
    disc, uv, rho = _disc(alone, rf + 3)
    h, w = disc.shape
    yy, xx = np.mgrid[0:h, 0:w]
    ring = ((xx - uv[0]) ** 2 + (yy - uv[1]) ** 2 <= (1.5 * rho) ** 2) & ~disc

    def hand_near(s: SceneRender) -> int:
        return int((_changed(s.frame(rf + 3, noise=False), empty) & ring).sum())

    assert hand_near(sr) > 0.1 * ring.sum()
    assert hand_near(sr) > 4 * max(hand_near(away), 10)


@pytest.mark.parametrize(("change", "needle"), [
    ({"shots.0.finger_cover": 0.7}, "shots[0].finger_cover"),
    ({"shots.0.finger_cover": -0.1}, "shots[0].finger_cover"),
    ({"shots.0.two_hand": "yes"}, "shots[0].two_hand"),
    ({"shots.0.follow_through": "stay"}, "shots[0].follow_through"),
], ids=["cover-too-high", "cover-negative", "two-hand-not-bool", "follow-unknown"])
def test_bad_hand_options_name_the_field(change: dict, needle: str) -> None:
    with pytest.raises(SceneError) as exc:
        load_scene(variant(small_lab_scene(), **change))
    assert needle in str(exc.value)


def test_hard_hand_scenes_cover_the_suite() -> None:
    """bench/scenes_hard: 20-50 % fingers, two-hand and near shots, 30 and 60 fps, 720p and 1080p, slow
    shutters and low bitrates, short scenes."""
    paths = sorted((REPO / "bench" / "scenes_hard").glob("*.json"))
    assert 4 <= len(paths) <= 6
    scenes = [load_scene(p) for p in paths]
    shots = [s for sc in scenes for s in sc.shots]
    assert all(4 <= len(sc.shots) <= 6 and sc.duration_s <= 15 for sc in scenes)
    assert all(0.2 <= s.finger_cover <= 0.5 for s in shots)
    assert min(s.finger_cover for s in shots) == 0.2 and max(s.finger_cover for s in shots) == 0.5
    assert sum(s.two_hand for s in shots) >= 5 and sum(s.follow_through == "near" for s in shots) >= 8
    assert {round(float(sc.camera.fps)) for sc in scenes} == {30, 60}
    assert {sc.camera.height for sc in scenes} == {720, 1080}
    assert all(28 <= sc.extras.crf <= 32 for sc in scenes)
    assert all(1 / 120 - 1e-9 <= sc.camera.exposure_s <= 1 / 60 + 1e-9 for sc in scenes)
    for p in paths:
        assert "x_end_m" in json.loads(p.read_text()).get("validation", {})
