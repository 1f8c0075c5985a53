"""Light sources and the part of a view ray each one lights (the paper's sec. III.C).

- `DirectionalLight` (the sun): its interval is the whole view ray between the near and far planes, clipped to
  the media (Eq. 10–16).
- `PointLight`: isotropic intensity I (W/sr) with inverse-square falloff inside a sphere of radius `range_m`
  (the paper's r), nothing beyond; its interval is the ray–sphere chord (Eq. 17–19).
- `SpotLight`: intensity I inside a hard-edged cone of half-angle θ and height h along its axis (the paper's
  0 ≤ |VA| cos θ ≤ h), none outside; its interval is the ray–cone chord (Eq. 20–22).

A positional light's chord gets `samples` segments of its own, spaced equiangularly as seen from the light
(Kulla & Fajardo 2012, "Importance Sampling Techniques for Path Tracing in Participating Media"): each
segment subtends the same angle, so the 1/r² peak of a ray passing near the light is resolved.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from scatter_jax.geometry._intersect import ray_cone, ray_sphere

# The sun's spectral irradiance at the top of the atmosphere at 680, 550 and 440 nm (W m⁻² nm⁻¹), the
# values Bruneton (2017, "Precomputed Atmospheric Scattering: a New Implementation") interpolates from the
# solar spectrum of Wehrli/ASTM E-490 for his RGB mode. Each channel is the spectral value at its wavelength.
SUN_IRRADIANCE_RGB = (1.474, 1.8504, 1.91198)


class Light(eqx.Module):
    """Interface: `positional` (static), `interval(origin, direction)`, `arriving(position)`.

    Static class constants: `kind` (the scene's name for it), `shadow_projection` (the shadow map that sees
    the scene from it: "orthographic", "perspective" or "cube").
    """

    positional = False
    kind: ClassVar[str] = "light"
    shadow_projection: ClassVar[str | None] = None

    def arriving(self, position):
        """(unit direction to the light (3,), irradiance (c,) on a plane facing it, distance or inf)."""
        raise NotImplementedError

    def without_disk(self) -> "Light":
        """The light without a disk visible to camera rays (itself where it has none)."""
        return self

    def reach_radius_m(self) -> float:
        """The radius (m) of a sphere about `position` that holds what a positional light lights (concrete)."""
        raise NotImplementedError(f"{type(self).__name__} has no finite reach")


class DirectionalLight(Light):
    """A light at infinity: unit `to_light` (point → light), `irradiance` (per channel) on a plane facing it.

    `angular_radius_rad` > 0 makes its disk visible to camera rays that leave the scene, with radiance
    irradiance / Ω, Ω = 2π(1 − cos α) (a uniform disk; the sun's is about 0.2666°).
    """

    to_light: Float[Array, "3"]
    irradiance: Float[Array, " c"]
    angular_radius_rad: Float[Array, ""] | None = None
    kind: ClassVar[str] = "directional"
    shadow_projection: ClassVar[str] = "orthographic"

    def arriving(self, position):
        return self.to_light, self.irradiance, jnp.asarray(jnp.inf, position.dtype)

    def without_disk(self):
        return dataclasses.replace(self, angular_radius_rad=None)

    def disk_radiance(self, direction):
        """Radiance (c,) of the light's disk seen along unit `direction`; 0 outside the disk or without one."""
        if self.angular_radius_rad is None:
            return jnp.zeros_like(self.irradiance)
        cos_alpha = jnp.cos(self.angular_radius_rad)
        solid_angle = 2.0 * math.pi * (1.0 - cos_alpha)
        inside = jnp.dot(direction, self.to_light) >= cos_alpha
        return jnp.where(inside, self.irradiance / solid_angle, 0.0)


def _inverse_square(intensity, position, light_position, min_distance):
    offset = light_position - position
    distance = jnp.sqrt(jnp.dot(offset, offset))
    # A sample exactly at the light would divide by 0; equiangular spacing never puts one there, but a ray
    # through the light itself may: clamp to a small fraction of the light's size.
    distance_safe = jnp.maximum(distance, min_distance)
    return offset / distance_safe, intensity / (distance_safe * distance_safe), distance, distance_safe


class PointLight(Light):
    position: Float[Array, "3"]
    intensity: Float[Array, " c"]
    range_m: Float[Array, ""]
    positional = True
    kind: ClassVar[str] = "point"
    shadow_projection: ClassVar[str] = "cube"

    def interval(self, origin, direction):
        return ray_sphere(origin, direction, self.position, self.range_m)

    def arriving(self, position):
        to_light, irradiance, distance, distance_safe = _inverse_square(
            self.intensity, position, self.position, 1e-6 * self.range_m)
        return to_light, jnp.where(distance <= self.range_m, irradiance, 0.0), distance_safe

    def centre(self):
        return self.position

    def reach_radius_m(self):
        return float(self.range_m)


class SpotLight(Light):
    position: Float[Array, "3"]
    axis: Float[Array, "3"]
    cos_half_angle: Float[Array, ""]
    range_m: Float[Array, ""]
    intensity: Float[Array, " c"]
    positional = True
    kind: ClassVar[str] = "spot"
    shadow_projection: ClassVar[str] = "perspective"

    def interval(self, origin, direction):
        return ray_cone(origin, direction, self.position, self.axis, self.cos_half_angle, self.range_m)

    def arriving(self, position):
        to_light, irradiance, distance, distance_safe = _inverse_square(
            self.intensity, position, self.position, 1e-6 * self.range_m)
        along = -jnp.dot(to_light, self.axis) * distance  # (x − apex)·axis
        inside = (along >= distance * self.cos_half_angle) & (along <= self.range_m)
        return to_light, jnp.where(inside, irradiance, 0.0), distance_safe

    def centre(self):
        return self.position

    def reach_radius_m(self):
        """The cone's bounding sphere about its apex: range / cos(half-angle)."""
        radius = float(self.range_m)
        return radius / max(float(self.cos_half_angle), 1e-6)


def equiangular_fractions(origin, direction, light_position, t0, t1, fractions):
    """Boundaries in [t0, t1] that split the chord into equal angles seen from the light (Kulla & Fajardo
    2012): t = t_c + D tan(θ0 + u(θ1 − θ0)), t_c the ray's closest approach, D its distance."""
    t_closest = jnp.dot(light_position - origin, direction)
    offset = origin + t_closest * direction - light_position
    distance = jnp.maximum(jnp.sqrt(jnp.dot(offset, offset)), 1e-6 * (jnp.abs(t1 - t0) + 1e-9))
    theta0 = jnp.arctan2(t0 - t_closest, distance)
    theta1 = jnp.arctan2(t1 - t_closest, distance)
    t = t_closest + distance * jnp.tan(theta0 + fractions * (theta1 - theta0))
    return jnp.clip(t, t0, t1)


def first_directional_index(lights) -> int | None:
    """The index of the first directional light in `lights` (the sun of a sky model or a composite), or None."""
    return next((i for i, light in enumerate(lights) if not light.positional), None)
