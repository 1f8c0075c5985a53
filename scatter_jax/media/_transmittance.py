r"""Column densities toward a light, from which transmittance follows: $T = \exp(-\sum_c \sigma_{t,c}\,X_c)$.

The media store their scattering and absorption coefficients apart from their density profiles, so a column
density $X_c = \int \rho_c(\mathbf x + s\mathbf l)\,ds$ (metres of unit-density medium) depends only on the
geometry and the profile shapes (scale heights, radii), never on β: gradients in β reach the image through
one multiplication, and a fit never rebuilds a table.

- Box and height fog: closed forms (in `media.py`).
- Earth atmosphere, plane-parallel: closed forms below.
- Earth atmosphere, spherical: `ColumnDensityLUT`, a table over (altitude, cos zenith) in Bruneton & Neyret
  (2008) / Bruneton (2017)'s transmittance-texture parametrisation, built inside the traced function by
  Gauss–Legendre quadrature (so it follows traced scale heights and radii) and read bilinearly.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from scatter_jax.geometry._intersect import safe_sqrt

LUT_ALTITUDE_SIZE = 64
LUT_COS_ZENITH_SIZE = 256
LUT_QUADRATURE_NODES = 128
# Columns fall off roughly exponentially with altitude, so the table holds log(column + offset) and
# interpolates that (linear interpolation of the columns themselves is 5% off at 10 km, where rows are about
# one Mie scale height apart). The offset keeps log finite where a column is 0 (ozone above its layer);
# 1 mm of sea-level air is an optical depth below 1e-7.
LOG_OFFSET_M = 1e-3


def exponential_column(altitude_m, top_m, scale_height_m):
    """$\\int_z^{top} e^{-z'/H} dz'$ (m): the vertical column of an exponential profile above z."""
    z = jnp.clip(altitude_m, 0.0, top_m)
    return scale_height_m * (jnp.exp(-z / scale_height_m) - jnp.exp(-top_m / scale_height_m))


def tent_cumulative(altitude_m, centre_m, width_m):
    """$\\int_{-\\infty}^{z} \\mathrm{tent}(z') dz'$ for a tent of peak 1 at `centre_m`, base `width_m` (m)."""
    half = 0.5 * width_m
    lower = centre_m - half
    upper = centre_m + half
    z = jnp.clip(altitude_m, lower, upper)
    rising = (z - lower) ** 2 / width_m
    falling = half - (upper - z) ** 2 / width_m
    return jnp.where(z < centre_m, rising, falling)


def tent_density(altitude_m, centre_m, width_m):
    """Ozone's tent profile: 1 at the centre, falling linearly to 0 at ±width/2."""
    return jnp.maximum(0.0, 1.0 - jnp.abs(altitude_m - centre_m) / (0.5 * width_m))


def slant_column(vertical_column, cos_zenith, unbounded=1e30):
    """A vertical column seen along a slant path with cos zenith μ: X/μ for μ > 0, `unbounded` otherwise.

    `unbounded` stands for an infinite column (a path that never leaves the medium): exp(−σ·1e30) is 0
    with a zero gradient, where an `inf` would give NaN gradients.
    """
    up = cos_zenith > 1e-12
    return jnp.where(up, vertical_column / jnp.where(up, cos_zenith, 1.0), unbounded)


class ColumnDensityLUT(eqx.Module):
    """Column densities of the atmosphere's profiles from (r, μ) to the top, for rays that miss the ground.

    `table[i_r, i_mu, c]` holds $\\int_0^{d} \\rho_c\\,ds$ (m) for profile c, along the ray from radius r with
    cos zenith μ to the top sphere. Coordinates (Bruneton 2017, `GetTransmittanceTextureUvFromRMu`):
    $x_r = \\rho/H$ with $\\rho = \\sqrt{r^2 - R_g^2}$, $H = \\sqrt{R_t^2 - R_g^2}$, and
    $x_\\mu = (d - d_{min})/(d_{max} - d_{min})$, $d$ the distance to the top, $d_{min} = R_t - r$,
    $d_{max} = \\rho + H$. Both run over [0, 1] at the table's nodes.
    """

    table: Float[Array, "n_r n_mu c"]  # log(column + LOG_OFFSET_M)
    planet_radius_m: Float[Array, ""]
    top_radius_m: Float[Array, ""]

    def lookup(self, altitude_m, cos_zenith):
        """Columns (c,) from a point at `altitude_m` along a direction with cos zenith μ (bilinear)."""
        rg, rt = self.planet_radius_m, self.top_radius_m
        h_top = rt - rg
        z = jnp.clip(altitude_m, 0.0, h_top)
        r = rg + z
        big_h = jnp.sqrt(h_top * (rt + rg))
        rho = jnp.sqrt(z * (r + rg))
        # Distance to the top; (R_t − r)(R_t + r) avoids the cancellation of R_t² − r² in float32.
        disc = (h_top - z) * (rt + r) + r * r * cos_zenith * cos_zenith
        d = -r * cos_zenith + safe_sqrt(disc)
        d_min = h_top - z
        d_max = rho + big_h
        x_mu = (d - d_min) / jnp.maximum(d_max - d_min, 1e-6)
        x_r = rho / big_h
        return jnp.exp(_bilinear(self.table, x_r, x_mu)) - LOG_OFFSET_M


def _bilinear(table, x0, x1):
    n0, n1 = table.shape[0], table.shape[1]
    u = jnp.clip(x0, 0.0, 1.0) * (n0 - 1)
    v = jnp.clip(x1, 0.0, 1.0) * (n1 - 1)
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n0 - 2)
    j = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, n1 - 2)
    fu = u - i
    fv = v - j
    top = table[i, j] * (1.0 - fv) + table[i, j + 1] * fv
    bottom = table[i + 1, j] * (1.0 - fv) + table[i + 1, j + 1] * fv
    return top * (1.0 - fu) + bottom * fu


