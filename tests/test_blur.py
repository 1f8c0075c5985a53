"""The bilateral blur (Eq. 23–24): keeps a constant image constant, does not smear across a depth edge,
and removes jitter noise."""

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import scatter_jax as sj
from fitting import relative_rmse
from scatter_jax.blur import bilateral_blur

ROOT = Path(__file__).resolve().parents[1]


def test_constant_image_stays_constant():
    image = jnp.full((9, 11, 3), 0.25)
    depth = jnp.asarray(np.random.default_rng(0).uniform(1, 100, (9, 11)))
    np.testing.assert_allclose(bilateral_blur(image, depth, 2.0, 5.0), 0.25, rtol=1e-12)


def test_no_smear_across_a_depth_edge():
    image = np.zeros((8, 12, 3))
    image[:, 6:] = 1.0
    depth = np.where(np.arange(12) < 6, 10.0, 1000.0)[None, :].repeat(8, 0)
    blurred = np.asarray(bilateral_blur(jnp.asarray(image), jnp.asarray(depth), 2.0, 1.0))
    np.testing.assert_allclose(blurred[:, :6], 0.0, atol=1e-12)
    np.testing.assert_allclose(blurred[:, 6:], 1.0, atol=1e-12)
    plain = np.asarray(bilateral_blur(jnp.asarray(image), jnp.ones((8, 12)), 2.0, 1.0))
    assert plain[0, 5, 0] > 0.2  # without a depth edge the same blur does spread


def test_blur_reduces_the_error_of_jittered_few_samples():
    document = json.loads((ROOT / "data/scenes/box_fog.json").read_text())
    document["camera"].update(width=48, height=36)
    scene = sj.load_scene(document, dtype=jnp.float64)
    reference = np.asarray(sj.render(scene, samples=1024))
    noisy = np.asarray(sj.render(scene, samples=8, jitter="blue"))
    blurred = np.asarray(sj.render(scene, samples=8, jitter="blue", blur={"sigma": 1.5, "depth_sigma": 10.0}))
    assert relative_rmse(blurred, reference) < 0.8 * relative_rmse(noisy, reference)
