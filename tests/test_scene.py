"""Scene files: defaults, validation messages that name the key path, overrides."""

import copy
import json
import warnings

import jax.numpy as jnp
import pytest

import scatter_jax as sj
from scatter_jax.schema._schema import SceneError, set_key_path, split_key_path

BOX = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "up": [0, 0, 1],
               "fov_y_deg": 50, "width": 8, "height": 6},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50],
               "beta": 0.015, "absorption": 0.002, "rho": 1.0, "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 16},
}


def with_change(path, value):
    document = copy.deepcopy(BOX)
    set_key_path(document, path, value)
    return document


def error_of(document):
    with pytest.raises(SceneError) as info:
        sj.load_scene(document)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_defaults_are_filled_in():
    scene = sj.load_scene(BOX)
    doc = scene.document
    assert doc["camera"]["kind"] == "pinhole"
    assert doc["camera"]["near"] == 0.1 and doc["camera"]["far"] is None
    assert doc["render"]["supersample"] == 1 and doc["render"]["jitter"] == "none"
    assert doc["media"][0]["phase"] == {"kind": "hg", "g": 0.55}
    atmosphere = sj.load_scene(with_change("media", [{"kind": "earth_atmosphere"}])).document["media"][0]
    assert atmosphere["rayleigh"]["beta"] == [5.802e-6, 13.558e-6, 33.1e-6]
    assert atmosphere["mie"]["phase"] == {"kind": "cornette_shanks", "g": 0.8}
    assert atmosphere["ozone"]["centre"] == 25e3 and atmosphere["planet_radius"] == 6360e3


def test_render_overrides_accumulate():
    """A second `with_render_options` keeps the first one's overrides (it used to rebuild the options from the
    file's render section alone, so `samples=256` then `chunk_rays=1024` rendered 64 samples)."""
    from scatter_jax.scene import with_render_options

    scene = with_render_options(with_render_options(sj.load_scene(BOX), samples=8, closed_form=False),
                                chunk_rays=512)
    assert (scene.options.samples, scene.options.closed_form, scene.options.chunk_rays) == (8, False, 512)
    assert scene.document["render"]["samples"] == 8


def test_normalised_document_round_trips():
    scene = sj.load_scene(BOX)
    again = sj.load_scene(json.loads(json.dumps(scene.document)))
    assert again.document == scene.document
    assert again.sha256 == scene.sha256


@pytest.mark.parametrize("path, value, expected", [
    ("media[0].phase.g", 1.3, "media[0].phase.g: 1.3 is outside [-0.999, 0.999]"),
    ("media[0].beta", -1.0, "media[0].beta: -1.0 is outside [0, inf]"),
    ("media[0].beta", [0.1, "x", 0.2], "media[0].beta[1]: expected a number"),
    ("media[0].bta", 0.1, "media[0].bta: unknown key (did you mean 'beta'?)"),
    ("media[0].kind", "box_fgo", "did you mean 'box_fog'?"),
    ("media[0].max", [50, -60, 50], "media[0].max: must exceed min on every axis (axis y"),
    ("camera.up", [0, 120, -10], "camera.up: [0.0, 120.0, -10.0] is parallel to the view direction"),
    ("camera.width", 6.5, "camera.width: expected an integer"),
    ("camera.fov_y_deg", 180, "camera.fov_y_deg: 180 is outside (0, 180)"),
    ("render.samples", 0, "render.samples: 0 is outside [1, 65536]"),
    ("render.scattering", "multi", "render.scattering: 'multi' is not one of 'single', 'multiple'"),
    ("lights[0].to_light", [0, 0, 0], "lights[0].to_light: must not be the zero vector"),
    ("media[0].phase.kind", "cornette_shanks", None),
])
def test_validation_messages_name_the_key(path, value, expected):
    document = with_change(path, value)
    if expected is None:
        sj.load_scene(document)
        return
    assert expected in error_of(document)


def test_cornette_shanks_range_is_the_papers():
    document = with_change("media[0].phase", {"kind": "cornette_shanks", "g": -0.8})
    assert "media[0].phase.g: -0.8 is outside [-0.75, 0.99]" in error_of(document)


def test_non_finite_and_missing():
    assert "is not finite" in error_of(with_change("media[0].rho", float("nan")))
    document = copy.deepcopy(BOX)
    del document["camera"]["look_at"]
    assert error_of(document) == "camera.look_at: is required"
    assert "media: needs at least 1 entry" in error_of(with_change("media", []))


def test_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(SceneError, match=r"bad.json: invalid JSON at line 1"):
        sj.load_scene(bad)
    with pytest.raises(SceneError, match=r"missing.json: cannot read"):
        sj.load_scene(tmp_path / "missing.json")
    good = tmp_path / "scene.json"
    good.write_text(json.dumps(with_change("media[0].phase.g", 2.0)))
    with pytest.raises(SceneError, match=r"scene.json: media\[0\].phase.g: 2.0 is outside"):
        sj.load_scene(good)


def test_key_paths():
    assert split_key_path("media[0].phase.g") == ["media", 0, "phase", "g"]
    assert split_key_path("a[1][2].b") == ["a", 1, 2, "b"]
    with pytest.raises(SceneError, match="media\\[3\\]: no such key"):
        set_key_path(copy.deepcopy(BOX), "media[3].beta", 1.0)


def test_render_overrides_are_validated():
    scene = sj.load_scene(BOX)
    with pytest.raises(SceneError, match="render.samples"):
        sj.render(scene, samples=-1)
    with pytest.raises(SceneError, match="render.bogus: unknown key"):
        sj.render(scene, bogus=1)


def test_traced_numbers_and_dtype():
    scene = sj.load_scene(BOX, dtype=jnp.float32)
    assert scene.media[0].beta.dtype == jnp.float32
    assert scene.media[0].phase.g.dtype == jnp.float32
    assert scene.media[0].beta.shape == (3,)
    spectral = sj.load_scene(with_change("render.spectral", {"wavelengths": 8}))
    assert spectral.media[0].beta.shape == (8,)
    assert spectral.channels_to_rgb.shape == (8, 3)


def test_rayleigh_beta_in_spectral_mode_warns_that_it_is_ignored():
    """Spectral mode computes Rayleigh scattering from the wavelengths: a given rayleigh.beta is not used."""
    document = with_change("media", [{"kind": "box_fog", "min": [-1, -1, -1], "max": [1, 1, 1], "beta": 0.01},
                                     {"kind": "earth_atmosphere", "rayleigh": {"beta": [1e-5, 2e-5, 3e-5]}}])
    spectral = copy.deepcopy(document)
    spectral["render"]["spectral"] = {"wavelengths": 4}
    with pytest.warns(UserWarning, match=r"^media\[1\]\.rayleigh\.beta: ignored in spectral mode") as record:
        sj.load_scene(spectral)
    assert len(record) == 1 and "\n" not in str(record[0].message)
    assert record[0].filename == __file__  # points at the caller's load_scene
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sj.load_scene(document)  # RGB mode uses it
        del spectral["media"][1]["rayleigh"]["beta"]
        sj.load_scene(spectral)  # nothing given, nothing ignored
