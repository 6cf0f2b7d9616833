"""The camera: lens intrinsics (presets, Gyroflow, files) and the camera pose solved from clicked points.

"Camera pose" here always means the camera's extrinsics (rotation, position); the shooter's body is
``worker.pipeline.body``. Entry points: ``load_calibration``, ``solve_calibration``, ``project_points``
(``calibration``) and the lens presets (``lens_presets``). See docs/calibration.md.
"""

from worker.pipeline.camera.calibration import load_calibration, project_points, solve_calibration

__all__ = ["load_calibration", "project_points", "solve_calibration"]