def build_column_lut(planet_radius_m, top_radius_m, densities_at_altitude, dtype,
                     n_altitude=LUT_ALTITUDE_SIZE, n_cos_zenith=LUT_COS_ZENITH_SIZE,
                     n_nodes=LUT_QUADRATURE_NODES) -> ColumnDensityLUT:
    """Tabulate column densities by Gauss–Legendre quadrature along each table ray.

    `densities_at_altitude(h) -> (..., c)` gives the profiles' densities at altitude h (m). Traceable: the
    table follows traced radii and scale heights.
    """
    rg = jnp.asarray(planet_radius_m, dtype)
    rt = jnp.asarray(top_radius_m, dtype)
    h_top = rt - rg
    big_h = jnp.sqrt(h_top * (rt + rg))
    x_r = jnp.linspace(0.0, 1.0, n_altitude, dtype=dtype)
    x_mu = jnp.linspace(0.0, 1.0, n_cos_zenith, dtype=dtype)
    rho = big_h * x_r[:, None]
    r = jnp.sqrt(rho * rho + rg * rg)
    d_min = rt - r
    d_max = rho + big_h
    d = d_min + x_mu[None, :] * (d_max - d_min)  # (n_r, n_mu) path length to the top
    # The ray's cos zenith at its start, from the triangle (r, d, R_t): R_t² = r² + d² + 2 r d μ.
    mu = jnp.where(d > 0, (big_h ** 2 - rho ** 2 - d * d) / (2.0 * r * jnp.where(d > 0, d, 1.0)), 1.0)
    mu = jnp.clip(mu, -1.0, 1.0)
    nodes, weights = np.polynomial.legendre.leggauss(n_nodes)
    s = (0.5 * (jnp.asarray(nodes, dtype) + 1.0))[None, None, :] * d[..., None]
    w = (0.5 * jnp.asarray(weights, dtype))[None, None, :] * d[..., None]
    # Altitude along the ray without cancellation: (r_s² − R_g²)/(r_s + R_g), r_s² − R_g² = s² + 2rμs + ρ².
    r0 = r[..., None]
    excess = s * s + 2.0 * r0 * mu[..., None] * s + (rho * rho)[..., None]
    r_s = jnp.sqrt(jnp.maximum(excess, 0.0) + rg * rg)
    altitude = jnp.maximum(excess, 0.0) / (r_s + rg)
    density = densities_at_altitude(altitude)  # (n_r, n_mu, n_nodes, c)
    table = jnp.log(jnp.sum(density * w[..., None], axis=2) + LOG_OFFSET_M)
    return ColumnDensityLUT(table=table, planet_radius_m=rg, top_radius_m=rt)
