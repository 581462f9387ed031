"""Intersection kernels against brute-force references."""

import numpy as np

from infer_bt.sim.geometry import point_segment_distance, points_segments_distance, ray_circle_hits, ray_segment_hits


def _solve_ray_segment(o, d, a, b):
    """Reference: solve o + t d = a + u (b - a) as a 2x2 linear system."""
    m = np.array([[d[0], a[0] - b[0]], [d[1], a[1] - b[1]]])
    if abs(np.linalg.det(m)) < 1e-12:
        return np.inf
    t, u = np.linalg.solve(m, a - o)
    return t if t > 0 and 0 <= u <= 1 else np.inf


def _march_circle(o, d, c, r, step=1e-4, far=12.0):
    """Reference: march along the ray and return the first point inside the circle."""
    ts = np.arange(step, far, step)
    inside = np.linalg.norm(o + ts[:, None] * d - c, axis=1) <= r
    return ts[np.argmax(inside)] if inside.any() else np.inf


def test_ray_segment_matches_linear_solve(rng):
    o = rng.uniform(-1, 1, 2)
    ang = rng.uniform(-np.pi, np.pi, 40)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    a = rng.uniform(-5, 5, (30, 2))
    b = rng.uniform(-5, 5, (30, 2))
    t, _ = ray_segment_hits(o, dirs, a, b)
    ref = np.array([[_solve_ray_segment(o, d, p, q) for p, q in zip(a, b)] for d in dirs])
    assert np.isfinite(ref).sum() > 50  # the random case actually has hits
    np.testing.assert_array_equal(np.isfinite(t), np.isfinite(ref))
    np.testing.assert_allclose(t[np.isfinite(t)], ref[np.isfinite(ref)], rtol=1e-9)


def test_ray_circle_matches_marching(rng):
    o = np.zeros(2)
    ang = rng.uniform(-np.pi, np.pi, 25)
    dirs = np.stack([np.cos(ang), np.sin(ang)], 1)
    c = rng.uniform(-6, 6, (12, 2))
    c = c[np.linalg.norm(c, axis=1) > 1.5]
    r = rng.uniform(0.2, 1.0, len(c))
    t = ray_circle_hits(o, dirs, c, r)
    ref = np.array([[_march_circle(o, d, cc, rr) for cc, rr in zip(c, r)] for d in dirs])
    assert np.isfinite(ref).sum() > 5
    np.testing.assert_array_equal(np.isfinite(t), np.isfinite(ref))
    np.testing.assert_allclose(t[np.isfinite(t)], ref[np.isfinite(ref)], atol=2e-4)


def test_point_segment_distance_matches_dense_sampling(rng):
    a = rng.uniform(-3, 3, (20, 2))
    b = rng.uniform(-3, 3, (20, 2))
    p = rng.uniform(-3, 3, (5, 2))
    u = np.linspace(0, 1, 20001)
    ref = np.array([[np.linalg.norm(q - (s + u[:, None] * (e - s)), axis=1).min() for s, e in zip(a, b)] for q in p])
    np.testing.assert_allclose(points_segments_distance(p, a, b), ref, atol=1e-3)
    np.testing.assert_allclose(point_segment_distance(p[0], a, b), ref[0], atol=1e-3)
