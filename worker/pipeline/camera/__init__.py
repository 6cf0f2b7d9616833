"""The camera: lens intrinsics (presets, Gyroflow, files) and the camera pose solved from clicked points.

"Camera pose" here always means the camera's extrinsics (rotation, position); the shooter's body is
``worker.pipeline.body``. Modules: ``calibration_file`` (``load_calibration``, ``calibration_to_dict``),
``frames`` (the user's and the internal world frame), ``intrinsics`` (``scale_intrinsics``, Gyroflow
profiles), ``focal`` (the focal length's prior and ``estimate_focal``), ``solve`` (``solve_calibration``,
``solve_with_focal_scale``, ``report_to_dict``), ``projection`` (``project_points``, ``undistort_points``,
``pixel_rays``), ``parse`` (the file's checked fields) and the lens presets (``lens_presets``). See
docs/calibration.md.
"""

from worker.pipeline.camera.calibration_file import calibration_to_dict, load_calibration
from worker.pipeline.camera.focal import estimate_focal
from worker.pipeline.camera.frames import from_user_frame, to_user_frame
from worker.pipeline.camera.intrinsics import load_gyroflow_profile, scale_intrinsics
from worker.pipeline.camera.projection import pixel_rays, project_points, undistort_points
from worker.pipeline.camera.solve import (
    pose_from_dict,
    pose_sigmas,
    report_to_dict,
    solve_calibration,
    solve_with_focal_scale,
)

__all__ = [
    "calibration_to_dict", "estimate_focal", "from_user_frame", "load_calibration", "load_gyroflow_profile",
    "pixel_rays", "pose_from_dict", "pose_sigmas", "project_points", "report_to_dict", "scale_intrinsics",
    "solve_calibration", "solve_with_focal_scale", "to_user_frame", "undistort_points",
]
