"""Targets that are models rather than images: `hosek:turbidity=T,albedo=A` renders the Hošek–Wilkie sky
through a scene's camera (sun from its first directional light; units as `scatter_jax.sky`). Pixels whose
rays point at or below the horizon are NaN, so a fit leaves them out."""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from scatter_jax.lights import first_directional_index
from scatter_jax.schema._schema import SceneError
from scatter_jax.sky import hosek_wilkie


def parse_hosek_spec(spec: str) -> dict:
    values = {"turbidity": None, "albedo": 0.1}
    for item in filter(None, spec[len("hosek:"):].split(",")):
        key, sep, text = item.partition("=")
        if key not in values or not sep:
            raise SceneError(f"{spec}: expected hosek:turbidity=T,albedo=A")
        try:
            values[key] = float(text)
        except ValueError:
            raise SceneError(f"{spec}: {key} {text!r} is not a number") from None
    if values["turbidity"] is None:
        raise SceneError(f"{spec}: turbidity is required")
    if not 1 <= values["turbidity"] <= 10:
        raise SceneError(f"{spec}: turbidity {values['turbidity']:g} is outside [1, 10]")
    if not 0 <= values["albedo"] <= 1:
        raise SceneError(f"{spec}: albedo {values['albedo']:g} is outside [0, 1]")
    return values


@eqx.filter_jit
def _model_radiance(camera, supersample, sun, turbidity, albedo):
    """The camera's sub-rays and the model's RGB radiance along them, in one compiled call (eagerly, each of
    their few dozen operations compiled on its own: 3 s of a fit's start)."""
    directions, _, _, valid = camera.rays(supersample)
    radiance = hosek_wilkie.radiance(directions.astype(jnp.float32), sun, turbidity, albedo)
    return radiance * hosek_wilkie.MITSUBA_RGB_SCALE, directions[..., 2], valid


def hosek_wilkie_target(spec: str, scene, supersample: int = 2) -> np.ndarray:
    """(H, W, 3) Hošek–Wilkie radiance seen by the scene's camera; NaN where any sub-ray is below the
    horizon."""
    values = parse_hosek_spec(spec)
    index = first_directional_index(scene.lights)
    if index is None:
        raise SceneError(f"{spec}: lights: the scene has no directional light to take the sun's direction from")
    sun = np.asarray(scene.lights[index].to_light, float)
    if math.asin(max(-1.0, min(1.0, sun[2]))) < 0:
        raise SceneError(f"{spec}: the sun (lights[{index}].to_light) is below the horizon; the model needs it "
                         "above")
    radiance, up, valid = _model_radiance(scene.camera, supersample, jnp.asarray(sun, jnp.float32),
                                          jnp.asarray(values["turbidity"], jnp.float32),
                                          jnp.asarray(values["albedo"], jnp.float32))
    radiance = np.asarray(radiance, float)
    above = (np.asarray(up) > 0) & np.asarray(valid)
    image = radiance.mean(axis=2)
    keep = above.all(axis=2)
    return np.where(keep[..., None], image, np.nan)
