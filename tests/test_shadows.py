"""Shadow maps (shadows.py): lookups against exact ray casts, the analytic shadow prism of a box, light shafts
through a gap, static specialisation, and gradients with shadows present."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, relative_error

import scatter_jax
from scatter_jax.geometry._surfaces import occluded
from scatter_jax.integrate._march import march_ray
from scatter_jax.integrate._pathtrace import pathtrace_layers
from scatter_jax.lights import _shadow_maps as shadows
from scatter_jax.lights._shadow_maps import build_shadow_maps as _build_shadow_maps

F64 = jnp.float64
build_shadow_maps = eqx.filter_jit(_build_shadow_maps)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _doc(lights, geometry, media=None, camera=None):
    return {"camera": camera or {"position": [0, -60, 15], "look_at": [0, 0, 10], "width": 6, "height": 4},
            "media": media or [{"kind": "box_fog", "min": [-50, -50, 0], "max": [50, 50, 50], "beta": 0.02,
                                "absorption": 0.002, "phase": {"kind": "hg", "g": 0.4}}],
            "lights": lights, "geometry": geometry}


CASTERS = [{"kind": "box", "min": [-6, -4, 20], "max": [4, 5, 24]},
           {"kind": "box", "min": [8, -12, 8], "max": [12, 2, 30]},
           {"kind": "heightfield", "origin": [-20, 10, 14], "size": [16, 12],
            "heights": [[0, 2, 1, 0], [1, 4, 3, 1], [0, 1, 2, 0]]}]

LIGHTS = {
    "directional": {"kind": "directional", "to_light": [0.3, -0.2, 0.9], "irradiance": 1.0,
                    "shadow_map_resolution": 256},
    "spot": {"kind": "spot", "position": [0, 0, 45], "direction": [0.05, 0.1, -1], "half_angle_deg": 40,
             "range": 60, "intensity": 100.0, "shadow_map_resolution": 256},
    "point": {"kind": "point", "position": [2, -3, 36], "range": 80, "intensity": 100.0,
              "shadow_map_resolution": 128},
}


def _texel_size(shadow_map, point):
    resolution = shadow_map.depth.shape[-1]
    if isinstance(shadow_map, shadows.OrthographicShadowMap):
        return float(max(shadow_map.extent_u, shadow_map.extent_v)) / resolution
    tan_half = float(shadow_map.tan_half) if isinstance(shadow_map, shadows.PerspectiveShadowMap) else 1.0
    return np.linalg.norm(point - np.asarray(shadow_map.apex)) * 2.0 * tan_half / resolution


@pytest.mark.parametrize("kind", ["directional", pytest.param("spot", marks=pytest.mark.slow),
                                  pytest.param("point", marks=pytest.mark.slow)])
def test_shadow_map_agrees_with_exact_ray_cast(kind):
    """Away from shadow boundaries (no exact verdict changes within 4.5 texels along the axes), the lookup is
    exactly 0 or 1 and equals the exact ray cast; near them it may blend. Most points are decided."""
    scene = scatter_jax.load_scene(_doc([LIGHTS[kind]], CASTERS), dtype=F64)
    light = scene.lights[0]
    (shadow_map,) = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters,
                                      scene.shadow_map_resolutions)
    casters = tuple(scene.geometry[k] for k in scene.shadow_casters[0])
    rng = np.random.default_rng(4)
    points = rng.uniform([-30, -30, 0], [30, 30, 30], (600, 3))

    @jax.jit
    def exact(p):
        to_light, _, distance = light.arriving(p)
        return occluded(casters, p, to_light, distance)

    lookup = np.asarray(jax.jit(jax.vmap(shadow_map.visibility))(jnp.asarray(points)))
    shadowed = np.asarray(jax.vmap(exact)(jnp.asarray(points)))
    offsets = np.concatenate([np.eye(3), -np.eye(3)])
    texels = np.array([_texel_size(shadow_map, p) for p in points])
    perturbed = points[:, None, :] + 4.5 * texels[:, None, None] * offsets[None]
    near = np.asarray(jax.vmap(exact)(jnp.asarray(perturbed.reshape(-1, 3)))).reshape(len(points), 6)
    inside_caster = np.zeros(len(points), bool)
    for c in casters:
        lo, hi = (np.asarray(b) for b in c.bounds())
        inside_caster |= np.all((points >= lo) & (points <= hi), axis=1)
    decided = ~inside_caster & np.all(near == shadowed[:, None], axis=1)
    wrong = decided & (np.abs(lookup - np.where(shadowed, 0.0, 1.0)) > 1e-9)  # PCF weights sum to 1 ± ulp
    assert decided.sum() > 400 and not wrong.any(), (decided.sum(), points[wrong], lookup[wrong], shadowed[wrong])
    assert 0 < shadowed.mean() < 0.9  # the casters do shadow part of the volume


def test_box_shadow_darkens_exactly_its_prism():
    """A horizontal ray through fog under a box lit by a slanted sun loses exactly the in-scattering of the
    shadow prism: against a float64 quadrature of the single-scattering integral with the analytic prism."""
    to_light = _unit([0.3, 0.0, 1.0])
    beta, absorption, g = 0.02, 0.002, 0.4
    media = [{"kind": "box_fog", "min": [-50, -50, 0], "max": [50, 50, 50], "beta": beta,
              "absorption": absorption, "phase": {"kind": "hg", "g": g}}]
    box = {"kind": "box", "min": [-5, -5, 20], "max": [5, 5, 25]}
    light = {"kind": "directional", "to_light": list(to_light), "irradiance": 1.0, "shadow_map_resolution": 512}
    origin, direction = np.array([-60.0, 0.0, 10.0]), np.array([1.0, 0.0, 0.0])

    def march(geometry):
        scene = scatter_jax.load_scene(_doc([light], geometry, media), dtype=F64)
        maps = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters, scene.shadow_map_resolutions)
        radiance, *_ = jax.jit(lambda o, d: march_ray(scene.media, scene.lights, o, d, jnp.asarray(0.0, F64),
                                                      jnp.asarray(jnp.inf, F64), jnp.asarray(0.5, F64), 2048,
                                                      geometry=scene.geometry, shadow_maps=maps))(
            jnp.asarray(origin), jnp.asarray(direction))
        return float(radiance[0])

    # Quadrature: x along the ray inside the fog; the prism on z = 10 is x + s·l_x ∈ [−5, 5] for the
    # s at which z = 10 + s·l_z ∈ [20, 25], i.e. x ∈ [−5 − 15 l_x/l_z, 5 − 10 l_x/l_z].
    sigma_t = beta + absorption
    x = np.linspace(-50.0, 50.0, 400001)
    light_path = np.minimum(40.0 / to_light[2], (50.0 - x) / to_light[0])
    cos_theta = to_light[0]
    phase = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * cos_theta) ** 1.5)
    integrand = np.exp(-sigma_t * (x + 50.0)) * beta * phase * np.exp(-sigma_t * light_path)
    ratio = to_light[0] / to_light[2]
    in_prism = (x >= -5 - 15 * ratio) & (x <= 5 - 10 * ratio)
    lit_expected = np.trapezoid(integrand * ~in_prism, x)
    open_expected = np.trapezoid(integrand, x)

    shadowed, unshadowed = march([box]), march([])
    np.testing.assert_allclose(unshadowed, open_expected, rtol=2e-3)
    np.testing.assert_allclose(shadowed, lit_expected, rtol=2e-3)
    assert shadowed < 0.93 * unshadowed  # the prism's share (10%) is large against the tolerance

    # Points: the map says shadow inside the analytic prism and light outside it, away from its faces.
    scene = scatter_jax.load_scene(_doc([light], [box], media), dtype=F64)
    (shadow_map,) = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters,
                                      scene.shadow_map_resolutions)
    rng = np.random.default_rng(5)
    z = rng.uniform(0, 19.5, 2000)
    px = rng.uniform(-20, 12, 2000)
    py = rng.uniform(-8, 8, 2000)
    s_low, s_high = (20 - z) / to_light[2], (25 - z) / to_light[2]
    x_low, x_high = -5 - s_high * to_light[0], 5 - s_low * to_light[0]
    inside = (px >= x_low) & (px <= x_high) & (np.abs(py) <= 5)
    margin = np.minimum(np.minimum(np.abs(px - x_low), np.abs(px - x_high)), np.abs(np.abs(py) - 5))
    clear = margin > 4 * float(max(shadow_map.extent_u, shadow_map.extent_v)) / 512
    vis = np.asarray(jax.vmap(shadow_map.visibility)(jnp.asarray(np.stack([px, py, z], -1))))
    assert clear.sum() > 1500
    np.testing.assert_allclose(vis[clear], np.where(inside[clear], 0.0, 1.0), rtol=0, atol=1e-9)


def test_light_shafts_through_a_gap_show():
    """Two roof slabs with a 4 m gap under an overhead sun: a horizontal ray along the gap sees the lit shaft,
    one under a slab sees (almost) none; a rendered image row across the gap peaks in its columns."""
    geometry = [{"kind": "box", "min": [-60, -60, 30], "max": [-2, 60, 32]},
                {"kind": "box", "min": [2, -60, 30], "max": [60, 60, 32]}]
    light = {"kind": "directional", "to_light": [0, 0, 1], "irradiance": 1.0, "shadow_map_resolution": 256}
    camera = {"position": [0, -45, 15], "look_at": [0, 0, 15], "fov_y_deg": 40, "width": 41, "height": 3,
              "far": 200}
    scene = scatter_jax.load_scene(_doc([light], geometry, camera=camera), dtype=F64)
    image = np.asarray(scatter_jax.render(scene, samples=64))[1, :, 0]
    centre, edge = image[20], image[[2, 38]]
    assert centre > 4 * edge.max()
    column = np.arange(41)
    assert set(column[image > 0.5 * centre]) <= set(range(15, 26))


def test_no_shadow_code_without_casters(monkeypatch):
    """Static specialisation: a scene without geometry, or a light none of whose casters it can reach, traces
    no shadow lookup; a light with casters does."""
    calls = []
    for cls in (shadows.OrthographicShadowMap, shadows.PerspectiveShadowMap, shadows.CubeShadowMap):
        original = cls.visibility
        monkeypatch.setattr(cls, "visibility", lambda self, p, _o=original: (calls.append(type(self)), _o(self, p))[1])
    point = {"kind": "point", "position": [0, 0, 10], "range": 15, "intensity": 10.0, "shadow_map_resolution": 16}
    far_box = [{"kind": "box", "min": [40, 40, 0], "max": [45, 45, 5]}]
    camera = {"position": [0, -60, 15], "look_at": [0, 0, 10], "width": 5, "height": 3}
    render = {"samples": 4}

    scene = scatter_jax.load_scene(dict(_doc([point], [], camera=camera), render=render), dtype=F64)
    eqx.filter_eval_shape(scatter_jax.render, scene)  # traces the render (what it would compile), runs nothing
    assert calls == [] and scene.shadow_casters == ((),)

    scene = scatter_jax.load_scene(dict(_doc([point], far_box, camera=camera), render=render), dtype=F64)
    eqx.filter_eval_shape(scatter_jax.render, scene)  # traces the render (what it would compile), runs nothing
    assert calls == [] and scene.shadow_casters == ((),)

    near_box = [{"kind": "box", "min": [-2, -2, 0], "max": [2, 2, 4]}]
    scene = scatter_jax.load_scene(dict(_doc([dict(point, shadow_map_resolution=0)], near_box, camera=camera),
                                        render=render), dtype=F64)
    eqx.filter_eval_shape(scatter_jax.render, scene)  # resolution 0: shadows turned off
    assert calls == [] and scene.shadow_casters == ((),)

    scene = scatter_jax.load_scene(dict(_doc([point], near_box, camera=camera), render=render), dtype=F64)
    eqx.filter_eval_shape(scatter_jax.render, scene)  # traces the render (what it would compile), runs nothing
    assert calls and set(calls) == {shadows.CubeShadowMap} and scene.shadow_casters == ((0,),)


def _gradient_scene():
    lights = [{"kind": "directional", "to_light": [0.2, 0.3, 0.9], "irradiance": [1.0, 0.9, 0.8],
               "shadow_map_resolution": 32},
              {"kind": "spot", "position": [0, 0, 40], "direction": [0, 0, -1], "half_angle_deg": 30, "range": 45,
               "intensity": [300, 250, 200], "shadow_map_resolution": 32}]
    geometry = [{"kind": "ground", "height": 0.0, "albedo": 0.3},
                {"kind": "box", "min": [-8, -8, 20], "max": [6, 4, 24], "albedo": 0.5}]
    camera = {"position": [0, -60, 12], "look_at": [0, 0, 12], "width": 4, "height": 3}
    doc = _doc(lights, geometry, camera=camera)
    doc["render"] = {"samples": 16}
    return scatter_jax.load_scene(doc, dtype=F64)


FIELDS = {"beta": lambda s: s.media[0].beta, "g": lambda s: s.media[0].phase.g, "rho": lambda s: s.media[0].rho}


@pytest.mark.parametrize("field", ["rho", pytest.param("beta", marks=pytest.mark.slow),
                                   pytest.param("g", marks=pytest.mark.slow)])
def test_gradients_with_lights_and_shadows_match_finite_differences(field):
    scene = _gradient_scene()
    where = FIELDS[field]
    weights = jnp.asarray(np.random.default_rng(8).uniform(0.2, 1.8, (3, 4, 3)))

    def loss(x):
        return jnp.sum(weights * scatter_jax.render(eqx.tree_at(where, scene, jnp.asarray(x, F64))))

    x0 = np.asarray(where(scene))
    value_and_grad = jax.jit(jax.value_and_grad(loss))  # one compilation for the gradient and the differences
    grad = np.asarray(value_and_grad(jnp.asarray(x0))[1])
    numeric = central_difference(lambda x: value_and_grad(jnp.asarray(x))[0], x0,
                                 1e-5 * float(np.max(np.abs(x0))))
    assert np.all(np.isfinite(grad)) and np.all(np.abs(numeric) > 0)
    assert relative_error(grad, numeric) <= 1e-5


@pytest.mark.slow
def test_shadowed_fog_matches_the_path_tracer():
    """Single scattering in box fog under a box occluder and a spot light whose cone a box cuts: the march
    with shadow maps against the project's path tracer (its NEE ray-casts the same boxes exactly), per pixel
    within 4.5 standard errors and in the image mean within 3%."""
    lights = [{"kind": "directional", "to_light": [0.3, 0.1, 0.9], "irradiance": 1.0, "shadow_map_resolution": 256},
              {"kind": "spot", "position": [20, 0, 45], "direction": [0, 0, -1], "half_angle_deg": 25, "range": 50,
               "intensity": 200.0, "shadow_map_resolution": 256}]
    geometry = [{"kind": "box", "min": [-60, -60, 40], "max": [4, 60, 42], "albedo": 0.0},
                {"kind": "box", "min": [16, -3, 30], "max": [24, 3, 32], "albedo": 0.0}]
    camera = {"position": [0, -90, 15], "look_at": [4, 0, 15], "fov_y_deg": 50, "width": 12, "height": 8}
    doc = _doc(lights, geometry, camera=camera)
    doc["render"] = {"samples": 256, "supersample": 2}
    scene = scatter_jax.load_scene(doc, dtype=F64)
    marched = np.asarray(scatter_jax.render(scene))
    layers = pathtrace_layers(scene, spp=512, max_bounces=1, seed=3)
    traced, variance = np.asarray(layers["radiance"]), np.asarray(layers["variance"])
    # Pixels whose fog is all in shadow, or barely grazed, get no light in 512 paths (zero variance): there
    # the march must be dark too.
    seen = variance > 0
    z = np.abs(marched - traced)[seen] / np.sqrt(variance[seen] + (1e-3 * marched[seen]) ** 2)
    assert seen.mean() > 0.4 and np.all(z < 4.5), (seen.mean(), z.max())
    assert np.all(marched[~seen] < 2e-3 * marched.max())
    np.testing.assert_allclose(marched.mean(), traced.mean(), rtol=0.03)
    # The occluders matter here: without them the march is brighter by far more than the tolerance.
    open_scene = dataclasses.replace(scene, shadow_casters=((), ()))
    assert np.asarray(scatter_jax.render(open_scene)).mean() > 1.3 * marched.mean()


def test_shadow_map_resolution_is_checked_and_the_street_rho_override_works(tmp_path):
    with pytest.raises(scatter_jax.SceneError, match=r"lights\[0\]\.shadow_map_resolution: 4 is below 8 texels"):
        scatter_jax.load_scene(_doc([dict(LIGHTS["spot"], shadow_map_resolution=4)], CASTERS))
    from conftest import scene_document

    from scatter_jax.schema._schema import set_key_path

    for key in ("media[0].rho", "media.0.rho"):
        document = scene_document("fig10_street")
        set_key_path(document, key, 0.1)
        assert scatter_jax.load_scene(document).document["media"][0]["rho"] == 0.1
