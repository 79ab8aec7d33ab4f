"""``mono-pnp``: solvePnP on the 7 keypoints against the cone model's 3D keypoints."""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np

from fsai_tools.cones import model_for
from fsai_tools.geometry import FloatArray
from fsai_tools.pipelines.depth.base import Estimate, FrameInput, keypoints_of, left_camera
from fsai_tools.rig import Camera


def solve_cone_pnp(kp: FloatArray, cls: str, cam: Camera) -> tuple[FloatArray, FloatArray] | None:
    """(rvec, tvec) of the cone's planar keypoint model in the camera; tvec is its ground point.

    Pinhole, as every projection of the toolkit: a distorted camera is refused before any
    tier runs (:func:`~fsai_tools.pipelines.depth.base.require_rectified`)."""
    obj = model_for(cls).keypoints_image_model()
    img = kp.astype(np.float64)
    # IPPE suits the planar model but can return NaN on noise-free symmetric points: SQPnP then
    for flag in (cv2.SOLVEPNP_IPPE, cv2.SOLVEPNP_SQPNP):
        ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, None, flags=flag)
        if ok and np.isfinite(rvec).all() and np.isfinite(tvec).all():
            break
    else:
        return None
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, None, rvec, tvec, True,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or not np.isfinite(tvec).all() or tvec[2, 0] <= 0:
        return None
    # cv2's stubs type the results as MatLike; solvePnP returns float64 (3, 1) vectors
    return cast(FloatArray, rvec), cast(FloatArray, tvec)


class PnPTier:
    """Position from PnP on the keypoints."""

    name = 'mono-pnp'

    def estimate(self, frame: FrameInput) -> list[Estimate]:
        """Per box: the cone's ground point from its pose."""
        cam = left_camera(frame.rig)
        out = []
        for row in frame.rows:
            kp = keypoints_of(row)
            if kp is None:
                out.append(Estimate(row.box_id, reason='no keypoints'))
                continue
            sol = solve_cone_pnp(kp, row.cls, cam)
            if sol is None:
                out.append(Estimate(row.box_id, reason='PnP failed'))
                continue
            t = sol[1].ravel()
            p = cam.T_base_cam[:3, :3] @ t + cam.T_base_cam[:3, 3]
            out.append(Estimate(row.box_id, float(p[0]), float(p[1]), float(t[2])))
        return out
