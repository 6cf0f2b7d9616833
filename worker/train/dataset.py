"""Training data for ReleaseRelationNet: patches around the release from synthetic clips and coach labels.

Two sources, one on-disk format (one ``.npz`` per clip in a directory, so the train/validation split is
BY CLIP):

- :func:`build_synthetic_set` renders small varied scenes with the project's renderer
  (``worker.pipeline.synth``), whose release times are exact, and cuts the patches of the frames around
  each release with the TRUE ball and wrist positions plus noise (a tracker's and a pose model's error);
- :func:`build_label_set` reads the directory written by ``monoshot export-release-labels`` (a clip's
  video, the ball observations of a shot and the release frame a coach set) and cuts the same patches.

Each clip file holds ``patches`` uint8 (F, 4, 96, 96, 3) (hand_t, hand_t-1, ball_t, ball_t-1),
``labels`` float32 (F,) (1 when the ball has left the hand at frame t, else 0), ``offsets`` int (F,)
(t minus the true release frame), ``push`` (F,) str and ``clip`` str.

Data recipe (variety so that the net does not learn one picture of the renderer): lab (seated) and
court (standing) scenes, plain or textured backgrounds, 640x360 or 960x540, 60 or 119.88 fps, shutter
1/2000 to 1/fps s (motion blur), camera 2 to 9 m from the shooter, focal length, sensor noise, overall
brightness, abrupt and fading pushes, backspin 0 to 4 rev/s, right and left hands, release speed and
angle; per clip colour gains (skin tone and white balance), JPEG recompression (a codec's blocks);
per sample window scale (0.8 to 1.25), wrist error (0.3 ball radii) and ball error (0.5 px).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from worker.pipeline.errors import SceneError
from worker.pipeline.release import net as rn

log = logging.getLogger(__name__)

OFFSETS = tuple(range(-12, 9))   # t - release frame of the pairs cut per shot (covers the inference window
#                                  around a candidate that is off by a few frames)
WRIST_NOISE_R = 0.3             # wrist error, ball radii (a pose model's)
BALL_NOISE_PX = 0.5


@dataclass
class ClipSamples:
    """The samples of one clip (see the module docstring for the arrays)."""

    clip: str
    patches: np.ndarray
    labels: np.ndarray
    offsets: np.ndarray
    push: np.ndarray

    def save(self, path: Path) -> None:
        np.savez_compressed(path, patches=self.patches, labels=self.labels, offsets=self.offsets,
                            push=self.push, clip=np.array(self.clip))


def random_scene(rng: np.random.Generator, index: int, size: tuple[int, int] | None = None) -> dict:
    """A small random scene dict (``monoshot.scene/1``) with two shots, for training or benchmarks.

    Args:
        rng: the source of every choice.
        index: used in the name and as the scene's seed.
        size: (width, height) or None to draw 640x360 / 960x540.
    """
    w, h = size or ((640, 360) if rng.random() < 0.7 else (960, 540))
    court = rng.random() < 0.35
    fps = 60 if rng.random() < 0.5 else "120000/1001"
    fps_f = 60.0 if fps == 60 else 120000 / 1001
    exposure = float(min(1.0 / fps_f, math.exp(rng.uniform(math.log(1 / 2000), math.log(1 / fps_f)))))
    hfov = math.radians(rng.uniform(62, 95))
    fx = (w / 2) / math.tan(hfov / 2)
    if court:
        dist = rng.uniform(5.0, 9.0)
        rel_pos = [rng.uniform(0.15, 0.45), rng.uniform(2.0, 2.3), rng.uniform(-0.1, 0.1)]
        look = [rel_pos[0] + rng.uniform(0.5, 2.0), rng.uniform(1.6, 2.4), rel_pos[2]]
        speed, elev = rng.uniform(6.6, 7.6), rng.uniform(47, 57)
        background = "court" if rng.random() < 0.7 else "plain"
        points = [{"name": "lane near", "world": [5.8, 0.0, 2.44]}, {"name": "lane far", "world": [5.8, 0.0, -2.44]},
                  {"name": "ft near", "world": [0.0, 0.0, 1.8]}, {"name": "ft far", "world": [0.0, 0.0, -1.8]},
                  {"name": "ft centre", "world": [0.0, 0.0, 0.0]}, {"name": "board low", "world": [6.1, 2.9, 0.0]}]
        stance = "standing"
    else:
        dist = rng.uniform(2.0, 4.0)
        stance = "seated" if rng.random() < 0.8 else "standing"
        rel_pos = [rng.uniform(0.1, 0.3), rng.uniform(1.35, 1.6) if stance == "seated" else rng.uniform(1.9, 2.2),
                   rng.uniform(-1.1, -0.95)]
        look = [rel_pos[0] + rng.uniform(0.3, 1.0), rel_pos[1] - rng.uniform(0.0, 0.4), rel_pos[2]]
        speed, elev = rng.uniform(4.3, 5.0), rng.uniform(45, 58)
        background = "lab" if rng.random() < 0.7 else "plain"
        points = [{"name": "P1", "world": [0.0, 0.08, -0.01]}, {"name": "P2", "world": [0.05, 0.03, -1.96]},
                  {"name": "P3", "world": [3.3, 0.0, -0.05]}, {"name": "P4", "world": [3.11, 1.56, -0.64]},
                  {"name": "P5", "world": [3.14, 1.55, -1.43]}, {"name": "foot", "world": [0.0, 0.0, -1.0]}]
    cam_pos = [look[0] + rng.uniform(-0.5, 0.5), look[1] + rng.uniform(-0.5, 0.2), look[2] + dist]
    shots = []
    for k, t_rel in enumerate((0.95, 3.6)):
        jitter = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05)])
        shots.append({"release_time_s": t_rel + float(rng.uniform(0, 1.0 / fps_f)),
                      "release_position_m": [float(x) for x in np.asarray(rel_pos) + jitter],
                      "speed_mps": float(speed + rng.uniform(-0.2, 0.2)),
                      "elevation_deg": float(elev + rng.uniform(-2, 2)),
                      "azimuth_deg": float(rng.uniform(-3, 3)), "backspin_rps": float(rng.uniform(0.0, 4.0)),
                      "push": "fade" if (k + index + int(rng.integers(0, 2))) % 2 else "abrupt",
                      "hand": "left" if rng.random() < 0.15 else "right",
                      "push_duration_s": float(rng.uniform(0.22, 0.32))})
    extras: dict = {"noise_sigma": float(rng.uniform(0.8, 4.0)), "crf": int(rng.integers(18, 27)),
                    "after_s": 0.3, "stance": stance}
    gain = float(rng.uniform(0.6, 1.3))
    if abs(gain - 1.0) > 0.05:
        extras["lighting_change"] = {"time_s": 0.0, "gain": gain, "ramp_s": 0.0}
    return {"schema": "monoshot.scene/1", "name": f"release_train_{index:04d}",
            "camera": {"intrinsics": {"fx": fx, "fy": fx}, "model": "pinhole",
                       "dist": [float(rng.uniform(-0.03, 0.0)), 0.0, 0.0, 0.0, 0.0],
                       "position_m": [float(x) for x in cam_pos], "look_at_m": [float(x) for x in look],
                       "roll_deg": float(rng.uniform(-2, 2)), "fps": fps, "width": w, "height": h,
                       "exposure_s": exposure, "rolling_shutter_readout_s": 0.0},
            "duration_s": 5.2, "seed": int(index), "background": background,
            "calibration": {"points": points, "click_noise_px": 1.0},
            "shots": shots, "extras": extras}


def wrist_and_ball_px(sr, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True shooting-wrist pixels (N, 2), ball centre pixels (N, 2) and ball radius px (N,) at times.

    The renderer has no public per-frame wrist output: the wrist is the far end of the shooter's
    ``forearm`` capsule from ``Shooter._pose`` (asked of the synth owner as a public function).
    """
    ball = sr.project_truth(times_s)
    pos = np.full((len(times_s), 3), np.nan)
    for p in sr.paths:
        m = (times_s >= p.t_start) & (times_s <= p.t_stop) & np.isnan(pos[:, 0])
        if np.any(m):
            pos[m] = p.position(times_s[m])
    z = sr.cam.to_camera(pos)[:, 2]
    radius = sr.cam.focal * sr.scene.physics.radius_m / z
    wrists = []
    for t in times_s:
        parts = sr.shooter._pose(float(t))  # noqa: SLF001 (see the docstring)
        wrists.append(next(b for a, b, _r, _c, name in parts if name == "forearm"))
    wrist = sr.cam.project(np.asarray(wrists))
    return wrist, ball, radius


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if out is None:
        raise RuntimeError("JPEG decoding failed")
    return np.asarray(out)


