r"""A straightforward JAX single-scattering marcher, as a tutorial writes it: the baseline of the speed/error
benchmarks (not part of the package).

It follows Scratchapixel's "Simulating the Colors of the Sky" and O'Neil's GPU Gems 2 ch. 16: along each view
ray, the whole interval from the near plane to where the media end (the atmosphere's exit, the ground, the fog
box's exit) is cut into `samples` equal steps; at the midpoint of each step an inner march of `light_steps`
equal midpoint steps toward the sun, up to where each medium ends (the top of the atmosphere, the box's exit),
gives the optical depth toward the light; a point whose sun ray hits the ground is in the planet's shadow and
gets no light. The view integral is the point (Riemann) sum
$L \approx \sum_i T(t_i)\,S(t_i)\,\Delta t + T_{end} L_{background}$, vmapped per pixel.

It uses only the media's public methods (`components()`, `densities(x)`, `view_interval`, `ground_distance`,
`ground_normal`) and the lights' (`irradiance`, `to_light`, `disk_radiance`), so the physics (phases,
coefficients, irradiance, ground albedo, sun disk, units) is the project's and the two converge to the same
image; what differs is only the discretisation. Two forms of the view transmittance in the point sum:

- `"midpoint"` (default): $T(t_i) = \exp(-\tau_{<i} - \sigma_i\Delta t/2)$, the transmittance at the sample.
- `"segment_end"`: Scratchapixel's code, which adds the whole current step to the optical depth before using
  it, $T = \exp(-\tau_{\le i})$ (first-order in Δt).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from scatter_jax.integrate._march import MAX_RAY_LENGTH_M

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from helpers import relative_rmse as relative_rmse  # noqa: E402  (tests/helpers.py, the one home; re-exported)

VIEW_TRANSMITTANCE_FORMS = ("midpoint", "segment_end")


def _interval(medium, origin, direction, t_min, t_max):
    """The medium's interval on the ray clipped to [t_min, t_max]; an empty one collapses to zero length."""
    t0, t1 = medium.view_interval(origin, direction)
    a = jnp.maximum(t0, t_min)
    a = jnp.where(jnp.isfinite(a), a, t_min)
    b = jnp.minimum(t1, t_max)
    b = jnp.where(jnp.isfinite(b) & (b > a), b, a)
    return a, b


def light_optical_depth(media, position, to_light, light_steps):
    """Optical depth (c,) from `position` toward the light: per medium, `light_steps` uniform midpoint steps
    over its interval on the light ray (to the top of the atmosphere, to the box's exit)."""
    depth = 0.0
    for medium in media:
        a, b = _interval(medium, position, to_light, jnp.zeros((), position.dtype), jnp.inf)
        b = jnp.minimum(b, a + MAX_RAY_LENGTH_M)
        step = (b - a) / light_steps
        s = a + (jnp.arange(light_steps, dtype=position.dtype) + 0.5) * step
        points = position + s[:, None] * to_light
        rho = jax.vmap(medium.densities)(points)
        for (beta, absorption, _), density in zip(medium.components(), rho):
            depth = depth + (beta + absorption) * (jnp.sum(density) * step)
    return depth


def in_shadow(media, position, to_light):
    """The planet's shadow: the ray toward the light hits the ground."""
    blocked = jnp.asarray(False)
    for medium in media:
        blocked = blocked | jnp.isfinite(medium.ground_distance(position, to_light))
    return blocked


