"""The release: when the ball leaves the hand.

Entry points: ``find_release`` (the kinematic change point, ``change_point``) and ``hybrid_release``
(refined by the shooting wrist and ReleaseRelationNet, ``net``). See docs/release-model.md.
"""

from worker.pipeline.release.change_point import find_release
from worker.pipeline.release.net import hybrid_release, load_release_net

__all__ = ["find_release", "hybrid_release", "load_release_net"]
