"""The 3D fit of a flight through the calibrated camera, and its uncertainty.

Entry points: ``fit_shot`` (``flight``: the configured method), ``fit_reprojection`` and
``refit_with_pose`` (``reprojection``: the release state fitted to the pixels), ``fit_fixed_depth``
(``fixed_depth``: the study's method), ``flight_positions`` / ``flight_state`` (``flight``: the fitted
flight at any time), ``ball_image`` (``image_model``: how the fit images the ball) and
``with_focal_uncertainty`` (``uncertainty``). The per-shot document is ``result.build.shot_document``.
See docs/method.md.
"""

from worker.pipeline.fit.fixed_depth import fit_fixed_depth
from worker.pipeline.fit.flight import fit_shot, flight_positions, flight_state
from worker.pipeline.fit.image_model import ball_image
from worker.pipeline.fit.observations import FitError
from worker.pipeline.fit.reprojection import fit_reprojection, refit_with_pose
from worker.pipeline.fit.uncertainty import with_focal_uncertainty

__all__ = ["FitError", "ball_image", "fit_fixed_depth", "fit_reprojection", "fit_shot", "flight_positions",
           "flight_state", "refit_with_pose", "with_focal_uncertainty"]
