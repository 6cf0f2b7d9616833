"""Small, fast scenes for tests of the renderer (and for other engineers' tests that need a clip).

Everything returned is a plain scene dict (``monoshot.scene/1``); render it with
``worker.pipeline.synth.render_scene(scene, outdir)``. Sizes are small (640x360) so a clip renders in
a few seconds on a shared machine.
"""

from __future__ import annotations

import copy
import csv
import json
import subprocess
from pathlib import Path

import numpy as np

from tests.factories import FFPROBE

SCENES_DIR = Path(__file__).resolve().parents[2] / "worker" / "scenes"


def shipped(name: str) -> dict:
    """A shipped scene (``worker/scenes/<name>.json``) as a dict."""
    return json.loads((SCENES_DIR / f"{name}.json").read_text())


def small_lab_scene(*, seed: int = 5, fps: str | int = 60, duration_s: float = 2.0, k1: float = -0.018,
                    exposure_s: float = 0.004, readout_s: float = 0.0, noise_sigma: float = 2.0,
                    shooter: bool = True, push: str = "abrupt", release_time_s: float = 0.9,
                    width: int = 640, height: int = 360, click_noise_px: float = 1.0,
                    intrinsics_rel_error: float = 0.0) -> dict:
    """The lab at 640x360 with one seated shot toward the table."""
    s = width / 1920
    return {
        "schema": "monoshot.scene/1", "name": "small_lab",
        "camera": {"intrinsics": {"fx": 1030.0 * s, "fy": 1030.0 * s, "cx": (width - 1) / 2, "cy": (height - 1) / 2},
                   "model": "pinhole", "dist": [k1, 0.006, 0.0, 0.0, 0.0],
                   "position_m": [1.6, 1.2, 2.0], "look_at_m": [1.6, 0.75, -1.0], "fps": fps,
                   "width": width, "height": height, "exposure_s": exposure_s,
                   "rolling_shutter_readout_s": readout_s},
        "duration_s": duration_s, "seed": seed, "background": "lab",
        "calibration": {"points": [{"name": n, "world": w} for n, w in [
            ("P1", [0.002955, 0.081709, -0.012093]), ("P2", [0.050017, 0.030884, -1.955751]),
            ("P3", [3.297116, 0.0, -0.046505]), ("P4", [3.110943, 1.562576, -0.639417]),
            ("P5", [3.140699, 1.546863, -1.433986]), ("wall", [0.4, 1.8, -4.2]),
            ("behind the camera", [1.6, 1.0, 4.0])]],
            "click_noise_px": click_noise_px, "intrinsics_rel_error": intrinsics_rel_error},
        "shots": [{"release_time_s": release_time_s, "release_position_m": [0.2, 1.42, -1.0], "speed_mps": 4.6,
                   "elevation_deg": 48.0, "azimuth_deg": 1.5, "backspin_rps": 2.0, "push": push,
                   "push_duration_s": 0.28}],
        "extras": {"noise_sigma": noise_sigma, "crf": 20, "shooter": shooter},
    }


def variant(scene: dict, **changes: object) -> dict:
    """A deep copy of ``scene`` with dotted-path changes, e.g. ``variant(s, **{"camera.fps": 30})``."""
    out = copy.deepcopy(scene)
    for path, value in changes.items():
        node = out
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        last = keys[-1]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return out


def read_truth(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(header, times/positions float (N, 4), phases (N,)) of a truth.csv."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    data = np.array([[float(x) for x in r[:4]] for r in rows[1:]]) if len(rows) > 1 else np.zeros((0, 4))
    phases = np.array([r[4] for r in rows[1:]])
    return header, data, phases


def ffprobe(path: Path) -> dict:
    """ffprobe's first video stream (r_frame_rate, nb_frames, width, height, codec_name, pix_fmt)."""
    out = subprocess.run([FFPROBE, "-v", "error", "-select_streams", "v:0", "-count_frames", "-show_entries",
                          "stream=r_frame_rate,nb_frames,nb_read_frames,width,height,codec_name,pix_fmt",
                          "-of", "json", str(path)], capture_output=True, text=True, check=True, timeout=120)
    return json.loads(out.stdout)["streams"][0]
