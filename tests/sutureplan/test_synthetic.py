"""The synthetic pads' ground truth against independent geometry (shapely, OpenCV projection)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from sutureplan.synthetic import make_wound


@pytest.mark.parametrize("kind", ["straight", "curved", "irregular"])
def test_truth_stitch_points_are_bite_outside_the_wound(pads, kind):
    """Each truth stitch point lies bite_mm from the wound polygon, outside it, and the stations are spacing_mm apart."""
    pad, _ = pads[kind]
    g, sc, tr = pad.geometry, pad.scene, pad.truth
    poly = Polygon(g.polygon_pad_mm()).buffer(0)
    e1, e2, o = sc.pad_u_cam, sc.pad_v_cam, sc.pad_origin_cam_mm
    to_pad = lambda p: ((np.asarray(p) - o) @ e1, (np.asarray(p) - o) @ e2)  # noqa: E731
    for s in tr.stitches:
        c = to_pad(s.station_cam_mm)
        for p in (s.left_cam_mm, s.right_cam_mm):
            q = to_pad(p)
            assert not poly.contains(Point(*q))
            # along the perpendicular: the part inside the wound is that side's half-width,
            # the rest is the bite
            ray = LineString([c, q])
            inside = ray.intersection(poly).length
            assert ray.length - inside == pytest.approx(tr.bite_mm, abs=0.02)
            # and nowhere is the wound closer than the bite, away from the tapering tips
            if s.width_mm > 0.8 * tr.wound.max_width_mm:
                assert poly.exterior.distance(Point(*q)) > tr.bite_mm - 0.35
    st = np.array([s.station_cam_mm for s in tr.stitches])
    chord = np.linalg.norm(np.diff(st, axis=0), axis=1)
    assert np.all(chord <= tr.spacing_mm + 1e-6) and np.all(chord > tr.spacing_mm - 0.05)
    assert tr.wound.length_mm == pytest.approx((len(tr.stitches) - 0.5) * tr.spacing_mm, abs=1e-6)


def test_truth_pixels_are_the_opencv_projection(pads):
    pad, _ = pads["curved"]
    cal = pad.calibration
    for s in pad.truth.stitches:
        px, _ = cv2.projectPoints(np.array([s.left_cam_mm]), np.zeros(3), np.zeros(3), cal.k1(), cal.d1())
        assert np.allclose(px.ravel(), s.left_px, atol=1e-6)


def test_rendered_wound_is_where_the_truth_says(pads):
    """The red region of the left image covers the projected truth polygon (independent of the planner)."""
    pad, _ = pads["straight"]
    sc = pad.scene
    px, _ = cv2.projectPoints(sc.pad_to_cam(pad.geometry.polygon_pad_mm()).reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                              pad.calibration.k1(), pad.calibration.d1())
    mask = np.zeros(pad.left_bgr.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(px).astype(np.int32)], 1)
    b, g, r = (pad.left_bgr[..., i].astype(float) for i in range(3))
    red = (r - g) / (r + g + b + 1) > 0.25
    inside = red[cv2.erode(mask, np.ones((3, 3), np.uint8)) > 0].mean()
    outside = red[cv2.dilate(mask, np.ones((9, 9), np.uint8)) == 0].mean()
    assert inside > 0.95 and outside < 0.001


def test_right_view_sees_the_same_pad_point(pads):
    """A textured pad point projects where the right image shows the same texture (stereo consistency)."""
    pad, _ = pads["straight"]
    cal, sc = pad.calibration, pad.scene
    rvec, _ = cv2.Rodrigues(cal.r())
    uv = np.array([[10.0, 12.0], [-15.0, -4.0], [3.0, 20.0]])
    p = sc.pad_to_cam(uv)
    pl, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.k1(), cal.d1())
    pr, _ = cv2.projectPoints(p.reshape(-1, 1, 3), rvec, cal.t_mm(), cal.k2(), cal.d2())
    gl = cv2.cvtColor(pad.left_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    gr = cv2.cvtColor(pad.right_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    for a, b in zip(pl.reshape(-1, 2), pr.reshape(-1, 2)):
        pa = cv2.getRectSubPix(gl, (15, 15), tuple(map(float, a)))
        pb = cv2.getRectSubPix(gr, (15, 15), tuple(map(float, b)))
        ncc = np.corrcoef(pa.ravel(), pb.ravel())[0, 1]
        assert ncc > 0.6


@pytest.mark.parametrize("kind", ["straight", "curved", "irregular"])
def test_wound_geometry_has_exact_length_and_tapers(kind):
    g = make_wound(kind, 37.5, 4.0, np.random.default_rng(3))
    assert g.length_mm == pytest.approx(37.5, abs=1e-9)
    seg = np.linalg.norm(np.diff(g.centre_pad_mm, axis=0), axis=1).sum()
    assert seg == pytest.approx(37.5, rel=1e-3)
    assert g.half_width_mm[0] == 0 and g.half_width_mm[-1] == 0 and g.half_width_mm.max() > 1.4
    assert np.allclose(np.linalg.norm(g.normal_pad, axis=1), 1.0)


def test_pads_are_deterministic():
    from sutureplan.synthetic import make_pad

    a, b = make_pad("irregular", 9, (320, 240)), make_pad("irregular", 9, (320, 240))
    assert np.array_equal(a.left_bgr, b.left_bgr) and np.array_equal(a.right_bgr, b.right_bgr) and a.truth == b.truth


def test_bent_pad_is_an_isometry_of_the_sheet(bent_pad):
    """Lengths and right angles in sheet coordinates are kept on the bent surface (so the truth holds on it)."""
    pad, _ = bent_pad
    sc = pad.scene
    t = np.linspace(0, 1, 2001)[:, None]
    for a, b in (((-30.0, 5.0), (30.0, 5.0)), ((0.0, -20.0), (10.0, 25.0))):
        line = np.asarray(a) + t * (np.asarray(b) - np.asarray(a))
        p = sc.pad_to_cam(line)
        assert np.linalg.norm(np.diff(p, axis=0), axis=1).sum() == pytest.approx(np.linalg.norm(np.subtract(b, a)), rel=1e-6)
    o = sc.pad_to_cam(np.array([12.0, 3.0]))
    du = sc.pad_to_cam(np.array([12.001, 3.0])) - o
    dv = sc.pad_to_cam(np.array([12.0, 3.001])) - o
    assert abs(du @ dv) < 1e-9
    assert pad.truth.bend_radius_mm == 150.0
