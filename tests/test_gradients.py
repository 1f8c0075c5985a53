"""Gradients of small float64 renders against central finite differences; no recompilation; dtypes."""

from __future__ import annotations

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scene_document
from helpers import central_difference, relative_error

import scatter_jax

SAMPLES = 32
GRADIENT_RTOL = 1e-5


def _box_scene(dtype=jnp.float64):
    doc = scene_document("box_fog")
    doc["camera"].update(width=6, height=4)
    doc["media"][0]["beta"] = [0.02, 0.015, 0.01]
    return scatter_jax.load_scene(doc, dtype=dtype)


def _atmosphere_scene(shape, dtype=jnp.float64):
    el, az = math.radians(8.0), math.radians(20.0)
    doc = {"camera": {"position": [0.0, 0.0, 2.0],
                      "look_at": [1000 * math.cos(el) * math.cos(az), 1000 * math.cos(el) * math.sin(az),
                                  2.0 + 1000 * math.sin(el)],
                      "fov_y_deg": 20.0, "width": 6, "height": 4},
           "media": [{"kind": "earth_atmosphere", "shape": shape, "ozone": None, "ground_albedo": 0}],
           "lights": [{"kind": "directional", "to_light": [math.cos(math.radians(10.0)), 0.0,
                                                           math.sin(math.radians(10.0))]}]}
    return scatter_jax.load_scene(doc, dtype=dtype)


_WEIGHTS = np.random.default_rng(7).uniform(0.2, 1.8, size=(4, 6, 3))

# name -> (scene builder, accessor of the traced field); the finite-difference step is 1e-5 × |value|.
FIELDS = {
    "box.beta": (_box_scene, lambda s: s.media[0].beta),
    "box.phase.g": (_box_scene, lambda s: s.media[0].phase.g),
    "box.rho": (_box_scene, lambda s: s.media[0].rho),
    "plane.mie_beta": (lambda: _atmosphere_scene("plane_parallel"), lambda s: s.media[0].mie_beta),
    "plane.mie_phase.g": (lambda: _atmosphere_scene("plane_parallel"), lambda s: s.media[0].mie_phase.g),
    "plane.mie_rho": (lambda: _atmosphere_scene("plane_parallel"), lambda s: s.media[0].mie_rho),
    "sphere.mie_beta": (lambda: _atmosphere_scene("sphere"), lambda s: s.media[0].mie_beta),
}


@pytest.mark.parametrize("weighted", [False, True], ids=["sum", "weighted"])
@pytest.mark.parametrize("field", list(FIELDS))
def test_gradient_matches_central_difference(field, weighted):
    build, where = FIELDS[field]
    scene = build()
    x0 = np.asarray(where(scene))
    weights = jnp.asarray(_WEIGHTS) if weighted else jnp.ones((4, 6, 3))

    def loss(x):
        image = scatter_jax.render(eqx.tree_at(where, scene, jnp.asarray(x, jnp.float64)), samples=SAMPLES)
        return jnp.sum(weights * image)

    start = time.perf_counter()
    # One compilation: the value and the gradient together (the central differences use the value).
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    grad = np.asarray(value_and_grad(jnp.asarray(x0))[1])
    grad_seconds = time.perf_counter() - start
    step = 1e-5 * float(np.max(np.abs(x0)))
    numeric = central_difference(lambda x: value_and_grad(jnp.asarray(x))[0], x0, step)
    error = relative_error(grad, numeric)
    print(f"{field} ({'weighted' if weighted else 'sum'}): grad {grad}, FD {numeric}, relative error "
          f"{error:.1e}, grad took {grad_seconds:.1f} s")
    assert np.all(np.isfinite(grad)) and np.all(np.abs(numeric) > 0)
    assert error <= GRADIENT_RTOL


def test_jvp_matches_grad_for_beta():
    scene = _box_scene()
    where = FIELDS["box.beta"][1]

    def loss(x):
        return jnp.sum(scatter_jax.render(eqx.tree_at(where, scene, x), samples=SAMPLES))

    x0 = where(scene)
    tangent = jnp.asarray([0.3, -1.0, 0.7])
    _, directional = jax.jvp(loss, (x0,), (tangent,))
    np.testing.assert_allclose(float(directional), float(jax.grad(loss)(x0) @ tangent), rtol=1e-10)


def test_no_recompilation_when_parameters_change():
    scene = _box_scene()
    rng = np.random.default_rng(3)
    images = []
    counts = []
    before = scatter_jax.trace_count()
    for k in range(5):
        new = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho), scene,
                          (jnp.asarray(rng.uniform(0.005, 0.03, 3)), jnp.asarray(rng.uniform(-0.8, 0.8)),
                           jnp.asarray(rng.uniform(0.5, 2.0))))
        images.append(np.asarray(scatter_jax.render(new, samples=SAMPLES)))
        counts.append(scatter_jax.trace_count())
    assert counts[0] - before <= 1
    assert counts[1:] == [counts[0]] * 4, (before, counts)
    assert all(not np.allclose(images[0], image) for image in images[1:])  # the parameters did change


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("kind", ["box", "plane_parallel", "sphere"])
def test_output_dtype_follows_scene(kind, dtype):
    scene = _box_scene(dtype) if kind == "box" else _atmosphere_scene(kind, dtype)
    layers = scatter_jax.render_layers(scene, samples=8)
    assert layers["radiance"].dtype == dtype
    assert layers["radiance"].shape == (4, 6, 3)
    assert layers["transmittance"].dtype == dtype
    assert np.all(np.isfinite(np.asarray(layers["radiance"])))
