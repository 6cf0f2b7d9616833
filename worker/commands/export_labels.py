"""``monoshot export-release-labels --data-dir DIR [--db URL] --out DIR``: coach-corrected releases as training data.

A coach who moves a shot's release frame in the review page creates a new shot version (``shots`` row
with ``version`` > 1, its full document under ``DATA_DIR/refits/<shot id>.json`` with a
``correction.release_frame``). This command writes ``OUT/labels.json`` listing, for the newest such
version of every shot, the clip's video path, the coach's release frame and the ball observations;
``monoshot train-release --data OUT`` (through ``worker.train.dataset.build_label_set``) cuts the
patches from it. The database is read through SQLAlchemy here only (never in worker/pipeline).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

SCHEMA = "monoshot.release-labels/1"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-dir", default=None,
                        help="the service's data folder (database, videos, refits); default $MONOSHOT_DATA_DIR "
                             "or ./data")
    parser.add_argument("--db", default=None, help="SQLAlchemy database URL (default: the data folder's SQLite)")
    parser.add_argument("--out", required=True, help="output folder (labels.json is written into it)")


def collect_labels(database_url: str | None, data_dir: Path) -> list[dict[str, Any]]:
    """The newest coach-corrected version of each shot, as label dicts (see the module docstring)."""
    from sqlalchemy import select

    from app.config import Settings
    from app.db import make_engine, make_session_factory
    from app.models import Shot, Video

    kw: dict[str, Any] = {"data_dir": data_dir}
    if database_url:
        kw["database_url"] = database_url
    settings = Settings(**kw)
    engine = make_engine(settings)
    try:
        factory = make_session_factory(engine)
        with factory() as session:
            rows = session.scalars(select(Shot).where(Shot.version > 1)
                                   .order_by(Shot.job_id, Shot.index, Shot.version)).all()
            newest: dict[tuple[str, int], Any] = {}
            for r in rows:
                newest[(r.job_id, r.index)] = r   # ordered by version: the last one wins
            videos = {v.id: v for v in session.scalars(select(Video)).all()}
            labels = []
            for (job_id, index), r in sorted(newest.items()):
                doc_path = Path(settings.data_dir) / "refits" / f"{r.id}.json"
                if not doc_path.is_file():
                    continue
                doc = json.loads(doc_path.read_text(encoding="utf-8"))
                frame = (doc.get("correction") or {}).get("release_frame")
                video = videos.get(r.video_id)
                if frame is None or video is None:
                    continue  # a refit that only excluded detections is no release label
                obs = [{"frame": int(o["frame"]), "u": float(o["u"]), "v": float(o["v"]),
                        "radius_px": o.get("radius_px")}
                       for o in doc.get("observations") or [] if o.get("u") is not None and o.get("v") is not None]
                labels.append({
                    "clip": f"{r.video_id}#s{index}", "video_id": r.video_id, "job_id": job_id, "index": index,
                    "version": r.version, "shot_id": r.id,
                    "video": str((Path(settings.videos_dir) / video.stored_name).resolve()),
                    "fps": video.fps, "release_frame": int(frame),
                    "engine_release_frame": ((doc.get("release") or {}).get("frame")),
                    "observations": obs, "wrist": doc.get("wrist") or None, "push": "unknown"})
            return labels
    finally:
        engine.dispose()


def run(args: argparse.Namespace) -> int:
    import os

    from worker.commands import UsageError

    data_dir = Path(args.data_dir or os.environ.get("MONOSHOT_DATA_DIR", "./data"))
    if not data_dir.is_dir():
        raise UsageError(f"data folder not found: {data_dir}")
    labels = collect_labels(args.db, data_dir)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "labels.json").write_text(json.dumps({"schema": SCHEMA, "shots": labels}, indent=1) + "\n",
                                     encoding="utf-8")
    print(f"{len(labels)} corrected release(s) written to {out / 'labels.json'}")
    return 0
