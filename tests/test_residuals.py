"""fitting.residuals: the residual vector the fitter minimises (the one `fit_views` calls), and the error
measure used across the project."""

import copy
import importlib

import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import scatter_jax as sj
from fitting import params as P

TINY = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": 8, "height": 6},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": 0.015,
               "absorption": 0.002, "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 8},
}


def test_relative_rmse_definition():
    reference = np.array([[1.0, 2.0], [3.0, 4.0]])
    image = reference + np.array([[0.1, -0.1], [0.0, 0.2]])
    expected = np.sqrt(np.mean((image - reference) ** 2)) / np.sqrt(np.mean(reference ** 2))
    assert float(fitting.relative_rmse(image, reference)) == pytest.approx(expected, rel=1e-12)
    assert float(fitting.relative_rmse(reference, reference)) == 0.0
    with pytest.raises(ValueError, match="shapes differ"):
        fitting.relative_rmse(image, reference[:1])


def test_residuals_linear_log_weights():
    """w·(image − target)/scale; w·(log(image + ε) − log(target + ε)) with ε = 1e-6·scale."""
    image = jnp.array([1.0, 2.0, 4.0, 0.0])
    target = jnp.array([1.0, 1.0, 1.0, 0.0])
    weights = jnp.array([1.0, 1.0, 0.5, 1.0])
    scale = 2.0
    np.testing.assert_allclose(fitting.residuals(image, target, weights, scale), [0.0, 0.5, 0.75, 0.0])
    eps = 2e-6
    np.testing.assert_allclose(fitting.residuals(image, target, weights, scale, space="log"),
                               [0.0, np.log((2 + eps) / (1 + eps)), 0.5 * np.log((4 + eps) / (1 + eps)), 0.0],
                               rtol=1e-12)
    assert fitting.residuals(image.reshape(2, 2), target.reshape(2, 2), 1.0, scale).shape == (4,)
    with pytest.raises(ValueError, match="space"):
        fitting.residuals(image, target, weights, scale, space="sqrt")


def test_fit_views_calls_it():
    assert importlib.import_module("fitting.fit").residuals is fitting.residuals


@pytest.mark.parametrize("space", ["linear", "log"])
def test_fit_loss_is_half_the_sum_of_squared_residuals(space):
    """The loss the fitter reports at each step is ½‖residuals(render, target, 1, rms(target), space)‖² at that
    step's values: the residual under test is the one minimised."""
    scene = sj.load_scene(TINY, dtype=jnp.float64)
    target = np.asarray(sj.render(scene))
    start = copy.deepcopy(TINY)
    start["media"][0]["beta"] = 0.01
    start_scene = sj.load_scene(start, dtype=jnp.float64)
    steps = []
    fitting.fit(start_scene, target, ("beta",), space=space, max_steps=2,
                progress=lambda step, loss, values: steps.append((loss, values["beta"])))
    assert steps
    parameters = P.resolve(start_scene, ("beta",))
    scale = np.sqrt(np.mean(target ** 2))
    for loss, beta in steps:
        image = sj.render(P.set_values(start_scene, parameters, [jnp.asarray(beta)]))
        r = np.asarray(fitting.residuals(image, jnp.asarray(target), jnp.ones_like(image), scale, space))
        assert loss == pytest.approx(0.5 * np.sum(r ** 2), rel=1e-9)
