"""The fitter's residual, and the project's error measure.

`residuals` is the residual vector `fit_views` minimises (one view): w·(image − target)/scale in linear
radiance, w·(log(image + ε) − log(target + ε)) with ε = 1e-6·scale in log radiance, where scale is the
target's weighted RMS.

Relative RMSE, used in every test and benchmark: sqrt(mean over pixels and channels of (render − reference)²)
/ sqrt(mean of reference²), over the whole image.
"""

from __future__ import annotations

import jax.numpy as jnp

SPACES = ("linear", "log")


def relative_rmse(image, reference):
    """sqrt(mean((image − reference)²)) / sqrt(mean(reference²)) over every pixel and channel."""
    image = jnp.asarray(image)
    reference = jnp.asarray(reference)
    if image.shape != reference.shape:
        raise ValueError(f"shapes differ: {image.shape} vs {reference.shape}")
    return jnp.sqrt(jnp.mean((image - reference) ** 2)) / jnp.sqrt(jnp.mean(reference ** 2))


def residuals(image, target, weights, scale, space="linear"):
    """Flattened residuals of one view, as `fit_views` minimises them: `weights`·(image − target)/`scale`
    (`space="linear"`) or `weights`·(log(image + ε) − log(target + ε)), ε = 1e-6·`scale` (`space="log"`);
    `scale` is the target's weighted RMS."""
    if space == "log":
        eps = 1e-6 * scale
        difference = (jnp.log(image + eps) - jnp.log(target + eps))
    elif space == "linear":
        difference = (image - target) / scale
    else:
        raise ValueError(f"space: {space!r} is not 'linear' or 'log'")
    return (weights * difference).reshape(-1)
