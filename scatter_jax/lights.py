"""Light sources. This module has the directional light (the sun); its interval is the whole view ray
between the near and far planes, clipped to the media (the paper's sec. III.C.1, Eq. 10–16)."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

# The sun's spectral irradiance at the top of the atmosphere at 680, 550 and 440 nm (W m⁻² nm⁻¹), the
# values Bruneton (2017, "Precomputed Atmospheric Scattering: a New Implementation") interpolates from the
# solar spectrum of Wehrli/ASTM E-490 for his RGB mode. Each channel is the spectral value at its wavelength.
SUN_IRRADIANCE_RGB = (1.474, 1.8504, 1.91198)


class DirectionalLight(eqx.Module):
    """A light at infinity: unit `to_light` (point → light), `irradiance` (per channel) on a plane facing it.

    `angular_radius_rad` > 0 makes its disk visible to camera rays that leave the scene, with radiance
    irradiance / Ω, Ω = 2π(1 − cos α) (a uniform disk; the sun's is about 0.2666°).
    """

    to_light: Float[Array, "3"]
    irradiance: Float[Array, "c"]
    angular_radius_rad: Float[Array, ""] | None = None

    def disk_radiance(self, direction):
        """Radiance (c,) of the light's disk seen along unit `direction`; 0 outside the disk or without one."""
        if self.angular_radius_rad is None:
            return jnp.zeros_like(self.irradiance)
        cos_alpha = jnp.cos(self.angular_radius_rad)
        solid_angle = 2.0 * math.pi * (1.0 - cos_alpha)
        inside = jnp.dot(direction, self.to_light) >= cos_alpha
        return jnp.where(inside, self.irradiance / solid_angle, 0.0)
