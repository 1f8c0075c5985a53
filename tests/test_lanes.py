"""The march on lanes (`integrate._lanes`, `integrate._march.march_rays`) against `jax.vmap` of the per-ray code.

`over_lanes` is a jaxpr interpreter: each rule (elementwise, shape, reduction, dot, nested jit, and the vmap
fallback for the rest) is checked on a function that uses it, values and forward- and reverse-mode
derivatives, against `jax.vmap` of the same function. `march_rays` is checked against `march_ray` vmapped on
scenes of every kind of medium, light, surface and multiple scattering the renderer has (those whose step
looks up tables keep the vmapped scan: `test_lanes_serve_the_scenes_without_tables`).
"""

from __future__ import annotations

import copy
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import SCENES_DIR, scene_document

import scatter_jax as sj
from scatter_jax.integrate._lanes import over_lanes, split_lanes, stack_lanes
from scatter_jax.integrate._march import march_ray, march_rays
from scatter_jax.lights._shadow_maps import build_shadow_maps
from scatter_jax.media._grid_fog import attach_lights
from scatter_jax.multiple._methods import prepare_multiple

TABLE = jnp.linspace(0.0, 2.0, 11)
MATRIX = jnp.asarray([[1.0, 0.5, -0.25], [0.0, 2.0, 1.0]])


@jax.custom_jvp
def _soft(x):
    return jnp.log1p(jnp.exp(x))


_soft.defjvp(lambda primals, tangents: (_soft(primals[0]), jax.nn.sigmoid(primals[0]) * tangents[0]))


@jax.jit
def _nested(x, y):
    return jnp.sqrt(x * x + y) - 1.5


def _per_ray(x, s):
    """A per-ray function of x (3,) and s () touching every rule of the interpreter."""
    a = x * 2.0 + s                                     # elementwise, a scalar literal, a broadcast
    b = jnp.concatenate([a, jnp.ones((2,)), s[None]])    # concatenate with unbatched parts
    c = b[1:4] * jnp.max(x) - jnp.sum(x ** 2)             # slice, reduce_max, reduce_sum, integer_pow
    d = MATRIX @ x + jnp.dot(x, x)                        # dot_general (matrix-vector and vector-vector)
    e = jnp.where(x > 0.1, jnp.exp(-x), jnp.expm1(x))     # select_n, comparisons
    f = jnp.reshape(jnp.outer(x, c), (9,))[::2].T         # broadcast_in_dim, reshape, strided slice
    g = jnp.interp(s, jnp.arange(11.0) / 5.0, TABLE)      # a table lookup (vmap fallback)
    h = _soft(s) + _nested(x[0], s)                       # custom_jvp (fallback), nested jit
    return jnp.concatenate([c, d, e, f, jnp.stack([g, h])]), jnp.min(x) * s


def _inputs(n=5, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.uniform(-1, 1, (n, 3))), jnp.asarray(rng.uniform(0.1, 1.9, n))


def _on_lanes(fn, x, s):
    n = x.shape[0]
    out = over_lanes(fn, n)(split_lanes(x.T), split_lanes(s))
    return tuple(stack_lanes(o, n).T for o in out)


def test_over_lanes_equals_vmap():
    x, s = _inputs()
    expected = jax.vmap(_per_ray)(x, s)
    got = _on_lanes(_per_ray, x, s)
    for e, g in zip(expected, got):
        np.testing.assert_allclose(np.asarray(g), np.asarray(e), rtol=1e-14, atol=1e-15)


def test_over_lanes_derivatives_equal_vmaps():
    x, s = _inputs(seed=1)
    dx, ds = _inputs(seed=2)

    def total(fn, x, s):
        first, second = fn(x, s)
        return jnp.sum(first ** 2) + jnp.sum(second)

    def lanes(x, s):
        return total(lambda a, b: _on_lanes(_per_ray, a, b), x, s)

    def vmapped(x, s):
        return total(jax.vmap(_per_ray), x, s)

    derivatives = {"jvp": lambda f: jax.jvp(f, (x, s), (dx, ds))[1], "grad": lambda f: jax.grad(f, (0, 1))(x, s)}
    for name, derivative in derivatives.items():
        for got, expected in zip(jax.tree.leaves(derivative(lanes)), jax.tree.leaves(derivative(vmapped))):
            np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-12, err_msg=name)


