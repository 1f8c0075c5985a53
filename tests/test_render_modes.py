"""Render modes: spectral against RGB, camera kinds, jitter, the sun's disk, the default scene."""

import copy
import json
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]
BOX = json.loads((ROOT / "data/scenes/box_fog.json").read_text())
BOX["camera"].update(width=16, height=12)


def test_grey_fog_is_the_same_in_spectral_and_rgb():
    document = copy.deepcopy(BOX)
    document["lights"][0]["irradiance"] = 1.0
    rgb = np.asarray(sj.render(sj.load_scene(document)))
    document["render"]["spectral"] = {"wavelengths": 16}
    spectral = np.asarray(sj.render(sj.load_scene(document)))
    # A flat spectrum maps to white within colour-science's rounding (~2e-4).
    np.testing.assert_allclose(spectral, rgb, rtol=1e-3, atol=1e-7)


def test_default_scene_is_finite_and_shows_sky_ground_and_fog():
    document = json.loads((ROOT / "data/scenes/default.json").read_text())
    document["camera"].update(width=32, height=18)
    layers = sj.render_layers(sj.load_scene(document), samples=32)
    radiance = np.asarray(layers["radiance"])
    depth = np.asarray(layers["depth"])
    assert np.all(np.isfinite(radiance)) and radiance.min() >= 0
    assert np.isinf(depth[0]).all() and np.isfinite(depth[-1]).all()  # sky at the top, ground below
    sky = radiance[0].mean(axis=0)
    assert sky[2] > sky[0]  # a blue sky overhead


@pytest.mark.parametrize("kind, extra", [("fisheye", {"fov_deg": 180}), ("equirectangular", {})])
def test_wide_cameras(kind, extra):
    document = copy.deepcopy(BOX)
    document["camera"] = {"kind": kind, "position": [0, 0, 0], "look_at": [0, 0, 1], "up": [0, 1, 0],
                          "width": 16, "height": 16, **extra}
    image = np.asarray(sj.render(sj.load_scene(document)))
    assert np.all(np.isfinite(image)) and image.max() > 0
    if kind == "fisheye":
        assert np.all(image[0, 0] == 0)  # outside the image circle
        assert np.all(image[8, 8] > 0)


def test_jitter_changes_samples_not_the_mean():
    march = {"samples": 8, "closed_form": False}  # the box would be integrated exactly, with no samples to jitter
    plain = np.asarray(sj.render(sj.load_scene(BOX), **march))
    for mode in ("white", "bayer", "blue"):
        jittered = np.asarray(sj.render(sj.load_scene(BOX), jitter=mode, **march))
        assert not np.allclose(jittered, plain)
        assert abs(jittered.mean() / plain.mean() - 1) < 0.02
    same = np.asarray(sj.render(sj.load_scene(BOX), jitter="white", seed=3, **march))
    again = np.asarray(sj.render(sj.load_scene(BOX), jitter="white", seed=3, **march))
    np.testing.assert_array_equal(same, again)


def test_sun_disk_radiance():
    """A ray through the disk of a sun with no medium in its way sees irradiance / (2π(1 − cos α))."""
    document = copy.deepcopy(BOX)
    document["media"][0].update(min=[-50, -50, -50], max=[-40, -40, -40])  # out of view
    document["camera"] = {"position": [0, 0, 0], "look_at": [0, 0, 1], "up": [0, 1, 0],
                          "fov_y_deg": 2, "width": 3, "height": 3}
    document["lights"][0].update(to_light=[0, 0, 1], irradiance=1.0, angular_radius_deg=5.0)
    image = np.asarray(sj.render(sj.load_scene(document, dtype=jnp.float64)))
    expected = 1.0 / (2 * math.pi * (1 - math.cos(math.radians(5.0))))
    np.testing.assert_allclose(image, expected, rtol=1e-9)


def test_blue_noise_has_little_low_frequency_energy():
    from scatter_jax.post import _noise as noise

    def low_frequency_fraction(x):
        power = np.abs(np.fft.fft2(x - x.mean())) ** 2
        k = np.fft.fftfreq(x.shape[0])
        radius = np.hypot(k[:, None], k[None, :])
        return power[(radius > 0) & (radius < 0.15)].sum() / power.sum()

    blue = noise.blue_noise()
    assert blue.shape == (64, 64) and len(np.unique(blue)) == 64 * 64  # a permutation of the ranks
    assert 0 < blue.min() and blue.max() < 1
    white = np.random.default_rng(0).random((64, 64))
    assert low_frequency_fraction(blue) < 0.01 * low_frequency_fraction(white)
    np.testing.assert_array_equal(noise.void_and_cluster(), blue)  # deterministic: the cache is reproducible


def test_jitter_offsets_stay_below_one_step_and_frames_shift():
    from scatter_jax.post import _noise as noise

    for kind in ("bayer", "white", "blue"):
        texture = noise.jitter_texture(kind, 37, 70, seed=1, frame=3)
        assert texture.shape == (37, 70) and texture.min() >= 0 and texture.max() < 1
    first = noise.jitter_texture("blue", 8, 8, frame=0)
    second = noise.jitter_texture("blue", 8, 8, frame=1)
    np.testing.assert_allclose(np.mod(second - first, 1.0), noise.GOLDEN_RATIO_CONJUGATE, atol=1e-12)
