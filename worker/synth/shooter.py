"""A simple articulated shooter whose hand carries the ball until release and then follows through.

The figure is a set of 3D capsules (torso, head, upper arms, forearms, hands, legs; a chair when
seated) projected through the true lens and drawn with anti-aliased thick lines, ordered by depth
around the ball (painter's algorithm), so the ball can be partly hidden by the guide hand of a
left-handed shooter and the shooting hand is visibly in contact with the ball until release.

Motion, per shot: the wrist reaches to where the ball appears, follows the ball's carry exactly
(a fixed contact offset behind and below the ball), and after release follows through: ``abrupt``
shots stop the hand with a 35 ms time constant (sharp separation), ``fade`` shots decelerate it
smoothly (Gaussian velocity profile, 70 ms), then the arm holds briefly and is back at rest 0.75 s after release. The elbow
comes from two-link inverse kinematics with the elbow pointing down and out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from worker.synth.camera import TrueCamera
from worker.synth.physics import BallPath
from worker.synth.scene import Scene

SKIN = (135.0, 160.0, 200.0)
SHIRT = (150.0, 70.0, 35.0)
SHORTS = (45.0, 45.0, 50.0)
HAIR = (30.0, 35.0, 40.0)
SHOE = (230.0, 230.0, 230.0)
CHAIR = (70.0, 75.0, 80.0)
UPPER_ARM, FOREARM = 0.30, 0.27
Y = np.array([0.0, 1.0, 0.0])


def _smooth(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _ik_elbow(shoulder: np.ndarray, wrist: np.ndarray, pole: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(elbow, reachable wrist) for a two-link arm; the elbow bends toward ``pole`` (unit (3,))."""
    d = wrist - shoulder
    L = float(np.linalg.norm(d))
    reach = UPPER_ARM + FOREARM - 1e-4
    if L > reach:
        wrist = shoulder + d / L * reach
        d = wrist - shoulder
        L = reach
    u = d / max(L, 1e-9)
    a = (UPPER_ARM**2 - FOREARM**2 + L * L) / (2 * L)
    h = math.sqrt(max(UPPER_ARM**2 - a * a, 0.0))
    p = pole - (pole @ u) * u
    pn = float(np.linalg.norm(p))
    p = p / pn if pn > 1e-9 else np.cross(u, np.array([0.0, 0.0, 1.0]))
    return shoulder + a * u + h * p, wrist


@dataclass
class _ShotRig:
    path: BallPath
    h: np.ndarray          # horizontal flight direction
    right: np.ndarray      # the shooter's right (h x Y)
    side: float            # +1 right-handed, -1 left-handed
    shoulder_rel: np.ndarray  # shooting shoulder at release
    wrist_rel: np.ndarray
    rise: float            # body rise at release (standing shots come up onto the toes)
    t_show: float          # arm starts reaching for the ball
    t_rel: float


