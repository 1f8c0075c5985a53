"""Skies: radiance arriving from beyond the scene along camera rays that leave it.

`HosekWilkieSky` is the Hošek–Wilkie (2012) fitted sky (`scatter_jax.hosek_wilkie`), lit by the scene's first
directional light, times `scale`; the renderer attenuates it by the media in front. Units: spectral radiance,
W m⁻² sr⁻¹ nm⁻¹, the units of the default sun's irradiance (W m⁻² nm⁻¹). The model's spectral tables are in
these units; its RGB tables are 106.75× larger (CIE-Y weighted sums), so RGB mode divides by that number, as
Mitsuba 3's `sunsky` does (`hosek_wilkie.MITSUBA_RGB_SCALE`), and the two modes agree.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from scatter_jax.sky import hosek_wilkie


class HosekWilkieSky(eqx.Module):
    turbidity: Float[Array, ""]
    albedo: Float[Array, ""]
    scale: Float[Array, ""]
    # (11, c): the model's 11 wavelengths to the render's (spectral mode); None in RGB mode.
    spectral_to_channels: Float[Array, "11 c"] | None = None
    params: Float[Array, "k 9"] | None = None
    mean_radiance: Float[Array, " k"] | None = None

    def prepare(self, to_sun):
        params, mean = hosek_wilkie.sky_coefficients(to_sun, self.turbidity, self.albedo,
                                                     spectral=self.spectral_to_channels is not None)
        return eqx.tree_at(lambda s: (s.params, s.mean_radiance), self, (params, mean),
                           is_leaf=lambda x: x is None)

    def radiance(self, direction, to_sun):
        """Radiance (c,) toward unit `direction`; 0 at and below the horizon."""
        sun = to_sun / jnp.linalg.norm(to_sun)
        values = hosek_wilkie.radiance_from_coefficients(self.params, self.mean_radiance, direction, sun)
        if self.spectral_to_channels is not None:
            return self.scale * (values @ self.spectral_to_channels)
        return (self.scale * hosek_wilkie.MITSUBA_RGB_SCALE) * values


def spectral_resampling(wavelengths_nm) -> np.ndarray:
    """(11, n) linear interpolation from the model's wavelengths to `wavelengths_nm`, held beyond 720 nm."""
    source = np.asarray(hosek_wilkie.WAVELENGTHS_NM, float)
    return np.stack([np.interp(wavelengths_nm, source, row) for row in np.eye(len(source))])
