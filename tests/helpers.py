"""Numerical helpers shared by the tests (independent of the renderer)."""

from __future__ import annotations

import numpy as np

# Every test that compares a float32 render or phase with float64 (tolerances stated beside each), as
# `file::function` under tests/. test_float32_isa.py runs them at XLA's default optimisation level under the
# machine's own ISA and three restricted ones; where it runs, conftest.py leaves them out of the suite's own
# level-0 run (the default-level native run checks the same and more).
FLOAT32_SELECTION = [
    "test_hard_cases.py::test_float32_matches_float64",
    "test_hard_cases.py::test_tiny_and_huge_boxes",
    "test_hard_cases.py::test_henyey_greenstein_range_ends",
    "test_hard_cases.py::test_rays_tangent_to_spheres",
    "test_phase.py::test_between_holds_the_peak_in_float32",
    "test_phase.py::test_normalised_float32",
]


def central_difference(f, x, h):
    """Central finite difference of a scalar function f at x (scalar or array), step h.

    For an array x, returns the gradient array of the same shape (one pair of evaluations per element).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        return (float(f(x + h)) - float(f(x - h))) / (2.0 * h)
    grad = np.zeros_like(x)
    for index in np.ndindex(x.shape):
        step = np.zeros_like(x)
        step[index] = h
        grad[index] = (float(f(x + step)) - float(f(x - step))) / (2.0 * h)
    return grad


def relative_error(actual, expected, floor=0.0):
    """max |actual − expected| / max(|expected|, floor), elementwise maximum (a scalar)."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    scale = np.maximum(np.abs(expected), floor)
    return float(np.max(np.abs(actual - expected) / scale))


def relative_rmse(actual, expected):
    """sqrt(mean((a − b)²)) / sqrt(mean(b²)) over all elements."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    return float(np.sqrt(np.mean((actual - expected) ** 2)) / np.sqrt(np.mean(expected ** 2)))


def _frame_and_pixel_grid(position, look_at, up, width, height):
    """The camera frame (forward, right, image up) and pixel-centre image coordinates x, y (H, W) in [−1, 1]."""
    position = np.asarray(position, float)
    forward = np.asarray(look_at, float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(up, float))
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    x = 2.0 * (np.arange(width) + 0.5) / width - 1.0
    y = 1.0 - 2.0 * (np.arange(height) + 0.5) / height
    x, y = np.meshgrid(x, y)
    return forward, right, image_up, x, y


def pinhole_directions(position, look_at, up, fov_y_deg, width, height):
    """Unit pixel-centre ray directions (H, W, 3) and cos(angle to forward) for a pinhole camera.

    forward = normalize(look_at − position), right = normalize(forward × up), image up = right × forward;
    pixel (i, j): x = 2(j + 0.5)/W − 1, y = 1 − 2(i + 0.5)/H, d ∝ forward + x·aspect·tan(fov/2)·right
    + y·tan(fov/2)·up.
    """
    forward, right, image_up, x, y = _frame_and_pixel_grid(position, look_at, up, width, height)
    tan_half = np.tan(0.5 * np.radians(fov_y_deg))
    aspect = width / height
    d = (forward + (x * aspect * tan_half)[..., None] * right + (y * tan_half)[..., None] * image_up)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d, d @ forward


def fisheye_directions(position, look_at, up, fov_deg, width, height):
    """Equidistant fisheye pixel-centre directions (H, W, 3) and the validity mask (H, W)."""
    forward, right, image_up, x, y = _frame_and_pixel_grid(position, look_at, up, width, height)
    short = min(width, height)
    px, py = x * width / short, y * height / short
    radius = np.hypot(px, py)
    theta = np.minimum(radius, 1.0) * 0.5 * np.radians(fov_deg)
    phi = np.arctan2(py, px)
    d = (np.cos(theta)[..., None] * forward + (np.sin(theta) * np.cos(phi))[..., None] * right
         + (np.sin(theta) * np.sin(phi))[..., None] * image_up)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d, radius <= 1.0


def composite_gauss_legendre(breaks, order=16):
    """Nodes and weights of a composite Gauss–Legendre rule on the panels between sorted `breaks`.

    `breaks` may be (..., n) for a batch of rules; returns nodes, weights of shape (..., (n − 1)·order).
    """
    breaks = np.asarray(breaks, float)
    xi, wi = np.polynomial.legendre.leggauss(order)
    a = breaks[..., :-1, None]
    b = breaks[..., 1:, None]
    nodes = 0.5 * (a + b) + 0.5 * (b - a) * xi
    weights = 0.5 * (b - a) * wi
    shape = breaks.shape[:-1] + (-1,)
    return nodes.reshape(shape), weights.reshape(shape)
