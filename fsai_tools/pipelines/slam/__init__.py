"""SLAM: EKF with NN / Mahalanobis NN / JCBB association, MRPT's kf-slam, the recorded stack.

Every variant is one entry of :data:`fsai_tools.pipelines.slam.variants.REGISTRY`;
``VARIANTS`` is its tuple of names (read lazily, so importing the package stays light).
"""

from __future__ import annotations


def __getattr__(name: str) -> tuple[str, ...]:
    if name == 'VARIANTS':
        from fsai_tools.pipelines.slam.variants import REGISTRY

        return tuple(REGISTRY)
    raise AttributeError(name)
