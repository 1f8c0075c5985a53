"""Ray intersections in numerically stable forms (distances in metres along unit directions).

Conventions: an interval is `(t_enter, t_exit)`; an empty one has `t_enter > t_exit`. Nothing here divides by
a quantity that can be zero, and masked branches feed finite values to `sqrt`, so gradients stay finite.
"""

from __future__ import annotations

import jax.numpy as jnp

_TINY_DIRECTION = 1e-20


def safe_reciprocal(x):
    """1/x with x pushed away from 0 (keeping its sign): slab tests need finite, huge values."""
    sign = jnp.where(x < 0, -1.0, 1.0).astype(x.dtype)
    return 1.0 / jnp.where(jnp.abs(x) < _TINY_DIRECTION, sign * _TINY_DIRECTION, x)


def safe_sqrt(x):
    """sqrt(max(x, 0)) whose gradient is 0, not NaN or Inf, where x ≤ 0 (the double-`where` pattern)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def ray_box(origin, direction, box_min, box_max):
    """Slab test: the ray's interval inside an axis-aligned box (empty when it misses)."""
    inv = safe_reciprocal(direction)
    t_a = (box_min - origin) * inv
    t_b = (box_max - origin) * inv
    t_enter = jnp.max(jnp.minimum(t_a, t_b))
    t_exit = jnp.min(jnp.maximum(t_a, t_b))
    return t_enter, t_exit


def ray_sphere_about_planet(origin, direction, planet_radius, sphere_radius):
    """Interval of a ray inside a sphere of radius `sphere_radius` centred at (0, 0, −planet_radius).

    The planet's frame puts the ground under the origin, so positions near the ground are small numbers.
    |o − c|² − R² is formed as |o|² + 2 o_z R_g − (R − R_g)(R + R_g), which does not cancel in float32
    (the naive form loses the metres of a camera 2 m above a 6360 km sphere), and the near root uses the
    stable quotient c/q (Numerical Recipes §5.6). Returns `(t_enter, t_exit, hit)`.
    """
    shell = sphere_radius - planet_radius
    b = jnp.dot(direction, origin) + direction[2] * planet_radius  # d·(o − c)
    c = (jnp.dot(origin, origin) + 2.0 * origin[2] * planet_radius
         - shell * (sphere_radius + planet_radius))
    disc = b * b - c
    hit = disc > 0
    root = safe_sqrt(disc)
    q = -(b + jnp.where(b < 0, -root, root))  # −b − sign(b)·sqrt(disc): no cancellation
    q_safe = jnp.where(jnp.abs(q) > 0, q, 1.0)
    t_a = jnp.where(jnp.abs(q) > 0, c / q_safe, 0.0)
    t_b = q
    t_enter = jnp.where(hit, jnp.minimum(t_a, t_b), jnp.inf)
    t_exit = jnp.where(hit, jnp.maximum(t_a, t_b), -jnp.inf)
    return t_enter, t_exit, hit


def altitude_above_planet(position, planet_radius):
    """|x − c| − R_g for c = (0, 0, −R_g), formed without cancellation: (|x|² + 2 z R_g)/(|x − c| + R_g)."""
    x, y, z = position[0], position[1], position[2]
    radius = jnp.sqrt(x * x + y * y + (z + planet_radius) ** 2)
    return (x * x + y * y + z * z + 2.0 * z * planet_radius) / (radius + planet_radius), radius
