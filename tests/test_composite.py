"""Colour synthesis (composite.py, the paper's Eq. 25–27): the curves against the equations as printed, the
stage on a render (identity cases, the blend rebuilt from the layers), the physical mode against closed forms
and an independent quadrature, no recompilation when its numbers change, and parse errors."""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scene_document

import scatter_jax
from scatter_jax import SceneError
from scatter_jax.pipeline._render import render_layers, trace_count
from scatter_jax.pipeline._sequence import scene_at
from scatter_jax.post import _composite as C

RNG = np.random.default_rng(7)


# --- the curves -------------------------------------------------------------------------------------------

def test_eq25_ambient_as_printed():
    h_total = 120.0
    for _ in range(20):
        h = RNG.uniform(0, h_total)
        t_start, t_end = sorted(RNG.uniform(0, 24, 2))
        t_cur = RNG.uniform(t_start, t_end)
        inc, stan = RNG.uniform(0, 1, 3), RNG.uniform(0, 1, 3)
        ratio = (t_cur - t_start) / (t_end - t_start)
        expected = h / (2 * h_total) * (1 - math.cos(ratio * 2 * math.pi)) * inc + stan
        tau = C.day_fraction(t_cur, t_start, t_end)
        got = C.ambient_colour(jnp.asarray(h), h_total, tau, jnp.asarray(inc), jnp.asarray(stan))
        np.testing.assert_allclose(got, expected, rtol=1e-12)
    # The negative-cosine curve peaks at mid-day and is C_stan at the ends of the range.
    assert np.allclose(C.ambient_colour(jnp.asarray(h_total), h_total, 0.5, jnp.ones(3), jnp.zeros(3)), 1.0)
    assert np.allclose(C.ambient_colour(jnp.asarray(h_total), h_total, 1.0, jnp.ones(3), jnp.zeros(3)), 0.0)


def test_eq26_sun_colour_as_printed():
    c0, c_end = RNG.uniform(0, 1, 3), RNG.uniform(0, 1, 3)
    for tau in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(C.sun_colour(tau, jnp.asarray(c0), jnp.asarray(c_end)),
                                   tau * c0 + (1 - tau) * c_end, rtol=1e-12)
    # V_s→f · V_v→f with V_s→f = −to_light: facing the sun through the fog centre gives 1, away 0 (clamped).
    to_light = jnp.asarray([0.0, 0.6, 0.8])
    assert float(C.sun_alignment(to_light, -to_light)) == pytest.approx(1.0)
    assert float(C.sun_alignment(to_light, to_light)) == 0.0
    side = jnp.asarray([1.0, 0.0, 0.0])
    assert float(C.sun_alignment(to_light, side)) == pytest.approx(0.0, abs=1e-15)


def test_eq27_blend_as_printed():
    fog, scene, sun, amb = (jnp.asarray(RNG.uniform(0, 1, (4, 3))) for _ in range(4))
    depth = jnp.asarray([1.0, 10.0, 49.9, jnp.inf])
    alpha, threshold = 0.3, 50.0
    got = np.asarray(C.blend(fog, scene, sun, amb, depth, alpha, threshold))
    for i, d in enumerate(np.asarray(depth)):
        expected = fog[i] if d < threshold else (1 - alpha) * (scene[i] + sun[i] + amb[i]) + alpha * fog[i]
        np.testing.assert_allclose(got[i], expected, rtol=1e-12)


def test_hemisphere_quadrature_is_exact_for_polynomials():
    directions, weights = C.hemisphere_quadrature(6, 12)
    assert np.allclose(np.linalg.norm(directions, axis=1), 1.0) and np.all(directions[:, 2] > 0)
    assert weights.sum() == pytest.approx(math.pi, rel=1e-12)                        # ∫ cos θ dω
    assert weights @ directions[:, 2] == pytest.approx(2 * math.pi / 3, rel=1e-12)   # ∫ cos² θ dω
    assert weights @ directions[:, 0] ** 2 == pytest.approx(math.pi / 4, rel=1e-12)  # ∫ sin²θ cos²φ cos θ dω


# --- the stage in a render --------------------------------------------------------------------------------

def _doc(composite=None, **camera):
    doc = scene_document("fig7a_directional")
    doc["camera"].update(width=12, height=8, **camera)
    doc["render"].update(samples=8, jitter="none")
    doc["render"].pop("blur", None)
    if composite is not None:
        doc["composite"] = composite
    return doc


@pytest.fixture(scope="module")
def plain():
    scene = scatter_jax.load_scene(_doc(), dtype=jnp.float64)
    return scene, {k: np.asarray(v) for k, v in render_layers(scene).items()}


