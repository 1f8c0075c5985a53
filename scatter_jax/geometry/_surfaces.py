r"""Opaque surfaces: a ground plane, axis-aligned boxes and a bilinear heightfield (the scene's `"geometry"`).

Camera rays stop at the first surface they hit; the surface is lit as a Lambertian reflector,
$L = \frac{a}{\pi}\sum_l E_l \max(\mathbf n\cdot\mathbf l, 0)\,T_l\,V_l$, and seen through the medium in front
of it (it is part of the attenuated background, like the atmosphere's ground). Boxes and heightfields also
cast shadows into the fog (sec. III.E, see `shadows.py`); the ground plane does not: it can only hide what lies
below it, where no camera ray is marched.

Every surface answers `hit(origin, direction) -> (t, normal)`: the distance (m) along the unit direction to the
first intersection with t > 0 (inf on a miss) and the unit normal there, facing the ray's origin. Nothing
divides by a quantity that can be zero, so values and gradients stay finite on every ray.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from scatter_jax.geometry._intersect import safe_reciprocal, stable_quadratic_roots


class Surface(eqx.Module):
    """Interface: `albedo` (c,), `hit(origin, direction)`, `bounds()` (finite ones only), `casts_shadows`,
    `is_ground_plane` (the level plane z = `height_m` (m), which splits space into above and below)."""

    casts_shadows: ClassVar[bool] = True
    is_ground_plane: ClassVar[bool] = False

    def hit(self, origin, direction):
        raise NotImplementedError

    def bounds(self):
        """(lo (3,), hi (3,)): an axis-aligned box that holds the surface."""
        raise NotImplementedError


def _facing(normal, direction):
    """The normal flipped, where needed, to face against `direction` (toward the ray's origin)."""
    return jnp.where(jnp.dot(normal, direction) > 0, -normal, normal)


class Ground(Surface):
    """The plane z = `height_m`, seen from either side; casts no shadows (see the module docstring)."""

    height_m: Float[Array, ""]
    albedo: Float[Array, " c"]
    casts_shadows: ClassVar[bool] = False
    is_ground_plane: ClassVar[bool] = True

    def hit(self, origin, direction):
        gap = origin[2] - self.height_m
        toward = gap * direction[2] < 0
        # |gap|/|d_z|: the sign comes from `toward` alone, not from a d_z that XLA may round to ±0 (media.py).
        t = jnp.where(toward, jnp.abs(gap) * safe_reciprocal(jnp.abs(direction[2])), jnp.inf)
        up = jnp.array([0.0, 0.0, 1.0], origin.dtype)
        return t, jnp.where(gap >= 0, up, -up)


class Box(Surface):
    """A solid axis-aligned box [`box_min`, `box_max`] (m); a ray that starts inside it does not see it."""

    box_min: Float[Array, "3"]
    box_max: Float[Array, "3"]
    albedo: Float[Array, " c"]

    def hit(self, origin, direction):
        inv = safe_reciprocal(direction)
        t_a = (self.box_min - origin) * inv
        t_b = (self.box_max - origin) * inv
        t_low = jnp.minimum(t_a, t_b)
        t_enter = jnp.max(t_low)
        t_exit = jnp.min(jnp.maximum(t_a, t_b))
        hit = (t_enter <= t_exit) & (t_enter > 0)
        axis = jnp.argmax(t_low)
        normal = -jnp.sign(direction[axis]) * jax.nn.one_hot(axis, 3, dtype=origin.dtype)
        return jnp.where(hit, t_enter, jnp.inf), normal

    def bounds(self):
        return self.box_min, self.box_max


class Heightfield(Surface):
    r"""The bilinear surface $z = z_0 + h(x, y)$ over the rectangle [x0, x0 + size_x] × [y0, y0 + size_y].

    `heights` (ny, nx), ny, nx ≥ 2, holds h at the grid points $x_i = x_0 + i\,\Delta x$, $y_j = y_0 + j\,\Delta y$
    (row j, column i); between them h is bilinear in each cell, and nothing exists outside the rectangle.
    It is a solid terrain block: below the surface down to its lowest height, with vertical side walls, so a
    ray that enters the rectangle's column beneath the surface hits the wall (or the block's bottom) there.

    The intersection is exact: the ray is cut where it crosses grid lines, so each piece lies in one cell, where
    $z(t) - h(x(t), y(t))$ is a quadratic in t (bilinear in x, y, each linear in t). Its coefficients follow
    from three values on the piece, and the first root found over the pieces is the hit: no step can skip
    a thin ridge, and the cost is nx + ny + 2 pieces per ray (static).
    """

    origin: Float[Array, "3"]
    size: Float[Array, "2"]
    heights: Float[Array, "ny nx"]
    albedo: Float[Array, " c"]

    def _spacing(self):
        ny, nx = self.heights.shape
        return self.size[0] / (nx - 1), self.size[1] / (ny - 1)

    def _surface(self, x, y, i, j):
        """h at (x, y) from the bilinear polynomial of cell (i, j) (extrapolated outside it), and ∂h/∂x, ∂h/∂y."""
        dx, dy = self._spacing()
        u = (x - self.origin[0]) / dx - i
        v = (y - self.origin[1]) / dy - j
        h00, h10 = self.heights[j, i], self.heights[j, i + 1]
        h01, h11 = self.heights[j + 1, i], self.heights[j + 1, i + 1]
        h = h00 + (h10 - h00) * u + (h01 - h00) * v + (h11 - h10 - h01 + h00) * u * v
        dh_du = (h10 - h00) + (h11 - h10 - h01 + h00) * v
        dh_dv = (h01 - h00) + (h11 - h10 - h01 + h00) * u
        return h, dh_du / dx, dh_dv / dy

    def _cell(self, x, y):
        ny, nx = self.heights.shape
        dx, dy = self._spacing()
        i = jnp.clip(jnp.floor((x - self.origin[0]) / dx), 0, nx - 2).astype(jnp.int32)
        j = jnp.clip(jnp.floor((y - self.origin[1]) / dy), 0, ny - 2).astype(jnp.int32)
        return i, j

    def bounds(self):
        lo = jnp.stack([self.origin[0], self.origin[1], self.origin[2] + jnp.min(self.heights)])
        hi = jnp.stack([self.origin[0] + self.size[0], self.origin[1] + self.size[1],
                        self.origin[2] + jnp.max(self.heights)])
        return lo, hi

    def hit(self, origin, direction):
        ny, nx = self.heights.shape
        dx, dy = self._spacing()
        lo, hi = self.bounds()
        pad = 1e-6 * (jnp.abs(hi[2] - lo[2]) + self.size[0] + self.size[1])
        lo = lo - jnp.stack([0.0, 0.0, pad])
        hi = hi + jnp.stack([0.0, 0.0, pad])
        inv = safe_reciprocal(direction)
        t_a, t_b = (lo - origin) * inv, (hi - origin) * inv
        t_low = jnp.minimum(t_a, t_b)
        t_enter = jnp.max(t_low)
        t0 = jnp.maximum(t_enter, 0.0)
        t1 = jnp.maximum(jnp.min(jnp.maximum(t_a, t_b)), t0)
        # A ray that misses the bounds gets a huge, finite t1: keep the pieces finite for the arithmetic below.
        t1 = jnp.minimum(t1, t0 + 4.0 * (self.size[0] + self.size[1] + (hi[2] - lo[2])))
        crossings_x = (self.origin[0] + dx * jnp.arange(nx, dtype=origin.dtype) - origin[0]) * inv[0]
        crossings_y = (self.origin[1] + dy * jnp.arange(ny, dtype=origin.dtype) - origin[1]) * inv[1]
        ts = jnp.sort(jnp.concatenate([t0[None], jnp.clip(crossings_x, t0, t1), jnp.clip(crossings_y, t0, t1),
                                       t1[None]]))
        t_a, t_b = ts[:-1], ts[1:]
        t_mid = 0.5 * (t_a + t_b)
        mid = origin[None, :] + t_mid[:, None] * direction[None, :]
        i, j = jax.vmap(self._cell)(mid[:, 0], mid[:, 1])

        def gap(t):  # z(t) − z_0 − h(x(t), y(t)) with the piece's own cell polynomial
            p = origin[None, :] + t[:, None] * direction[None, :]
            h, _, _ = jax.vmap(self._surface)(p[:, 0], p[:, 1], i, j)
            return p[:, 2] - self.origin[2] - h

        f0, fm, f1 = gap(t_a), gap(t_mid), gap(t_b)
        # f(s) = A s² + B s + C on s ∈ [0, 1] through f(0), f(½), f(1).
        a = 2.0 * (f0 + f1 - 2.0 * fm)
        b = f1 - f0 - a
        s_low, s_high, has = stable_quadratic_roots(a, b, f0)
        tol = 1e-6
        first_ok = has & (s_low >= -tol) & (s_low <= 1 + tol)
        second_ok = has & (s_high >= -tol) & (s_high <= 1 + tol)
        # Rounding can push a root just outside both adjacent pieces; a sign change still brackets it.
        bracket = (f0 * f1 <= 0) & (f0 != f1)
        s_bracket = f0 / jnp.where(bracket, f0 - f1, 1.0)
        s = jnp.where(first_ok, s_low, jnp.where(second_ok, s_high, jnp.where(bracket, s_bracket, jnp.inf)))
        found = jnp.isfinite(s) & (t_b > t_a)
        t_piece = jnp.where(found, t_a + jnp.clip(jnp.where(found, s, 0.0), 0.0, 1.0) * (t_b - t_a), jnp.inf)
        t = jnp.min(t_piece)
        # Entering the block's column from outside beneath the surface: the wall (or bottom) is the hit.
        entry = origin + t0 * direction
        ei, ej = self._cell(entry[0], entry[1])
        f_entry = entry[2] - self.origin[2] - self._surface(entry[0], entry[1], ei, ej)[0]
        through_wall = (t_enter > 0) & (t1 > t0) & (f_entry < 0)
        t = jnp.where(through_wall, t_enter, t)
        t = jnp.where(t > 0, t, jnp.inf)
        point = origin + jnp.where(jnp.isfinite(t), t, 0.0) * direction
        ci, cj = self._cell(point[0], point[1])
        _, slope_x, slope_y = self._surface(point[0], point[1], ci, cj)
        normal = jnp.stack([-slope_x, -slope_y, jnp.ones_like(slope_x)])
        normal = normal / jnp.sqrt(jnp.dot(normal, normal))
        axis = jnp.argmax(t_low)
        wall = -jnp.sign(direction[axis]) * jax.nn.one_hot(axis, 3, dtype=origin.dtype)
        return t, jnp.where(through_wall, wall, _facing(normal, direction))


def first_hit(surfaces, origin, direction):
    """The nearest hit over `surfaces` (a static tuple): `(t, normal (3,), albedo (c,))`; t = inf on a miss."""
    t_best, normal_best, albedo_best = None, None, None
    for surface in surfaces:
        t, normal = surface.hit(origin, direction)
        if t_best is None:
            t_best, normal_best, albedo_best = t, normal, surface.albedo
            continue
        nearer = t < t_best
        t_best = jnp.where(nearer, t, t_best)
        normal_best = jnp.where(nearer, normal, normal_best)
        albedo_best = jnp.where(nearer, surface.albedo, albedo_best)
    return t_best, normal_best, albedo_best


def occluded(surfaces, position, to_light, distance):
    """Whether any of `surfaces` lies on the segment from `position` along unit `to_light` up to `distance`
    (inf for a directional light)."""
    blocked = jnp.asarray(False)
    for surface in surfaces:
        t, _ = surface.hit(position, to_light)
        blocked = blocked | (t < distance)
    return blocked


def surface_offset(position, normal, t):
    """A shadow ray's start, lifted off the surface along its normal so that it does not hit the surface it
    leaves: 1 mm plus 10⁻⁵ of the camera distance (float32 resolves ~10⁻⁷ of it)."""
    return position + (1e-3 + 1e-5 * jnp.abs(t)) * normal


def lambertian_radiance(point, normal, albedo, lights, shadow_maps, transmittance_toward):
    r"""Radiance (c,) leaving a Lambertian surface toward the camera: $\frac{a}{\pi}\sum_l E_l
    \max(\mathbf n\cdot\mathbf l, 0)\,T_l\,V_l$.

    `shadow_maps`: per light a `shadows.ShadowMap` or None (nothing shadows that light); the surface's own
    visibility $V_l$ is an exact ray cast against the map's casters from a point lifted off the surface.
    `transmittance_toward(point, to_light, distance or None)`: the media's transmittance toward a light.
    """
    maps = shadow_maps if shadow_maps is not None else (None,) * len(lights)
    irradiance = 0.0
    for light, shadow_map in zip(lights, maps):
        to_light, arriving, distance = light.arriving(point)
        cosine = jnp.maximum(jnp.dot(normal, to_light), 0.0)
        received = arriving * cosine * transmittance_toward(point, to_light, distance if light.positional else None)
        if shadow_map is not None:
            start = surface_offset(point, normal, jnp.sqrt(jnp.dot(point, point)))
            received = jnp.where(shadow_map.occluded_exact(start, to_light, distance), 0.0, received)
        irradiance = irradiance + received
    return albedo / jnp.pi * irradiance
