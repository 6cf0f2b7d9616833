"""Make or miss from the image alone on the 172 real rim clips, scored against their author's labels.

    .venv/bin/python bench/rim_outcome.py [--real-dir DIR] [--split dev|test|all] [--only STEM ...]
                                          [--jobs 2] [--cache DIR] [--list] [--json OUT.json]

The clips (``rim-make-miss/`` in the real-clip folder, with ``labels.tsv``) are never part of the
repository: this script looks for them in ``--real-dir``, else ``$MONOSHOT_REAL_DIR``, else
``../shared/real`` next to the repository root, and when they are not there it prints that it
skipped and why, and exits 0.

Each clip is decoded with the engine's reader (``worker.pipeline.video``), downscaled to 320 px on
its longer side as it is read, and decided by ``worker.pipeline.outcome.analyse_frames`` with no
calibration (the ring is found in the frames). ``--cache DIR`` keeps the downscaled frames of each
clip (npz) so that a second run skips the decoding; the timings then say so.

Splits (docs/outcome.md): ``labels.tsv``'s own ``split`` column says ``train`` for every clip (the
author's training folders), so a held-out split is made by a fixed rule: a clip whose IMG number is
a multiple of 3 is ``test``, the others ``dev``. Every threshold was set on ``dev`` only.

Camera kinds, from the tsv's ``cam_drift_max_px`` (largest shift against frame 0) and
``cam_step_max_px`` (largest frame-to-frame step): ``fixed`` drift <= 6 px; ``slight drift`` drift
<= 30 px and step <= 8 px; ``moving`` otherwise.

Printed: per split and camera kind the clips, how many were decided (not unknown), how many of those
match the label (accuracy = right / decided; unknown counts as neither), the coverage (decided /
clips), the confusion matrix (label x decision, unknown a column), and the median time per clip
(decode, and the decision itself). ``--list`` adds every wrong or unknown clip with its reason.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

FOLDER = "rim-make-miss"
KINDS = ("fixed", "slight drift", "moving")
#: the camera kinds' limits, pixels (see the module docstring)
FIXED_DRIFT_PX = 6
SLIGHT_DRIFT_PX = 30
SLIGHT_STEP_PX = 8


@dataclass(frozen=True)
class Clip:
    file: str
    label: str
    tsv_split: str
    drift_px: int
    step_px: int

    @property
    def stem(self) -> str:
        return self.file.replace("sujaygarlanka__basketball-shot-count__", "").rsplit(".", 1)[0]

    @property
    def split(self) -> str:
        return our_split(self.file)

    @property
    def camera(self) -> str:
        return camera_kind(self.drift_px, self.step_px)


def our_split(file: str) -> str:
    """``test`` for a clip whose IMG number is a multiple of 3, else ``dev`` (docs/outcome.md)."""
    m = re.search(r"IMG_(\d+)", file)
    return "test" if m is not None and int(m.group(1)) % 3 == 0 else "dev"


def camera_kind(drift_px: int, step_px: int) -> str:
    if drift_px <= FIXED_DRIFT_PX:
        return "fixed"
    if drift_px <= SLIGHT_DRIFT_PX and step_px <= SLIGHT_STEP_PX:
        return "slight drift"
    return "moving"


def real_dir(explicit: str | None = None) -> tuple[Path | None, str]:
    """The rim-clip folder, or None and why not."""
    candidates = [Path(explicit)] if explicit else []
    if os.environ.get("MONOSHOT_REAL_DIR"):
        candidates.append(Path(os.environ["MONOSHOT_REAL_DIR"]))
    candidates.append(ROOT.parent / "shared" / "real")
    for c in candidates:
        if (c / FOLDER / "labels.tsv").is_file():
            return c / FOLDER, ""
    return None, ("no rim clips: none of " + ", ".join(str(c / FOLDER / "labels.tsv") for c in candidates)
                  + " exists (the clips are never committed; see docs/outcome.md)")


def read_labels(folder: Path) -> list[Clip]:
    lines = (folder / "labels.tsv").read_text().splitlines()
    head = lines[0].split("\t")
    col = {name: i for i, name in enumerate(head)}
    out = []
    for line in lines[1:]:
        f = line.split("\t")
        if len(f) < len(head):
            continue
        out.append(Clip(file=f[col["file"]], label=f[col["label"]], tsv_split=f[col["split"]],
                        drift_px=int(f[col["cam_drift_max_px"]].rstrip("px")),
                        step_px=int(f[col["cam_step_max_px"]].rstrip("px"))))
    return out


def run_clip(folder: str, clip: Clip, cache: str | None) -> dict[str, Any]:
    """Decode (or load the cached frames of) one clip and decide it."""
    import cv2

    from worker.pipeline.outcome.clip import analyse_frames, read_work_frames

    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    cached = Path(cache) / (clip.stem + ".npz") if cache else None
    if cached is not None and cached.is_file():
        z = np.load(cached)
        frames = list(z["frames"])
        idx = [int(i) for i in z["idx"]]
        times = [float(t) for t in z["times"]]
        size = (int(z["size"][0]), int(z["size"][1]))
        from_cache = True
    else:
        frames, idx, times, size = read_work_frames(Path(folder) / clip.file)
        from_cache = False
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(cached, frames=np.stack(frames), idx=np.array(idx), times=np.array(times), size=np.array(size))
    t1 = time.perf_counter()
    res = analyse_frames(frames, idx, times, full_size=size)
    t2 = time.perf_counter()
    o = res.outcome
    return {"stem": clip.stem, "label": clip.label, "split": clip.split, "camera": clip.camera,
            "result": o.result, "kind": o.kind, "confidence": o.confidence, "frames": list(o.frames),
            "reason": o.reason, "n_frames": len(frames), "decode_ms": (t1 - t0) * 1e3, "from_cache": from_cache,
            "decide_ms": (t2 - t1) * 1e3, "rim": None if res.rim is None else res.rim.as_dict(),
            "stabilised": res.stabilised}


def table(rows: list[dict[str, Any]], title: str) -> list[str]:
    out = [f"{title}", f"  {'camera':13s} {'clips':>5s} {'decided':>7s} {'right':>5s} {'accuracy':>8s} "
           f"{'coverage':>8s}   confusion (label: ->make ->miss ->unknown)"]
    for kind in (*KINDS, "all"):
        rr = [r for r in rows if kind == "all" or r["camera"] == kind]
        if not rr:
            continue
        dec = [r for r in rr if r["result"] != "unknown"]
        right = sum(r["result"] == r["label"] for r in dec)
        acc = f"{right / len(dec):8.3f}" if dec else f"{'-':>8s}"
        conf = "  ".join(f"{lab}: " + " ".join(f"{sum(r['label'] == lab and r['result'] == res for r in rr):3d}"
                                               for res in ("make", "miss", "unknown")) for lab in ("make", "miss"))
        out.append(f"  {kind:13s} {len(rr):5d} {len(dec):7d} {right:5d} {acc} {len(dec) / len(rr):8.2f}   {conf}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real-dir", help="folder holding rim-make-miss/ (default: ../shared/real)")
    ap.add_argument("--split", choices=("dev", "test", "all"), default="all", help="which clips (default all)")
    ap.add_argument("--only", nargs="*", help="clip stems (or parts of them) to run")
    ap.add_argument("--jobs", type=int, default=2, help="clips decided in parallel (processes)")
    ap.add_argument("--cache", help="keep / reuse the downscaled frames here (e.g. bench/.cache/rim)")
    ap.add_argument("--list", action="store_true", help="list every wrong or unknown clip")
    ap.add_argument("--json", help="write the per-clip rows here")
    args = ap.parse_args(argv)
    folder, why = real_dir(args.real_dir)
    if folder is None:
        print(f"bench/rim_outcome.py: skipped: {why}")
        return 0
    clips = read_labels(folder)
    if args.split != "all":
        clips = [c for c in clips if c.split == args.split]
    if args.only:
        clips = [c for c in clips if any(o in c.file for o in args.only)]
    if not clips:
        print("bench/rim_outcome.py: no clip matches")
        return 0
    t0 = time.perf_counter()
    if args.jobs > 1 and len(clips) > 1:
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            rows = list(pool.map(run_clip, [str(folder)] * len(clips), clips, [args.cache] * len(clips)))
    else:
        rows = [run_clip(str(folder), c, args.cache) for c in clips]
    wall = time.perf_counter() - t0
    tsv_splits = sorted({c.tsv_split for c in clips})
    print(f"rim clips: {len(rows)} from {folder} (labels.tsv split column: {', '.join(tsv_splits)}; "
          f"held-out rule: IMG number % 3 == 0 is test)")
    for split in ("dev", "test"):
        rr = [r for r in rows if r["split"] == split]
        if rr:
            name = "dev (thresholds set here)" if split == "dev" else "test (held out)"
            print("\n".join(table(rr, f"split {name}")))
    if {r["split"] for r in rows} == {"dev", "test"}:
        print("\n".join(table(rows, "all clips")))
    dec = np.array([r["decode_ms"] for r in rows])
    cost = np.array([r["decide_ms"] for r in rows])
    frames = np.array([r["n_frames"] for r in rows])
    cached = sum(r["from_cache"] for r in rows)
    note = f" (from the cache for {cached} clips)" if cached else ""
    print(f"time per clip (median): decode {np.median(dec):.0f} ms{note}"
          f", decide {np.median(cost):.0f} ms, {np.median(frames):.0f} frames; decide per frame "
          f"{np.median(cost / np.maximum(frames, 1)):.1f} ms; wall {wall:.0f} s with {args.jobs} job(s)")
    if args.list:
        for r in sorted(rows, key=lambda r: (r["split"], r["camera"], r["stem"])):
            if r["result"] != r["label"]:
                tag = "unknown" if r["result"] == "unknown" else "WRONG  "
                print(f"  {tag} {r['split']:4s} {r['camera']:12s} {r['stem']:22s} label {r['label']:4s} -> "
                      f"{r['result']} {r['kind'] or ''}: {r['reason']} frames {r['frames']}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
