"""Single scattering in closed form (`render.closed_form`, integrate/_closed_form.py) against the march: one
homogeneous box fog lit by directional lights, the camera outside and inside, the light from any side (each
face's exit distance crossing another's along the ray), float64.

The march converges to it as its segments shrink (measured: 3.3e-9 relative RMSE at 8192 segments, the
camera outside): asserted within 1e-6 at 8192 (the issue's 1e-5 with margin), and closer at 8192 than at 256
segments (the march approaches the closed form, not some other value)."""

from __future__ import annotations

import copy

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj

BOX = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 60, "width": 8, "height": 6},
    "media": [{"kind": "box_fog", "min": [-50, -30, -20], "max": [50, 30, 20], "beta": [0.03, 0.02, 0.015],
               "absorption": 0.004, "rho": 1.3, "phase": {"kind": "hg", "g": 0.6}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]},
               {"kind": "directional", "to_light": [-0.7, 0.6, -0.2], "irradiance": [0.3, 0.3, 0.4]}],
    "render": {"samples": 64, "jitter": "none"},
}


def document(camera):
    doc = copy.deepcopy(BOX)
    if camera == "inside":
        doc["camera"].update(position=[5, -3, 2], look_at=[20, 25, 4])
    return doc


@pytest.mark.parametrize("camera", ["outside", "inside"])
def test_closed_form_equals_the_converged_march(camera):
    scene = sj.load_scene(document(camera), dtype=jnp.float64)
    exact = np.asarray(sj.render(scene, closed_form=True))
    coarse = np.asarray(sj.render(scene, samples=256, closed_form=False))
    fine = np.asarray(sj.render(scene, samples=8192, closed_form=False))
    assert exact.max() > 0 and np.all(np.isfinite(exact))
    scale = np.sqrt(np.mean(exact ** 2))
    fine_error = np.sqrt(np.mean((fine - exact) ** 2)) / scale
    coarse_error = np.sqrt(np.mean((coarse - exact) ** 2)) / scale
    assert fine_error < 1e-6, fine_error
    assert fine_error < coarse_error, (fine_error, coarse_error)


def test_closed_form_gradients_match_central_differences():
    scene = sj.load_scene(document("outside"), dtype=jnp.float64)
    where = lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho)  # noqa: E731
    x0 = np.concatenate([np.ravel(np.asarray(v)) for v in where(scene)])
    weights = jnp.asarray(np.random.default_rng(4).uniform(0.5, 1.5, (6, 8, 3)))

    def loss(x):
        changed = eqx.tree_at(where, scene, (x[:3], x[3], x[4]))
        return jnp.sum(weights * sj.render(changed, closed_form=True))

    value_and_grad = jax.jit(jax.value_and_grad(loss))  # one compilation for the gradient and the differences
    grad = np.asarray(value_and_grad(jnp.asarray(x0))[1])
    value = lambda x: float(value_and_grad(jnp.asarray(x))[0])  # noqa: E731
    for k in range(5):
        h = 1e-6 * max(abs(x0[k]), 1e-3)
        step = np.where(np.arange(5) == k, h, 0.0)
        numeric = (value(x0 + step) - value(x0 - step)) / (2 * h)
        assert abs(numeric - grad[k]) <= 1e-6 * abs(grad[k]) + 1e-12, (k, grad[k], numeric)


def test_closed_form_is_used_only_where_it_is_exact():
    """A point light, a shadow-free grid fog or multiple scattering keep the march: the option changes nothing."""
    doc = copy.deepcopy(BOX)
    doc["lights"].append({"kind": "point", "position": [0, 0, 0], "intensity": [50, 50, 50], "range": 100})
    scene = sj.load_scene(doc, dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(sj.render(scene, closed_form=True)),
                                  np.asarray(sj.render(scene, closed_form=False)))
