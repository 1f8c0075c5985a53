"""fitting.residuals: the error measure used across the project, and residual vectors."""

import jax.numpy as jnp
import numpy as np
import pytest

import fitting


def test_relative_rmse_definition():
    reference = np.array([[1.0, 2.0], [3.0, 4.0]])
    image = reference + np.array([[0.1, -0.1], [0.0, 0.2]])
    expected = np.sqrt(np.mean((image - reference) ** 2)) / np.sqrt(np.mean(reference ** 2))
    assert float(fitting.relative_rmse(image, reference)) == pytest.approx(expected, rel=1e-12)
    assert float(fitting.relative_rmse(reference, reference)) == 0.0
    with pytest.raises(ValueError, match="shapes differ"):
        fitting.relative_rmse(image, reference[:1])


def test_residuals_linear_log_weights():
    image = jnp.array([1.0, 2.0, 4.0])
    target = jnp.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(fitting.residuals(image, target), [0.0, 1.0, 3.0])
    np.testing.assert_allclose(fitting.residuals(image, target, space="log", epsilon=0.0),
                               np.log([1.0, 2.0, 4.0]))
    np.testing.assert_allclose(fitting.residuals(image, target, weights=jnp.array([0.0, 1.0, 0.5])),
                               [0.0, 1.0, 1.5])
    with pytest.raises(ValueError, match="space"):
        fitting.residuals(image, target, space="sqrt")
