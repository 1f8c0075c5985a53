"""Point and spot lights: intervals against brute force, single scattering against an independent float64
quadrature, convergence near the light with equiangular segments, and finite gradients."""

import copy
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate

import scatter_jax as sj
from fitting import relative_rmse
from scatter_jax.geometry._intersect import ray_cone, ray_sphere

BETA, ABSORPTION, G = 0.015, 0.002, 0.55
BOX = {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 40, "width": 6, "height": 5},
       "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": BETA,
                  "absorption": ABSORPTION, "phase": {"kind": "hg", "g": G}}],
       "lights": []}
POINT = {"kind": "point", "position": [5.0, 0.0, 3.0], "intensity": [100.0, 90.0, 80.0], "range": 40.0}
SPOT = {"kind": "spot", "position": [0.0, 0.0, 40.0], "direction": [0.1, 0.0, -1.0], "half_angle_deg": 20.0,
        "range": 80.0, "intensity": [500.0, 400.0, 300.0]}
unit = st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > 0.1)
point3 = st.lists(st.floats(-20, 20), min_size=3, max_size=3)


def brute_interval(origin, direction, inside):
    # Wide enough for the widest cone tested (height 25 at 80°: radius 142) at a 1 mm step.
    ts = np.linspace(-160, 160, 320001)
    mask = inside(origin[None] + ts[:, None] * direction[None])
    return (ts[mask].min(), ts[mask].max()) if mask.any() else None


@settings(max_examples=60, deadline=None, derandomize=True)
@given(point3, unit)
def test_sphere_interval_against_brute_force(origin, direction):
    origin, direction = np.asarray(origin), np.asarray(direction) / np.linalg.norm(direction)
    centre, radius = np.array([1.0, -2.0, 0.5]), 9.0
    t0, t1 = (float(v) for v in ray_sphere(jnp.asarray(origin), jnp.asarray(direction), jnp.asarray(centre), radius))
    expected = brute_interval(origin, direction, lambda x: np.linalg.norm(x - centre, axis=1) <= radius)
    if expected is None:
        assert not t1 > t0 + 2e-3
    else:
        assert abs(t0 - expected[0]) < 2e-3 and abs(t1 - expected[1]) < 2e-3


@settings(max_examples=80, deadline=None, derandomize=True)
@given(point3, unit, st.floats(5, 80))
def test_cone_interval_against_brute_force(origin, direction, half_angle):
    origin, direction = np.asarray(origin), np.asarray(direction) / np.linalg.norm(direction)
    apex, axis, height = np.array([0.0, 1.0, 15.0]), np.array([0.0, 0.0, -1.0]), 25.0
    cos_half = math.cos(math.radians(half_angle))

    def inside(x):
        rel = x - apex
        along = rel @ axis
        return (along >= 0) & (along <= height) & (along >= np.linalg.norm(rel, axis=1) * cos_half)

    t0, t1 = (float(v) for v in ray_cone(jnp.asarray(origin), jnp.asarray(direction), jnp.asarray(apex),
                                         jnp.asarray(axis), cos_half, height))
    expected = brute_interval(origin, direction, inside)
    if expected is None:
        assert not t1 > t0 + 2e-3
    else:
        assert abs(t0 - expected[0]) < 2e-3 and abs(t1 - expected[1]) < 2e-3


def test_cone_special_rays():
    apex, axis, cos_half = jnp.array([0.0, 0.0, 10.0]), jnp.array([0.0, 0.0, -1.0]), math.cos(math.radians(45))
    # Along the axis from inside: from the camera (t = 0 is inside, the interval starts behind it) to the base.
    t0, t1 = ray_cone(jnp.array([0.0, 0.0, 5.0]), jnp.array([0.0, 0.0, -1.0]), apex, axis, cos_half, 8.0)
    assert float(t0) == pytest.approx(-5.0, abs=1e-9) and float(t1) == pytest.approx(3.0, abs=1e-9)
    # Parallel to the surface (a = 0): enters at the surface, leaves through the base.
    d = jnp.array([math.sqrt(0.5), 0.0, -math.sqrt(0.5)])
    t0, t1 = ray_cone(jnp.array([-1.0, 0.0, 10.0]), d, apex, axis, cos_half, 8.0)
    assert np.isfinite(float(t0)) and float(t1) > float(t0)
    # Through the far nappe only (above the apex): no light there.
    t0, t1 = ray_cone(jnp.array([-5.0, 0.0, 14.0]), jnp.array([1.0, 0.0, 0.0]), apex, axis, cos_half, 8.0)
    assert not float(t1) > float(t0)


