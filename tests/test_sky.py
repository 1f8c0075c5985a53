"""The scene's Hošek–Wilkie sky: seen through the media in front, units, and its limits."""

import copy
import math

import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj
from fitting.targets import hosek_wilkie_target, parse_hosek_spec
from scatter_jax.sky import hosek_wilkie

SUN = [0.0, math.cos(math.radians(30)), math.sin(math.radians(30))]
SCENE = {
    "camera": {"position": [0, 0, 0], "look_at": [0, 0.3, 1], "up": [0, 1, 0], "fov_y_deg": 60,
               "width": 6, "height": 5},
    "media": [{"kind": "box_fog", "min": [-1e4, -1e4, -10], "max": [1e4, 1e4, 40], "beta": 0.0,
               "absorption": 0.01}],
    "lights": [{"kind": "directional", "to_light": SUN}],
    "sky": {"kind": "hosek_wilkie", "turbidity": 4, "albedo": 0.2, "scale": 2.0},
}


def test_sky_is_attenuated_by_the_medium_in_front():
    scene = sj.load_scene(SCENE, dtype=jnp.float64)
    image = np.asarray(sj.render(scene, samples=4))
    directions = np.asarray(scene.camera.rays(1)[0])[:, :, 0]
    sky = np.asarray(hosek_wilkie.radiance(jnp.asarray(directions), jnp.asarray(SUN), 4.0, 0.2))
    path = (40.0 - 0.1 / (directions @ np.asarray(scene.camera.frame()[0]))[..., None] * directions[..., 2:]) \
        / directions[..., 2:]
    expected = 2.0 * hosek_wilkie.MITSUBA_RGB_SCALE * sky * np.exp(-0.01 * path)
    np.testing.assert_allclose(image, expected, rtol=1e-9)


def test_rgb_and_spectral_skies_agree():
    document = copy.deepcopy(SCENE)
    document["media"][0]["absorption"] = 0.0
    rgb = np.asarray(sj.render(sj.load_scene(document), samples=2))
    document["render"] = {"spectral": {"wavelengths": 16}}
    spectral = np.asarray(sj.render(sj.load_scene(document), samples=2))
    # The model's RGB tables against its spectral tables through the CIE observer: luminance agrees (0.4%
    # measured); the red channel differs by ~20% (the tables end at 720 nm, and the model's RGB primaries are
    # not sRGB's), so only luminance is compared.
    luminance = np.array([0.2126, 0.7152, 0.0722])
    assert spectral.mean(axis=(0, 1)) @ luminance == pytest.approx(rgb.mean(axis=(0, 1)) @ luminance, rel=0.03)


def test_sun_below_the_horizon_is_an_error():
    document = copy.deepcopy(SCENE)
    document["lights"][0]["to_light"] = [0, 1, -0.05]
    with pytest.raises(sj.SceneError, match="sky.kind: the Hosek–Wilkie sky is defined only for the sun above"):
        sj.load_scene(document)
    document["lights"][0]["to_light"] = SUN
    document["sky"]["turbidity"] = 12
    with pytest.raises(sj.SceneError, match=r"sky.turbidity: 12 is outside \[1, 10\]"):
        sj.load_scene(document)


def test_hosek_target_leaves_out_the_ground():
    document = copy.deepcopy(SCENE)
    document["camera"] = {"kind": "fisheye", "position": [0, 0, 2], "look_at": [0, 1, 2], "up": [0, 0, 1],
                          "fov_deg": 180, "width": 9, "height": 9}
    target = hosek_wilkie_target("hosek:turbidity=3,albedo=0.1", sj.load_scene(document))
    assert np.isnan(target[-1]).all() and np.isnan(target[0, 0]).all()  # ground, outside the circle
    assert np.isfinite(target[1, 4]).all() and (target[1, 4] > 0).all()  # sky
    with pytest.raises(sj.SceneError, match="turbidity 11 is outside"):
        parse_hosek_spec("hosek:turbidity=11")
    with pytest.raises(sj.SceneError, match="expected hosek:turbidity=T,albedo=A"):
        parse_hosek_spec("hosek:turb=3")


def test_hosek_target_takes_the_sun_from_the_first_directional_light():
    """Not from lights[0] when that is a point light; a scene with no directional light is an error."""
    document = copy.deepcopy(SCENE)
    del document["sky"]
    point = {"kind": "point", "position": [0.0, 5.0, 3.0], "intensity": [10.0, 10.0, 10.0], "range": 20.0}
    spec = "hosek:turbidity=3,albedo=0.1"
    expected = hosek_wilkie_target(spec, sj.load_scene(document))
    document["lights"] = [point, {"kind": "directional", "to_light": SUN}]
    np.testing.assert_array_equal(hosek_wilkie_target(spec, sj.load_scene(document)), expected)
    document["lights"] = [point]
    with pytest.raises(sj.SceneError, match="lights: the scene has no directional light") as info:
        hosek_wilkie_target(spec, sj.load_scene(document))
    assert "\n" not in str(info.value)
