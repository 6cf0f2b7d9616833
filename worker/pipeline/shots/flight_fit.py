"""The 3D fit of one flight by the method asked for, with everything the calibration knows.

Entry point: :func:`fit_flight` (the decision, the join and a coach's refit all fit through it).
"""

from __future__ import annotations

from worker.pipeline.fit import fit_fixed_depth, fit_reprojection
from worker.pipeline.types import (
    CalibrationInput,
    CalibrationReport,
    Flight,
    PipelineConfig,
    Release,
    ShotFit,
)


def _readout_s(ci: CalibrationInput, config: PipelineConfig) -> float:
    """The sensor's rolling-shutter readout: the option wins over the calibration file's value."""
    if config.rolling_shutter_readout_s is not None:
        return float(config.rolling_shutter_readout_s)
    return float(ci.rolling_shutter_readout_s)


def fit_flight(flight: Flight, rel: Release, report: CalibrationReport, ci: CalibrationInput,
               config: PipelineConfig, method: str) -> ShotFit:
    """The 3D fit of one flight by ``method`` with everything the calibration knows about the camera."""
    if method == "fixed-depth":
        return fit_fixed_depth(flight, rel, report.pose, config)
    return fit_reprojection(flight, rel, report.pose, config, pose_covariance=report.pose_covariance,
                            readout_s=_readout_s(ci, config))