def synthetic_clip_samples(scene: dict, rng: np.random.Generator, offsets: tuple[int, ...] = OFFSETS
                           ) -> ClipSamples | None:
    """Render the frames around each release of ``scene`` and cut labelled patches.

    Returns None when the scene does not render (SceneError) or no release is in the picture.
    """
    from worker.synth.clip import SceneRender, load_scene, release_frame

    try:
        sr = SceneRender(load_scene(scene))
    except SceneError as exc:
        log.info("scene %s skipped: %s", scene.get("name"), exc)
        return None
    gains = rng.uniform(0.8, 1.2, size=3)
    quality = int(rng.integers(40, 92))
    blur = float(rng.uniform(0.0, 1.0)) if rng.random() < 0.3 else 0.0
    h, w = sr.background.shape[:2]
    patches, labels, offs, pushes = [], [], [], []
    for p in sr.paths:
        r_frame = release_frame(p.release_time_s, sr.fps)
        need = list(range(r_frame + min(offsets) - 1, r_frame + max(offsets) + 1))
        if need[0] < 0 or need[-1] >= sr.n_frames:
            continue
        times = np.array([sr.frame_time(i) for i in need])
        wrist, ball, radius = wrist_and_ball_px(sr, times)
        if not (np.all(np.isfinite(ball)) and np.all(np.isfinite(wrist))):
            continue
        k_rel = need.index(r_frame)
        rk = float(radius[k_rel])
        if not (2 * rk <= ball[k_rel, 0] < w - 2 * rk and 2 * rk <= ball[k_rel, 1] < h - 2 * rk):
            continue
        frames = {}
        for i in need:
            img = np.clip(sr.frame(i).astype(np.float32) * gains, 0, 255).astype(np.uint8)
            if blur > 0:
                img = np.asarray(cv2.GaussianBlur(img, (0, 0), blur))
            frames[i] = _jpeg(img, quality)
        for off in offsets:
            t = r_frame + off
            k = need.index(t)
            r = float(radius[k])
            wn = wrist[k] + rng.normal(0.0, WRIST_NOISE_R * r, size=2)
            bn = ball[k] + rng.normal(0.0, BALL_NOISE_PX, size=2)
            scale = float(math.exp(rng.uniform(math.log(0.8), math.log(1.25))))
            patches.append(rn.pair_patches(frames[t], frames[t - 1], wn, bn, r * rng.uniform(0.95, 1.05), scale))
            labels.append(1.0 if off >= 0 else 0.0)
            offs.append(off)
            pushes.append(p.shot.push)
    if not patches:
        return None
    return ClipSamples(scene["name"], np.stack(patches), np.asarray(labels, dtype=np.float32),
                       np.asarray(offs, dtype=np.int64), np.asarray(pushes))