def tutorial_ray(media, lights, origin, direction, t_near, t_far, samples, light_steps,
                 view_transmittance="midpoint", sky=None):
    """Radiance (c,) along one view ray."""
    dtype = origin.dtype
    channels = lights[0].irradiance.shape[0]
    t_ground = jnp.asarray(jnp.inf, dtype)
    for medium in media:
        t_ground = jnp.minimum(t_ground, medium.ground_distance(origin, direction))
    t_end = jnp.minimum(jnp.minimum(t_far, t_ground), t_near + MAX_RAY_LENGTH_M)
    # The whole interval where any medium is: from the first entry to the last exit.
    t_start, t_stop = jnp.asarray(jnp.inf, dtype), jnp.asarray(-jnp.inf, dtype)
    for medium in media:
        a, b = _interval(medium, origin, direction, t_near, t_end)
        nonempty = b > a
        t_start = jnp.where(nonempty, jnp.minimum(t_start, a), t_start)
        t_stop = jnp.where(nonempty, jnp.maximum(t_stop, b), t_stop)
    t_start = jnp.where(jnp.isfinite(t_start), t_start, t_near)
    t_stop = jnp.where(t_stop > t_start, t_stop, t_start)
    step = (t_stop - t_start) / samples

    # beta·phase(cos θ) per (light, component): constant along the ray for a directional light.
    weights = [[[None if phase is None else beta * phase(jnp.dot(direction, light.to_light))
                 for beta, _, phase in medium.components()] for medium in media] for light in lights]

    def body(carry, i):
        tau, radiance = carry
        position = origin + (t_start + (i + 0.5) * step) * direction
        extinction = jnp.zeros((channels,), dtype)
        rhos = []
        for medium in media:
            rho = medium.densities(position)
            rhos.append(rho)
            for (beta, absorption, _), density in zip(medium.components(), rho):
                extinction = extinction + (beta + absorption) * density
        source = jnp.zeros((channels,), dtype)
        for light, per_light in zip(lights, weights):
            scattered = jnp.zeros((channels,), dtype)
            for rho, component_weights in zip(rhos, per_light):
                for density, weight in zip(rho, component_weights):
                    if weight is not None:
                        scattered = scattered + weight * density
            t_light = jnp.exp(-light_optical_depth(media, position, light.to_light, light_steps))
            t_light = jnp.where(in_shadow(media, position, light.to_light), 0.0, t_light)
            source = source + light.irradiance * t_light * scattered
        if view_transmittance == "midpoint":
            transmittance = jnp.exp(-(tau + 0.5 * extinction * step))
            tau = tau + extinction * step
        else:  # Scratchapixel: the whole current step first
            tau = tau + extinction * step
            transmittance = jnp.exp(-tau)
        return (tau, radiance + transmittance * source * step), None

    init = (jnp.zeros((channels,), dtype), jnp.zeros((channels,), dtype))
    (tau, radiance), _ = jax.lax.scan(body, init, jnp.arange(samples, dtype=dtype))

    background = jnp.zeros((channels,), dtype)
    hits_ground = jnp.isfinite(t_ground) & (t_ground <= t_far)
    for medium in media:
        if hasattr(medium, "ground_albedo"):  # Lambertian ground, lit through the inner march
            point = origin + jnp.where(hits_ground, t_ground, 0.0) * direction
            normal = medium.ground_normal(point)
            irradiance = jnp.zeros((channels,), dtype)
            for light in lights:
                cosine = jnp.maximum(jnp.dot(normal, light.to_light), 0.0)
                t_light = jnp.exp(-light_optical_depth(media, point, light.to_light, light_steps))
                irradiance = irradiance + light.irradiance * cosine * t_light
            background = background + jnp.where(hits_ground, medium.ground_albedo / math.pi * irradiance, 0.0)
    escapes = ~jnp.isfinite(t_ground) & ~jnp.isfinite(t_far)
    for light in lights:
        background = background + jnp.where(escapes, light.disk_radiance(direction), 0.0)
    if sky is not None:
        background = background + jnp.where(escapes, sky.radiance(direction, lights[0].to_light), 0.0)
    return radiance + jnp.exp(-tau) * background


@eqx.filter_jit
def _render(scene, samples, light_steps, view_transmittance):
    camera = scene.camera
    sky = None if scene.sky is None else scene.sky.prepare(scene.lights[0].to_light)
    directions, near, far, valid = camera.rays(1)
    height, width = near.shape[:2]

    def one_ray(direction, t_near, t_far):
        return tutorial_ray(scene.media, scene.lights, camera.position, direction, t_near, t_far, samples,
                            light_steps, view_transmittance, sky)

    radiance = jax.vmap(one_ray)(directions.reshape(-1, 3), near.reshape(-1), far.reshape(-1))
    radiance = jnp.where(valid.reshape(-1)[:, None], radiance, 0.0)
    radiance = radiance.reshape(height, width, -1)
    if scene.channels_to_rgb is not None:
        radiance = radiance @ scene.channels_to_rgb
    return radiance


def render_tutorial(scene, samples, light_steps=16, view_transmittance="midpoint"):
    """Linear radiance (H, W, 3) of a parsed `scatter_jax` Scene by the tutorial marcher.

    `samples` uniform midpoint steps over each view ray's whole interval in the media, `light_steps` inner
    steps toward each light; `view_transmittance` as in the module docstring. One ray per pixel (the
    scene's supersample and jitter are ignored).
    """
    if view_transmittance not in VIEW_TRANSMITTANCE_FORMS:
        raise ValueError(f"view_transmittance: {view_transmittance!r} not in {VIEW_TRANSMITTANCE_FORMS}")
    return _render(dataclasses.replace(scene, document=None), int(samples), int(light_steps),
                   view_transmittance)


def convergence_check(document, width=32, height=18, samples=2048, light_steps=128):
    """Relative RMSE between the tutorial and the project, both at high sample counts in float64 (x64 must
    be enabled): their converged answers should agree (< 0.5%)."""
    import copy

    import scatter_jax as sj
    document = copy.deepcopy(document)
    document["camera"].update(width=width, height=height)
    scene = sj.load_scene(document, dtype=jnp.float64)
    project = sj.render(scene, samples=samples)
    tutorial = render_tutorial(scene, samples, light_steps)
    return {"width": width, "height": height, "samples": samples, "light_steps": light_steps,
            "relative_rmse": relative_rmse(tutorial, project)}
