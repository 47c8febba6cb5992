"""Property tests of the axis geometry helpers."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sutureplan.wound import WoundAxis, left_normals, resample, smooth_curve


@settings(max_examples=20, deadline=None)
@given(a=st.floats(-0.05, 0.05), b=st.floats(-0.5, 0.5), c=st.floats(-5, 5), sigma=st.floats(0.5, 3.0))
def test_local_quadratic_smoothing_keeps_quadratics(a, b, c, sigma):
    """Local quadratic regression reproduces any curve quadratic in its parameter, ends included."""
    s = np.linspace(0.0, 40.0, 161)
    p = np.stack([a * s * s + b * s + c, -0.5 * a * s * s + 2 * b * s - c], axis=1)
    out = smooth_curve(s, p, sigma)
    assert np.max(np.abs(out - p)) < 1e-8


@settings(max_examples=30, deadline=None)
@given(radius=st.floats(20, 200), turn=st.floats(0.2, 1.5), step=st.floats(0.1, 1.0))
def test_resample_is_uniform_and_normals_point_left(radius, turn, step):
    th = np.linspace(0, turn, 400)
    p = np.stack([radius * np.sin(th), radius * (1 - np.cos(th))], axis=1)  # turns left (counter-clockwise)
    s, q = resample(p, step)
    d = np.linalg.norm(np.diff(q, axis=0), axis=1)
    assert np.allclose(d, d.mean(), rtol=1e-3) and abs(s[-1] - radius * turn) < 1e-3 * radius * turn + 1e-6
    n = left_normals(q)
    centre = np.array([0.0, radius])
    assert np.all(np.einsum("ij,ij->i", n, centre - q) > 0)  # left normals point to the centre of a left turn


@settings(max_examples=30, deadline=None)
@given(s_query=st.floats(-3.0, 43.0), angle=st.floats(-np.pi, np.pi))
def test_axis_project_inverts_at(s_query, angle):
    t = np.array([np.cos(angle), np.sin(angle)])
    s = np.linspace(0, 40, 161)
    p = s[:, None] * t + np.array([3.0, -2.0])
    n = np.broadcast_to(np.array([-t[1], t[0]]), p.shape).copy()
    axis = WoundAxis(s, p, n, np.ones_like(s), np.ones_like(s), 1.0)
    point, *_ = axis.at(np.array([s_query]))
    assert abs(axis.project(point[0]) - s_query) < 1e-6
    rev = axis.reversed()
    assert abs(rev.project(point[0]) - (40 - s_query)) < 1e-6


@settings(max_examples=30, deadline=None)
@given(q3=st.floats(-0.005, 0.005), q5=st.floats(-0.005, 0.005), q4=st.floats(-0.002, 0.002),
       u=st.floats(-40, 40), v=st.floats(-40, 40))
def test_ray_surface_intersection_inverts_lift(q3, q4, q5, u, v):
    from sutureplan.stereo import Surface

    n = np.array([0.1, -0.2, -1.0])
    n /= np.linalg.norm(n)
    surf = Surface(np.array([5.0, -3.0, 300.0]), n, 0.0, 1.0, 0, (0.3, 0.01, -0.02, q3, q4, q5))
    p = surf.lift(np.array([u, v]))
    hit = surf.intersect(p[None, :] / p[2])[0]
    assert np.allclose(hit, p, atol=1e-6)
