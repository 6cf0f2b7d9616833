"""``monoshot sync --clip drop.mp4 --truth truth.csv``: the offset between a ball-drop clip and mocap.

The study's synchronisation (Section 5.2.1): the first floor impact of a dropped ball in the video and
the lowest Y of the ball in the mocap at that impact. Prints ``offset_s`` (truth time = video time +
offset) for ``monoshot validate --offset-s``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--clip", required=True, help="video of a ball dropped in view (the fixed camera)")
    p.add_argument("--truth", required=True, help="truth trajectory holding the drop (truth.csv or Motive CSV)")
    p.add_argument("--truth-format", choices=["auto", "monoshot", "motive"], default="auto")
    p.add_argument("--axis-remap", default=None, help="as for 'monoshot validate' (Y must end up vertical)")
    p.add_argument("--rigid-body", default=None, help="Motive: the ball's rigid body name")
    p.add_argument("--truth-from-s", type=float, default=None, help="the drop lies after this truth time")
    p.add_argument("--truth-to-s", type=float, default=None, help="the drop lies before this truth time")
    p.add_argument("--json", dest="json_out", help="write the result as JSON here")


def run(args: argparse.Namespace) -> int:
    from worker.validation import truth_io
    from worker.validation.sync import sync_offset

    truth = truth_io.load_truth(args.truth, fmt=args.truth_format, axis_remap=args.axis_remap,
                                rigid_body=args.rigid_body)
    window = None
    if args.truth_from_s is not None or args.truth_to_s is not None:
        window = (args.truth_from_s if args.truth_from_s is not None else float("-inf"),
                  args.truth_to_s if args.truth_to_s is not None else float("inf"))
    res = sync_offset(args.clip, truth, truth_window_s=window)
    if args.json_out:
        path = Path(args.json_out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(res.to_dict(), indent=1), encoding="utf-8")
    print(f"video impact {res.video_impact_s:.4f} s (frame {res.video_impact_frame}), truth impact "
          f"{res.truth_impact_s:.4f} s (lowest sample {res.truth_lowest_s:.4f} s), detector {res.detector}")
    print(f"offset_s {res.offset_s:.4f}")
    return 0
