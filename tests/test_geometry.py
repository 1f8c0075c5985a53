"""Surfaces (geometry.py): ray hits against brute force, Lambertian radiance against closed forms, parsing."""

from __future__ import annotations

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax
from scatter_jax.geometry._surfaces import Box, Ground, Heightfield
from scatter_jax.integrate._march import march_ray
from scatter_jax.lights._shadow_maps import build_shadow_maps
from scatter_jax.schema._schema import SceneError

F64 = jnp.float64
_hit = jax.jit(lambda surface, origin, direction: surface.hit(origin, direction))


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _first_crossing(inside, t_max, n=200001):
    """Brute force: the first t on a fine grid where `inside(t)` (vectorised) holds; inf if none."""
    t = np.linspace(0.0, t_max, n)
    hit = inside(t)
    return (t[np.argmax(hit)] if hit.any() else np.inf), t[1] - t[0]


def test_box_hit_matches_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(60):
        lo = rng.uniform(-5, 0, 3)
        hi = lo + rng.uniform(0.3, 4, 3)
        origin = rng.uniform(-12, 12, 3)
        target = rng.uniform(lo - 1, hi + 1)  # aim near the box: about half the rays hit
        direction = _unit(target - origin)
        box = Box(box_min=jnp.asarray(lo), box_max=jnp.asarray(hi), albedo=jnp.ones(3))
        t, normal = _hit(box, jnp.asarray(origin), jnp.asarray(direction))

        def inside(ts):
            p = origin[None] + ts[:, None] * direction[None]
            return np.all((p >= lo) & (p <= hi), axis=1)

        starts_inside = bool(inside(np.zeros(1))[0])
        expected, step = _first_crossing(inside, 40.0)
        if starts_inside:
            assert not np.isfinite(float(t))  # a solid box is not seen from inside
            continue
        if not np.isfinite(expected):
            assert not np.isfinite(float(t))
            continue
        assert abs(float(t) - expected) <= 1.01 * step
        point = origin + float(t) * direction
        normal = np.asarray(normal)
        axis = int(np.argmax(np.abs(normal)))
        face = hi[axis] if normal[axis] > 0 else lo[axis]
        assert abs(point[axis] - face) < 1e-9 and np.dot(normal, direction) < 0 and np.isclose(np.abs(normal).sum(), 1)


def test_ground_hit_closed_form():
    ground = Ground(height_m=jnp.asarray(2.0), albedo=jnp.ones(3))
    rng = np.random.default_rng(2)
    for _ in range(40):
        origin = rng.uniform(-10, 10, 3)
        direction = _unit(rng.normal(size=3))
        t, normal = ground.hit(jnp.asarray(origin), jnp.asarray(direction))
        expected = (2.0 - origin[2]) / direction[2]
        if expected > 0:
            np.testing.assert_allclose(float(t), expected, rtol=1e-12)
            assert np.dot(np.asarray(normal), direction) < 0
        else:
            assert not np.isfinite(float(t))


def _bilinear(heights, x0, y0, sx, sy, x, y):
    """Independent numpy bilinear interpolation of a (ny, nx) grid; nan outside the rectangle."""
    ny, nx = heights.shape
    gx = (x - x0) / sx * (nx - 1)
    gy = (y - y0) / sy * (ny - 1)
    outside = (gx < 0) | (gx > nx - 1) | (gy < 0) | (gy > ny - 1)
    i = np.clip(np.floor(gx).astype(int), 0, nx - 2)
    j = np.clip(np.floor(gy).astype(int), 0, ny - 2)
    u, v = gx - i, gy - j
    h = (heights[j, i] * (1 - u) * (1 - v) + heights[j, i + 1] * u * (1 - v)
         + heights[j + 1, i] * (1 - u) * v + heights[j + 1, i + 1] * u * v)
    return np.where(outside, np.nan, h)