def reference_pixels(scene, light, kind):
    """Single scattering by quadrature (scipy quad with the closest approach as a breakpoint)."""
    directions = np.asarray(scene.camera.rays(1)[0])[:, :, 0]
    forward = np.asarray(scene.camera.frame()[0])
    origin = np.asarray(scene.camera.position, float)
    sigma_t = BETA + ABSORPTION
    p = np.asarray(light["position"])
    intensity = np.asarray(light["intensity"])
    if kind == "spot":
        axis = np.asarray(light["direction"]) / np.linalg.norm(light["direction"])
        cos_half = math.cos(math.radians(light["half_angle_deg"]))

    def integrand(t, d):
        x = origin + t * d
        if np.any(np.abs(x) > 50):
            return 0.0
        offset = p - x
        r = np.linalg.norm(offset)
        if r > light["range"] and kind == "point":
            return 0.0
        if kind == "spot":
            along = -(offset @ axis)
            if not (along >= r * cos_half and along <= light["range"]):
                return 0.0
        mu = d @ offset / r
        phase = (1 - G * G) / (4 * math.pi * (1 + G * G - 2 * G * mu) ** 1.5)
        t_enter = max((np.where(d != 0, (np.sign(d) * -50 - origin) / d, -np.inf)).max(), 0.0)
        return math.exp(-sigma_t * (t - t_enter)) * BETA * phase * math.exp(-sigma_t * r) / (r * r)

    image = np.zeros(directions.shape[:2] + (3,))
    for i in range(directions.shape[0]):
        for j in range(directions.shape[1]):
            d = directions[i, j]
            near = 0.1 / (d @ forward)
            closest = max(near, (p - origin) @ d)
            value = sum(integrate.quad(integrand, a, b, args=(d,), limit=400, epsabs=0, epsrel=1e-9)[0]
                        for a, b in ((near, closest), (closest, 400.0)))
            image[i, j] = value * intensity
    return image


@pytest.mark.parametrize("kind, light", [("point", POINT), ("spot", SPOT)])
def test_single_scattering_against_quadrature(kind, light):
    document = copy.deepcopy(BOX)
    document["lights"] = [light]
    scene = sj.load_scene(document, dtype=jnp.float64)
    image = np.asarray(sj.render(scene, samples=256))
    reference = reference_pixels(scene, light, kind)
    assert float(relative_rmse(image, reference)) <= 0.01


def test_sixty_four_samples_near_a_point_light():
    """A ray passing 0.5 m from a point light: equiangular segments put 64 samples within 1% of converged."""
    document = copy.deepcopy(BOX)
    document["camera"] = {"position": [0, -45, 0.5], "look_at": [0, 0, 0.5], "fov_y_deg": 0.1, "width": 1,
                          "height": 1}
    document["lights"] = [dict(POINT, position=[0.0, 0.0, 0.0], range=30.0)]
    scene = sj.load_scene(document, dtype=jnp.float64)
    converged = np.asarray(sj.render(scene, samples=8192))
    assert float(relative_rmse(np.asarray(sj.render(scene, samples=64)), converged)) < 0.01


def test_camera_inside_the_light_volumes_and_gradients():
    document = copy.deepcopy(BOX)
    document["camera"] = {"position": [3, 0, 10], "look_at": [4, 5, 0], "fov_y_deg": 60, "width": 4, "height": 3}
    document["lights"] = [POINT, SPOT]
    scene = sj.load_scene(document, dtype=jnp.float64)
    image = np.asarray(sj.render(scene, samples=32))
    assert np.all(np.isfinite(image)) and image.max() > 0

    def total(beta, g, rho):
        s = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho), scene,
                        (jnp.full(3, beta), g, rho))
        return jnp.sum(sj.render(s, samples=32))

    value_and_grads = jax.jit(jax.value_and_grad(total, argnums=(0, 1, 2)))  # one compilation for both
    grads = value_and_grads(BETA, G, 1.0)[1]
    assert all(np.isfinite(float(x)) for x in grads)
    h = 1e-6
    fd = (value_and_grads(BETA + h, G, 1.0)[0] - value_and_grads(BETA - h, G, 1.0)[0]) / (2 * h)
    assert float(grads[0]) == pytest.approx(float(fd), rel=1e-5)


def test_light_validation():
    document = copy.deepcopy(BOX)
    document["lights"] = [dict(SPOT, half_angle_deg=95)]
    with pytest.raises(sj.SceneError, match=r"lights\[0\].half_angle_deg: 95 is outside \(0, 90\)"):
        sj.load_scene(document)
    document["lights"] = [dict(POINT, range=0)]
    with pytest.raises(sj.SceneError, match=r"lights\[0\].range: 0 is outside \(0, inf\]"):
        sj.load_scene(document)
    document["lights"] = [POINT]
    document["sky"] = {"kind": "hosek_wilkie"}
    with pytest.raises(sj.SceneError, match="lights\\[0\\] must be a directional light"):
        sj.load_scene(document)


def test_cone_chord_near_the_apex_in_float32():
    """A ray from 140 m passing 0.2 m from the apex (the Fig. 7c view): the float32 chord matches float64's to
    1e-4 relative (solving the quadratic at the camera lost ~5%)."""
    apex, axis = np.array([0.0, 0.0, 50.0]), np.array([0.2, 0.1, -1.0]) / np.linalg.norm([0.2, 0.1, -1.0])
    origin = np.array([0.0, -140.0, 12.0])
    target = apex + np.array([0.1, 0.0, -0.6])  # just inside the cone, below the apex
    direction = (target - origin) / np.linalg.norm(target - origin)
    chords = []
    for dtype in (jnp.float32, jnp.float64):
        t0, t1 = ray_cone(*(jnp.asarray(v, dtype) for v in (origin, direction, apex, axis)),
                          jnp.asarray(math.cos(math.radians(18.0)), dtype), jnp.asarray(55.0, dtype))
        chords.append(float(t1) - float(t0))
    assert chords[1] > 0.1
    assert chords[0] == pytest.approx(chords[1], rel=1e-4)
