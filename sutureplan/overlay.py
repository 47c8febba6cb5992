"""``overlay.png``: the left image with the wound edges, the axis and the numbered stitch points."""

from __future__ import annotations

import numpy as np

from sutureplan.case import StereoCalibration


def draw_overlay(left_bgr: np.ndarray, plan, calib: StereoCalibration) -> np.ndarray:
    """Draw a plan onto a copy of the left image (BGR)."""
    import cv2

    from sutureplan.wound import project_left

    img = left_bgr.copy()
    k, d = calib.k1(), calib.d1()
    scale = max(1, int(round(img.shape[1] / 640)))

    def poly(points, colour, thickness):
        px = project_left(np.asarray(points, dtype=float), k, d)
        pts = np.round(px * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, colour, thickness, cv2.LINE_AA, shift=4)

    poly(plan.wound.left_edge_cam_mm, (255, 200, 0), scale)
    poly(plan.wound.right_edge_cam_mm, (0, 200, 255), scale)
    poly(plan.wound.axis_cam_mm, (255, 255, 255), scale)
    for s in plan.stitches:
        colour = (160, 160, 160) if s.fixed else (0, 255, 0)
        for p in (s.left_px, s.right_px):
            c = (int(round(p[0] * 16)), int(round(p[1] * 16)))
            cv2.circle(img, c, 3 * scale * 16, colour, scale, cv2.LINE_AA, shift=4)
        a = (int(round(s.left_px[0] * 16)), int(round(s.left_px[1] * 16)))
        b = (int(round(s.right_px[0] * 16)), int(round(s.right_px[1] * 16)))
        cv2.line(img, a, b, colour, 1, cv2.LINE_AA, shift=4)
        org = (int(round(s.left_px[0] + 4 * scale)), int(round(s.left_px[1] - 4 * scale)))
        cv2.putText(img, str(s.index), org, cv2.FONT_HERSHEY_SIMPLEX, 0.35 * scale, colour, 1, cv2.LINE_AA)
    return img