class Shooter:
    """Draws the shooter for every frame (``draw``)."""

    def __init__(self, scene: Scene, cam: TrueCamera, paths: list[BallPath]) -> None:
        self.cam = cam
        self.r_ball = scene.physics.radius_m
        self.seated = (scene.extras.stance or ("seated" if scene.background == "lab" else "standing")) == "seated"
        self.rigs = [self._rig(p) for p in paths]

    def _rig(self, p: BallPath) -> _ShotRig:
        az = math.radians(p.shot.azimuth_deg)
        h = np.array([math.cos(az), 0.0, math.sin(az)])
        right = np.cross(h, Y)
        side = 1.0 if p.shot.hand == "right" else -1.0
        w_rel = p.release_position_m + p.hand_contact
        shoulder_h = 0.98 if self.seated else 1.45
        reach = 0.93 * (UPPER_ARM + FOREARM)
        dy = w_rel[1] - shoulder_h
        rise = 0.0
        if dy > reach * 0.97:
            rise = dy - reach * 0.97 if not self.seated else 0.0
            dy = reach * 0.97
        dx = math.sqrt(max(reach * reach - dy * dy, 0.0))
        shoulder = np.array([w_rel[0], w_rel[1] - dy, w_rel[2]]) - dx * h
        return _ShotRig(p, h, right, side, shoulder, w_rel, min(rise, 0.15), p.t_start - 0.35, p.release_time_s)

    def _rig_at(self, t: float) -> tuple[_ShotRig, np.ndarray]:
        """The rig in charge at ``t`` and a body offset (3,) that walks the shooter smoothly from the
        previous shot's spot to this one's during the 0.4 s before the arm reaches for the ball."""
        k = 0
        for i, rig in enumerate(self.rigs):
            if t >= rig.t_show - 0.4:
                k = i
        rig = self.rigs[k]
        offset = np.zeros(3)
        if k > 0:
            prev = self.rigs[k - 1]
            s = _smooth((t - (rig.t_show - 0.4)) / 0.4)
            offset = (1.0 - s) * (prev.shoulder_rel - rig.shoulder_rel)
            offset[1] = 0.0  # standing height is set by the stance; only walk horizontally
        return rig, offset

    # ------------------------------------------------------------ pose

    def _pose(self, t: float) -> list[tuple[np.ndarray, np.ndarray, float, tuple[float, float, float], str]]:
        rig, walk = self._rig_at(t)
        p = rig.path
        tau = t - rig.t_rel
        # Body rise: up through the push, down after release.
        lift = rig.rise * (_smooth((t - p.set_time_s + 0.15) / 0.4) if tau <= 0 else 1.0 - _smooth(tau / 0.45))
        body = np.array([0.0, lift - rig.rise, 0.0]) + walk
        s_shoot = rig.shoulder_rel + body
        s_off = s_shoot - rig.side * 0.36 * rig.right
        neck = 0.5 * (s_shoot + s_off) + np.array([0.0, 0.08, 0.0]) - 0.04 * rig.h
        hip = 0.5 * (s_shoot + s_off) - np.array([0.0, 0.52, 0.0]) - 0.06 * rig.h
        head = neck + np.array([0.0, 0.17, 0.0]) + 0.03 * rig.h
        rest_shoot = hip + 0.25 * rig.h + rig.side * 0.2 * rig.right + np.array([0.0, 0.12 if self.seated else -0.05, 0.0])
        rest_off = hip + 0.25 * rig.h - rig.side * 0.2 * rig.right + np.array([0.0, 0.12 if self.seated else -0.05, 0.0])
        centre = p.position(np.array([min(max(t, p.t_start), p.release_time_s)]))[0]
        contact = p.hand_contact
        if t < p.t_start:
            g0 = p.position(np.array([p.t_start]))[0] + contact
            w = rest_shoot + (g0 - rest_shoot) * _smooth((t - rig.t_show) / (p.t_start - rig.t_show))
            go0 = p.position(np.array([p.t_start]))[0] - rig.side * (self.r_ball + 0.035) * rig.right
            wo = rest_off + (go0 - rest_off) * _smooth((t - rig.t_show) / (p.t_start - rig.t_show))
        elif tau <= 0:
            w = centre + contact + body * 0.0
            wo = centre - rig.side * (self.r_ball + 0.035) * rig.right
            if tau > -0.1:  # the guide hand comes off the ball just before release
                wo = wo - rig.side * 0.06 * _smooth((tau + 0.1) / 0.1) * rig.right
        else:
            v = rig.path.release_velocity_mps
            if p.shot.push == "abrupt":
                disp = v * 0.035 * (1.0 - math.exp(-tau / 0.035))
            else:
                tf = 0.07
                disp = v * tf * math.sqrt(math.pi) / 2 * math.erf(tau / tf)
            w_ft = rig.wrist_rel + disp
            back = _smooth((tau - 0.35) / 0.4)
            w = w_ft + (rest_shoot - w_ft) * back
            wo0 = rig.wrist_rel - contact - rig.side * (self.r_ball + 0.095) * rig.right
            wo = wo0 + (rest_off - wo0) * _smooth((tau - 0.1) / 0.45)
        pole_s = -Y * 0.7 + rig.side * 0.5 * rig.right - 0.2 * rig.h
        pole_o = -Y * 0.7 - rig.side * 0.5 * rig.right - 0.2 * rig.h
        e_s, w = _ik_elbow(s_shoot, w, pole_s / np.linalg.norm(pole_s))
        e_o, wo = _ik_elbow(s_off, wo, pole_o / np.linalg.norm(pole_o))
        # Hand: from the wrist toward the ball (under it while carrying), then flexed down.
        if t <= rig.t_rel and t >= p.t_start:
            to_ball = centre - w
            fing = w + 0.8 * to_ball + 0.02 * rig.h
        else:
            fwd = (w - e_s) / max(float(np.linalg.norm(w - e_s)), 1e-9)
            fing = w + 0.13 * (0.6 * fwd - 0.8 * Y if t > rig.t_rel else fwd)
        fo = wo + 0.1 * (wo - e_o) / max(float(np.linalg.norm(wo - e_o)), 1e-9)
        parts = [
            (hip, neck, 0.14, SHIRT, "torso"),
            (neck, head, 0.05, SKIN, "neck"),
            (head, head + 0.01 * Y, 0.11, SKIN, "head"),
            (head + 0.04 * Y - 0.05 * rig.h, head + 0.05 * Y - 0.06 * rig.h, 0.095, HAIR, "hair"),
            (s_shoot, e_s, 0.052, SHIRT if False else SKIN, "upper_arm"),
            (e_s, w, 0.042, SKIN, "forearm"),
            (w, fing, 0.038, SKIN, "hand"),
            (s_off, e_o, 0.052, SKIN, "upper_arm_off"),
            (e_o, wo, 0.042, SKIN, "forearm_off"),
            (wo, fo, 0.036, SKIN, "hand_off"),
            (s_shoot, s_off, 0.07, SHIRT, "shoulders"),
        ]
        for sgn in (1.0, -1.0):
            hp = hip + sgn * 0.1 * rig.right
            if self.seated:
                knee = np.array([hp[0], 0.5, hp[2]]) + 0.42 * rig.h
                ankle = np.array([knee[0], 0.08, knee[2]])
                parts += [(hp, knee, 0.075, SHORTS, "thigh"), (knee, ankle, 0.055, SKIN, "shin"),
                          (ankle, ankle + 0.18 * rig.h - 0.04 * Y, 0.045, SHOE, "foot")]
            else:
                # feet a little behind the hips (a shooter leans into the shot), heels up as the body rises
                heel = 0.06 * (lift / rig.rise if rig.rise > 1e-9 else 0.0)
                ankle = np.array([hp[0], 0.08 + heel, hp[2]]) - 0.12 * rig.h
                d = float(np.linalg.norm(hp - ankle))
                if d < 0.9:  # bent knees: the knee goes forward
                    half = 0.5 * (hp + ankle)
                    knee = half + rig.h * math.sqrt(max(0.45**2 - (d / 2) ** 2, 0.0))
                else:
                    knee = 0.5 * (hp + ankle)
                parts += [(hp, knee, 0.075, SHORTS, "thigh"), (knee, ankle, 0.055, SKIN, "shin"),
                          (ankle, ankle + 0.2 * rig.h - 0.03 * Y, 0.045, SHOE, "foot")]
        if self.seated:
            seat = hip + np.array([0.0, -0.04, 0.0])
            for sgn in (1.0, -1.0):
                leg_top = seat + sgn * 0.2 * rig.right - 0.1 * rig.h
                parts.append((np.array([leg_top[0], 0.0, leg_top[2]]), leg_top, 0.02, CHAIR, "chair_leg"))
                parts.append((seat + sgn * 0.2 * rig.right - 0.15 * rig.h, seat + sgn * 0.2 * rig.right + 0.3 * rig.h,
                              0.025, CHAIR, "chair_seat"))
            parts.append((seat - 0.2 * rig.h + 0.05 * Y, seat - 0.2 * rig.h + 0.5 * Y, 0.03, CHAIR, "chair_back"))
        return parts

    def wrist(self, t: float) -> np.ndarray:
        """float64 (3,) world position of the shooting wrist at time ``t`` (what a pose model's wrist
        keypoint should find), metres."""
        for a, _b, _r, _c, name in self._pose(t):
            if name == "hand":
                return np.asarray(a, dtype=np.float64)
        raise AssertionError("the pose has no shooting hand")

    # ------------------------------------------------------------ drawing

    def _draw_parts(self, img: np.ndarray, parts: list, order: list[int]) -> None:
        """Project all parts at once and draw those in ``order`` (far to near)."""
        if not order:
            return
        n_seg = 2
        pts = np.concatenate([np.linspace(parts[i][0], parts[i][1], n_seg + 1) for i in order])
        pc = self.cam.to_camera(pts)
        uv = self.cam.project(np.where(pc[:, 2:3] > 0.1, pts, np.nan))
        for k, i in enumerate(order):
            _a, _b, radius, colour, _n = parts[i]
            seg_uv = uv[k * (n_seg + 1):(k + 1) * (n_seg + 1)]
            if not np.all(np.isfinite(seg_uv)):
                continue
            z = float(np.mean(pc[k * (n_seg + 1):(k + 1) * (n_seg + 1), 2]))
            thick = max(1, int(round(2 * self.cam.focal * radius / z)))
            q = np.round(seg_uv * 16).astype(np.int32)
            dark = tuple(0.8 * c for c in colour)
            cv2.polylines(img, [q.reshape(-1, 1, 2)], False, dark, thick, cv2.LINE_AA, shift=4)
            if thick >= 6:  # a lighter core gives the limb some volume
                cv2.polylines(img, [q.reshape(-1, 1, 2)], False, colour, max(1, int(thick * 0.6)), cv2.LINE_AA,
                              shift=4)

    def draw(self, img: np.ndarray, t: float, balls: list, ball_renderer) -> None:
        """Draw the shooter and the given ball motions into ``img`` (uint8, in place), depth ordered."""
        parts = self._pose(t)
        depth = []
        for a, b, _r, _c, name in parts:
            z = float(np.mean(self.cam.to_camera(np.stack([a, b]))[:, 2]))
            if name in ("hand", "forearm"):
                z += 0.05  # the shooting hand and forearm are under and behind the ball they carry
            depth.append(z)
        ball_depths = []
        for m in balls:
            pos = m.position(np.array([t]))[0]
            ball_depths.append(float(self.cam.to_camera(pos[None])[0, 2]) if np.all(np.isfinite(pos)) else -1.0)
        items = [(z, 0, i) for i, z in enumerate(depth)] + [(z, 1, j) for j, z in enumerate(ball_depths) if z > 0]
        items.sort(key=lambda x: -x[0])
        run: list[int] = []
        for _z, kind, i in items:
            if kind == 0:
                run.append(i)
            else:
                self._draw_parts(img, parts, run)
                run = []
                ball_renderer.draw(img, balls[i], t)
        self._draw_parts(img, parts, run)
