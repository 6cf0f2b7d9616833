"""Probe and decode: a file -> VideoInfo, then (index, time_s, BGR frame) with exact time stamps.

Entry points: ``probe``, ``iter_frames``, ``read_frame``, ``FrameWindow`` (``decode``). See docs/engine.md.
"""

from worker.pipeline.video.decode import FrameWindow, iter_frames, probe, read_frame

__all__ = ["FrameWindow", "iter_frames", "probe", "read_frame"]
