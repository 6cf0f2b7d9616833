"""Constructed ground truth for the validation tests: a shooter's hand push, a drag flight, an impact.

Independent of the renderer (worker/pipeline/synth.py): a session of shots is written down piecewise
so that every position is known exactly at any time:

- ``hand``: the ball rests in the hand, then is pushed with a constant acceleration ``v0 / push_s``
  (its vertical part is far above gravity, as a real release) so it leaves with velocity ``v0``;
- ``flight``: the drag ODE (``physics.simulate``) from the release state until the ball reaches a
  vertical board (X = ``board_x``) or the floor;
- ``after``: it bounces back off the board, falls and bounces on the floor;
- back to ``hand``: it is caught and carried (a smooth cosine path) to the next shot's start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from worker.pipeline import physics
from worker.pipeline.types import PhysicsParams
from worker.validation.truth_io import Truth

STUDY_PHYSICS = PhysicsParams(g_mps2=9.81, buoyancy=False)
BALL_R = 0.12


@dataclass(frozen=True)
class ShotSpec:
    """One constructed shot. Angles in degrees (the study's definitions), speed m/s, times s."""

    t_release_s: float
    p_release_m: tuple[float, float, float] = (0.2, 1.1, 1.0)
    speed_mps: float = 5.0
    elevation_deg: float = 50.0
    azimuth_deg: float = 1.5
    push_s: float = 0.15

    @property
    def v0_mps(self) -> np.ndarray:
        el, az = math.radians(self.elevation_deg), math.radians(self.azimuth_deg)
        h = self.speed_mps * math.cos(el)
        return np.array([h * math.cos(az), self.speed_mps * math.sin(el), h * math.sin(az)])


@dataclass
class _Piece:
    t0: float
    t1: float
    kind: str  # hold | push | flight | after | carry
    phase: str
    data: dict[str, Any] = field(default_factory=dict)


class Session:
    """A sequence of shots whose ball position is known exactly at any time.

    Args:
        shots: the shots, in time order, at least 1.6 s apart.
        duration_s: length of the session.
        physics_params: the flight's physics (default: the study's, so a GT fit can be exact).
        board_x: X of the vertical board the flights end on, metres.
        catch_after_s: time after the impact at which the ball is caught (end of ``after``).
        carry_s: duration of the carry to the next shot's start.
    """

    def __init__(self, shots: list[ShotSpec], duration_s: float, physics_params: PhysicsParams = STUDY_PHYSICS,
                 board_x: float = 3.1, catch_after_s: float = 0.6, carry_s: float = 0.6,
                 hold_s: float = 0.2) -> None:
        self.shots = shots
        self.duration_s = duration_s
        self.phys = physics_params
        self.board_x = board_x
        self.pieces: list[_Piece] = []
        self.impacts: list[float] = []
        prev_end = 0.0
        prev_pos: np.ndarray | None = None
        for n, s in enumerate(shots):
            v0 = s.v0_mps
            p_rel = np.asarray(s.p_release_m, dtype=np.float64)
            p_start = p_rel - 0.5 * v0 * s.push_s  # rest position: constant push from rest
            t_push = s.t_release_s - s.push_s
            t_hold = t_push - hold_s
            if prev_pos is None:
                self.pieces.append(_Piece(0.0, t_push, "hold", "hand", {"p": p_start}))
            else:
                t_carry_end = t_hold
                if t_carry_end - prev_end < carry_s:
                    raise ValueError("shots too close together")
                self.pieces.append(_Piece(prev_end, prev_end + carry_s, "carry", "hand",
                                          {"a": prev_pos, "b": p_start}))
                self.pieces.append(_Piece(prev_end + carry_s, t_push, "hold", "hand", {"p": p_start}))
            self.pieces.append(_Piece(t_push, s.t_release_s, "push", "hand",
                                      {"p_rel": p_rel, "v0": v0, "a": v0 / s.push_s, "t_rel": s.t_release_s}))
            t_imp, p_imp, v_imp = self._impact(p_rel, v0, s.t_release_s)
            self.impacts.append(t_imp)
            self.pieces.append(_Piece(s.t_release_s, t_imp, "flight", "flight",
                                      {"p0": p_rel, "v0": v0, "t0": s.t_release_s}))
            is_last = n == len(shots) - 1
            t_catch = duration_s + 1.0 if is_last else t_imp + catch_after_s
            after_t, after_p = self._after(p_imp, v_imp, t_imp, t_catch)
            self.pieces.append(_Piece(t_imp, t_catch, "after", "after", {"t": after_t, "p": after_p}))
            prev_end = t_catch
            prev_pos = after_p[-1]

    def _impact(self, p0: np.ndarray, v0: np.ndarray, t0: float) -> tuple[float, np.ndarray, np.ndarray]:
        """First contact with the board (x + r = board_x) or the floor (y = r), found to 0.1 ms."""
        times = t0 + np.arange(1, 30001) * 1e-4
        pos = physics.simulate(p0, v0, times, self.phys, t0)
        hit = (pos[:, 0] + BALL_R >= self.board_x) | (pos[:, 1] <= BALL_R)
        k = int(np.flatnonzero(hit)[0])
        t_imp = float(times[k])
        p, v = physics.state_at(p0, v0, t_imp, self.phys, t0)
        return t_imp, p, v

    def _after(self, p: np.ndarray, v: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounce off the board or floor, then fall and bounce on the floor (0.2 ms Euler steps)."""
        p, v = p.copy(), v.copy()
        if p[0] + BALL_R >= self.board_x - 1e-6:
            v[0] = -0.5 * v[0]
        else:
            v[1] = -0.6 * v[1]
        h = 2e-4
        n = int(math.ceil((t1 - t0) / h)) + 1
        ts = t0 + np.arange(n) * h
        out = np.empty((n, 3))
        for i in range(n):
            out[i] = p
            v[1] -= self.phys.g_mps2 * h
            p = p + v * h
            if p[1] < BALL_R and v[1] < 0:
                p[1] = 2 * BALL_R - p[1]
                v[1] = -0.6 * v[1]
                v[0] *= 0.8
                v[2] *= 0.8
        return ts, out

    def positions(self, times_s: np.ndarray) -> np.ndarray:
        """Exact ball centre (N, 3) metres at times (N,) seconds."""
        times = np.asarray(times_s, dtype=np.float64).reshape(-1)
        out = np.full((times.size, 3), np.nan)
        for pc in self.pieces:
            sel = (times >= pc.t0) & (times < pc.t1)
            if not np.any(sel):
                continue
            t = times[sel]
            d = pc.data
            if pc.kind == "hold":
                out[sel] = d["p"]
            elif pc.kind == "push":
                tau = (d["t_rel"] - t)[:, None]
                out[sel] = d["p_rel"] - d["v0"] * tau + 0.5 * d["a"] * tau**2
            elif pc.kind == "flight":
                out[sel] = physics.simulate(d["p0"], d["v0"], t, self.phys, d["t0"])
            elif pc.kind == "after":
                for c in range(3):
                    out[sel, c] = np.interp(t, d["t"], d["p"][:, c])
            elif pc.kind == "carry":
                s = ((t - pc.t0) / (pc.t1 - pc.t0))[:, None]
                w = 0.5 * (1.0 - np.cos(math.pi * s))
                out[sel] = d["a"] + (d["b"] - d["a"]) * w
        return out

    def phases(self, times_s: np.ndarray) -> np.ndarray:
        times = np.asarray(times_s, dtype=np.float64).reshape(-1)
        out = np.full(times.size, "hand", dtype=object)
        for pc in self.pieces:
            sel = (times >= pc.t0) & (times < pc.t1)
            out[sel] = pc.phase
        return out.astype(str)

    def velocity(self, shot: int, t_s: float) -> np.ndarray:
        """Free-flight velocity (3,) m/s of a shot at t_s (the flight model, also before release)."""
        s = self.shots[shot]
        return physics.state_at(np.asarray(s.p_release_m, dtype=np.float64), s.v0_mps, t_s, self.phys,
                                s.t_release_s)[1]

    def truth(self, rate_hz: float = 240.0, noise_m: float = 0.0, rng: np.random.Generator | None = None,
              with_phase: bool = True) -> Truth:
        """Sampled truth (the mocap's view), optionally with Gaussian position noise."""
        times = np.arange(int(math.floor(self.duration_s * rate_hz))) / rate_hz
        xyz = self.positions(times)
        if noise_m > 0:
            if rng is None:
                raise ValueError("noise needs an rng")
            xyz = xyz + rng.normal(0.0, noise_m, xyz.shape)
        return Truth(times, xyz, self.phases(times) if with_phase else None, source="constructed")


def result_doc(session: Session, release_times_s: list[float], fps: float = 120000 / 1001,
               shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0), with_velocity: bool = False,
               shot_ids: list[int] | None = None) -> dict[str, Any]:
    """A ``monoshot.result/1`` document whose shots follow the exact truth, shifted by ``shift_m``.

    Args:
        session: the constructed truth.
        release_times_s: one detected release time per shot, video time (seconds).
        fps: the video's frame rate; trajectory samples are on its frames from the release.
        shift_m: added to every reported position.
        with_velocity: also report ``release.velocity_mps`` (the true free-flight velocity there) and
            the physics in ``options`` so the validator can integrate the state.
        shot_ids: which session shot each detection follows (default: in order); -1 makes a detection
            with no trajectory of a real shot (a false shot).
    """
    ids = shot_ids if shot_ids is not None else list(range(len(release_times_s)))
    shift = np.asarray(shift_m, dtype=np.float64)
    shots: list[dict[str, Any]] = []
    for t_rel, sid in zip(release_times_s, ids, strict=True):
        if sid < 0:
            p = np.array([1.0, 1.5, 1.0])
            shots.append({"release": {"frame": int(round(t_rel * fps)), "time_s": t_rel,
                                      "position_m": p.tolist()},
                          "speed_mps": 5.0, "elevation_deg": 45.0, "azimuth_deg": 0.0,
                          "trajectory": [{"frame": int(round(t_rel * fps)), "time_s": t_rel,
                                          "position_m": p.tolist()}]})
            continue
        end = session.impacts[sid]
        f0 = int(math.ceil(t_rel * fps - 1e-9))
        frames = np.arange(f0, int(math.floor(end * fps)) + 1)
        times = np.concatenate([[t_rel], frames[frames / fps > t_rel + 1e-9] / fps])
        pos = session.positions(times)
        # Before the true release the detector would not see a free flight; a late or early detected
        # release still reports the free-flight model (what a fit gives), so use it throughout.
        s = session.shots[sid]
        pos = physics.simulate(np.asarray(s.p_release_m), s.v0_mps, times, session.phys, s.t_release_s)
        pos = pos + shift
        v_rel = session.velocity(sid, t_rel)
        sp, el, az = physics.release_angles(v_rel)
        shot: dict[str, Any] = {
            "release": {"frame": f0, "time_s": t_rel, "position_m": pos[0].tolist()},
            "speed_mps": sp, "elevation_deg": el, "azimuth_deg": az,
            "trajectory": [{"frame": int(round(t * fps)), "time_s": float(t), "position_m": p.tolist()}
                           for t, p in zip(times, pos, strict=True)],
        }
        if with_velocity:
            shot["release"]["velocity_mps"] = v_rel.tolist()
        shots.append(shot)
    doc: dict[str, Any] = {"schema": "monoshot.result/1", "video": {"fps": fps}, "shots": shots, "warnings": []}
    if with_velocity:
        p = session.phys
        doc["options"] = {"physics": {"mass_kg": p.mass_kg, "radius_m": p.radius_m, "cd": p.cd,
                                      "rho_kgm3": p.rho_kgm3, "g_mps2": p.g_mps2, "buoyancy": p.buoyancy,
                                      "lift_per_speed": p.lift_per_speed}}
    return doc


def motive_csv_text(truth: Truth, body: str = "Ball", units: str = "Millimeters",
                    to_file: np.ndarray | None = None, lost_frames: tuple[int, ...] = (),
                    rate_hz: float = 240.0) -> str:
    """A realistic OptiTrack Motive 2.x CSV export of ``truth`` as rigid body ``body``.

    The file holds a second rigid body ("Hand"), the rigid body's markers, quaternion rotations and
    mean marker errors, like a real take. ``to_file`` (3, 3) maps our frame to the file's
    (p_file = to_file @ p_ours); ``lost_frames`` become empty cells.
    """
    scale = {"Millimeters": 1000.0, "Meters": 1.0, "Centimeters": 100.0}[units]
    m = np.eye(3) if to_file is None else np.asarray(to_file, dtype=np.float64)
    n = len(truth)
    meta = ["Format Version", "1.23", "Take Name", "Take 2026-12-13 10.15.02 AM", "Take Notes", "",
            "Capture Frame Rate", f"{rate_hz:.6f}", "Export Frame Rate", f"{rate_hz:.6f}",
            "Capture Start Time", "2026-12-13 10.15.02.417 AM", "Capture Start Frame", "51822",
            "Total Frames in Take", str(n), "Total Exported Frames", str(n), "Rotation Type", "Quaternion",
            "Length Units", units, "Coordinate Space", "Global"]
    # Columns: Frame, Time, then Hand (rot 4 + pos 3 + err), Ball (rot 4 + pos 3 + err), Ball markers.
    types = ["", "Type"]
    names = ["", "Name"]
    ids = ["", "ID"]
    kinds = ["", ""]
    cols = ["Frame", "Time (Seconds)"]
    for nm, rid in (("Hand", "2"), (body, "1")):
        types += ["Rigid Body"] * 8
        names += [nm] * 8
        ids += [rid] * 8
        kinds += ["Rotation"] * 4 + ["Position"] * 3 + ["Mean Marker Error"]
        cols += ["X", "Y", "Z", "W", "X", "Y", "Z", ""]
    for k in range(1, 4):
        types += ["Rigid Body Marker"] * 3 + ["Rigid Body Marker"]
        names += [f"{body}:Marker{k}"] * 4
        ids += [f"1:{k}"] * 4
        kinds += ["Position"] * 3 + ["Marker Quality"]
        cols += ["X", "Y", "Z", ""]
    lines = [",".join(meta), "", ",".join(types), ",".join(names), ",".join(ids), ",".join(kinds), ",".join(cols)]
    lost = set(lost_frames)
    hand = np.array([0.1, 0.9, 1.2])
    for i in range(n):
        p = m @ truth.xyz[i] * scale
        h = m @ hand * scale
        row = [str(i), f"{truth.times_s[i]:.6f}"]
        row += ["0.000000", "0.000000", "0.000000", "1.000000"] + [f"{c:.6f}" for c in h] + ["0.000412"]
        if i in lost:
            row += [""] * 8 + [""] * 12
        else:
            row += ["0.012345", "-0.070711", "0.002000", "0.997490"] + [f"{c:.6f}" for c in p] + ["0.000531"]
            for k in range(3):
                mk = p + np.array([30.0 * k, 95.0, -40.0 * k]) * (scale / 1000.0)
                row += [f"{c:.6f}" for c in mk] + ["0.998"]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"


def drop_heights(t_s: np.ndarray, t_drop_s: float, y0_m: float = 1.3, restitution: float = 0.7,
                 g: float = 9.81) -> tuple[np.ndarray, float]:
    """Height (N,) of a ball held at y0 until t_drop and then dropped (bouncing), and the first impact time."""
    t = np.asarray(t_s, dtype=np.float64)
    y = np.full(t.shape, y0_m)
    fall = math.sqrt(2.0 * (y0_m - BALL_R) / g)
    t_imp = t_drop_s + fall
    tau = t - t_drop_s
    falling = (tau > 0) & (t < t_imp)
    y[falling] = y0_m - 0.5 * g * tau[falling] ** 2
    # Bounces: each one leaves the floor with restitution times the arrival speed.
    v = g * fall * restitution
    t0 = t_imp
    while v > 0.3:
        dur = 2.0 * v / g
        sel = (t >= t0) & (t < t0 + dur)
        s = t[sel] - t0
        y[sel] = BALL_R + v * s - 0.5 * g * s**2
        t0 += dur
        v *= restitution
    y[t >= t0] = BALL_R
    return y, t_imp


def drop_truth(offset_s: float, duration_s: float, t_drop_video_s: float, rate_hz: float = 240.0) -> tuple[Truth, float]:
    """Mocap of a dropped ball at (1.0, y, 0.5); truth time = video time + offset_s. Returns the truth
    and the exact impact time on the truth's time base."""
    times = np.arange(int(duration_s * rate_hz)) / rate_hz
    y, t_imp = drop_heights(times, t_drop_video_s + offset_s)
    xyz = np.stack([np.full_like(y, 1.0), y, np.full_like(y, 0.5)], axis=1)
    return Truth(times, xyz, None, source="drop"), t_imp


def render_drop_clip(path: str, fps_num: int = 120000, fps_den: int = 1001, duration_s: float = 1.5,
                     t_drop_s: float = 0.3, size: tuple[int, int] = (640, 360)) -> float:
    """Encode an H.264 clip (ffmpeg) of an orange ball dropped in front of a structured background.

    The view is orthographic: image row v = 330 - 200 y (pixels), so the ball is lowest in the image
    exactly when it is lowest in the world. Returns the exact first impact time (video time, s).
    """
    import subprocess

    import cv2

    w, h = size
    fps = fps_num / fps_den
    n = int(round(duration_s * fps))
    times = np.arange(n) / fps
    y, t_imp = drop_heights(times, t_drop_s)
    bg = np.zeros((h, w, 3), np.uint8)
    bg[:] = (120, 118, 112)
    for k in range(0, w, 80):  # a wall with panels and a floor line: structure for the background model
        cv2.rectangle(bg, (k + 6, 20), (k + 70, 250), (140 + (k % 3) * 10, 135, 128), -1)
    cv2.rectangle(bg, (0, 300), (w, h), (90, 95, 100), -1)
    cv2.rectangle(bg, (520, 230), (560, 300), (30, 110, 210), -1)  # a static orange box (distractor)
    r_px = int(round(BALL_R * 200))
    proc = subprocess.Popen(
        ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{w}x{h}",
         "-r", f"{fps_num}/{fps_den}", "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-crf", "18",
         "-pix_fmt", "yuv420p", str(path)], stdin=subprocess.PIPE)
    assert proc.stdin is not None
    for k in range(n):
        img = bg.copy()
        v = 330.0 - 200.0 * y[k]
        # Sub-pixel centre via cv2's fixed-point shift.
        cv2.circle(img, (300 * 16, int(round(v * 16))), r_px * 16, (20, 100, 235),
                   -1, lineType=cv2.LINE_AA, shift=4)
        proc.stdin.write(img.tobytes())
    proc.stdin.close()
    if proc.wait(timeout=60) != 0:
        raise RuntimeError("ffmpeg failed to encode the drop clip")
    return t_imp
