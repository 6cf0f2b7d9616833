"""The classic ball detector (no model): background model + orange + circularity + size, refined to a
sub-pixel circle at full resolution; a colour-independent path finds a ball of the tracked size that
is not orange (docs/engine.md, the classic detector without colour).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from worker.pipeline.detect.circle import fit_circle_robust, ray_edges
from worker.pipeline.detect.roi import Roi, clip_roi
from worker.pipeline.types import Detection


@dataclass(frozen=True)
class ClassicParams:
    """Tuning of the classic detector (pixels of the full frame unless stated).

    Attributes:
        hue_ranges: accepted OpenCV hues (0..180); basketball orange to brown-red, wrapping at red.
        sat_min, val_min: HSV floors (0..255) of a ball pixel; low enough for a dull, lit-from-the-
            side ball, high enough to reject grey walls, white lines and most skin in shadow.
        sat_min_near_hint: saturation floor inside ``hint_radii`` ball radii of the tracker's
            prediction (a ROI call with a ``hint``): there the track's size, place and motion already
            say "ball", and a motion-blurred ball (its colour mixed with the background's) falls to
            saturation 80-100 on real footage. Everywhere else ``sat_min`` holds.
        hint_radii: radius of the relaxed disk around the prediction, in the predicted ball radii.
        hint_min_quality: a circle refined from the prediction alone below this quality is measured
            again from the blob's own seed (the better of the two is kept).
        fg_threshold: per-channel difference to the background (0..255) that counts as motion.
        bg_alpha: background learning rate per full-frame call (a static object is absorbed after
            about 3 / bg_alpha full-frame calls).
        min_radius_px, max_radius_px: plausible apparent radius; None derives them from the height
            (0.006 H and 0.12 H: a size-7 ball from ~1 m to ~20 m away with a normal lens).
        max_candidates: candidates refined per call (the tracker picks among them).
        work_width: width of the downscaled frame the background model runs on.
        contrast_path: look for the ball without its colour (``_with_contrast``, ``_with_lone_discs``):
            a backlit ball is a dark grey disk against the sky, a sunlit one nearly white.
        contrast_radii: a colourless candidate of a ROI call lies within this many predicted radii
            of the tracker's prediction.
        contrast_radius_range: its radius, as a multiple of the predicted (ROI call) or tracked
            (``radius_hint_px``, full-frame call) radius.
        contrast_min_quality: circle quality (``_refine``) a colourless candidate near the
            prediction needs (on the real clips the backlit ball in the sky scores 0.81-0.90, the
            washed-out indoor ball 0.71-0.83, a dark leg next to a drifting prediction 0.61).
        contrast_min_quality_at_hint, contrast_at_hint_radii: the quality a colourless candidate
            needs when its centre lies within this many predicted radii of the prediction: there
            the place, the size and the motion already say "ball", and a fast ball's motion blur
            (its outline smeared along the flight: 0.59-0.74 on a ball crossing the sky at 30 px a
            frame in one real clip) costs the circle fit more than any misplaced guess would pass.
        contrast_min_coverage: fraction of the rays that must find an edge in that fit (the ball
            in front of a roof of its own brightness shows half its outline).
        contrast_min_motion: fraction of the fitted disk that must differ from the background.
        contrast_skip_score: a colour candidate of the predicted size this good makes the
            colourless search unnecessary.
        contrast_max_starts: starting points refined by the colourless search per call.
        contrast_max_colour: the largest fraction of the disk that may pass the colour gate (the
            path is for balls that are not orange).
        lone_min_fill, lone_min_quality, lone_min_motion, lone_max_colour: a full-frame colourless
            candidate is a moving blob whose box it fills like a disk (area / inscribed ellipse of
            the box), whose circle fit is this clean, whose disk moves this much and is at most this
            much orange.
    """

    hue_ranges: tuple[tuple[int, int], ...] = ((0, 25), (168, 180))
    sat_min: int = 90
    val_min: int = 40
    sat_min_near_hint: int = 75
    hint_radii: float = 1.5
    hint_min_quality: float = 0.8
    fg_threshold: float = 18.0
    bg_alpha: float = 0.04
    min_radius_px: float | None = None
    max_radius_px: float | None = None
    max_candidates: int = 4
    work_width: int = 480
    contrast_path: bool = True
    contrast_radii: float = 2.0
    contrast_radius_range: tuple[float, float] = (0.75, 1.33)
    contrast_min_quality: float = 0.68
    contrast_min_quality_at_hint: float = 0.55
    contrast_at_hint_radii: float = 0.35
    contrast_min_coverage: float = 0.4
    contrast_min_motion: float = 0.8
    contrast_skip_score: float = 0.3
    contrast_max_starts: int = 4
    lone_min_fill: float = 0.85
    lone_min_quality: float = 0.8
    contrast_max_colour: float = 0.5
    lone_min_motion: float = 0.8
    lone_max_colour: float = 0.3


class ClassicBallDetector:
    """Background model + colour + shape, with sub-pixel refinement at full resolution.

    Call ``detect`` on every frame in order; calls without a ROI also update the background model, so
    the caller must make one regularly (the tracker does every few frames, see track.py).
    """

    needs_full_frames = True

    def __init__(self, image_size: tuple[int, int], params: ClassicParams | None = None) -> None:
        self.params = params or ClassicParams()
        self.width, self.height = int(image_size[0]), int(image_size[1])
        self.scale = max(1, self.width // max(1, self.params.work_width))
        self.small_size = (self.width // self.scale, self.height // self.scale)
        h = self.height
        self.min_r = self.params.min_radius_px if self.params.min_radius_px is not None else max(3.0, 0.006 * h)
        self.max_r = self.params.max_radius_px if self.params.max_radius_px is not None else max(12.0, 0.12 * h)
        self._bg: np.ndarray | None = None  # float32 (hs, ws, 3) background at the working scale
        self._bg_u8: np.ndarray | None = None  # uint8 copy of background * gain, for cv2.absdiff
        self._frames_seen = 0
        #: apparent radius of the balls being tracked (set by the tracker; None = unknown)
        self.radius_hint_px: float | None = None
        #: apparent radius of a ball at the hoop, from the calibration (set by the engine; None =
        #: unknown): the colourless full-frame path also looks for lone disks of this size, so a ball
        #: the colour gate never passes (dull brown-grey against the sky) is found before any track is
        #: confirmed, or while the confirmed tracks are other things (a head, a shoe)
        self.radius_prior_px: float | None = None

    # -- public -----------------------------------------------------------------------------------

    def observe_background(self, frame_bgr: np.ndarray) -> None:
        """Update the background model from a full frame without detecting."""
        small = self._downscale(frame_bgr, (0, 0, self.width, self.height))
        self._update_background(small, None)

    def detect(self, frame_bgr: np.ndarray, roi: Roi | None = None,
               hint: tuple[float, float, float] | None = None) -> list[Detection]:
        """Ball candidates in the frame (or in ``roi``), best first.

        A full-frame call requires motion (background difference) for a candidate; a ROI call (the
        tracker already follows a ball there) accepts a ball that stands still, with a lower score,
        so a ball held before the shot keeps being measured. ``hint`` (u, v, r), the tracker's
        prediction, starts the refinement of the blob it falls in (one fine pass instead of two).
        """
        if frame_bgr.shape[1] != self.width or frame_bgr.shape[0] != self.height:
            raise ValueError(f"frame is {frame_bgr.shape[1]}x{frame_bgr.shape[0]}, detector expects "
                             f"{self.width}x{self.height}")
        s = self.scale
        full = roi is None
        x0, y0, x1, y1 = clip_roi(roi, self.width, self.height)
        # align the window to the working grid so ROI and full-frame calls see the same pixels
        x0, y0 = (x0 // s) * s, (y0 // s) * s
        x1, y1 = min(self.width, -(-x1 // s) * s), min(self.height, -(-y1 // s) * s)
        if x1 - x0 < 2 * s or y1 - y0 < 2 * s:
            return []
        small = self._downscale(frame_bgr, (x0, y0, x1, y1))
        if self._bg is None:
            # the first frame is the background: nothing in it counts as moving
            if full:
                self._update_background(small, None)
            return []
        if full and self._frames_seen % 4 == 0:
            self._estimate_gain(small)
        assert self._bg_u8 is not None
        bg = self._bg_u8[y0 // s : y0 // s + small.shape[0], x0 // s : x0 // s + small.shape[1]]
        diff = cv2.absdiff(small, bg)
        # "some channel differs by more than the threshold" = not (all channels within it); inRange
        # is 5x faster than a max over channels
        t = self.params.fg_threshold
        fg = cv2.bitwise_not(cv2.inRange(diff, (0, 0, 0), (t, t, t)))
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        colour = self._colour_mask(hsv)
        if hint is not None and not full and self.params.sat_min_near_hint < self.params.sat_min:
            self._relax_near_hint(colour, hsv, hint, (x0, y0))
        close = np.ones((3, 3), np.uint8)
        colour_c = cv2.morphologyEx(colour, cv2.MORPH_CLOSE, close)
        if full:
            # seeds from what is orange AND moves (a ball next to a static orange-ish thing stays a
            # blob of its own), and from orange blobs that move at all (a ball that only starts to
            # move shows a thin crescent of motion, too thin to hold its shape)
            moving = cv2.morphologyEx(cv2.bitwise_and(colour, fg), cv2.MORPH_CLOSE, close)
            boxes: list[tuple[int, int, int, int]] = []
            seeds = self._seeds(moving, fg, moving_required=False, boxes=boxes)
            # the orange blob around each moving bit, looked for only near it (labelling the whole
            # frame's orange-ish things, tables and skin included, costs more than all the rest)
            hh, ww = colour_c.shape
            for bx, by, bw, bh in boxes[: self.params.max_candidates]:
                m = max(bw, bh) + 2
                wx0, wy0 = max(0, bx - m), max(0, by - m)
                wx1, wy1 = min(ww, bx + bw + m), min(hh, by + bh + m)
                seeds += [(sx + wx0, sy + wy0, sr) for sx, sy, sr in
                          self._seeds(colour_c[wy0:wy1, wx0:wx1], fg[wy0:wy1, wx0:wx1], moving_required=True)]
        else:
            seeds = self._seeds(colour_c, fg, moving_required=False)
        dets = self._refine_seeds(frame_bgr, seeds, colour, fg, (x0, y0), moving_required=full, hint=hint)
        # the colourless paths need the size of a ball the tracker has followed (radius_hint_px): a
        # grey disk is the ball only when it has that size, and a window around a track much
        # smaller than any ball followed is a fragment's (a seam, a hand), not the ball's
        if hint is not None and not full and self.params.contrast_path and self.radius_hint_px \
                and hint[2] >= 0.6 * self.radius_hint_px and not any(self._fits_hint(d, hint) for d in dets):
            dets = self._with_contrast(frame_bgr, dets, seeds, colour, fg, (x0, y0), hint)
        if full and self.params.contrast_path and (self.radius_hint_px or self.radius_prior_px):
            dets = self._with_lone_discs(frame_bgr, dets, colour, fg)
        if full:
            self._update_background(small, None)
            self._frames_seen += 1
        return dets

    # -- internals --------------------------------------------------------------------------------

    def _colour_mask(self, hsv: np.ndarray) -> np.ndarray:
        p = self.params
        mask: np.ndarray | None = None
        for lo, hi in p.hue_ranges:
            m = cv2.inRange(hsv, (lo, p.sat_min, p.val_min), (hi, 255, 255))
            mask = m if mask is None else cv2.bitwise_or(mask, m)
        assert mask is not None
        return mask

    def _relax_near_hint(self, colour: np.ndarray, hsv: np.ndarray, hint: tuple[float, float, float],
                         origin: tuple[int, int]) -> None:
        """Add to ``colour`` (in place, working scale) the pixels that pass the lower saturation
        floor inside a disk of ``hint_radii`` predicted radii around the prediction ``hint`` (u, v, r
        in full-frame pixels)."""
        p, s = self.params, self.scale
        cx = (hint[0] - origin[0] + 0.5) / s - 0.5
        cy = (hint[1] - origin[1] + 0.5) / s - 0.5
        rr = p.hint_radii * max(hint[2], self.min_r) / s + 1.0
        h, w = colour.shape
        x0, x1 = max(0, int(cx - rr)), min(w, int(cx + rr) + 2)
        y0, y1 = max(0, int(cy - rr)), min(h, int(cy + rr) + 2)
        if x0 >= x1 or y0 >= y1:
            return
        sub = hsv[y0:y1, x0:x1]
        loose: np.ndarray | None = None
        for lo, hi in p.hue_ranges:
            m = cv2.inRange(sub, (lo, p.sat_min_near_hint, p.val_min), (hi, 255, 255))
            loose = m if loose is None else cv2.bitwise_or(loose, m)
        assert loose is not None
        disk = np.zeros_like(loose)
        cv2.circle(disk, (int(round(cx - x0)), int(round(cy - y0))), int(round(rr)), 255, -1)
        region = colour[y0:y1, x0:x1]
        cv2.bitwise_or(region, cv2.bitwise_and(loose, disk), dst=region)

    def _downscale(self, frame: np.ndarray, box: Roi) -> np.ndarray:
        x0, y0, x1, y1 = box
        s = self.scale
        crop = frame[y0:y1, x0:x1]
        if s == 1:
            return np.ascontiguousarray(crop)
        # INTER_LINEAR at an integer factor averages a 2x2 block per output pixel: 5x cheaper than
        # INTER_AREA at 1080p and enough smoothing for a background model
        return cv2.resize(crop, ((x1 - x0) // s, (y1 - y0) // s), interpolation=cv2.INTER_LINEAR)

    def _estimate_gain(self, small: np.ndarray) -> None:
        """Per-channel gain frame/background (a lighting change must not make everything move)."""
        assert self._bg is not None
        # a fixed sparse grid: the median of a few thousand pixels is plenty and the ball covers few
        a = small[2::9, 2::9].reshape(-1, 3).astype(np.float32)
        b = self._bg[2::9, 2::9].reshape(-1, 3)
        ok = (b > 20).all(axis=1) & (a > 5).all(axis=1) & (a < 250).all(axis=1)
        if ok.sum() < 50:
            return
        ratio = np.median(a[ok] / b[ok], axis=0)
        gain = np.clip(ratio, 0.3, 3.0).astype(np.float32)
        if not np.allclose(gain, 1.0, atol=0.02):
            # follow a lighting change at once, then absorb slowly what stays
            self._bg *= gain
            self._bg_u8 = np.clip(self._bg + 0.5, 0, 255).astype(np.uint8)

    def _update_background(self, small: np.ndarray, _mask: np.ndarray | None) -> None:
        if self._bg is None or self._bg.shape[:2] != small.shape[:2]:
            self._bg = small.astype(np.float32)
        else:
            cv2.accumulateWeighted(small, self._bg, self.params.bg_alpha)
        self._bg_u8 = cv2.convertScaleAbs(self._bg)

    def _seeds(self, mask: np.ndarray, fg: np.ndarray, moving_required: bool,
               boxes: list[tuple[int, int, int, int]] | None = None) -> list[tuple[float, float, float]]:
        """(u, v, r) seeds at the working scale (pixels of the window): largest inscribed disks.

        ``boxes``, when given, receives the (x, y, w, h) of every blob large enough, biggest first.
        """
        # labelling costs; run it only on the bounding box of what is set (usually a small part)
        bx, by, bw, bh = cv2.boundingRect(mask)
        if bw == 0 or bh == 0:
            return []
        mask = mask[by : by + bh, bx : bx + bw]
        fgc = fg[by : by + bh, bx : bx + bw]
        s = self.scale
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        min_area = max(2.0, 0.35 * math.pi * (self.min_r / s) ** 2)
        order = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area]
        if moving_required and order:
            moving = np.bincount(labels[fgc > 0], minlength=n)
            order = [i for i in order if moving[i] >= max(4.0, 0.05 * stats[i, cv2.CC_STAT_AREA])]
        order.sort(key=lambda i: -stats[i, cv2.CC_STAT_AREA])
        if boxes is not None:
            boxes.extend((bx + int(stats[i, 0]), by + int(stats[i, 1]), int(stats[i, 2]), int(stats[i, 3]))
                         for i in order)
        seeds: list[tuple[float, float, float]] = []
        for i in order[: 3 * self.params.max_candidates]:
            x, y, w, h, _area = (int(c) for c in stats[i])
            sub = (labels[y : y + h, x : x + w] == i).astype(np.uint8)
            # the largest inscribed disk: the ball even when a hand or arm joins its blob
            dist = cv2.distanceTransform(np.pad(sub, 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
            _, r_in, _, (px, py) = cv2.minMaxLoc(dist)
            seeds.append((float(bx + x + px), float(by + y + py), float(r_in) + 0.5))
        return seeds

    def _refine_seeds(self, frame: np.ndarray, seeds: list[tuple[float, float, float]], colour: np.ndarray,
                      fg: np.ndarray, origin: tuple[int, int], moving_required: bool,
                      hint: tuple[float, float, float] | None = None) -> list[Detection]:
        mask_shape = colour.shape
        s = self.scale
        out: list[Detection] = []
        done: list[tuple[float, float, float]] = []
        # refinement is the expensive part: the biggest inscribed disks first, and only a few (the
        # small ones are bits of skin, shirts and shadows around the shooter)
        # a blob of one or two working pixels says nothing about its shape
        r_floor = max(0.75 * self.min_r, 1.6 * s)
        if moving_required and self.radius_hint_px:
            # the tracker has seen balls of this size: a blob a third of it is a hand or a shoe
            r_floor = max(r_floor, 0.35 * self.radius_hint_px)
        if hint is not None:
            r_floor = max(r_floor, 0.4 * hint[2])
        seeds = [sd for sd in seeds if sd[2] * s >= r_floor]
        if moving_required:
            seeds.sort(key=lambda sd: -sd[2])
            budget = self.params.max_candidates
        else:
            # a window around a prediction: the seed nearest its centre is the tracked ball
            cx, cy = 0.5 * (mask_shape[1] - 1), 0.5 * (mask_shape[0] - 1)
            seeds.sort(key=lambda sd: math.hypot(sd[0] - cx, sd[1] - cy) - sd[2])
            budget = 2
        for sx, sy, sr in seeds:
            if len(done) >= budget:
                break
            if any(math.hypot(sx - a, sy - b) < 0.5 * max(sr, c) for a, b, c in done):
                continue
            done.append((sx, sy, sr))
            r0 = sr * s
            if not (0.6 * self.min_r <= r0 <= 1.25 * self.max_r):
                continue
            u0 = origin[0] + (sx + 0.5) * s - 0.5
            v0 = origin[1] + (sy + 0.5) * s - 0.5
            det = None
            if hint is not None and math.hypot(u0 - hint[0], v0 - hint[1]) < 0.5 * hint[2] + s \
                    and 0.6 * hint[2] < r0 + s < 1.6 * hint[2]:
                det = self._refine(frame, hint[0], hint[1], hint[2], coarse=False)
            if det is None or det[3] < self.params.hint_min_quality:
                # the fine pass from the prediction did not find a clean circle (the predicted
                # radius is off by more than its 20% search band): measure from the blob instead
                alt = self._refine(frame, u0, v0, r0)
                if alt is not None and (det is None or alt[3] > det[3]):
                    det = alt
            if det is None:
                continue
            u, v, r, quality = det
            if not (self.min_r <= r <= self.max_r):
                continue
            # colour and motion support inside the fitted disk at the working scale
            cf, mf = self._support(colour, fg, (u - origin[0], v - origin[1]), r)
            if moving_required and mf < 0.03:
                continue
            score = quality * (0.4 + 0.6 * cf) * (0.7 + 0.3 * mf)
            out.append(Detection(u=u, v=v, radius_px=r, score=float(min(1.0, max(0.0, score)))))
            if not moving_required and score >= 0.6:
                break  # the window's ball is measured well: the tracker needs nothing else here
        out.sort(key=lambda d: -d.score)
        # one candidate per ball: drop near-duplicates (two blobs of one ball split by a seam)
        kept: list[Detection] = []
        for d in out:
            if all(math.hypot(d.u - k.u, d.v - k.v) > 0.7 * max(d.radius_px, k.radius_px) for k in kept):
                kept.append(d)
        return kept[: self.params.max_candidates]

    def _fits_hint(self, d: Detection, hint: tuple[float, float, float]) -> bool:
        """Whether a colour candidate already measures the predicted ball: its size, near the
        prediction, a circle of fair quality (then the contrast path is not needed)."""
        p = self.params
        r_h = max(hint[2], self.min_r)
        lo, hi = p.contrast_radius_range
        return (lo * r_h <= d.radius_px <= hi * r_h and d.score >= p.contrast_skip_score
                and math.hypot(d.u - hint[0], d.v - hint[1]) <= p.contrast_radii * r_h)

    def _with_contrast(self, frame: np.ndarray, dets: list[Detection], seeds: list[tuple[float, float, float]],
                       colour: np.ndarray, fg: np.ndarray, origin: tuple[int, int],
                       hint: tuple[float, float, float]) -> list[Detection]:
        """``dets`` plus the colour-independent candidates of a ROI call with a prediction.

        A ball whose colour the gate does not pass (a backlit ball: a dark grey disc against a bright
        sky; a ball washed out by the sun or blurred into a pale wall) is still a moving disk with
        an edge against what is behind it. Near the tracker's prediction only, the disk is looked
        for from the centres of the moving blobs (the background difference, any colour), of the
        colour blobs and of the prediction itself, with the PREDICTED radius (not the blob's), and
        refined by the same ray-edge circle fit as a colour candidate. It is kept when the circle is
        clean (``contrast_min_quality``: a head joined to its neck, an arm or a shirt is no
        circle), its size is the tracked ball's (``contrast_radius_range``), it lies within
        ``contrast_radii`` predicted radii of the prediction, most of it moves
        (``contrast_min_motion``: the rim, a board or a roof never move, whatever their shape) and
        most of it is NOT orange (``contrast_max_colour``: an orange ball is the colour path's to
        measure; where that path fails on one, merged with an orange floor, this path would change
        what the colour path was tuned on). These candidates only continue a track.
        """
        p, s = self.params, self.scale
        u_h, v_h = hint[0], hint[1]
        r_h = max(hint[2], self.min_r)
        lo, hi = p.contrast_radius_range
        # the moving pixels inside the search disk (working scale, window coordinates)
        cx = (u_h - origin[0] + 0.5) / s - 0.5
        cy = (v_h - origin[1] + 0.5) / s - 0.5
        rr = (p.contrast_radii + 1.0) * r_h / s + 1.0
        hh, ww = fg.shape
        x0, x1 = max(0, int(cx - rr)), min(ww, int(cx + rr) + 2)
        y0, y1 = max(0, int(cy - rr)), min(hh, int(cy + rr) + 2)
        starts: list[tuple[float, float]] = [(u_h, v_h)]
        if x0 < x1 and y0 < y1:
            sub = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.circle(sub, (int(round(cx - x0)), int(round(cy - y0))), int(round(rr)), 255, -1)
            moving = cv2.bitwise_and(fg[y0:y1, x0:x1], sub)
            moving = cv2.morphologyEx(moving, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            for sx, sy, sr in self._seeds(moving, moving, moving_required=False):
                if sr * s >= 0.35 * r_h:
                    starts.append((origin[0] + (sx + x0 + 0.5) * s - 0.5, origin[1] + (sy + y0 + 0.5) * s - 0.5))
        for sx, sy, sr in seeds:
            if sr * s >= 0.35 * r_h:
                starts.append((origin[0] + (sx + 0.5) * s - 0.5, origin[1] + (sy + 0.5) * s - 0.5))
        out = list(dets)
        tried: list[tuple[float, float]] = []
        for u0, v0 in starts:
            if len(tried) >= p.contrast_max_starts:
                break
            if math.hypot(u0 - u_h, v0 - v_h) > (p.contrast_radii + 0.5) * r_h:
                continue
            if any(math.hypot(u0 - a, v0 - b) < 0.3 * r_h for a, b in tried):
                continue
            tried.append((u0, v0))
            det = self._refine(frame, u0, v0, r_h, min_coverage=p.contrast_min_coverage)
            if det is None:
                continue
            u, v, r, quality = det
            if not (lo * r_h <= r <= hi * r_h) or math.hypot(u - u_h, v - v_h) > p.contrast_radii * r_h:
                continue
            cf, mf = self._support(colour, fg, (u - origin[0], v - origin[1]), r)
            q_min = p.contrast_min_quality_at_hint if math.hypot(u - u_h, v - v_h) <= p.contrast_at_hint_radii * r_h \
                else p.contrast_min_quality
            if quality < q_min or mf < p.contrast_min_motion or cf > p.contrast_max_colour:
                continue
            score = 0.8 * quality * mf
            out.append(Detection(u=u, v=v, radius_px=r, score=float(min(1.0, max(0.0, score)))))
        # a candidate of the tracked ball's size first: a colour blob a third of the ball (the part
        # the hands leave uncovered) must not hide the disk measured around it
        out.sort(key=lambda d: (not lo * r_h <= d.radius_px <= hi * r_h, -d.score))
        kept: list[Detection] = []
        for d in out:
            if all(math.hypot(d.u - k.u, d.v - k.v) > 0.7 * max(d.radius_px, k.radius_px) for k in kept):
                kept.append(d)
        return kept[: p.max_candidates]

    def _with_lone_discs(self, frame: np.ndarray, dets: list[Detection], colour: np.ndarray,
                         fg: np.ndarray) -> list[Detection]:
        """``dets`` plus the moving blobs of a full-frame call that are a lone disk of the tracked
        balls' size, whatever their colour (a backlit ball in the sky, a ball washed out by the sun).

        Only a blob that is nothing but a disk counts: its box is one ball wide and high
        (``radius_hint_px`` within ``contrast_radius_range``), the disk fills it
        (``lone_min_fill``: a head joins a body, an arm is long), the full-resolution ray-edge fit
        finds a clean circle there (``lone_min_quality``), most of that circle moves and little of
        it is orange (``lone_max_colour``: an orange ball is the colour path's; taking it here too
        would hand the tracker a second measurement of a ball it follows). A person, a shadow, a tan
        floor or a lighting change is never such a blob.

        At most ``max_candidates`` in all, and a colour candidate is never dropped for a lone disk
        (which scores up to 0.8, above a half-hidden orange ball): the colour path's detections are
        returned as with ``contrast_path`` off, and lone disks fill only the slots left free.
        """
        p, s = self.params, self.scale
        # every colour candidate stays (an orange ball is found exactly as with contrast_path off):
        # lone disks only fill the slots the colour path left
        free = p.max_candidates - len(dets)
        if free <= 0:
            return list(dets)
        sizes = [float(r) for r in (self.radius_hint_px, self.radius_prior_px) if r]
        lo, hi = p.contrast_radius_range
        # the outlines of the moving blobs (15x cheaper than labelling them): a ball is a blob one
        # ball wide and high that its disk fills
        contours, _ = cv2.findContours(fg, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        boxes = [(2.0 * lo * r_h / s - 1.0, 2.0 * hi * r_h / s + 1.0) for r_h in sizes]
        cands: list[tuple[float, float, float, float]] = []  # (fill, u0, v0, r0) full-frame pixels
        for c in contours:
            bx, by, bw, bh = cv2.boundingRect(c)
            if not any(d_lo <= bw <= d_hi and d_lo <= bh <= d_hi for d_lo, d_hi in boxes):
                continue
            # the outline runs through the edge pixels' centres: a disk of w pixels encloses
            # pi/4 (w - 1)^2
            fill = cv2.contourArea(c) / max(0.25 * math.pi * (bw - 1) * (bh - 1), 1.0)
            if fill >= p.lone_min_fill:
                cands.append((fill, (bx + 0.5 * bw) * s - 0.5, (by + 0.5 * bh) * s - 0.5, 0.25 * (bw + bh) * s))
        cands.sort(key=lambda c: -c[0])
        # the colour path's balls out first, so that they take none of the refinements
        cands = [c for c in cands if not any(math.hypot(c[1] - d.u, c[2] - d.v) < 0.7 * d.radius_px for d in dets)]
        lone: list[Detection] = []
        for _fill, u0, v0, r0 in cands[: p.max_candidates]:
            det = self._refine(frame, u0, v0, r0)
            if det is None:
                continue
            u, v, r, quality = det
            if quality < p.lone_min_quality or not any(lo * r_h <= r <= hi * r_h for r_h in sizes):
                continue
            cf, mf = self._support(colour, fg, (u, v), r)
            if mf < p.lone_min_motion or cf > p.lone_max_colour:
                continue
            score = 0.8 * quality * mf
            lone.append(Detection(u=u, v=v, radius_px=r, score=float(min(1.0, max(0.0, score)))))
        lone.sort(key=lambda d: -d.score)
        out = list(dets) + lone[:free]
        out.sort(key=lambda d: -d.score)  # stable: the colour candidates keep their order
        return out

    def _support(self, colour: np.ndarray, fg: np.ndarray, uv: tuple[float, float],
                 r: float) -> tuple[float, float]:
        s = self.scale
        cx, cy, rs = (uv[0] + 0.5) / s - 0.5, (uv[1] + 0.5) / s - 0.5, 0.8 * r / s
        x0, x1 = max(0, int(cx - rs)), min(colour.shape[1], int(cx + rs) + 2)
        y0, y1 = max(0, int(cy - rs)), min(colour.shape[0], int(cy + rs) + 2)
        if x0 >= x1 or y0 >= y1:
            return 0.0, 0.0
        yy, xx = np.mgrid[y0:y1, x0:x1]
        inside = (xx - cx) ** 2 + (yy - cy) ** 2 <= max(rs, 0.8) ** 2
        if not inside.any():
            return 0.0, 0.0
        return (float((colour[y0:y1, x0:x1][inside] > 0).mean()),
                float((fg[y0:y1, x0:x1][inside] > 0).mean()))

    def _refine(self, frame: np.ndarray, u0: float, v0: float, r0: float, coarse: bool = True,
                min_coverage: float = 0.5) -> tuple[float, float, float, float] | None:
        """Sub-pixel centre and radius from edge points along rays; returns (u, v, r, quality).

        ``coarse`` False skips the first pass (the start is already within a few percent of r).
        """
        u, v, r = u0, v0, r0
        quality = 0.0
        for it in range(0 if coarse else 1, 2):
            # a coarse pass (few rays, ~30 samples across the band) finds the circle, a fine one
            # measures it
            if it == 0:
                res = ray_edges(frame, u, v, r, search=0.45, n_rays=24, step=max(0.5, r / 30.0))
            else:
                res = ray_edges(frame, u, v, r, search=0.2)
            if res is None:
                return None
            pts, n_rays = res
            if len(pts) < max(8, min_coverage * n_rays):
                return None
            un, vn, rn, inl, rms = fit_circle_robust(pts, init=(u, v, r))
            if not np.isfinite(rn) or rn <= 1.0 or math.hypot(un - u, vn - v) > 0.8 * r + 2:
                return None
            u, v, r = un, vn, rn
            coverage = float(inl.sum()) / n_rays
            quality = math.sqrt(min(1.0, coverage)) / (1.0 + (rms / (0.5 + 0.04 * r)) ** 2)
        return u, v, r, quality