def test_none_mode_and_identity_settings(plain):
    _, layers = plain
    for settings in ({"mode": "none"}, {"mode": "paper", "threshold_m": None}, {"mode": "paper", "alpha": 1.0}):
        scene = scatter_jax.load_scene(_doc(settings), dtype=jnp.float64)
        np.testing.assert_array_equal(np.asarray(render_layers(scene)["radiance"]), layers["radiance"])


def test_paper_mode_rebuilt_from_the_layers(plain):
    """α = 0, l = 0: every pixel is C_r + C_sun + C_amb. The box fog has no background (C_r = 0) and every
    ray leaves the scene (vertex at infinity, H_cur = H_total), so the image is the curves alone."""
    _, layers = plain
    settings = {"mode": "paper", "alpha": 0.0, "threshold_m": 0.0, "time_h": 9.0, "start_h": 6.0, "end_h": 18.0,
                "height_total_m": 80.0, "ambient_standard": [0.01, 0.02, 0.03],
                "ambient_increment": [0.2, 0.1, 0.05], "sun_colour_0": [0.5, 0.2, 0.1],
                "sun_colour_s_end": [0.1, 0.2, 0.4]}
    scene = scatter_jax.load_scene(_doc(settings), dtype=jnp.float64)
    got = np.asarray(render_layers(scene)["radiance"])
    assert np.all(np.isinf(layers["depth"]))
    irradiance = np.asarray(scene.lights[0].irradiance)
    scale = irradiance.mean() / math.pi
    tau = (9.0 - 6.0) / 12.0
    ambient = 0.5 * (1 - math.cos(2 * math.pi * tau)) * np.array([0.2, 0.1, 0.05]) + [0.01, 0.02, 0.03]
    sun = tau * np.array([0.5, 0.2, 0.1]) + (1 - tau) * np.array([0.1, 0.2, 0.4])
    directions = np.asarray(scene.camera.rays(1)[0][:, :, 0, :])
    to_light = np.asarray(scene.lights[0].to_light)
    alignment = np.maximum(directions @ to_light, 0.0)  # vertex at infinity: V̂_v→f = −w
    expected = scale * (ambient + sun * alignment[..., None])
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)


def test_paper_mode_sun_is_down_outside_the_day(plain):
    settings = {"mode": "paper", "alpha": 0.0, "threshold_m": 0.0, "time_h": 20.0,
                "ambient_standard": [0.01, 0.02, 0.03]}
    scene = scatter_jax.load_scene(_doc(settings), dtype=jnp.float64)
    got = np.asarray(render_layers(scene)["radiance"])
    scale = float(np.mean(scene.lights[0].irradiance)) / math.pi
    np.testing.assert_allclose(got, np.broadcast_to(scale * np.array([0.01, 0.02, 0.03]), got.shape), rtol=1e-12)


def test_changing_composite_numbers_does_not_recompile():
    scene = scatter_jax.load_scene(_doc({"mode": "paper"}), dtype=jnp.float64)
    first = np.asarray(render_layers(scene)["radiance"])
    before = trace_count()
    images = []
    for alpha, time_h, threshold in ((0.2, 8.0, 10.0), (0.9, 15.0, 300.0)):
        changed = eqx.tree_at(lambda s: (s.composite.alpha, s.composite.time_h, s.composite.threshold_m), scene,
                              tuple(jnp.asarray(x, jnp.float64) for x in (alpha, time_h, threshold)))
        changed = eqx.tree_at(lambda s: s.composite.ambient_standard, changed, jnp.asarray([0.1, 0.0, 0.2]))
        images.append(np.asarray(render_layers(changed)["radiance"]))
    assert trace_count() == before
    assert not np.allclose(images[0], first) and not np.allclose(images[0], images[1])


def test_composite_time_follows_the_scene_clock():
    doc = _doc({"mode": "paper"})
    doc["time"] = {"local": "07:30"}
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    assert float(scene.composite.time_h) == 7.5 and scene.composite.time_from_clock
    assert float(scene_at(scene, 16.25).composite.time_h) == 16.25
    fixed = dict(doc, composite={"mode": "paper", "time_h": 11.0})
    assert float(scene_at(scatter_jax.load_scene(fixed, dtype=jnp.float64), 16.25).composite.time_h) == 11.0


# --- the physical mode ------------------------------------------------------------------------------------

