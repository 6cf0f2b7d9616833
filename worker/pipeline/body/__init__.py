"""The shooter's body pose (wrist keypoints): YOLOv8-pose exports and the built-in BlazePose.

Not the camera's pose (that is ``worker.pipeline.camera``). Entry points: ``open_estimator`` and
``shooter_wrist_track`` (``pose``); ``BlazePoseEstimator`` (``blazepose``).
"""

from worker.pipeline.body.pose import PersonPose, PoseEstimator, open_estimator, shooter_wrist_track

__all__ = ["PersonPose", "PoseEstimator", "open_estimator", "shooter_wrist_track"]
