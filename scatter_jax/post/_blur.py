r"""The paper's Gaussian bilateral blur (Eq. 23–24), which removes the noise that jittered sampling leaves.

The weight of pixel i at pixel distance $x_i$ and depth difference $\Delta z_i$ from the target pixel is
$w_i = \exp(-x_i^2/(2\sigma^2) - (\Delta z_i/\sigma_z)^2)$, normalised over the window (Eq. 24; the
constant $1/(\sigma\sqrt{2\pi})$ of Eq. 23 cancels). Eq. 23 has the depth term $\exp(-d_i^2)$ with no scale;
`depth_sigma_m` = σ_z is that scale, in metres, so the blur does not smear across a depth edge. The window
is (2⌈2σ⌉ + 1)² pixels; edges replicate. It is applied to the in-scattered light, not to what lies behind
the medium.

**Demodulation** (`render.blur.light_sigma` > 0; not in the paper). In a fog without geometry the depth term is
flat, and the Gaussian smears what is sharp in the image and not noise: the 1/D peak of a ray passing at
distance D from a point light, the silhouettes of a spot cone and of a fog box. `light_guide` gives each ray
a noise-free estimate $G$ of that structure (the in-scattering of a non-extinguishing, isotropic medium of
unit β, in closed form per light: directional $E\,\ell$ over the chord ℓ in the medium; point or spot
$I\,(\theta_1 - \theta_0)/D$ over the chord in both the medium and the light's sphere or cone, the angles
seen from the light as in equiangular sampling). The blur then smooths the ratio L/G, where the jitter noise
is and the sharp structure is not: $L'_i = G_i \sum_j w_{ij} L_j / \sum_j w_{ij} G_j$ (a normalised
convolution), which keeps any image proportional to G exactly. The weights also stop at changes of ln G
larger than `light_sigma` (a factor $e^{\sigma}$): $w_{ij} \mathrel{*}= \exp(-((\ln G_j - \ln G_i)/\sigma)^2)$,
so the few pixels around a light, where the ratio itself varies (the phase along a ray through the light's
neighbourhood), are hardly blurred. Measured on the Fig. 7 scenes at 96×72, 64 samples with blue-noise jitter
(benchmarks/sampling.py), relative RMSE against converged: point 29% → 0.94%, spot 59% → 0.79%,
directional 0.88% → 0.62% (the paper's blur → this one).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from scatter_jax.geometry._intersect import safe_sqrt


def bilateral_blur(image, depth_m, sigma_px: float, depth_sigma_m, modulation=None, modulation_sigma=None):
    """Blur (H, W, C) `image` guided by (H, W) `depth_m` (finite; metres). `sigma_px` is static.

    `modulation` (H, W), ≥ 0: demodulate by it (see the module docstring): the blurred image is
    `modulation` × the weighted mean of image/modulation, formed as a ratio of sums; pixels whose window has
    no modulation keep the plain blur. `modulation_sigma`: also stop the weights at changes of
    ln(modulation) of that size (where both are positive).
    """
    radius = max(1, int(math.ceil(2.0 * sigma_px)))
    height, width = depth_m.shape

    def pad(x):
        return jnp.pad(x, ((radius, radius), (radius, radius)) + ((0, 0),) * (x.ndim - 2), mode="edge")

    def window(padded, dy, dx):
        return padded[radius + dy: radius + dy + height, radius + dx: radius + dx + width]

    padded_image, padded_depth = pad(image), pad(depth_m)
    padded_modulation = None if modulation is None else pad(modulation)
    if modulation_sigma is not None:
        positive = modulation > 0
        log_modulation = jnp.log(jnp.where(positive, modulation, 1.0))
        padded_log, padded_positive = pad(log_modulation), pad(positive)
    total = jnp.zeros_like(image)
    weights = jnp.zeros_like(depth_m)
    modulation_total = jnp.zeros_like(depth_m)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            relative = (window(padded_depth, dy, dx) - depth_m) / depth_sigma_m
            exponent = -(dx * dx + dy * dy) / (2.0 * sigma_px * sigma_px) - relative * relative
            if modulation_sigma is not None:
                both = positive & window(padded_positive, dy, dx)
                log_ratio = jnp.where(both, (window(padded_log, dy, dx) - log_modulation) / modulation_sigma, 0.0)
                exponent = exponent - log_ratio * log_ratio
            w = jnp.exp(exponent)
            total = total + w[..., None] * window(padded_image, dy, dx)
            weights = weights + w
            if modulation is not None:
                modulation_total = modulation_total + w * window(padded_modulation, dy, dx)
    plain = total / weights[..., None]
    if modulation is None:
        return plain
    has = modulation_total > 0
    scale = jnp.where(has, modulation / jnp.where(has, modulation_total, 1.0), 0.0)
    return jnp.where(has[..., None], total * scale[..., None], plain)


def light_guide(media, lights, origin, direction, t_near, t_end):
    """The demodulation guide G of one ray (W m⁻² sr⁻¹ per m⁻¹; see the module docstring): Σ over lights and
    media of the unattenuated, isotropic, unit-β in-scattering, in closed form. Channels are averaged (the
    guide is grey); `t_end` is where the ray stops (far plane, ground or geometry)."""
    total = jnp.zeros((), origin.dtype)
    for medium in media:
        m0, m1 = medium.view_interval(origin, direction)
        m0 = jnp.maximum(m0, t_near)
        m1 = jnp.minimum(m1, t_end)
        for light in lights:
            if not light.positional:
                total = total + jnp.mean(light.irradiance) * jnp.maximum(m1 - m0, 0.0)
                continue
            l0, l1 = light.interval(origin, direction)
            a = jnp.maximum(m0, l0)
            b = jnp.maximum(jnp.minimum(m1, l1), a)
            # ∫ dt / (D² + (t − t_c)²) = (θ_b − θ_a)/D; D floored as in `equiangular_fractions`.
            t_closest = jnp.dot(light.centre() - origin, direction)
            offset = origin + t_closest * direction - light.centre()
            distance = jnp.maximum(safe_sqrt(jnp.dot(offset, offset)), 1e-6 * light.range_m)
            angle = jnp.arctan2(b - t_closest, distance) - jnp.arctan2(a - t_closest, distance)
            total = total + jnp.mean(light.intensity) * angle / distance
    return total