def test_physical_sun_colour_is_the_transmittance_through_the_box():
    """C_sun at the levels (heights base_m … base_m + H_total above the fog centre's x, y) is
    E·exp(−σ_t·s)/π, s the slant distance from there out of the box toward the sun."""
    doc = _doc({"mode": "physical", "levels": 2, "fog_centre": [0.0, 0.0, 20.0], "base_m": 5.0,
                "height_total_m": 30.0, "zenith_steps": 2, "azimuth_steps": 4, "samples": 8})
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)
    sun, _ = scene.composite.physical_colours(media, scene.lights, None)
    to_light = np.asarray(scene.lights[0].to_light)
    fog = doc["media"][0]
    sigma_t = fog["beta"] + fog["absorption"]
    for level, z in enumerate((5.0, 35.0)):
        # Leaves the box through the top z = 60 or the side x = 60 / y = 60, whichever comes first.
        exits = [(60.0 - z) / to_light[2], 60.0 / to_light[0], 60.0 / to_light[1]]
        expected = np.asarray(scene.lights[0].irradiance) * math.exp(-sigma_t * min(exits)) / math.pi
        np.testing.assert_allclose(np.asarray(sun)[level], expected, rtol=1e-9)


def test_physical_ambient_is_the_sky_irradiance():
    """Under a Hosek–Wilkie sky, through a negligible fog, C_amb·π is ∫ L_sky cos θ dω over the upper
    hemisphere: against a fine midpoint quadrature of the sky model written here."""
    doc = _doc({"mode": "physical", "levels": 1, "fog_centre": [0.0, 0.0, 1.0], "zenith_steps": 12,
                "azimuth_steps": 48, "samples": 2})
    doc["media"][0].update(beta=1e-12, absorption=0.0)
    doc["lights"][0]["to_light"] = [0.3, 0.5, 0.4]
    doc["sky"] = {"kind": "hosek_wilkie", "turbidity": 3.0}
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)
    sky = scene.sky.prepare(scene.lights[0].to_light)
    _, ambient = scene.composite.physical_colours(media, scene.lights, sky)
    n_theta, n_phi = 200, 400
    theta = (np.arange(n_theta) + 0.5) * (math.pi / 2 / n_theta)
    phi = (np.arange(n_phi) + 0.5) * (2 * math.pi / n_phi)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    directions = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    import jax
    radiance = np.asarray(jax.vmap(lambda d: sky.radiance(d, scene.lights[0].to_light))(jnp.asarray(directions)))
    weights = (np.cos(t) * np.sin(t)).reshape(-1) * (math.pi / 2 / n_theta) * (2 * math.pi / n_phi)
    expected = weights @ radiance / math.pi
    np.testing.assert_allclose(np.asarray(ambient)[0], expected, rtol=0.02)


def test_physical_mode_at_night_is_dark():
    doc = scene_document("default")
    doc["camera"].update(width=8, height=6)
    doc["render"]["samples"] = 8
    doc["time"] = {"local": "23:00", "date": "2026-06-21"}
    doc["composite"] = {"mode": "physical", "alpha": 0.0, "threshold_m": 0.0, "zenith_steps": 3,
                        "azimuth_steps": 6, "samples": 8}
    radiance = np.asarray(render_layers(scatter_jax.load_scene(doc, dtype=jnp.float32))["radiance"])
    assert np.all(np.isfinite(radiance)) and radiance.max() == 0.0


# --- parsing ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("settings, message", [
    ({"mode": "artistic"}, "composite.mode: 'artistic' is not one of"),
    ({"start_h": 18, "end_h": 6}, "composite.end_h: 6 must be after start_h"),
    ({"alpha": 1.5}, r"composite.alpha: 1.5 is outside \[0, 1\]"),
    ({"height_total_m": 0}, "composite.height_total_m: 0 is outside"),
    ({"ambient_standard": [0.1, 0.2]}, "composite.ambient_standard: expected a number or a list"),
    ({"levels": 0}, "composite.levels: 0 is outside"),
    ({"colour": 1}, "composite.colour: unknown key"),
])
def test_parse_errors(settings, message):
    with pytest.raises(SceneError, match=message):
        scatter_jax.load_scene(_doc(settings))


def test_composite_needs_the_sun():
    doc = _doc({"mode": "physical"})
    doc["lights"] = [{"kind": "point", "position": [0, 0, 10], "intensity": 1.0, "range": 20}]
    with pytest.raises(SceneError, match="composite.mode: 'physical' needs a directional light"):
        scatter_jax.load_scene(doc)
    doc["composite"] = {"mode": "none"}
    scatter_jax.load_scene(doc)