def test_heightfield_hit_matches_brute_force():
    rng = np.random.default_rng(3)
    heights = rng.uniform(0.0, 3.0, (5, 7))
    x0, y0, z0, sx, sy = -4.0, -2.0, 1.0, 8.0, 5.0
    field = Heightfield(origin=jnp.asarray([x0, y0, z0]), size=jnp.asarray([sx, sy]), heights=jnp.asarray(heights),
                        albedo=jnp.ones(3))
    hits = walls = 0
    for k in range(80):
        origin = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(4.5, 9.0)])
        target = np.array([rng.uniform(x0 - 1, x0 + sx + 1), rng.uniform(y0 - 1, y0 + sy + 1), rng.uniform(0, 4.5)])
        if k % 4 == 0:  # grazing rays, nearly level, from outside through the relief
            origin[0] = x0 - rng.uniform(1.0, 5.0)
            origin[2] = target[2] = z0 + rng.uniform(0.5, 2.5)
            target[2] += rng.uniform(-0.05, 0.05)
        direction = _unit(target - origin)
        t, normal = _hit(field, jnp.asarray(origin), jnp.asarray(direction))

        def below(ts):
            p = origin[None] + ts[:, None] * direction[None]
            h = _bilinear(heights, x0, y0, sx, sy, p[:, 0], p[:, 1])
            # The block: under the surface and above its lowest point (side walls, a bottom).
            return (np.nan_to_num(p[:, 2] - z0 - h, nan=1.0) <= 0) & (p[:, 2] >= z0 + heights.min())

        expected, step = _first_crossing(below, 40.0)
        if not np.isfinite(expected):
            assert not np.isfinite(float(t)), k
            continue
        hits += 1
        assert abs(float(t) - expected) <= 1.01 * step, (k, float(t), expected)
        point = origin + float(t) * direction
        surface = _bilinear(heights, x0, y0, sx, sy, np.clip(point[0], x0, x0 + sx), np.clip(point[1], y0, y0 + sy))
        on_wall = min(abs(point[0] - x0), abs(point[0] - x0 - sx), abs(point[1] - y0), abs(point[1] - y0 - sy)) < 1e-9
        if on_wall:
            walls += 1
            assert point[2] - z0 <= surface + 1e-9
            continue
        assert abs(point[2] - z0 - surface) < 1e-8
        # The normal against a finite-difference gradient of the independent interpolation.
        e = 1e-6
        gx = (_bilinear(heights, x0, y0, sx, sy, point[0] + e, point[1])
              - _bilinear(heights, x0, y0, sx, sy, point[0] - e, point[1])) / (2 * e)
        gy = (_bilinear(heights, x0, y0, sx, sy, point[0], point[1] + e)
              - _bilinear(heights, x0, y0, sx, sy, point[0], point[1] - e)) / (2 * e)
        if np.isfinite(gx) and np.isfinite(gy):
            expected_normal = _unit([-gx, -gy, 1.0]) * (-np.sign(np.dot([-gx, -gy, 1.0], direction)))
            assert np.dot(np.asarray(normal), expected_normal) > 1 - 1e-4, k
    assert hits >= 30 and 0 < walls < hits


def _scene_doc(geometry, lights, media=None):
    return {"camera": {"position": [0, -30, 10], "look_at": [0, 0, 0], "width": 4, "height": 3},
            "media": media or [{"kind": "box_fog", "min": [-100, -100, -1], "max": [100, 100, 60],
                                "beta": 0.0, "absorption": 0.004}],
            "lights": lights, "geometry": geometry}


@eqx.filter_jit
def _march_jit(scene, origin, direction, samples):
    maps = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters, scene.shadow_map_resolutions)
    media = tuple(m.prepare() for m in scene.media)
    return march_ray(media, scene.lights, origin, direction, jnp.asarray(0.0, F64), jnp.asarray(jnp.inf, F64),
                     jnp.asarray(0.5, F64), samples, geometry=scene.geometry, shadow_maps=maps)


def _march(scene, origin, direction, samples=64):
    return _march_jit(scene, jnp.asarray(origin, F64), jnp.asarray(_unit(direction)), samples)


def test_lambertian_ground_under_a_directional_light_closed_form():
    """a/π E cos θ, attenuated by an absorbing fog toward the light and toward the camera."""
    to_light = _unit([0.3, -0.2, 0.8])
    albedo = np.array([0.2, 0.5, 0.8])
    scene = scatter_jax.load_scene(_scene_doc([{"kind": "ground", "height": 0.0, "albedo": list(albedo)}],
                                              [{"kind": "directional", "to_light": list(to_light),
                                                "irradiance": [1.0, 2.0, 3.0]}]), dtype=F64)
    origin = np.array([1.0, -20.0, 10.0])
    direction = _unit([0.2, 1.0, -0.7])
    radiance, transmittance, depth, background = _march(scene, origin, direction)
    t_hit = 10.0 / -direction[2]
    light_path = 60.0 / to_light[2]  # from the ground up to the fog's top
    expected = (albedo / math.pi * np.array([1.0, 2.0, 3.0]) * to_light[2]
                * math.exp(-0.004 * light_path) * math.exp(-0.004 * t_hit))
    np.testing.assert_allclose(np.asarray(background), expected, rtol=1e-9)
    np.testing.assert_allclose(float(depth), t_hit, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(radiance), 0.0, atol=1e-15)  # β = 0: nothing scattered


def test_lambertian_box_top_under_a_point_light_closed_form():
    """a/π I cos θ / d² on a box's top face; a face turned away from the light is black."""
    light = np.array([1.0, 2.0, 12.0])
    scene = scatter_jax.load_scene(_scene_doc(
        [{"kind": "box", "min": [-3, -3, 0], "max": [3, 3, 4], "albedo": 0.6}],
        [{"kind": "point", "position": list(light), "intensity": [50.0, 40.0, 30.0], "range": 100.0,
          "shadow_map_resolution": 32}],
        media=[{"kind": "box_fog", "min": [-1, -1, 200], "max": [1, 1, 201], "beta": 0.0}]), dtype=F64)
    origin = np.array([-8.0, -9.0, 15.0])
    point = np.array([0.5, -1.0, 4.0])
    radiance, _, depth, background = _march(scene, origin, point - origin)
    offset = light - point
    d = np.linalg.norm(offset)
    expected = 0.6 / math.pi * np.array([50.0, 40.0, 30.0]) * (offset[2] / d) / d ** 2
    np.testing.assert_allclose(np.asarray(background), expected, rtol=1e-9)
    np.testing.assert_allclose(float(depth), np.linalg.norm(point - origin), rtol=1e-12)
    # The face x = −3 looks away from a light at x = 1.
    _, _, _, back = _march(scene, np.array([-20.0, 0.0, 2.0]), np.array([1.0, 0.05, 0.0]))
    np.testing.assert_allclose(np.asarray(back), 0.0, atol=1e-15)


