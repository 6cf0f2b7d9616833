"""The user's world frame and the internal one (docs/coordinates.md, docs/calibration.md).

The internal world frame is right-handed, metres, Y up. A file may declare ``"handedness": "left"`` (the
reference study's frame: X toward the board, Y up, Z away from the camera): its points are mirrored in
Z (``z -> -z``) before solving, so every 3D result must be mirrored back with ``to_user_frame`` before it
is shown (positions and velocities: negate Z; azimuth ``atan2(Vz, Vx)``: negate).
"""

from __future__ import annotations

from typing import Literal

import numpy as np

Handedness = Literal["right", "left"]


def to_user_frame(xyz: np.ndarray, handedness: Handedness) -> np.ndarray:
    """Map internal (right-handed) world vectors to the user's frame: negate Z when ``left``.

    The mirror is its own inverse, so the same function maps user to internal (``from_user_frame``).

    Args:
        xyz: float64 (..., 3) positions (metres) or velocities (m/s).
        handedness: the calibration's ``handedness``.

    Returns:
        float64 (..., 3), a new array.
    """
    arr = np.array(xyz, dtype=np.float64, copy=True)
    if handedness == "left":
        arr[..., 2] *= -1.0
    return arr


from_user_frame = to_user_frame
