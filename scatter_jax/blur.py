r"""The paper's Gaussian bilateral blur (Eq. 23–24), which removes the noise that jittered sampling leaves.

The weight of pixel i at pixel distance $x_i$ and depth difference $\Delta z_i$ from the target pixel is
$w_i = \exp(-x_i^2/(2\sigma^2) - (\Delta z_i/\sigma_z)^2)$, normalised over the window (Eq. 24; the
constant $1/(\sigma\sqrt{2\pi})$ of Eq. 23 cancels). Eq. 23 has the depth term $\exp(-d_i^2)$ with no scale;
`depth_sigma_m` = σ_z is that scale, in metres, so the blur does not smear across a depth edge. The window
is (2⌈2σ⌉ + 1)² pixels; edges replicate. It is applied to the in-scattered light, not to what lies behind
the medium.
"""

from __future__ import annotations

import math

import jax.numpy as jnp


def bilateral_blur(image, depth_m, sigma_px: float, depth_sigma_m):
    """Blur (H, W, C) `image` guided by (H, W) `depth_m` (finite; metres). `sigma_px` is static."""
    radius = max(1, int(math.ceil(2.0 * sigma_px)))
    height, width = depth_m.shape
    padded_image = jnp.pad(image, ((radius, radius), (radius, radius), (0, 0)), mode="edge")
    padded_depth = jnp.pad(depth_m, ((radius, radius), (radius, radius)), mode="edge")
    total = jnp.zeros_like(image)
    weights = jnp.zeros_like(depth_m)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            shifted = padded_image[radius + dy: radius + dy + height, radius + dx: radius + dx + width]
            shifted_depth = padded_depth[radius + dy: radius + dy + height, radius + dx: radius + dx + width]
            relative = (shifted_depth - depth_m) / depth_sigma_m
            w = jnp.exp(-(dx * dx + dy * dy) / (2.0 * sigma_px * sigma_px) - relative * relative)
            total = total + w[..., None] * shifted
            weights = weights + w
    return total / weights[..., None]
