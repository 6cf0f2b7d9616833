"""Approximate lens intrinsics for common cameras, as a starting point when no calibration exists.

A preset is NOT a calibration: every unit differs a little, and the in-camera processing (stabiliser
crop, digital lens mode, zoom) changes the focal length. Prefer, in this order: a Gyroflow lens profile
of the exact mode, a checkerboard calibration of your own camera, then a preset. docs/calibration.md
explains how to use one (``"intrinsics": {"preset": "gopro-hero7-black-linear-1080p"}``).

How the values were derived (assumptions, stated so they can be checked):

- GoPro HERO7 Black, "Linear" digital lens, 16:9, HyperSmooth off. The camera dewarps its fisheye
  in-camera, so the output is close to rectilinear: a pinhole model with small residual distortion
  fits. We take a horizontal field of view of 86 deg for Linear 16:9, the figure GoPro gives for this
  generation's Linear mode; fx = (W / 2) / tan(HFOV / 2) = 960 / tan(43 deg) = 1029.5 px at 1920 wide,
  which agrees with the reference study's calibration of the same camera (fx about 1035 px at 1080p
  with k1 about -0.02). The principal point is the image centre; residual distortion is set to the
  study's small values (k1 -0.018, k2 0.006). The 4K (3840x2160) preset is the same lens scaled by 2
  (Linear is a crop of the same sensor area at both resolutions). With HyperSmooth on, the stabiliser
  crops about 10 %: fx grows by about 1.1; use a Gyroflow profile for that mode.
- A typical phone main camera at 1080p (16:9 video from a 4:3 sensor, 26 mm full-frame equivalent
  focal length, the common main-camera value of recent phones). The 35 mm equivalent is defined on the
  diagonal (43.27 mm); the 4:3 sensor's width is then 43.27 * 4 / 5 = 34.6 mm equivalent, and 16:9
  video keeps the full width, so HFOV = 2 atan(17.3 / 26) = 67.3 deg and fx = 960 / tan(33.7 deg) =
  1442 px at 1920 wide. Phones correct distortion in their image processor: distortion zero. Video
  stabilisation crops 5 to 15 % more (fx 1500 to 1650): treat this preset as +/-10 % on fx.

How well each preset's focal length is known (``focal_sigma_rel``, a relative 1-sigma that the
calibration carries into every shot's uncertainty, docs/calibration.md):

- GoPro HERO7 Linear: 3 %. The in-camera dewarp is the same on every unit, and the study's own
  calibration of this camera is 0.5 % from the preset; the rest is the field of view figure (86 deg
  is rounded: 85.5 to 86.5 deg is 1.2 % of fx) and the unit-to-unit spread of the lens mount.
- Phone main camera: 10 %. Phones differ (24 to 28 mm equivalent is 8 % either side of 26 mm) and
  video stabilisation crops 5 to 15 % more.

A wrong focal length mostly biases the camera distance (and so the ball's depth and speed) by the same
factor; the calibration solve cannot detect a wrong fx from a few points, so say which preset you used.
"""

from __future__ import annotations

from worker.pipeline.errors import CalibrationError
from worker.pipeline.types import Intrinsics

_PRESETS: dict[str, Intrinsics] = {
    "gopro-hero7-black-linear-1080p": Intrinsics(
        model="pinhole", fx=1029.5, fy=1029.5, cx=959.5, cy=539.5,
        dist=(-0.018, 0.006, 0.0, 0.0, 0.0), image_size=(1920, 1080)),
    "gopro-hero7-black-linear-4k": Intrinsics(
        model="pinhole", fx=2059.0, fy=2059.0, cx=1919.5, cy=1079.5,
        dist=(-0.018, 0.006, 0.0, 0.0, 0.0), image_size=(3840, 2160)),
    "phone-main-1080p": Intrinsics(
        model="pinhole", fx=1442.0, fy=1442.0, cx=959.5, cy=539.5,
        dist=(0.0, 0.0, 0.0, 0.0, 0.0), image_size=(1920, 1080)),
}

# Relative 1-sigma of each preset's fx (and fy): see the module docstring. Every preset has one
# (tests/pipeline/test_calibration.py checks it); a preset added without one gets
# DEFAULT_FOCAL_SIGMA_REL rather than ending a user's job with a KeyError.
FOCAL_SIGMA_REL: dict[str, float] = {
    "gopro-hero7-black-linear-1080p": 0.03,
    "gopro-hero7-black-linear-4k": 0.03,
    "phone-main-1080p": 0.10,
}

# A preset without a stated tolerance: the widest of ours (the phone's 10 %), since a preset's
# focal length is a guess until someone has checked it; too wide only costs precision shown.
DEFAULT_FOCAL_SIGMA_REL = 0.10

# One-line descriptions for a UI's drop-down and for error messages.
DESCRIPTIONS: dict[str, str] = {
    "gopro-hero7-black-linear-1080p": "GoPro HERO7 Black, Linear, 1920x1080 (HFOV about 86 deg), approximate",
    "gopro-hero7-black-linear-4k": "GoPro HERO7 Black, Linear, 3840x2160 (HFOV about 86 deg), approximate",
    "phone-main-1080p": "typical phone main camera (26 mm equiv.), 1920x1080 video, approximate +/-10 % fx",
}


def preset_names() -> list[str]:
    """The names ``get_preset`` accepts, sorted."""
    return sorted(_PRESETS)


def _key(name: str) -> str:
    return str(name).strip().lower().replace("_", "-").replace(" ", "-")


def focal_sigma_rel(name: str) -> float:
    """Relative 1-sigma of a preset's focal length (``get_preset``'s name rules; unknown: raises).

    A known preset without an entry in FOCAL_SIGMA_REL gets DEFAULT_FOCAL_SIGMA_REL.
    """
    get_preset(name)
    return FOCAL_SIGMA_REL.get(_key(name), DEFAULT_FOCAL_SIGMA_REL)


def get_preset(name: str) -> Intrinsics:
    """The intrinsics of a named preset at its native resolution.

    Args:
        name: one of ``preset_names()`` (case-insensitive; ``_`` and spaces read as ``-``).

    Raises:
        CalibrationError: unknown preset (the message lists the known ones).
    """
    key = _key(name)
    try:
        return _PRESETS[key]
    except KeyError:
        raise CalibrationError(f"unknown lens preset {name!r}; known presets: {', '.join(preset_names())}") \
            from None
