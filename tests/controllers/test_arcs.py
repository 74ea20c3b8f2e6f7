"""The 3-D needle geometry (needle_gym.controllers.arcs) against eq. 6 and elementary geometry."""

import numpy as np
import pytest

from needle_gym.controllers.arcs import arc_points, arc_to, bevel_angle, heading_cosine, tip_frame
from needle_gym.plant.kinematics import full_rates

RNG = np.random.default_rng(3)


def _angles(n):
    return RNG.uniform(-1.2, 1.2, n), RNG.uniform(-1.2, 1.2, n), RNG.uniform(-4, 4, n)


def test_heading_is_eq6_velocity_and_frame_is_orthonormal():
    a, b, g = _angles(50)
    t, ea, eb = tip_frame(a, b)
    q = (0.0, 0.0, 0.0, a, b, g)
    v = np.stack(full_rates(q, 0.01, 0.0)[:3], axis=1)  # eq. 6's position rates at u1 = 1 mm/s: the heading
    np.testing.assert_allclose(t, v, atol=1e-15)
    F = np.stack([t, ea, eb], axis=1)
    np.testing.assert_allclose(F @ np.transpose(F, (0, 2, 1)), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-14)
    np.testing.assert_allclose(heading_cosine(a, b), t[:, 2], atol=1e-15)


def test_needle_curves_toward_n_gamma_with_curvature_kappa():
    """d t / ds along eq. 6 (u = 0) equals k n(gamma), n = sin(gamma) e_beta + cos(gamma) e_alpha (central
    differences of the heading along the flow)."""
    a, b, g = _angles(40)
    k, h = 0.0123, 1e-5
    t0, ea, eb = tip_frame(a, b)
    r = full_rates((0, 0, 0, a, b, g), k, 0.0)
    tp, _, _ = tip_frame(a + h * r[3], b + h * r[4])
    tm, _, _ = tip_frame(a - h * r[3], b - h * r[4])
    n = np.sin(g)[:, None] * eb + np.cos(g)[:, None] * ea
    np.testing.assert_allclose((tp - tm) / (2 * h), k * n, atol=1e-9)
    np.testing.assert_allclose(np.cos(bevel_angle(n, ea, eb) - g), 1.0, atol=1e-12)  # gamma recovered mod 2 pi


@pytest.mark.parametrize("ahead", [True, False])
def test_arc_to_passes_through_the_point_with_its_curvature(ahead):
    n_cases = 30
    a, b, _ = _angles(n_cases)
    t, _, _ = tip_frame(a, b)
    p = RNG.normal(0, 5, (n_cases, 3))
    d = RNG.normal(0, 20, (n_cases, 3))
    d = np.where((np.sum(d * t, 1) > 0)[:, None] == ahead, d, -d)
    g = p + d
    k, n, length, t_end = arc_to(p, t, g)
    end = arc_points(p, t, n, k, length[:, None])[:, 0]
    np.testing.assert_allclose(end, g, atol=1e-8)
    # every point of the arc lies at 1/k from the centre p + n / k; the heading at g is the arc's tangent there
    s = np.linspace(0, 1, 7)[None, :] * length[:, None]
    pts = arc_points(p, t, n, k, s)
    centre = p + n / k[:, None]
    np.testing.assert_allclose(np.linalg.norm(pts - centre[:, None], axis=2), np.broadcast_to(1 / k[:, None],
                               (n_cases, 7)), rtol=1e-9)
    eps = 1e-5
    fd = (arc_points(p, t, n, k, (length + eps)[:, None]) - arc_points(p, t, n, k, (length - eps)[:, None]))[:, 0]
    np.testing.assert_allclose(fd / (2 * eps), t_end, atol=1e-6)
    assert np.all(np.abs(np.sum(n * t, 1)) < 1e-12)


def test_arc_to_a_point_on_the_line_is_straight():
    p = np.zeros((1, 3))
    t = np.array([[0.0, 0.0, 1.0]])
    k, n, length, t_end = arc_to(p, t, np.array([[0.0, 0.0, 7.0]]))
    assert k[0] == 0 and length[0] == pytest.approx(7.0) and abs(n[0] @ t[0]) < 1e-15
    np.testing.assert_allclose(arc_points(p, t, n, k, np.array([[7.0]]))[0, 0], [0, 0, 7.0], atol=1e-15)
