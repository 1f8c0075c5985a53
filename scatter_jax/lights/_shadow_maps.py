r"""Shadow maps (the paper's sec. III.E): per light, the depth of the nearest occluder as seen from the light.

Built once per frame inside the jitted render (before the rays are marched) by ray-casting the light's shadow
casters (boxes, heightfields), and looked up at every march sample, so that a light's in-scattering is zero
where an occluder stands between the sample and the light:

- directional light: an orthographic map looking along −`to_light`, fitted to the casters' bounds (a point
  whose projection falls outside the map has nothing between it and the light); depth is the distance along
  the light's direction from the map's plane;
- spot light: a perspective map from the apex along the axis whose square frustum holds the cone; depth is
  the distance from the apex;
- point light: a cube map (six 90° perspective faces) about the light; depth is the distance from the light.

A lookup compares the sample's depth with the stored one plus a bias of 1.5 texels (the texel's size at the
sample's distance) and blends the four nearest texels' verdicts bilinearly (percentage-closer filtering), so
a shadow's edge is resolved to a texel and moves continuously with the sample.

Which casters can shadow which light is decided once, when the scene is loaded (`shadow_casters`): a light
without any gets no map, and its march traces no shadow code at all.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from scatter_jax.geometry._surfaces import occluded

DEFAULT_RESOLUTION = 512
# Depth bias in texels: a sample this close behind the stored depth still counts as lit.
BIAS_TEXELS = 1.5
# Rays of one batch when the map is ray-cast (bounds the memory of a heightfield's per-ray pieces).
_BUILD_BATCH_RAYS = 8192
_NO_OCCLUDER = 1e30


def _frame(w):
    """Unit vectors u, v completing unit w to a right-handed frame (u × v = w)."""
    helper = jnp.where(jnp.abs(w[2]) < 0.9, jnp.array([0.0, 0.0, 1.0], w.dtype), jnp.array([1.0, 0.0, 0.0], w.dtype))
    u = jnp.cross(helper, w)
    u = u / jnp.sqrt(jnp.dot(u, u))
    return u, jnp.cross(w, u)


def _texel_centres(resolution, dtype):
    return (jnp.arange(resolution, dtype=dtype) + 0.5) / resolution


def _first_distance(casters, origins, directions):
    """Distance to the nearest caster along each ray (_NO_OCCLUDER on a miss): (n,)."""

    def one(ray):
        origin, direction = ray
        t = jnp.asarray(jnp.inf, origin.dtype)
        for caster in casters:
            t = jnp.minimum(t, caster.hit(origin, direction)[0])
        return jnp.where(jnp.isfinite(t), t, _NO_OCCLUDER)

    return jax.lax.map(one, (origins, directions), batch_size=_BUILD_BATCH_RAYS)


def _filtered_compare(depth, face, x, y, distance, bias):
    """Percentage-closer filtering: the bilinear blend of the 2×2 nearest texels' lit verdicts at map
    coordinates x, y ∈ [0, 1] of `face`."""
    resolution = depth.shape[-1]
    px = x * resolution - 0.5
    py = y * resolution - 0.5
    i0 = jnp.floor(px)
    j0 = jnp.floor(py)
    fx, fy = px - i0, py - j0
    i0 = i0.astype(jnp.int32)
    j0 = j0.astype(jnp.int32)
    visibility = 0.0
    for di, wx in ((0, 1.0 - fx), (1, fx)):
        for dj, wy in ((0, 1.0 - fy), (1, fy)):
            i = jnp.clip(i0 + di, 0, resolution - 1)
            j = jnp.clip(j0 + dj, 0, resolution - 1)
            lit = distance <= depth[face, j, i] + bias
            visibility = visibility + wx * wy * lit
    return visibility


class ShadowMap(eqx.Module):
    """Interface: `depth` (faces, R, R) and `visibility(position)` ∈ [0, 1]; `casters` for exact queries."""

    depth: Float[Array, "f r r"]
    casters: tuple

    def visibility(self, position):
        raise NotImplementedError

    def occluded_exact(self, position, to_light, distance):
        """An exact ray cast against the casters (for surfaces, where one ray per pixel is cheap)."""
        return occluded(self.casters, position, to_light, distance)


class OrthographicShadowMap(ShadowMap):
    """Depth along w = −to_light from the plane through `corner`, over [0, extent_u] × [0, extent_v] in u, v."""

    corner: Float[Array, "3"]
    u: Float[Array, "3"]
    v: Float[Array, "3"]
    w: Float[Array, "3"]
    extent_u: Float[Array, ""]
    extent_v: Float[Array, ""]

    def visibility(self, position):
        offset = position - self.corner
        x = jnp.dot(offset, self.u) / self.extent_u
        y = jnp.dot(offset, self.v) / self.extent_v
        distance = jnp.dot(offset, self.w)
        resolution = self.depth.shape[-1]
        bias = BIAS_TEXELS * jnp.maximum(self.extent_u, self.extent_v) / resolution
        inside = (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
        return jnp.where(inside, _filtered_compare(self.depth, 0, x, y, distance, bias), 1.0)


class PerspectiveShadowMap(ShadowMap):
    """Distance from `apex` over a square frustum along w of half-width `tan_half` (tan of its half-angle)."""

    apex: Float[Array, "3"]
    u: Float[Array, "3"]
    v: Float[Array, "3"]
    w: Float[Array, "3"]
    tan_half: Float[Array, ""]

    def visibility(self, position):
        offset = position - self.apex
        along = jnp.dot(offset, self.w)
        along_safe = jnp.where(along > 0, along, 1.0)
        x = 0.5 + 0.5 * jnp.dot(offset, self.u) / (along_safe * self.tan_half)
        y = 0.5 + 0.5 * jnp.dot(offset, self.v) / (along_safe * self.tan_half)
        distance = jnp.sqrt(jnp.dot(offset, offset))
        resolution = self.depth.shape[-1]
        bias = BIAS_TEXELS * distance * 2.0 * self.tan_half / resolution
        # Outside the frustum lies outside the spot's cone, which is unlit anyway.
        inside = (along > 0) & (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
        return jnp.where(inside, _filtered_compare(self.depth, 0, x, y, distance, bias), 1.0)


def _cube_face_basis(face, dtype):
    """Face k looks along s·e_a (a = k // 2, s = + for even k); its image axes are e_(a+1), e_(a+2)."""
    axis, sign = face // 2, 1.0 - 2.0 * (face % 2)
    eye = np.eye(3)
    return (jnp.asarray(sign * eye[axis], dtype), jnp.asarray(eye[(axis + 1) % 3], dtype),
            jnp.asarray(eye[(axis + 2) % 3], dtype))


class CubeShadowMap(ShadowMap):
    """Distance from `apex` in six 90° faces (`_cube_face_basis`)."""

    apex: Float[Array, "3"]

    def visibility(self, position):
        offset = position - self.apex
        magnitude = jnp.abs(offset)
        axis = jnp.argmax(magnitude)
        major = jnp.maximum(magnitude[axis], 1e-30)
        face = 2 * axis + (offset[axis] < 0).astype(jnp.int32)
        x = 0.5 + 0.5 * offset[(axis + 1) % 3] / major
        y = 0.5 + 0.5 * offset[(axis + 2) % 3] / major
        distance = jnp.sqrt(jnp.dot(offset, offset))
        resolution = self.depth.shape[-1]
        bias = BIAS_TEXELS * distance * 2.0 / resolution
        return _filtered_compare(self.depth, face, x, y, distance, bias)


def _caster_bounds(casters):
    corners = []
    for caster in casters:
        lo, hi = caster.bounds()
        for k in range(8):
            corners.append(jnp.stack([hi[a] if (k >> a) & 1 else lo[a] for a in range(3)]))
    return jnp.stack(corners)


def _perspective_rays(resolution, u, v, w, tan_half, dtype):
    c = _texel_centres(resolution, dtype) * 2.0 - 1.0
    y, x = jnp.meshgrid(c, c, indexing="ij")  # row j ↔ y, column i ↔ x
    directions = (w[None, None, :] + tan_half * (x[..., None] * u + y[..., None] * v))
    directions = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
    return directions.reshape(-1, 3)


def _orthographic_map(light, casters, resolution, dtype):
    """A directional light's map: parallel rays along −to_light over the casters' bounds."""
    w = -light.to_light / jnp.linalg.norm(light.to_light)
    u, v = _frame(w)
    corners = _caster_bounds(casters)
    pu, pv, pw = corners @ u, corners @ v, corners @ w
    span = jnp.max(jnp.stack([jnp.ptp(pu), jnp.ptp(pv), jnp.ptp(pw)]))
    # One texel of margin each side, and start the rays well before the nearest corner.
    margin_u = (jnp.ptp(pu) + 1e-3 * span) / (resolution - 2)
    margin_v = (jnp.ptp(pv) + 1e-3 * span) / (resolution - 2)
    u0, v0, w0 = jnp.min(pu) - margin_u, jnp.min(pv) - margin_v, jnp.min(pw) - 0.01 * span - 1.0
    extent_u = jnp.ptp(pu) + 2.0 * margin_u
    extent_v = jnp.ptp(pv) + 2.0 * margin_v
    corner = u0 * u + v0 * v + w0 * w
    cu = _texel_centres(resolution, dtype) * extent_u
    cv = _texel_centres(resolution, dtype) * extent_v
    yy, xx = jnp.meshgrid(cv, cu, indexing="ij")
    origins = (corner + xx[..., None] * u + yy[..., None] * v).reshape(-1, 3)
    directions = jnp.broadcast_to(w, origins.shape)
    depth = _first_distance(casters, origins, directions).reshape(1, resolution, resolution)
    return OrthographicShadowMap(depth=depth, casters=casters, corner=corner, u=u, v=v, w=w,
                                 extent_u=extent_u, extent_v=extent_v)


def _perspective_map(light, casters, resolution, dtype):
    """A spot light's map: a square frustum about its axis that holds the cone."""
    w = light.axis
    u, v = _frame(w)
    sin_half = jnp.sqrt(jnp.maximum(1.0 - light.cos_half_angle ** 2, 0.0))
    # The square frustum holds the cone, with two texels to spare for the filter.
    tan_half = sin_half / light.cos_half_angle * (1.0 + 4.0 / resolution)
    directions = _perspective_rays(resolution, u, v, w, tan_half, dtype)
    origins = jnp.broadcast_to(light.position, directions.shape)
    depth = _first_distance(casters, origins, directions).reshape(1, resolution, resolution)
    return PerspectiveShadowMap(depth=depth, casters=casters, apex=light.position, u=u, v=v, w=w,
                                tan_half=tan_half)


def _cube_map(light, casters, resolution, dtype):
    """A point light's map: the six faces of a cube about it."""
    faces = []
    for face in range(6):
        w, u, v = _cube_face_basis(face, dtype)
        directions = _perspective_rays(resolution, u, v, w, jnp.asarray(1.0, dtype), dtype)
        origins = jnp.broadcast_to(light.position, directions.shape)
        faces.append(_first_distance(casters, origins, directions).reshape(resolution, resolution))
    return CubeShadowMap(depth=jnp.stack(faces), casters=casters, apex=light.position)


_MAP_BUILDERS = {"orthographic": _orthographic_map, "perspective": _perspective_map, "cube": _cube_map}


def build_shadow_map(light, casters, resolution):
    """Ray-cast the depth map of `casters` (a non-empty tuple of surfaces) as seen from `light` (by its
    `shadow_projection`)."""
    dtype = casters[0].albedo.dtype
    if light.shadow_projection not in _MAP_BUILDERS:
        raise TypeError(f"no shadow map for a {type(light).__name__}")
    return _MAP_BUILDERS[light.shadow_projection](light, casters, resolution, dtype)


def build_shadow_maps(geometry, lights, casters_per_light, resolutions):
    """One map per light (None where the light has no casters): a static tuple, built from traced numbers."""
    maps = []
    for light, caster_indices, resolution in zip(lights, casters_per_light, resolutions):
        if not caster_indices:
            maps.append(None)
            continue
        maps.append(build_shadow_map(light, tuple(geometry[k] for k in caster_indices), resolution))
    return tuple(maps)


def _box_sphere_overlap(lo, hi, centre, radius):
    nearest = np.clip(centre, lo, hi)
    return float(np.sum((nearest - centre) ** 2)) <= radius * radius


def shadow_casters(light, geometry) -> tuple[int, ...]:
    """Indices of the surfaces that can shadow `light`'s lit region (decided on concrete numbers when a
    scene is loaded, so part of the static structure): every box and heightfield for a directional light,
    those that meet the light's sphere of `range` for a point light and the cone's bounding sphere for a spot."""
    indices = []
    for k, surface in enumerate(geometry):
        if not surface.casts_shadows:
            continue
        if not light.positional:
            indices.append(k)
            continue
        lo, hi = (np.asarray(b, float) for b in surface.bounds())
        centre = np.asarray(light.position, float)
        radius = light.reach_radius_m()
        if _box_sphere_overlap(lo, hi, centre, radius):
            indices.append(k)
    return tuple(indices)
