"""The 3D fit of a flight through the calibrated camera, and its uncertainty.

Entry points: ``fit_shot`` (``reprojection``: the release state fitted to the pixels, or the study's fixed
depth) and ``with_focal_uncertainty`` (``uncertainty``). See docs/method.md.
"""

from worker.pipeline.fit.reprojection import fit_fixed_depth, fit_reprojection, fit_shot
from worker.pipeline.fit.uncertainty import with_focal_uncertainty

__all__ = ["fit_fixed_depth", "fit_reprojection", "fit_shot", "with_focal_uncertainty"]