def _small(name, **render):
    document = copy.deepcopy(scene_document(name))
    document["camera"].update(width=7, height=5)
    document["render"] = {**document.get("render", {}), "samples": 12, "jitter": "none", "supersample": 1,
                          "blur": None, **render}
    document["render"].pop("blur")
    return sj.load_scene(document, dtype=jnp.float64, base_dir=SCENES_DIR)


def _both_unjitted(scene):
    """march_rays and vmap(march_ray) on every ray of the scene's camera, prepared as `render` prepares."""
    media = tuple(m.prepare() for m in attach_lights(scene.media, scene.lights))
    sky = None if scene.sky is None else scene.sky.prepare(scene.lights[0].to_light)
    multiple = prepare_multiple(scene, media)
    maps = (build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters, scene.shadow_map_resolutions)
            if scene.geometry else None)
    directions, near, far, _ = scene.camera.rays(1)
    rays = (directions.reshape(-1, 3), near.reshape(-1), far.reshape(-1))
    jitter = jnp.full_like(rays[1], 0.37)
    o = scene.options
    args = (o.samples, sky, o.interval_clipping, multiple, scene.geometry, maps, o.closed_form)
    batched = march_rays(media, scene.lights, scene.camera.position, *rays, jitter, *args)
    per_ray = jax.vmap(lambda d, a, b, j: march_ray(media, scene.lights, scene.camera.position, d, a, b, j,
                                                    *args))(*rays, jitter)
    return batched, per_ray


_both = eqx.filter_jit(_both_unjitted)

SCENES = {
    "box_directional": ("box_fog", {"closed_form": False}),
    "point": ("fig7b_point", {}),
    "spot": ("fig7c_spot", {}),
    "multiple": ("box_fog", {"scattering": "multiple", "closed_form": False}),
    "atmosphere_height_fog": ("default", {}),
    "surfaces_shadows": ("fig12_room", {}),
}
ON_LANES = ("box_directional", "point", "spot", "multiple")  # the others keep the vmapped scan


@pytest.mark.parametrize("name", ON_LANES)
def test_march_rays_equals_march_ray(name):
    file, render = SCENES[name]
    scene = dataclasses.replace(_small(file, **render), document=None)
    batched, per_ray = _both(scene)
    for b, p, what in zip(batched, per_ray, ("in-scattered", "transmittance", "depth", "background")):
        b, p = np.asarray(b), np.asarray(p)
        assert b.shape == p.shape, what
        finite = np.isfinite(p)
        assert np.array_equal(finite, np.isfinite(b)), what
        scale = max(float(np.max(np.abs(p[finite]))), 1e-300) if finite.any() else 1.0
        np.testing.assert_allclose(b[finite], p[finite], rtol=1e-12, atol=1e-13 * scale, err_msg=what)
    assert float(np.max(np.asarray(per_ray[0]))) > 0  # the scene scatters light into the camera


def test_merge_sorted_equals_sort():
    """`segment_boundaries` merges its sorted pieces (no comparison sort): the same array as sorting their union,
    ties and empty-length pieces included."""
    from scatter_jax.integrate._march import merge_sorted

    rng = np.random.default_rng(3)
    merge = jax.jit(jax.vmap(merge_sorted))  # one compilation per pair of lengths
    for size_a, size_b in ((1, 1), (1, 9), (7, 3), (12, 12)):
        a = np.sort(rng.integers(0, 8, (40, size_a)).astype(float), axis=1)
        b = np.sort(rng.integers(0, 8, (40, size_b)).astype(float), axis=1)
        merged = np.asarray(merge(jnp.asarray(a), jnp.asarray(b)))
        np.testing.assert_array_equal(merged, np.sort(np.concatenate([a, b], axis=1), axis=1))


def test_lanes_serve_the_scenes_without_tables():
    """Box fogs under directional, point and spot lights, and their multiple scattering (looked up before the
    loop), march on lanes; a spherical atmosphere's column table and shadow maps keep the vmapped scan."""
    import scatter_jax.integrate._march as march

    calls = []
    original = march.over_lanes

    def spy(fn, n):
        calls.append(n)
        return original(fn, n)

    expected = {name: name in ON_LANES for name in SCENES}
    march.over_lanes = spy
    try:
        for name, on_lanes in expected.items():
            calls.clear()
            file, render = SCENES[name]
            eqx.filter_eval_shape(_both_unjitted, dataclasses.replace(_small(file, **render), document=None))
            assert bool(calls) == on_lanes, name
    finally:
        march.over_lanes = original
