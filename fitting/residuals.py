"""Residuals between a render and a target image, and the project's error measure.

Relative RMSE, used in every test and benchmark: sqrt(mean over pixels and channels of (render − reference)²)
/ sqrt(mean of reference²), over the whole image.
"""

from __future__ import annotations

import jax.numpy as jnp


def relative_rmse(image, reference):
    """sqrt(mean((image − reference)²)) / sqrt(mean(reference²)) over every pixel and channel."""
    image = jnp.asarray(image)
    reference = jnp.asarray(reference)
    if image.shape != reference.shape:
        raise ValueError(f"shapes differ: {image.shape} vs {reference.shape}")
    return jnp.sqrt(jnp.mean((image - reference) ** 2)) / jnp.sqrt(jnp.mean(reference ** 2))


def residuals(image, target, weights=None, space="linear", epsilon=1e-12):
    """Flattened residuals w·(image − target) in linear radiance, or in log radiance (`space="log"`)."""
    image = jnp.asarray(image)
    target = jnp.asarray(target)
    if space == "log":
        difference = jnp.log(image + epsilon) - jnp.log(target + epsilon)
    elif space == "linear":
        difference = image - target
    else:
        raise ValueError(f"space: {space!r} is not 'linear' or 'log'")
    if weights is not None:
        difference = difference * jnp.asarray(weights)
    return difference.reshape(-1)
