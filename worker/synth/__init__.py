"""The synthetic renderer: a scene file -> an MP4, its calibration and motion-capture-style truth.

Not part of the engine (the engine never imports it). Entry points: ``render_scene``, ``load_scene``
(``clip``, ``scene``). See docs/scenes.md.
"""

from worker.synth.clip import SceneRender, load_scene, release_frame, render_scene

__all__ = ["SceneRender", "load_scene", "release_frame", "render_scene"]
