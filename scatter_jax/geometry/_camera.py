"""Cameras: a primary ray for each pixel and sub-pixel sample, and the near/far distances along it.

Pixel (row i, column j) samples through its centre; row 0 is the top, column 0 the left;
forward = normalize(look_at − position), right = normalize(forward × up), image up = right × forward.
`supersample` k takes k×k stratified sub-pixel positions (cell centres: a box filter).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float


class Camera(eqx.Module):
    """`kind`: "pinhole" (vertical `fov_y_deg`), "fisheye" (equidistant, `fov_deg` across the image circle,
    inscribed in the shorter side) or "equirectangular" (the whole sphere, forward at the image centre).

    `near_m`/`far_m`: the marched interval starts `near_m` from the camera and ends `far_m` from it, both
    measured along forward for the pinhole camera (planes, the paper's Eq. 10–16) and along the ray for the
    others (spheres). `far_m` = inf: where the media end.
    """

    position: Float[Array, "3"]
    look_at: Float[Array, "3"]
    up: Float[Array, "3"]
    fov_deg: Float[Array, ""]
    near_m: Float[Array, ""]
    far_m: Float[Array, ""]
    width: int = eqx.field(static=True)
    height: int = eqx.field(static=True)
    kind: str = eqx.field(static=True, default="pinhole")

    def frame(self):
        forward = self.look_at - self.position
        forward = forward / jnp.linalg.norm(forward)
        right = jnp.cross(forward, self.up)
        right = right / jnp.linalg.norm(right)
        image_up = jnp.cross(right, forward)
        return forward, right, image_up

    def rays(self, supersample: int):
        """Directions (H, W, k·k, 3), near and far distances (H, W, k·k) and a validity mask (H, W, k·k)
        (False outside a fisheye's image circle)."""
        dtype = self.position.dtype
        k = supersample
        sub = (jnp.arange(k, dtype=dtype) + 0.5) / k
        rows = jnp.arange(self.height, dtype=dtype)[:, None, None, None] + sub[None, None, :, None]
        cols = jnp.arange(self.width, dtype=dtype)[None, :, None, None] + sub[None, None, None, :]
        # Image-plane coordinates: x to the right, y up, both in [−1, 1] across the image.
        # (2c − W)/W, not 2c/W − 1: exactly 0 at the centre. XLA turns the division into a multiplication by
        # 1/W in some fusions and not others, so 2c/W − 1 was 0 in one of the marcher's sign tests and 1e-16
        # in the next, and the tests disagreed on a level ray (the middle row of a level camera came out black).
        x = (2.0 * cols - self.width) / self.width
        y = (self.height - 2.0 * rows) / self.height
        x, y = jnp.broadcast_arrays(x, y)
        x = x.reshape(self.height, self.width, k * k)
        y = y.reshape(self.height, self.width, k * k)
        forward, right, image_up = self.frame()
        aspect = self.width / self.height
        half_fov = 0.5 * jnp.deg2rad(self.fov_deg)
        valid = jnp.ones(x.shape, bool)
        if self.kind == "pinhole":
            tan_half = jnp.tan(half_fov)
            d = (forward + (x * aspect * tan_half)[..., None] * right
                 + (y * tan_half)[..., None] * image_up)
        elif self.kind == "fisheye":
            short = min(self.width, self.height)
            px = x * self.width / short
            py = y * self.height / short
            radius = jnp.sqrt(px * px + py * py)
            valid = radius <= 1.0
            theta = jnp.minimum(radius, 1.0) * half_fov
            phi = jnp.arctan2(py, px)
            d = (jnp.cos(theta)[..., None] * forward
                 + (jnp.sin(theta) * jnp.cos(phi))[..., None] * right
                 + (jnp.sin(theta) * jnp.sin(phi))[..., None] * image_up)
        elif self.kind == "equirectangular":
            azimuth = x * math.pi
            elevation = y * (0.5 * math.pi)
            d = (jnp.cos(elevation)[..., None] * (jnp.cos(azimuth)[..., None] * forward
                                                  + jnp.sin(azimuth)[..., None] * right)
                 + jnp.sin(elevation)[..., None] * image_up)
        else:  # validated in scene.py
            raise ValueError(f"camera.kind: unknown kind {self.kind!r}")
        d = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
        if self.kind == "pinhole":
            cos_forward = d @ forward
            near = self.near_m / cos_forward
            far = self.far_m / cos_forward
        else:
            near = jnp.broadcast_to(self.near_m, x.shape)
            far = jnp.broadcast_to(self.far_m, x.shape)
        return d, near, far, valid