def test_surface_in_shadow_is_black_and_depth_layer():
    """A ground point under a box sees no direct light; the render's depth layer is the hit distance."""
    doc = _scene_doc([{"kind": "ground", "height": 0.0}, {"kind": "box", "min": [-4, -4, 5], "max": [4, 4, 6]}],
                     [{"kind": "directional", "to_light": [0, 0, 1], "irradiance": 1.0,
                       "shadow_map_resolution": 64}])
    scene = scatter_jax.load_scene(doc, dtype=F64)
    _, _, _, shaded = _march(scene, np.array([0.0, -20.0, 3.0]), np.array([0.0, 20.0, -3.0]))
    _, _, _, lit = _march(scene, np.array([0.0, -20.0, 3.0]), np.array([0.0, 10.0, -3.0]))
    assert np.all(np.asarray(shaded) == 0) and np.all(np.asarray(lit) > 0)
    layers = scatter_jax.render_layers(scene, samples=8)
    directions, _, _, _ = scene.camera.rays(1)
    d = np.asarray(directions)[:, :, 0]
    origin = np.asarray(scene.camera.position)
    # Independently: the ground's plane distance, or the box's slab entry where that is nearer.
    expected = origin[2] / -d[..., 2]
    lo, hi = np.array([-4, -4, 5.0]), np.array([4, 4, 6.0])
    with np.errstate(divide="ignore"):
        t_a, t_b = (lo - origin) / d, (hi - origin) / d
    t_in, t_out = np.minimum(t_a, t_b).max(-1), np.maximum(t_a, t_b).min(-1)
    expected = np.where((t_in <= t_out) & (t_in > 0), np.minimum(t_in, expected), expected)
    np.testing.assert_allclose(np.asarray(layers["depth"]), expected, rtol=1e-10)


def test_heightfield_parses_from_npy_relative_to_the_scene_file(tmp_path):
    heights = np.arange(12.0).reshape(3, 4) * 0.5
    (tmp_path / "terrain").mkdir()
    np.save(tmp_path / "terrain" / "h.npy", heights)
    doc = _scene_doc([{"kind": "heightfield", "origin": [0, 0, 0], "size": [10, 5], "heights": "terrain/h.npy",
                       "albedo": [0.1, 0.2, 0.3]}], [{"kind": "directional", "to_light": [0, 0, 1]}])
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(doc))
    scene = scatter_jax.load_scene(str(path), dtype=F64)
    np.testing.assert_array_equal(np.asarray(scene.geometry[0].heights), heights)
    doc["geometry"][0]["heights"] = heights.tolist()
    inline = scatter_jax.load_scene(doc, dtype=F64)
    np.testing.assert_array_equal(np.asarray(inline.geometry[0].heights), heights)
    assert scene.shadow_casters == ((0,),)


@pytest.mark.parametrize("surface, message", [
    ({"kind": "heightfield", "origin": [0, 0, 0], "size": [1, 1], "heights": [1.0, 2.0]},
     "geometry[0].heights: expected a 2-dimensional array"),
    ({"kind": "heightfield", "origin": [0, 0, 0], "size": [1, 1], "heights": [[1.0, 2.0]]},
     "geometry[0].heights: needs at least 2×2"),
    ({"kind": "heightfield", "origin": [0, 0, 0], "size": [1, 1], "heights": "missing.npy"},
     "geometry[0].heights: cannot read 'missing.npy'"),
    ({"kind": "heightfield", "origin": [0, 0, 0], "size": [1, -1], "heights": [[0, 0], [0, 0]]},
     "geometry[0].size:"),
    ({"kind": "box", "min": [0, 0, 0], "max": [1, -1, 1]}, "geometry[0].max: must exceed min"),
    ({"kind": "box", "min": [0, 0, 0], "max": [1, 1, 1], "albedo": 2.0}, "geometry[0].albedo:"),
    ({"kind": "sphere"}, "geometry[0].kind: 'sphere' is not one of"),
    ({"kind": "ground", "hieght": 1.0}, "geometry[0].hieght: unknown key (did you mean 'height'?)"),
])
def test_bad_geometry_raises_scene_error_naming_the_key(surface, message, tmp_path):
    doc = _scene_doc([surface], [{"kind": "directional", "to_light": [0, 0, 1]}])
    with pytest.raises(SceneError) as error:
        scatter_jax.load_scene(doc, dtype=F64, base_dir=str(tmp_path))
    assert message in str(error.value) and "\n" not in str(error.value)
