"""The synthetic shot renderer: scene file in, video plus motion-capture-style truth out.

``render_scene(scene, outdir)`` writes into ``outdir``:

- ``clip.mp4``: H.264 (libx264, yuv420p) at the scene's exact frame rate (e.g. 120000/1001);
- ``truth.csv``: ``time_s,x,y,z,phase`` at 240 Hz on the video time base (time 0 = frame 0), world
  metres, phase ``hand`` | ``flight`` | ``after``; rows only while a shot's ball is in the scene;
- ``shots.json``: the exact release state of every shot and the frame of release;
- ``calibration.json``: the engine's calibration format: intrinsics with the scene's error, clicked
  points (true projection with distortion plus click noise); nothing about the true pose;
- ``scene_truth.json``: the TRUE camera (rvec, tvec, K, dist) for tests and benchmarks only;
- ``wrist.csv``: the shooting wrist per frame (world and true pixels), when a shooter is drawn.

Frame timing: frame ``i``'s first row is exposed from ``i/fps - exposure/2`` to ``i/fps + exposure/2``
(mid-exposure at ``i/fps``); row ``r`` is ``r / height * rolling_shutter_readout_s`` later.
The release frame is the first frame whose (first-row) mid-exposure time is at or after release.

See docs/scenes.md for the scene format and the modelling choices.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from worker.pipeline.errors import SceneError
from worker.synth.background import render_background, scene_world
from worker.synth.camera import TrueCamera
from worker.synth.physics import BallPath, build_ball_path, release_velocity
from worker.synth.render import BallRenderer, SensorNoise, SphereMotion, rotation_about
from worker.synth.scene import Scene, ShotSpec, load_scene, scene_from_dict

__all__ = ["Scene", "load_scene", "scene_from_dict", "render_scene", "SceneRender", "TRUTH_RATE_HZ",
           "fps_string", "release_frame"]

log = logging.getLogger(__name__)

TRUTH_RATE_HZ = 240
FFMPEG = shutil.which("ffmpeg") or "/usr/bin/ffmpeg"


def fps_string(fps: Fraction) -> str:
    """``120000/1001`` or ``60`` (what ffmpeg's ``-r`` and ffprobe's r_frame_rate print)."""
    return f"{fps.numerator}/{fps.denominator}" if fps.denominator != 1 else str(fps.numerator)


def release_frame(release_time_s: float, fps: Fraction) -> int:
    """First frame index whose mid-exposure time ``i / fps`` is at or after ``release_time_s``.

    The time is read as the decimal it prints as (0.9 is 9/10, not the binary float just above it).
    """
    return int(math.ceil(Fraction(repr(float(release_time_s))) * fps))


class SceneRender:
    """A scene prepared for rendering: true camera, ray map, background, truth paths, noise.

    Build once, then ``frame(i)`` or ``iter_frames()``; ``render_scene`` writes the files.
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        cam = scene.camera
        ss = np.random.SeedSequence(scene.seed)
        self.rng_bg, self.rng_noise, self.rng_clicks, self.rng_balls, self.rng_truth = (
            np.random.default_rng(s) for s in ss.spawn(5))
        self.fps = cam.fps
        self.n_frames = scene.frame_count
        self.cam = TrueCamera.from_spec(cam)
        self.world = scene_world(scene)
        self.paths = self._build_paths()
        self.rays = self.cam.ray_map()
        self.ball = BallRenderer(self.cam, self.rays, cam.exposure_s, cam.rolling_shutter_readout_s)
        self.motions = [self._motion(p) for p in self.paths]
        self.background = render_background(scene, self.cam, self.rays, self.rng_bg)
        ex = scene.extras
        if ex.distractor_orange is not None:
            d = ex.distractor_orange
            rb = rotation_about(self.rng_balls.normal(size=3), float(self.rng_balls.uniform(0, 2 * math.pi)))
            centre = np.asarray(d.position_m, dtype=np.float64)

            def still_position(t: np.ndarray, c: np.ndarray = centre) -> np.ndarray:
                return np.tile(c, (np.size(t), 1))

            def still_orientation(_t: float, rb: np.ndarray = rb) -> np.ndarray:
                return rb

            still = SphereMotion(still_position, d.radius_m, still_orientation,
                                 np.asarray(d.colour_bgr, dtype=np.float32), seams=True)
            static = BallRenderer(self.cam, self.rays, 0.0, 0.0)
            static.draw(self.background, still, 0.0)
        self.noise = SensorNoise(self.background.shape, ex.noise_sigma, self.rng_noise)
        self.shooter = None
        if ex.shooter and self.paths:
            from worker.synth.shooter import Shooter

            self.shooter = Shooter(scene, self.cam, self.paths)
        self.rolling = self._rolling_motion()

    # ------------------------------------------------------------ truth

    def _build_paths(self) -> list[BallPath]:
        sc = self.scene
        order = sorted(range(len(sc.shots)), key=lambda i: sc.shots[i].release_time_s)
        appear = [sc.shots[i].release_time_s - sc.shots[i].push_duration_s - sc.extras.gather_s for i in order]
        paths = []
        for k, i in enumerate(order):
            t_limit = appear[k + 1] if k + 1 < len(order) else sc.duration_s
            if k + 1 < len(order) and appear[k + 1] < sc.shots[i].release_time_s:
                raise SceneError(f"scene: shot {i + 1}'s ball would still be in the hands when the next ball appears")
            paths.append(build_ball_path(i, sc.shots[i], sc.physics, self.world, after_s=sc.extras.after_s,
                                         gather_s=sc.extras.gather_s, t_limit=t_limit,
                                         next_ball=k + 1 < len(order)))
        return paths

    def _motion(self, path: BallPath) -> SphereMotion:
        r0 = rotation_about(self.rng_balls.normal(size=3), float(self.rng_balls.uniform(0, 2 * math.pi)))
        axis = path.omega / max(float(np.linalg.norm(path.omega)), 1e-12)

        def orientation(t: float, path: BallPath = path, axis: np.ndarray = axis, r0: np.ndarray = r0) -> np.ndarray:
            return rotation_about(axis, float(path.spin_angle(np.array([t]))[0])) @ r0

        return SphereMotion(path.position, self.scene.physics.radius_m, orientation)

    def _rolling_motion(self) -> SphereMotion | None:
        spec = self.scene.extras.second_ball_rolling
        if spec is None:
            return None
        r = self.scene.physics.radius_m
        v0 = np.array([spec.velocity_mps[0], 0.0, spec.velocity_mps[1]])
        speed0 = float(np.linalg.norm(v0))
        u = v0 / speed0 if speed0 > 0 else np.array([1.0, 0.0, 0.0])
        t_stop = speed0 / spec.deceleration_mps2 if spec.deceleration_mps2 > 0 else np.inf
        start = np.array([spec.start_m[0], r, spec.start_m[1]])

        def dist(t: np.ndarray) -> np.ndarray:
            tau = np.clip(t - spec.start_time_s, 0.0, t_stop)
            return speed0 * tau - 0.5 * spec.deceleration_mps2 * tau * tau

        def position(t: np.ndarray) -> np.ndarray:
            t = np.atleast_1d(np.asarray(t, dtype=np.float64))
            p = start + dist(t)[:, None] * u
            p[(t < spec.start_time_s) | (t > spec.end_time_s)] = np.nan
            return p

        axis = np.cross(np.array([0.0, 1.0, 0.0]), u)  # rolling without slipping
        r0 = rotation_about(self.rng_balls.normal(size=3), 1.0)
        return SphereMotion(position, r, lambda t: rotation_about(axis, float(dist(np.array([t]))[0]) / r) @ r0)

    def truth_rows(self) -> list[tuple[float, float, float, float, str]]:
        """240 Hz samples (time_s, x, y, z, phase) while a shot's ball is in the scene."""
        n = int(math.floor(self.scene.duration_s * TRUTH_RATE_HZ + 1e-9)) + 1
        t = np.arange(n) / TRUTH_RATE_HZ
        rows: list[tuple[float, float, float, float, str]] = []
        pos = np.full((n, 3), np.nan)
        phase = np.full(n, "", dtype=object)
        for path in self.paths:
            m = (t >= path.t_start) & (t <= path.t_stop) & (phase == "")
            if np.any(m):
                pos[m] = path.position(t[m])
                phase[m] = path.phase(t[m])
        if self.scene.extras.truth_noise_m > 0:
            pos = pos + self.rng_truth.normal(0.0, self.scene.extras.truth_noise_m, size=pos.shape)
        for i in np.nonzero(phase != "")[0]:
            rows.append((float(t[i]), float(pos[i, 0]), float(pos[i, 1]), float(pos[i, 2]), str(phase[i])))
        return rows

    def shots_doc(self) -> dict:
        """The ``shots.json`` document (exact release states)."""
        shots = []
        for k, p in enumerate(self.paths):
            s = p.shot
            v = p.release_velocity_mps
            # the truth derivative at release, from the flight segment (equals the scene's velocity)
            v_truth = p.velocity(np.array([p.release_time_s]))[0]
            hf = math.hypot(v[0], v[2])
            shots.append({
                "index": k, "scene_index": p.shot_index,
                "release_time_s": p.release_time_s,
                "release_frame": release_frame(p.release_time_s, self.fps),
                "release_position_m": [float(x) for x in p.release_position_m],
                "release_velocity_mps": [float(x) for x in v_truth],
                "speed_mps": float(np.linalg.norm(v)),
                "elevation_deg": math.degrees(math.atan2(v[1], hf)),
                "azimuth_deg": math.degrees(math.atan2(v[2], v[0])),
                "backspin_rps": s.backspin_rps,
                "push": s.push, "hand": s.hand, "push_duration_s": s.push_duration_s,
                "set_time_s": p.set_time_s,
                "ball_appears_s": p.t_start, "ball_removed_s": p.t_stop,
                "flight_end": {"kind": p.end_kind, "time_s": p.end_time_s,
                               "position_m": [float(x) for x in p.end_position_m],
                               "frame": int(math.floor(Fraction(repr(p.end_time_s)) * self.fps))},
                **self._rim_plane(p),
                **_hard_hand(s),
            })
        return {"schema": "monoshot.synth-shots/1", "fps": fps_string(self.fps), "frame_count": self.n_frames,
                "truth_rate_hz": TRUTH_RATE_HZ, "shots": shots}

    def _rim_plane(self, p: BallPath) -> dict:
        """Where the flight crosses the rim plane going down (a convention-free comparison point)."""
        if self.world.rim is None:
            return {}
        y_rim = self.world.rim.centre[1]
        seg = next(s for s in p.segments if s.phase == "flight")
        ts = np.linspace(seg.t0, seg.t1, 2000)
        y = seg.pos(ts)[:, 1]
        idx = np.nonzero((y[:-1] > y_rim) & (y[1:] <= y_rim))[0]
        if idx.size == 0:
            return {"rim_plane": None}
        from scipy.optimize import brentq

        i = int(idx[-1])
        tc = brentq(lambda t: float(seg.pos(np.array([t]))[0, 1]) - y_rim, ts[i], ts[i + 1], xtol=1e-10)
        pc, vc = seg.pos(np.array([tc]))[0], seg.vel(np.array([tc]))[0]
        return {"rim_plane": {"time_s": tc, "position_m": [float(x) for x in pc],
                              "entry_angle_deg": math.degrees(math.atan2(-vc[1], math.hypot(vc[0], vc[2])))}}

    def wrist_rows(self) -> list[tuple[int, float, float, float, float, float, float]]:
        """Per frame: (frame, time_s, x, y, z, u, v) of the shooting wrist (world metres, true pixels)."""
        if self.shooter is None:
            return []
        rows = []
        for i in range(self.n_frames):
            t = self.frame_time(i)
            w = self.shooter.wrist(t)
            uv = self.cam.project(w[None])[0]
            rows.append((i, t, float(w[0]), float(w[1]), float(w[2]), float(uv[0]), float(uv[1])))
        return rows

    def calibration_doc(self) -> tuple[dict, list[str]]:
        """The engine-format calibration (intrinsics with the scene's error, noisy clicks) and dropped names."""
        cs = self.scene.calibration
        cam = self.scene.camera
        e = cs.intrinsics_rel_error
        pts, dropped = [], []
        for p in cs.points:
            w = np.asarray(p.world, dtype=np.float64)
            uv = self.cam.project(w[None])[0]
            noise = self.rng_clicks.normal(0.0, cs.click_noise_px, size=2)
            if not np.all(np.isfinite(uv)) or not (0 <= uv[0] <= cam.width - 1 and 0 <= uv[1] <= cam.height - 1):
                dropped.append(p.name)
                continue
            img = uv + noise
            pts.append({"name": p.name, "world": [float(x) for x in w],
                        "image": [round(float(img[0]), 2), round(float(img[1]), 2)]})
        doc: dict[str, Any] = {
            "image_size": [cam.width, cam.height],
            "intrinsics": {"model": cam.model, "fx": round(cam.fx * (1 + e), 4), "fy": round(cam.fy * (1 + e), 4),
                           "cx": round(cam.cx + cs.principal_offset_px[0], 4),
                           "cy": round(cam.cy + cs.principal_offset_px[1], 4),
                           "dist": [float(x) for x in cam.dist]},
            "points": pts,
        }
        if cam.rolling_shutter_readout_s > 0:
            # A camera spec (sensor readout), not pose: a user reads it off the camera's data sheet.
            doc["rolling_shutter_readout_s"] = cam.rolling_shutter_readout_s
        return doc, dropped

    def scene_truth_doc(self) -> dict:
        cam = self.scene.camera
        return {"schema": "monoshot.synth-truth/1", "scene": self.scene.name, "seed": self.scene.seed,
                "image_size": [cam.width, cam.height], "fps": fps_string(self.fps),
                "frame_count": self.n_frames,
                "intrinsics": {"model": cam.model, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
                               "dist": list(cam.dist)},
                "K": self.cam.K.tolist(), "dist": self.cam.dist.tolist(),
                "rvec": self.cam.rvec.tolist(), "tvec": self.cam.t.tolist(), "R": self.cam.R.tolist(),
                "camera_position_m": self.cam.C.tolist(),
                "yaw_deg": cam.yaw_deg, "pitch_deg": cam.pitch_deg, "roll_deg": cam.roll_deg,
                "exposure_s": cam.exposure_s, "rolling_shutter_readout_s": cam.rolling_shutter_readout_s,
                "physics": {"g_eff_mps2": _g_eff(self.scene), "k_b": _k_b(self.scene),
                            "lift_model": self.scene.physics.lift_model},
                "background": self.scene.background}

    # ------------------------------------------------------------ frames

    def frame_time(self, i: int) -> float:
        return float(Fraction(i) / self.fps)

    def gain_at(self, t: float) -> float:
        lc = self.scene.extras.lighting_change
        if lc is None or t < lc.time_s:
            return 1.0
        if lc.ramp_s <= 0 or t >= lc.time_s + lc.ramp_s:
            return lc.gain
        s = (t - lc.time_s) / lc.ramp_s
        return 1.0 + (lc.gain - 1.0) * (3 * s * s - 2 * s ** 3)

    def frame(self, i: int, *, noise: bool = True, out: np.ndarray | None = None) -> np.ndarray:
        """Render frame ``i`` as uint8 (H, W, 3) BGR."""
        t = self.frame_time(i)
        if out is None:
            img = self.background.copy()
        else:
            np.copyto(out, self.background)
            img = out
        balls = [m for p, m in zip(self.paths, self.motions, strict=True)
                 if p.t_start - 0.05 <= t <= p.t_stop + 0.05]
        if self.rolling is not None:
            balls.append(self.rolling)
        if self.shooter is not None:
            self.shooter.draw(img, t, balls, self.ball)  # depth ordered with the shooter's limbs
        else:
            for m in sorted(balls, key=lambda m: -self._depth(m, t)):
                self.ball.draw(img, m, t)
        occ = self.scene.extras.occluder
        if occ is not None and occ.start_time_s <= t <= occ.end_time_s:
            self._draw_occluder(img, t)
        g = self.gain_at(t)
        if g != 1.0:
            cv2.convertScaleAbs(img, dst=img, alpha=g)
        if noise:
            self.noise.apply(img, i)
        return img

    def _depth(self, motion: SphereMotion, t: float) -> float:
        pos = motion.position(np.array([t]))[0]
        return float(self.cam.to_camera(pos[None])[0, 2]) if np.all(np.isfinite(pos)) else -1.0

    def _draw_occluder(self, img: np.ndarray, t: float) -> None:
        occ = self.scene.extras.occluder
        assert occ is not None
        c = np.asarray(occ.start_m) + np.asarray(occ.velocity_mps) * (t - occ.start_time_s)
        h = np.asarray(occ.size_m) / 2
        corners = np.array([[c[0] + sx * h[0], c[1] + sy * h[1], c[2] + sz * h[2]]
                            for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        pc = self.cam.to_camera(corners)
        if np.any(pc[:, 2] <= 0.05):
            return
        uv = self.cam.project(corners)
        hull = cv2.convexHull(np.round(uv * 16).astype(np.int32))
        cv2.fillConvexPoly(img, hull, tuple(float(x) for x in occ.colour_bgr), cv2.LINE_AA, shift=4)

    def iter_frames(self, start: int = 0, stop: int | None = None, *, noise: bool = True) -> Iterator[tuple[int, np.ndarray]]:
        """(index, frame) for frames [start, stop); the frame buffer is reused (copy to keep)."""
        buf = np.empty_like(self.background)
        for i in range(start, self.n_frames if stop is None else min(stop, self.n_frames)):
            yield i, self.frame(i, noise=noise, out=buf)

    def project_truth(self, times_s: np.ndarray) -> np.ndarray:
        """Pixel position (N, 2) of the ball centre's projection through the true lens (NaN: no ball)."""
        pos = np.full((len(times_s), 3), np.nan)
        for p in self.paths:
            m = (times_s >= p.t_start) & (times_s <= p.t_stop) & np.isnan(pos[:, 0])
            if np.any(m):
                pos[m] = p.position(times_s[m])
        return self.cam.project(pos)


def _hard_hand(shot: ShotSpec) -> dict:
    """The shot's hand options when any differs from the default (so default scenes' files are unchanged)."""
    if shot.finger_cover == 0 and not shot.two_hand and shot.follow_through == "away":
        return {}
    return {"hard_hand": {"finger_cover": shot.finger_cover, "two_hand": shot.two_hand,
                          "follow_through": shot.follow_through}}


def _g_eff(scene: Scene) -> float:
    p = scene.physics
    return p.g_mps2 * (1 - p.rho_kgm3 * (4 / 3 * math.pi * p.radius_m**3) / p.mass_kg)


def _k_b(scene: Scene) -> float:
    p = scene.physics
    return p.cd * p.rho_kgm3 * math.pi * p.radius_m**2 / (2 * p.mass_kg)


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)


def write_truth_csv(path: Path, rows: list[tuple[float, float, float, float, str]]) -> None:
    """``time_s,x,y,z,phase`` with microsecond times and 0.01 mm positions."""
    lines = ["time_s,x,y,z,phase"]
    lines += [f"{t:.6f},{x:.6f},{y:.6f},{z:.6f},{ph}" for t, x, y, z, ph in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


class _Encoder:
    """ffmpeg libx264 fed raw BGR frames on stdin."""

    def __init__(self, path: Path, width: int, height: int, fps: Fraction, crf: int, preset: str) -> None:
        if not Path(FFMPEG).exists():
            raise SceneError(f"ffmpeg not found at {FFMPEG}; install it (apt-get install ffmpeg)")
        r = fps_string(fps)
        self.cmd = [FFMPEG, "-hide_banner", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "bgr24",
                    "-s", f"{width}x{height}", "-framerate", r, "-i", "-", "-an", "-c:v", "libx264",
                    "-preset", preset, "-crf", str(crf), "-pix_fmt", "yuv420p", "-r", r,
                    "-threads", "2", "-movflags", "+faststart", str(path)]
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)

    def write(self, frame: np.ndarray) -> None:
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(np.ascontiguousarray(frame).data)
        except BrokenPipeError:
            self.close()

    def close(self) -> None:
        if self.proc.stdin and not self.proc.stdin.closed:
            try:
                self.proc.stdin.close()
            except BrokenPipeError:
                pass
        err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
        rc = self.proc.wait()
        if rc != 0:
            raise SceneError(f"ffmpeg failed (exit {rc}): {err.strip()[-500:]}")


def render_scene(scene: Scene | str | Path | dict, outdir: str | Path,
                 progress: Callable[[float, str], None] | None = None, *, frames_only: bool = False,
                 seed: int | None = None) -> dict:
    """Render a scene and write clip.mp4, truth.csv, shots.json, calibration.json, scene_truth.json.

    Args:
        scene: a ``Scene`` or anything ``load_scene`` takes.
        outdir: created if missing; files in it are overwritten.
        progress: optional callback (fraction 0..1, stage).
        frames_only: write PNG stills (frame 0 and each release frame, ``frames/``) instead of the video.
        seed: overrides the scene's seed.

    Returns:
        A summary: paths, frame count, fps, render time and speed (frames/s), dropped calibration points.

    Raises:
        SceneError: an invalid scene, or ffmpeg failing.
    """
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    if seed is not None:
        sc = sc.with_seed(seed)
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if progress:
        progress(0.0, "preparing")
    sr = SceneRender(sc)
    t_prep = time.perf_counter() - t0
    write_truth_csv(out / "truth.csv", sr.truth_rows())
    wrist = sr.wrist_rows()
    if wrist:
        lines = ["frame,time_s,x,y,z,u,v"] + [f"{i},{t:.6f},{x:.6f},{y:.6f},{z:.6f},{u:.3f},{v:.3f}"
                                              for i, t, x, y, z, u, v in wrist]
        (out / "wrist.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    _write_json(out / "shots.json", sr.shots_doc())
    calib, dropped = sr.calibration_doc()
    _write_json(out / "calibration.json", calib)
    _write_json(out / "scene_truth.json", sr.scene_truth_doc())
    if dropped:
        log.info("scene %s: calibration points outside the image were left out: %s", sc.name, ", ".join(dropped))
    t1 = time.perf_counter()
    files = ["truth.csv", "shots.json", "calibration.json", "scene_truth.json"] + (["wrist.csv"] if wrist else [])
    if frames_only:
        (out / "frames").mkdir(exist_ok=True)
        wanted = sorted({0} | {release_frame(p.release_time_s, sr.fps) for p in sr.paths if
                               release_frame(p.release_time_s, sr.fps) < sr.n_frames})
        for i in wanted:
            cv2.imwrite(str(out / "frames" / f"frame_{i:06d}.png"), sr.frame(i))
            files.append(f"frames/frame_{i:06d}.png")
        n_rendered = len(wanted)
    else:
        enc = _Encoder(out / "clip.mp4", sc.camera.width, sc.camera.height, sr.fps, sc.extras.crf, sc.extras.preset)
        try:
            for i, img in sr.iter_frames():
                enc.write(img)
                if progress and i % 16 == 0:
                    progress(i / max(sr.n_frames, 1), "rendering")
        finally:
            enc.close()
        files.insert(0, "clip.mp4")
        n_rendered = sr.n_frames
    t_render = time.perf_counter() - t1
    if progress:
        progress(1.0, "done")
    return {"outdir": str(out), "files": files, "scene": sc.name, "seed": sc.seed,
            "frame_count": sr.n_frames, "fps": fps_string(sr.fps), "width": sc.camera.width,
            "height": sc.camera.height, "shots": len(sr.paths), "calibration_points": len(calib["points"]),
            "dropped_points": dropped, "prepare_s": round(t_prep, 3), "render_s": round(t_render, 3),
            "frames_per_s": round(n_rendered / t_render, 1) if t_render > 0 else None,
            "release_velocity_check": [float(np.max(np.abs(release_velocity(p.shot) - p.velocity(
                np.array([p.release_time_s]))[0]))) for p in sr.paths]}
