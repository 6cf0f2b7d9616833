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

The hard hand (docs/scenes.md, "The hard hand"), per shot: ``finger_cover`` draws finger shapes over
the held ball that hide that fraction of its image disc until release; ``two_hand`` keeps the second
hand on the ball's side until release (with a second group of fingers over the ball) and lets it
follow through with the ball; ``follow_through: near`` places the shoulder so that the arm can
extend two ball radii along the release velocity after release, with the fingers pointing at the
ball 1 cm off its surface. None of these changes the ball's path: the release stays where contact ends.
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
NEAR_REACH = 0.98 * (UPPER_ARM + FOREARM)  # the reach a near follow-through or a two-hand hold may ask (elbow a little bent)
FINGER_GAP_M = 0.01   # a near follow-through's fingertips hover this far off the ball's surface
HAND_RADIUS_M, HAND_OFF_RADIUS_M = 0.038, 0.036
OFF_SHOULDER_M = 0.36  # the second shoulder's distance from the shooting one
TWO_HAND_GAP_M = 0.045  # a two-hand shot's second wrist from the ball's surface (its 0.042 m forearm stays clear)
# Finger shapes over the held ball, in ball image radii (rho) from the ball's image centre: a palm
# outside the disc toward the wrist, fingers fanning from it across the disc; their length is
# solved per frame so that they hide exactly the shot's finger_cover of the disc.
PALM_OFFSET, PALM_RADIUS = 1.6, 0.7
FINGER_ANGLES_DEG = (-27.0, -9.0, 9.0, 27.0)
FINGER_START, FINGER_MAX_LEN, FINGER_WIDTH = 0.45, 2.1, 0.36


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
    jump: float = 0.0      # the part of ``rise`` that lifts the feet off the floor (a near follow-through)
    v_hat: np.ndarray | None = None  # unit release velocity (a near follow-through's direction), or None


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
        rise = min(rise, 0.15)
        speed = float(np.linalg.norm(p.release_velocity_mps))
        v_hat = p.release_velocity_mps / speed if p.shot.follow_through == "near" and speed > 1e-6 else None
        off = -side * OFF_SHOULDER_M * right  # the second shoulder, from the shooting one
        targets: list[tuple[np.ndarray, np.ndarray]] = []  # (shoulder offset, wrist the arm must reach)
        if v_hat is not None:  # a near follow-through: the wrist extends 2 ball radii along the release velocity
            targets.append((np.zeros(3), w_rel + 2.0 * self.r_ball * v_hat))
        if p.shot.two_hand:  # the second hand holds the ball's side until release (and follows through)
            wo_rel = p.release_position_m - side * (self.r_ball + TWO_HAND_GAP_M) * right
            targets.append((off, wo_rel))
            if v_hat is not None:
                targets.append((off, wo_rel + 2.0 * self.r_ball * v_hat))
        if not targets:
            return _ShotRig(p, h, right, side, shoulder, w_rel, rise, p.t_start - 0.35, p.release_time_s)
        # Move the shoulders (the body) toward the ball until every target is within reach: the arm is
        # more bent at release. A seated shooter leans forward; a standing one also comes up by that
        # much more during the push (its feet leave the floor: a jump shot).
        if self.seated:
            direction = h
        elif v_hat is not None:
            direction = v_hat
        else:
            d = targets[0][1] - (shoulder + off)
            direction = d / float(np.linalg.norm(d))

        def reachable(delta: float) -> bool:
            return all(float(np.linalg.norm(tw - (shoulder + delta * direction + so))) <= NEAR_REACH
                       for so, tw in targets)

        lo, hi = 0.0, 0.5
        if not reachable(lo):
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if reachable(mid) else (mid, hi)
            lo = hi
        shoulder = shoulder + lo * direction
        jump = 0.0 if self.seated else max(0.0, lo * float(direction[1]))
        return _ShotRig(p, h, right, side, shoulder, w_rel, rise + jump, p.t_start - 0.35, p.release_time_s,
                        jump, v_hat)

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
        s_off = s_shoot - rig.side * OFF_SHOULDER_M * rig.right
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
            if p.shot.two_hand:  # the second hand stays on the ball's side, its forearm clear of the ball
                wo = centre - rig.side * (self.r_ball + TWO_HAND_GAP_M) * rig.right
            else:
                wo = centre - rig.side * (self.r_ball + 0.035) * rig.right
                if tau > -0.1:  # the guide hand comes off the ball just before release
                    wo = wo - rig.side * 0.06 * _smooth((tau + 0.1) / 0.1) * rig.right
        else:
            v = rig.path.release_velocity_mps
            if rig.v_hat is not None:
                # near: the wrist keeps the ball's speed at first and extends 2 ball radii along its path
                reach = 2.0 * self.r_ball
                disp = rig.v_hat * reach * (1.0 - math.exp(-float(np.linalg.norm(v)) * tau / reach))
            elif p.shot.push == "abrupt":
                disp = v * 0.035 * (1.0 - math.exp(-tau / 0.035))
            else:
                tf = 0.07
                disp = v * tf * math.sqrt(math.pi) / 2 * math.erf(tau / tf)
            w_ft = rig.wrist_rel + disp
            back = _smooth((tau - 0.35) / 0.4)
            w = w_ft + (rest_shoot - w_ft) * back
            if p.shot.two_hand:  # the second hand pushed too: it follows through like the shooting hand
                wo_ft = rig.wrist_rel - contact - rig.side * (self.r_ball + TWO_HAND_GAP_M) * rig.right + disp
                wo = wo_ft + (rest_off - wo_ft) * back
            else:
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
        if tau > 0 and (rig.v_hat is not None or p.shot.two_hand):
            # Hands that stay near the flying ball point their fingers at it and stop 1 cm short of
            # its surface (they never touch it after release), then flex as the ball gets away.
            ball = p.position(np.array([t]))[0]
            k = _smooth((tau - 0.12) / 0.1)
            if np.all(np.isfinite(ball)) and k < 1.0:
                if rig.v_hat is not None:
                    fing = (1.0 - k) * self._short_of_ball(w, ball, 0.13, HAND_RADIUS_M) + k * fing
                fo = (1.0 - k) * self._short_of_ball(wo, ball, 0.1, HAND_OFF_RADIUS_M) + k * fo
        parts = [
            (hip, neck, 0.14, SHIRT, "torso"),
            (neck, head, 0.05, SKIN, "neck"),
            (head, head + 0.01 * Y, 0.11, SKIN, "head"),
            (head + 0.04 * Y - 0.05 * rig.h, head + 0.05 * Y - 0.06 * rig.h, 0.095, HAIR, "hair"),
            (s_shoot, e_s, 0.052, SHIRT if False else SKIN, "upper_arm"),
            (e_s, w, 0.042, SKIN, "forearm"),
            (w, fing, HAND_RADIUS_M, SKIN, "hand"),
            (s_off, e_o, 0.052, SKIN, "upper_arm_off"),
            (e_o, wo, 0.042, SKIN, "forearm_off"),
            (wo, fo, HAND_OFF_RADIUS_M, SKIN, "hand_off"),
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
                if rig.jump > 0:  # a near follow-through's extra rise is a jump
                    ankle[1] += max(0.0, lift - (rig.rise - rig.jump))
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

    def _short_of_ball(self, wrist: np.ndarray, ball: np.ndarray, length: float, radius: float) -> np.ndarray:
        """The fingertip of a hand at ``wrist`` pointing at the ball, at most ``length`` long and
        ending ``FINGER_GAP_M`` off the ball's surface (world metres)."""
        d = ball - wrist
        n = float(np.linalg.norm(d))
        reach = min(length, max(n - self.r_ball - radius - FINGER_GAP_M, 0.0))
        return wrist + d / max(n, 1e-9) * reach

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
        rig, _walk = self._rig_at(t)
        held = rig.path if rig.path.shot.finger_cover > 0 and rig.path.t_start <= t < rig.t_rel else None
        run: list[int] = []
        for _z, kind, i in items:
            if kind == 0:
                run.append(i)
            else:
                self._draw_parts(img, parts, run)
                run = []
                ball_renderer.draw(img, balls[i], t)
                if held is not None and getattr(balls[i].position, "__self__", None) is held:
                    self.draw_fingers(img, t, parts)
        self._draw_parts(img, parts, run)

    # ------------------------------------------------------------ fingers over the held ball

    def finger_layout(self, t: float, parts: list | None = None
                      ) -> tuple[np.ndarray, float, list[tuple[np.ndarray, bool]]] | None:
        """(ball image centre (2,), image radius rho px, finger groups) while a ball with
        ``finger_cover`` is held at ``t``, else None.

        A group is (direction, behind): the unit image vector (2,) from the ball's centre toward its
        hand, and whether the hand itself is hidden behind the ball (then only its fingers show, curled
        over the ball's edge). The shooting hand's group points at its wrist's projection; a two-hand
        shot's second group at the second wrist's, or, when that hand is in line with the ball, 100 deg
        from the first on the side away from the ball's motion, where its fingers wrap the ball."""
        rig, _walk = self._rig_at(t)
        p = rig.path
        if p.shot.finger_cover <= 0 or not (p.t_start <= t < rig.t_rel):
            return None
        parts = self._pose(t) if parts is None else parts
        centre = p.position(np.array([t]))[0]
        pc = self.cam.to_camera(centre[None])[0]
        if not np.all(np.isfinite(centre)) or pc[2] <= 1.5 * self.r_ball:
            return None
        c = self.cam.project(centre[None])[0]
        # the image radius from the silhouette's projection (distortion included, to a fraction of a pixel)
        ray = self.cam.R.T @ (pc / np.linalg.norm(pc))
        e1 = np.cross(ray, Y)
        e1 /= max(float(np.linalg.norm(e1)), 1e-9)
        e2 = np.cross(ray, e1)
        phi = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
        rim = centre + self.r_ball * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        rho = float(np.mean(np.linalg.norm(self.cam.project(rim) - c, axis=1)))
        if not math.isfinite(rho) or rho < 1.0:
            return None
        hands = {name: a for a, _b, _r, _c, name in parts if name in ("hand", "hand_off")}

        def towards(point: np.ndarray) -> np.ndarray | None:
            d = self.cam.project(np.asarray(point, dtype=np.float64)[None])[0] - c
            n = float(np.linalg.norm(d))
            return d / n if np.all(np.isfinite(d)) and n > 0.6 * rho else None

        d_a = towards(hands["hand"])
        if d_a is None:
            d_a = np.array([0.0, 1.0])
        groups = [(d_a, False)]
        if p.shot.two_hand:
            d_b = towards(hands["hand_off"])
            behind = d_b is None or float(d_b @ d_a) > math.cos(math.radians(60))
            if behind:
                motion = self.cam.project((centre + 0.05 * p.release_velocity_mps)[None])[0] - c
                ang = math.radians(100.0)
                cands = [np.array([math.cos(sg * ang) * d_a[0] - math.sin(sg * ang) * d_a[1],
                                   math.sin(sg * ang) * d_a[0] + math.cos(sg * ang) * d_a[1]]) for sg in (1, -1)]
                d_b = min(cands, key=lambda d: float(d @ motion)) if np.all(np.isfinite(motion)) else cands[0]
            assert d_b is not None
            groups.append((d_b, behind))
        return c, rho, groups

    @staticmethod
    def _finger_mask(shape: tuple[int, int], c: np.ndarray, rho: float, groups: list[tuple[np.ndarray, bool]],
                     length: float, width_scale: float = 1.0) -> np.ndarray:
        """uint8 (h, w) anti-aliased mask of the palms and fingers (``c`` in the mask's pixels, sizes in rho)."""
        mask = np.zeros(shape, dtype=np.uint8)
        thick = max(1, int(round(FINGER_WIDTH * rho * width_scale)))
        for d, behind in groups:
            palm = c + PALM_OFFSET * rho * d
            layer = np.zeros(shape, dtype=np.uint8) if behind else mask
            if not behind:
                cv2.circle(layer, tuple(int(x) for x in np.round(palm * 16)),
                           int(round(PALM_RADIUS * rho * width_scale * 16)), 255, -1, cv2.LINE_AA, shift=4)
            for a_deg in FINGER_ANGLES_DEG:
                a = math.radians(a_deg)
                e = -np.array([math.cos(a) * d[0] - math.sin(a) * d[1], math.sin(a) * d[0] + math.cos(a) * d[1]])
                p0 = palm + FINGER_START * rho * e
                p1 = palm + (FINGER_START + length) * rho * e
                cv2.line(layer, tuple(int(x) for x in np.round(p0 * 16)), tuple(int(x) for x in np.round(p1 * 16)),
                         255, thick, cv2.LINE_AA, shift=4)
            if behind:  # a hand behind the ball: its fingers show only where they curl over the ball's edge
                clip = np.zeros(shape, dtype=np.uint8)
                cv2.circle(clip, tuple(int(x) for x in np.round(c * 16)), int(round(1.12 * rho * 16)), 255, -1,
                           cv2.LINE_AA, shift=4)
                np.maximum(mask, cv2.min(layer, clip), out=mask)
        return mask

    def draw_fingers(self, img: np.ndarray, t: float, parts: list | None = None) -> float | None:
        """Draw the fingers over the held ball (uint8 BGR ``img`` in place); returns the fraction of the
        ball's image disc they hide (the shot's ``finger_cover`` to about 0.01), or None (nothing drawn)."""
        layout = self.finger_layout(t, parts)
        if layout is None:
            return None
        c, rho, groups = layout
        target = self._rig_at(t)[0].path.shot.finger_cover
        H, W = img.shape[:2]
        ext = PALM_OFFSET * rho + PALM_RADIUS * rho + 2.0
        reach = max(ext, (FINGER_START + FINGER_MAX_LEN + FINGER_WIDTH) * rho) + 2.0
        x0, x1 = max(int(c[0] - reach), 0), min(int(c[0] + reach) + 2, W)
        y0, y1 = max(int(c[1] - reach), 0), min(int(c[1] + reach) + 2, H)
        if x0 >= x1 or y0 >= y1:
            return None
        shape = (y1 - y0, x1 - x0)
        cl = c - np.array([x0, y0], dtype=np.float64)
        disc = np.zeros(shape, dtype=np.uint8)
        cv2.circle(disc, tuple(int(x) for x in np.round(cl * 16)), int(round(rho * 16)), 255, -1, cv2.LINE_AA, shift=4)
        d = disc.astype(np.float32) / 255.0
        area = float(d.sum())
        if area <= 0:
            return None

        def cover(length: float) -> tuple[float, np.ndarray]:
            m = self._finger_mask(shape, cl, rho, groups, length)
            return float((m.astype(np.float32) / 255.0 * d).sum()) / area, m

        lo, hi = 0.0, FINGER_MAX_LEN
        f_hi, m_hi = cover(hi)
        best = (hi, f_hi, m_hi)
        if f_hi > target:
            f_lo, m_lo = cover(lo)
            if f_lo >= target:
                best = (lo, f_lo, m_lo)
            else:
                for _ in range(14):  # the hidden fraction grows with the fingers' length: bisect it
                    mid = 0.5 * (lo + hi)
                    f_mid, m_mid = cover(mid)
                    if f_mid > target:
                        hi, f_hi, m_hi = mid, f_mid, m_mid
                    else:
                        lo, f_lo, m_lo = mid, f_mid, m_mid
                best = (lo, f_lo, m_lo) if target - f_lo < f_hi - target else (hi, f_hi, m_hi)
        length, frac, mask = best
        core = self._finger_mask(shape, cl, rho, groups, length, width_scale=0.55)
        a = mask.astype(np.float32)[..., None] / 255.0
        ac = core.astype(np.float32)[..., None] / 255.0
        skin = np.asarray(SKIN, dtype=np.float32)
        colour = 0.78 * skin * (1.0 - ac) + skin * ac  # a darker rim between and around the fingers
        region = img[y0:y1, x0:x1].astype(np.float32)
        img[y0:y1, x0:x1] = np.clip(region * (1.0 - a) + colour * a + 0.5, 0, 255).astype(np.uint8)
        return frac