def build_synthetic_set(out_dir: str | Path, n_clips: int, seed: int = 0, start_index: int = 0,
                        size: tuple[int, int] | None = None,
                        progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Render ``n_clips`` random scenes (two shots each) and write one ``.npz`` per clip.

    Args:
        out_dir: created if missing.
        n_clips: number of scenes.
        seed: the data recipe's seed (scene ``start_index + i`` draws from ``SeedSequence([seed, i])``).
        size: fixed (width, height) or None for the recipe's mix.
        progress: optional ``(done, total)`` callback.

    Returns:
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for i in range(start_index, start_index + n_clips):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i]))
        scene = random_scene(rng, i, size)
        samples = synthetic_clip_samples(scene, rng)
        if samples is not None:
            path = out / f"{scene['name']}.npz"
            samples.save(path)
            written.append(path)
        if progress:
            progress(i - start_index + 1, n_clips)
    return written


def build_label_set(labels_dir: str | Path, out_dir: str | Path, rng: np.random.Generator,
                    read_frame_factory: Callable[[Path], Callable[[int], np.ndarray]] | None = None) -> list[Path]:
    """Patches from coach-corrected release frames (the output of ``monoshot export-release-labels``).

    ``labels_dir/labels.json`` lists shots: ``clip`` (an id), ``video`` (path, relative to labels_dir or
    absolute), ``release_frame`` (the coach's), ``observations`` (frame, u, v, radius_px) and optionally
    ``wrist`` (frame, u, v, conf). Without a wrist track the hand patch is centred one ball radius
    behind and below the ball along its motion (where the shooting hand holds it): a stand-in until the
    shot carries a pose.

    Returns:
        The ``.npz`` files written (one per shot).
    """
    from worker.pipeline.video import decode as video

    src = Path(labels_dir)
    doc = json.loads((src / "labels.json").read_text(encoding="utf-8"))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for shot in doc.get("shots", []):
        vpath = Path(shot["video"])
        if not vpath.is_absolute():
            vpath = src / vpath
        read = read_frame_factory(vpath) if read_frame_factory else (lambda i, p=vpath: video.read_frame(p, i))
        obs = sorted(shot["observations"], key=lambda o: o["frame"])
        bf = np.array([o["frame"] for o in obs], dtype=np.int64)
        bv = np.array([[o["u"], o["v"], o.get("radius_px") or np.nan] for o in obs], dtype=np.float64)
        if bf.size < 4:
            continue
        good = np.isfinite(bv[:, 2])
        bv[~good, 2] = float(np.median(bv[good, 2])) if np.any(good) else 10.0
        if shot.get("wrist"):
            wl = sorted(shot["wrist"], key=lambda o: o["frame"])
            wf = np.array([o["frame"] for o in wl], dtype=np.int64)
            wv = np.array([[o["u"], o["v"]] for o in wl], dtype=np.float64)
        else:
            vel = np.gradient(bv[:, :2], bf.astype(np.float64), axis=0)
            unit = vel / np.maximum(np.linalg.norm(vel, axis=1, keepdims=True), 1e-9)
            wf, wv = bf, bv[:, :2] - unit * bv[:, 2:3]
        r_frame = int(shot["release_frame"])
        patches, labels, offs = [], [], []
        cache: dict[int, np.ndarray] = {}
        for off in OFFSETS:
            t = r_frame + off
            if t - 1 < 0 or t < bf[0] or t > bf[-1] or t < wf[0] or t > wf[-1]:
                continue
            for i in (t - 1, t):
                if i not in cache:
                    cache[i] = read(i)
            b = np.array([np.interp(t, bf, bv[:, c]) for c in range(3)])
            wr = np.array([np.interp(t, wf, wv[:, c]) for c in range(2)])
            scale = float(math.exp(rng.uniform(math.log(0.9), math.log(1.1))))
            patches.append(rn.pair_patches(cache[t], cache[t - 1], wr, b[:2], float(b[2]), scale))
            labels.append(1.0 if off >= 0 else 0.0)
            offs.append(off)
        if not patches:
            continue
        name = f"coach_{shot['clip']}"
        cs = ClipSamples(name, np.stack(patches), np.asarray(labels, dtype=np.float32),
                         np.asarray(offs, dtype=np.int64), np.asarray([shot.get("push", "unknown")] * len(labels)))
        path = out / f"{name.replace('#', '-')}.npz"
        cs.save(path)
        written.append(path)
    return written


def load_clips(data_dir: str | Path) -> list[ClipSamples]:
    """Every clip file (``*.npz``, recursively) under ``data_dir``, sorted by name."""
    clips = []
    for path in sorted(Path(data_dir).rglob("*.npz")):
        with np.load(path, allow_pickle=False) as z:
            clips.append(ClipSamples(str(z["clip"]), z["patches"], z["labels"], z["offsets"], z["push"]))
    return clips


def split_by_clip(clips: list[ClipSamples], val_fraction: float, rng: np.random.Generator
                  ) -> tuple[list[ClipSamples], list[ClipSamples]]:
    """Train / validation split by clip (never frames of one clip on both sides).

    Coach labels are one file per shot named ``coach_<video>#s<index>``: the part before ``#`` is the
    clip, so shots of one video stay on one side too.
    """
    groups = sorted({c.clip.split("#")[0] for c in clips})
    idx = rng.permutation(len(groups))
    n_val = max(1, int(round(val_fraction * len(groups)))) if len(groups) > 1 else 0
    val_groups = {groups[i] for i in idx[:n_val]}
    val = [c for c in clips if c.clip.split("#")[0] in val_groups]
    train = [c for c in clips if c.clip.split("#")[0] not in val_groups]
    return train, val
