"""The bilateral blur (Eq. 23–24): keeps a constant image constant, does not smear across a depth edge,
and removes jitter noise."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj
from fitting import relative_rmse
from scatter_jax.post._blur import bilateral_blur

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
    reference = np.asarray(sj.render(scene))  # exact (integrate/_closed_form.py)
    # Marched with 8 jittered samples (the box would otherwise be integrated exactly).
    noisy = np.asarray(sj.render(scene, samples=8, jitter="blue", closed_form=False))
    blurred = np.asarray(sj.render(scene, samples=8, jitter="blue", blur={"sigma": 1.5, "depth_sigma": 10.0},
                                   closed_form=False))
    assert relative_rmse(blurred, reference) < 0.8 * relative_rmse(noisy, reference)


# ----------------------------------------------------------------------------- demodulation by the light guide


def test_demodulated_blur_keeps_what_the_guide_predicts():
    """An image proportional to the guide (a sharp 1/r peak, a hard edge) is left exactly as it is, a constant
    image under a constant guide stays constant, and a depth edge still stops the blur."""
    rng = np.random.default_rng(1)
    y, x = np.mgrid[0:9, 0:11]
    guide = 1.0 / (0.3 + np.hypot(y - 4, x - 5)) * (x < 8)  # a peak and an edge to zero
    image = guide[..., None] * np.array([0.2, 0.3, 0.4])
    depth = jnp.asarray(rng.uniform(1, 100, (9, 11)))
    for light_sigma in (None, 0.5):
        kept = bilateral_blur(jnp.asarray(image), depth, 1.0, 5.0, jnp.asarray(guide), light_sigma)
        np.testing.assert_allclose(kept, image, rtol=1e-12, atol=1e-15)
        constant = bilateral_blur(jnp.full((9, 11, 3), 0.25), depth, 1.0, 5.0, jnp.full((9, 11), 3.0),
                                  light_sigma)
        np.testing.assert_allclose(constant, 0.25, rtol=1e-12)
    step = np.zeros((8, 12, 3))
    step[:, 6:] = 1.0
    depth_edge = np.where(np.arange(12) < 6, 10.0, 1000.0)[None, :].repeat(8, 0)
    noisy_guide = jnp.asarray(rng.uniform(0.5, 2.0, (8, 12)))
    blurred = np.asarray(bilateral_blur(jnp.asarray(step), jnp.asarray(depth_edge), 1.0, 1.0, noisy_guide, 0.5))
    np.testing.assert_allclose(blurred[:, :6], 0.0, atol=1e-12)
    assert np.all(blurred[:, 6:] > 0)


def test_demodulated_blur_removes_noise_where_the_plain_blur_smears():
    """Multiplicative noise on a guide-shaped image: the demodulated blur reduces it, the plain blur (a flat
    depth guide, as in fog without geometry) smears the peak into an error larger than the noise."""
    rng = np.random.default_rng(2)
    y, x = np.mgrid[0:24, 0:32]
    guide = 1.0 / (0.5 + np.hypot(y - 12, x - 16)) + 0.05
    truth = guide[..., None] * np.ones(3)
    noisy = truth * (1.0 + 0.1 * rng.standard_normal(truth.shape))
    flat = jnp.full((24, 32), 1e3)
    plain = np.asarray(bilateral_blur(jnp.asarray(noisy), flat, 1.0, 10.0))
    demodulated = np.asarray(bilateral_blur(jnp.asarray(noisy), flat, 1.0, 10.0, jnp.asarray(guide), 0.5))
    assert relative_rmse(demodulated, truth) < 0.6 * relative_rmse(noisy, truth)
    assert relative_rmse(plain, truth) > relative_rmse(noisy, truth)


def test_light_guide_on_the_point_light_preset():
    """In the Fig. 7 point-light scene, blue-noise jitter at 64 samples with the demodulated blur is within
    3% of a converged render over the pixels away from the light; the paper's blur (depth only) is not."""
    document = json.loads((ROOT / "data/scenes/fig7b_point.json").read_text())
    document["camera"].update(width=32, height=24)
    scene = sj.load_scene(document, dtype=jnp.float64)
    reference = np.asarray(sj.render(scene, samples=512, jitter="none", blur=None))
    mask = np.ones((24, 32), bool)
    i, j = np.unravel_index(np.argmax(reference.sum(-1)), mask.shape)
    mask[i - 1: i + 2, j - 1: j + 2] = False
    guided = np.asarray(sj.render(scene, samples=64, jitter="blue",
                                  blur={"sigma": 1.0, "depth_sigma": 10.0, "light_sigma": 0.5}))
    paper = np.asarray(sj.render(scene, samples=64, jitter="blue", blur={"sigma": 1.0, "depth_sigma": 10.0}))
    assert relative_rmse(guided[mask], reference[mask]) < 0.03
    assert relative_rmse(paper[mask], reference[mask]) > 0.05


def test_light_sigma_needs_single_scattering():
    document = json.loads((ROOT / "data/scenes/fig7b_point.json").read_text())
    document["render"].update(scattering="multiple", blur={"sigma": 1.0, "light_sigma": 0.5})
    with pytest.raises(sj.SceneError, match=r"render.blur.light_sigma: demodulation by the light guide needs"):
        sj.load_scene(document)


def test_demodulated_blur_gradient_matches_finite_differences():
    """The demodulated blur's derivative along a random direction in image and guide, against central
    differences (the guide enters through ln G and the normalisation)."""
    rng = np.random.default_rng(3)
    image = jnp.asarray(rng.uniform(0.1, 1.0, (6, 7, 3)))
    guide = jnp.asarray(rng.uniform(0.5, 2.0, (6, 7)))
    depth = jnp.asarray(rng.uniform(1.0, 20.0, (6, 7)))
    d_image = jnp.asarray(rng.standard_normal((6, 7, 3)))
    d_guide = jnp.asarray(rng.standard_normal((6, 7)))
    weights = jnp.asarray(rng.standard_normal((6, 7, 3)))

    def f(t):
        return jnp.sum(weights * bilateral_blur(image + t * d_image, depth, 1.0, 5.0, guide + t * d_guide, 0.5))

    h = 1e-6
    assert float(jax.grad(f)(0.0)) == pytest.approx(float((f(h) - f(-h)) / (2 * h)), rel=1e-6)


@pytest.mark.slow
def test_guided_blur_gradients_match_finite_differences():
    """d(image sum)/dβ and /dg through a render with the demodulated blur (a spot light, whose guide has
    hard edges)."""
    import equinox as eqx

    document = json.loads((ROOT / "data/scenes/fig7c_spot.json").read_text())
    document["camera"].update(width=8, height=6)
    document["render"].update(samples=16)
    scene = sj.load_scene(document, dtype=jnp.float64)

    def total(beta, g):
        s = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g), scene, (jnp.full(3, beta), g))
        return jnp.sum(sj.render(s))

    beta, g = 0.012, 0.6
    grads = jax.grad(total, argnums=(0, 1))(beta, g)
    h = 1e-6
    fd_beta = (total(beta + h, g) - total(beta - h, g)) / (2 * h)
    fd_g = (total(beta, g + h) - total(beta, g - h)) / (2 * h)
    assert float(grads[0]) == pytest.approx(float(fd_beta), rel=1e-5)
    assert float(grads[1]) == pytest.approx(float(fd_g), rel=1e-5)
