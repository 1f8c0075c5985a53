"""Single scattering by the ray-marcher against independent float64 references written here with numpy.

Nothing below calls the renderer's internals for a reference: ray directions come from the camera formulas
(helpers.pinhole_directions / fisheye_directions), intersections and integrals are re-derived.

- Box fog: per pixel, L = ∫ T(t) σ_s p(d·l) E exp(−σ_t s_light(t)) dt over the ray–box interval (clipped to
  the near plane), by composite Gauss–Legendre split at the kinks of the light path length s_light(t)
  (piecewise linear in t: the exit face toward the light changes), so each piece is exp(linear) and the
  rule is exact to rounding.
- Plane-parallel Earth atmosphere: Rayleigh + Mie (Cornette–Shanks g = 0.8), top at 100 km, exact sun
  transmittance (vertical column / μ_s), closed-form view optical depth (exp profiles along a straight line),
  composite Gauss–Legendre on geometric panels along the ray, rays capped at 2000 km like the renderer.
- Spherical atmosphere: column densities toward the light from the renderer's LUT against scipy `quad`
  along the spherical-geometry ray.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scene_document
from helpers import composite_gauss_legendre, fisheye_directions, pinhole_directions, relative_rmse
from scipy.integrate import quad

import scatter_jax

# ----------------------------------------------------------------------------- phase functions (numpy)


def phase_np(spec, mu):
    mu = np.asarray(mu, float)
    kind = spec["kind"]
    if kind == "isotropic":
        return np.full_like(mu, 1 / (4 * math.pi))
    if kind == "rayleigh":
        return 3 / (16 * math.pi) * (1 + mu * mu)
    g = spec["g"]
    denom = (1 + g * g - 2 * g * mu) ** 1.5
    if kind == "hg":
        return (1 - g * g) / (4 * math.pi * denom)
    if kind == "cornette_shanks":
        return 3 * (1 - g * g) / (8 * math.pi * (2 + g * g)) * (1 + mu * mu) / denom
    raise ValueError(kind)


def _colour(value):
    return np.broadcast_to(np.asarray(value, float), (3,)).copy()


# ----------------------------------------------------------------------------- box fog reference


def _slab(origin, direction, lo, hi):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / direction
        ta = (lo - origin) * inv
        tb = (hi - origin) * inv
    t_enter = np.max(np.minimum(ta, tb))
    t_exit = np.min(np.maximum(ta, tb))
    return t_enter, t_exit


def box_fog_reference(doc):
    """(radiance (H, W, 3), transmittance (H, W)) of a box-fog pinhole scene, float64."""
    cam = doc["camera"]
    (medium,), (light,) = doc["media"], doc["lights"]
    width, height = cam["width"], cam["height"]
    position = np.asarray(cam["position"], float)
    directions, cos_forward = pinhole_directions(position, cam["look_at"], cam.get("up", [0, 0, 1]),
                                                 cam.get("fov_y_deg", 50.0), width, height)
    near = cam.get("near", 0.1)
    lo, hi = np.asarray(medium["min"], float), np.asarray(medium["max"], float)
    rho = medium.get("rho", 1.0)
    sigma_s = _colour(medium["beta"]) * rho
    sigma_t = sigma_s + _colour(medium.get("absorption", 0.0)) * rho
    to_light = np.asarray(light["to_light"], float)
    to_light /= np.linalg.norm(to_light)
    irradiance = _colour(light["irradiance"])
    # Exit distance toward the light from x inside the box: min over axes of the far slab plane.
    far_plane = np.where(to_light > 0, hi, lo)
    moving = np.abs(to_light) > 0

    radiance = np.zeros((height, width, 3))
    transmittance = np.ones((height, width))
    for i in range(height):
        for j in range(width):
            d = directions[i, j]
            t_near = near / cos_forward[i, j]
            t_enter, t_exit = _slab(position, d, lo, hi)
            a, b = max(t_enter, t_near), t_exit
            if not b > a:
                continue
            transmittance[i, j] = np.mean(np.exp(-sigma_t * (b - a)))
            # s_i(t) = (far_plane_i − o_i − t d_i)/l_i: linear in t for each axis; breaks where two cross.
            c0 = (far_plane - position)[moving] / to_light[moving]
            c1 = -d[moving] / to_light[moving]
            breaks = [a, b]
            for p in range(len(c0)):
                for q in range(p + 1, len(c0)):
                    if c1[p] != c1[q]:
                        t_cross = (c0[q] - c0[p]) / (c1[p] - c1[q])
                        if a < t_cross < b:
                            breaks.append(t_cross)
            breaks = np.sort(breaks)
            fine = np.concatenate([np.linspace(u, v, 5)[:-1] for u, v in zip(breaks[:-1], breaks[1:])] + [[b]])
            t, w = composite_gauss_legendre(fine, order=16)
            s_light = np.maximum(np.min(c0[None, :] + c1[None, :] * t[:, None], axis=1), 0.0)
            integrand = np.exp(-sigma_t[None, :] * ((t - a)[:, None] + s_light[:, None]))
            phase = phase_np(medium.get("phase", {"kind": "isotropic"}), d @ to_light)
            radiance[i, j] = irradiance * sigma_s * phase * (w @ integrand)
    return radiance, transmittance


def _box_doc(camera, phase, beta):
    doc = scene_document("box_fog")
    doc["camera"].update(camera)
    doc["media"][0]["phase"] = phase
    doc["media"][0]["beta"] = beta
    return doc


OUTSIDE = {"width": 12, "height": 9}
INSIDE = {"position": [0, 0, 0], "look_at": [1, 2, 0.3], "width": 12, "height": 9}
PHASES = {"hg0.55": {"kind": "hg", "g": 0.55}, "cs0.7": {"kind": "cornette_shanks", "g": 0.7},
          "rayleigh": {"kind": "rayleigh"}}
BETAS = {"grey": 0.015, "colour": [0.02, 0.015, 0.01]}


@pytest.mark.parametrize("beta", BETAS, ids=list(BETAS))
@pytest.mark.parametrize("phase", PHASES, ids=list(PHASES))
@pytest.mark.parametrize("camera", ["outside", "inside"])
def test_box_fog_single_scattering(camera, phase, beta):
    doc = _box_doc(OUTSIDE if camera == "outside" else INSIDE, PHASES[phase], BETAS[beta])
    expected, _ = box_fog_reference(doc)
    image = np.asarray(scatter_jax.render(scatter_jax.load_scene(doc, dtype=jnp.float64), samples=256))
    assert image.shape == (9, 12, 3) and image.dtype == np.float64
    assert np.mean(expected > 0) > 0.5  # the fog fills most of the frame
    error = relative_rmse(image, expected)
    print(f"box fog {camera} {phase} {beta}: relative RMSE {error:.2e}")
    assert error <= 5e-3


@pytest.mark.parametrize("camera", ["outside", "inside"])
def test_box_fog_transmittance_and_depth_layers(camera):
    doc = _box_doc(OUTSIDE if camera == "outside" else INSIDE, PHASES["hg0.55"], BETAS["colour"])
    _, expected = box_fog_reference(doc)
    layers = scatter_jax.render_layers(scatter_jax.load_scene(doc, dtype=jnp.float64), samples=64)
    transmittance = np.asarray(layers["transmittance"])
    assert transmittance.shape == (9, 12)
    assert np.any(expected < 0.5)
    np.testing.assert_allclose(transmittance, expected, rtol=0, atol=1e-6)
    depth = np.asarray(layers["depth"])
    assert depth.shape == (9, 12) and np.all(np.isposinf(depth))


def test_box_fog_missed_pixels_are_black():
    """Rays that miss the box: radiance 0, transmittance 1 (a box off to the side of a wide view)."""
    doc = _box_doc({"width": 12, "height": 9, "fov_y_deg": 100}, PHASES["hg0.55"], BETAS["grey"])
    doc["media"][0]["min"], doc["media"][0]["max"] = [20, -10, -10], [60, 30, 30]
    expected, expected_t = box_fog_reference(doc)
    layers = scatter_jax.render_layers(scatter_jax.load_scene(doc, dtype=jnp.float64), samples=256)
    missed = expected_t == 1.0
    assert 0 < missed.sum() < missed.size
    assert np.all(np.asarray(layers["radiance"])[missed] == 0)
    assert np.all(np.asarray(layers["transmittance"])[missed] == 1)
    assert relative_rmse(layers["radiance"], expected) <= 5e-3


# ----------------------------------------------------------------------------- plane-parallel atmosphere

RAYLEIGH_BETA = np.array([5.802e-6, 13.558e-6, 33.1e-6])
RAYLEIGH_H = 8000.0
MIE_BETA, MIE_ABSORPTION, MIE_H, MIE_G = 3.996e-6, 0.444e-6, 1200.0, 0.8
TOP_M = 100e3
SUN_IRRADIANCE = np.array([1.474, 1.8504, 1.91198])
MAX_RAY_M = 2.0e6
CAMERA_Z = 2.0


def _sun(elevation_deg, azimuth_deg=0.0):
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]


def _atmosphere_doc(camera, sun_elevation_deg):
    return {"camera": dict(camera, position=[0.0, 0.0, CAMERA_Z]),
            "media": [{"kind": "earth_atmosphere", "shape": "plane_parallel", "ozone": None,
                       "ground_albedo": 0}],
            "lights": [{"kind": "directional", "to_light": _sun(sun_elevation_deg)}]}


# Fisheye looking up, 13×13: the centre pixel looks at the zenith and the outermost pixel centre inside the
# image circle (radius sqrt(164)/13) at 90° − 0.985·90.3° ≈ 1.04° elevation; pixels outside the circle are 0.
FISHEYE_UP = {"kind": "fisheye", "look_at": [0.0, 0.0, 1000.0], "up": [0.0, 1.0, 0.0], "fov_deg": 180.6,
              "width": 13, "height": 13}
# Pinhole low over the horizon, 30° in azimuth off the sun: elevations ≈ 1.01°–16.1°.
_LOW_AZ, _LOW_EL = math.radians(30.0), math.radians(8.55)
PINHOLE_LOW = {"kind": "pinhole", "look_at": [1000 * math.cos(_LOW_EL) * math.cos(_LOW_AZ),
                                              1000 * math.cos(_LOW_EL) * math.sin(_LOW_AZ),
                                              CAMERA_Z + 1000 * math.sin(_LOW_EL)],
               "fov_y_deg": 18.0, "width": 8, "height": 6}


def _view_depth(t, t_near, dz, k_rayleigh, k_mie):
    """Closed-form view optical depth (…, 3) from t_near to t (exponential profiles along a straight ray)."""
    z0 = CAMERA_Z + t_near * dz
    z = np.minimum(CAMERA_Z + t * dz, TOP_M)
    z0 = min(z0, TOP_M)
    col_r = RAYLEIGH_H / dz * (np.exp(-z0 / RAYLEIGH_H) - np.exp(-z / RAYLEIGH_H))
    col_m = MIE_H / dz * (np.exp(-z0 / MIE_H) - np.exp(-z / MIE_H))
    return col_r[..., None] * k_rayleigh + col_m[..., None] * k_mie


def atmosphere_ray_reference(direction, t_near, to_light, panels=400, order=12):
    """Single-scattered radiance (3,) of one rising ray of the plane-parallel atmosphere, float64."""
    dz = direction[2]
    assert dz > 0
    mu_sun = to_light[2]
    t_top = (TOP_M - CAMERA_Z) / dz
    t_end = min(t_top, t_near + MAX_RAY_M)
    length = t_end - t_near
    breaks = t_near + np.concatenate([[0.0], np.geomspace(1e-3, length, panels)])
    t, w = composite_gauss_legendre(breaks, order)
    z = CAMERA_Z + t * dz
    dens_r, dens_m = np.exp(-z / RAYLEIGH_H), np.exp(-z / MIE_H)
    k_mie = MIE_BETA + MIE_ABSORPTION
    view = np.exp(-_view_depth(t, t_near, dz, RAYLEIGH_BETA, k_mie))
    col_r = RAYLEIGH_H * (dens_r - math.exp(-TOP_M / RAYLEIGH_H))
    col_m = MIE_H * (dens_m - math.exp(-TOP_M / MIE_H))
    sun = np.exp(-(col_r[:, None] * RAYLEIGH_BETA + col_m[:, None] * k_mie) / mu_sun)
    cos_theta = float(direction @ to_light)
    p_r = phase_np({"kind": "rayleigh"}, cos_theta)
    p_m = phase_np({"kind": "cornette_shanks", "g": MIE_G}, cos_theta)
    scattering = dens_r[:, None] * RAYLEIGH_BETA * p_r + (dens_m * MIE_BETA * p_m)[:, None]
    return SUN_IRRADIANCE * (w @ (view * sun * scattering))


def atmosphere_reference(doc):
    cam = doc["camera"]
    to_light = np.asarray(doc["lights"][0]["to_light"], float)
    to_light /= np.linalg.norm(to_light)
    args = (cam["position"], cam["look_at"], cam.get("up", [0, 0, 1]))
    if cam["kind"] == "fisheye":
        directions, valid = fisheye_directions(*args, cam["fov_deg"], cam["width"], cam["height"])
        t_near = np.full(valid.shape, 0.1)
    else:
        directions, cos_forward = pinhole_directions(*args, cam["fov_y_deg"], cam["width"], cam["height"])
        valid = np.ones(cos_forward.shape, bool)
        t_near = 0.1 / cos_forward
    elevation = np.degrees(np.arcsin(directions[..., 2]))
    out = np.zeros(directions.shape)
    for index in zip(*np.nonzero(valid)):
        out[index] = atmosphere_ray_reference(directions[index], t_near[index], to_light)
    return out, elevation[valid]


def test_atmosphere_reference_self_checks():
    """The reference's view depth (closed form) matches a cumulative quadrature; its ray integral converges."""
    d = np.array([math.cos(math.radians(1.0)), 0.0, math.sin(math.radians(1.0))])
    t = np.linspace(0.1, 0.1 + MAX_RAY_M, 400001)
    z = CAMERA_Z + t * d[2]
    sigma = np.exp(-z / RAYLEIGH_H)[:, None] * RAYLEIGH_BETA + (np.exp(-z / MIE_H) * 4.44e-6)[:, None]
    cumulative = np.sum(0.5 * (sigma[1:] + sigma[:-1]) * np.diff(t)[:, None], axis=0)
    np.testing.assert_allclose(_view_depth(t[-1], 0.1, d[2], RAYLEIGH_BETA, 4.44e-6), cumulative, rtol=1e-6)
    sun = np.asarray(_sun(5.0))
    coarse = atmosphere_ray_reference(d, 0.1, sun, panels=200, order=8)
    fine = atmosphere_ray_reference(d, 0.1, sun, panels=800, order=16)
    np.testing.assert_allclose(coarse, fine, rtol=1e-9)


@pytest.mark.parametrize("sun_elevation", [5.0, 40.0])
@pytest.mark.parametrize("camera", ["fisheye_up", "pinhole_low"])
def test_plane_parallel_atmosphere(camera, sun_elevation):
    doc = _atmosphere_doc(FISHEYE_UP if camera == "fisheye_up" else PINHOLE_LOW, sun_elevation)
    expected, elevations = atmosphere_reference(doc)
    assert 1.0 <= elevations.min() <= 1.1 and elevations.max() <= 90.0
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    image = np.asarray(scatter_jax.render(scene, samples=256))
    error = relative_rmse(image, expected)
    worst = np.max(np.abs(image - expected) / np.maximum(np.abs(expected), 1e-30), where=expected > 0,
                   initial=0.0)
    print(f"plane-parallel {camera} sun {sun_elevation}°: elevations {elevations.min():.2f}–"
          f"{elevations.max():.2f}°, relative RMSE {error:.2e}, worst pixel {worst:.2e}")
    assert error <= 1e-2


def test_plane_parallel_pixels_outside_fisheye_circle_are_black():
    doc = _atmosphere_doc(FISHEYE_UP, 40.0)
    layers = scatter_jax.render_layers(scatter_jax.load_scene(doc, dtype=jnp.float64), samples=16)
    _, valid = fisheye_directions(doc["camera"]["position"], FISHEYE_UP["look_at"], FISHEYE_UP["up"],
                                  FISHEYE_UP["fov_deg"], 13, 13)
    radiance = np.asarray(layers["radiance"])
    assert np.all(radiance[~valid] == 0) and np.all(radiance[valid] > 0)
    assert np.all(np.isposinf(np.asarray(layers["depth"])))  # every valid ray rises: no ground


# ----------------------------------------------------------------------------- spherical atmosphere LUT

PLANET_M, TOP_RADIUS_M = 6360e3, 6460e3
LUT_ALTITUDES = (0.0, 1e3, 10e3, 60e3)
# "Not tiny": the component's optical depth with Earth's coefficients (Rayleigh blue, Mie extinction) ≥ 1e-3.
TINY_OPTICAL_DEPTH = 1e-3
COMPONENT_EXTINCTION = {"rayleigh": RAYLEIGH_BETA[2], "mie": MIE_BETA + MIE_ABSORPTION}


def spherical_column(altitude, mu, scale_height):
    """∫_0^d exp(−h(s)/H) ds along a ray from altitude h0 with cos zenith μ to the top sphere."""
    r0 = PLANET_M + altitude
    d = -r0 * mu + math.sqrt(r0 * r0 * (mu * mu - 1.0) + TOP_RADIUS_M ** 2)
    excess0 = altitude * (2.0 * PLANET_M + altitude)  # r0² − R²

    def density(s):
        excess = s * s + 2.0 * r0 * mu * s + excess0  # r(s)² − R², without cancellation
        return math.exp(-(excess / (math.sqrt(excess + PLANET_M ** 2) + PLANET_M)) / scale_height)

    tangent = -r0 * mu
    value, _ = quad(density, 0.0, d, points=[tangent] if 0.0 < tangent < d else None, limit=400,
                    epsabs=0.0, epsrel=1e-11)
    return value


def _lut_cases():
    """(altitude, μ) pairs: a grid from −0.15 to 1 plus rays just above the horizon; ground hits skipped."""
    cases = []
    for h in LUT_ALTITUDES:
        mu_horizon = -math.sqrt(h * (2 * PLANET_M + h)) / (PLANET_M + h)
        grid = list(np.linspace(-0.15, 1.0, 47)) + [mu_horizon + dm for dm in (1e-4, 1e-3, 3e-3, 1e-2)]
        cases += [(h, float(mu)) for mu in sorted(grid) if mu > mu_horizon]
    return cases


@pytest.fixture(scope="module")
def lut_columns():
    """{(h, μ): (renderer columns (2,), reference columns (2,))} for the spherical atmosphere, float64."""
    doc = {"camera": {"position": [0, 0, 2], "look_at": [1, 0, 2], "width": 2, "height": 2},
           "media": [{"kind": "earth_atmosphere", "ozone": None}],
           "lights": [{"kind": "directional", "to_light": [0, 0, 1]}]}
    atmosphere = scatter_jax.load_scene(doc, dtype=jnp.float64).media[0].prepare()
    cases = _lut_cases()
    positions = jnp.asarray([[0.0, 0.0, h] for h, _ in cases])
    to_light = jnp.asarray([[math.sqrt(1.0 - mu * mu), 0.0, mu] for _, mu in cases])
    columns = jax.vmap(lambda p, l: jnp.stack(atmosphere.columns_toward(p, l)))(positions, to_light)
    columns = np.asarray(columns)
    out = {}
    for (h, mu), got in zip(cases, columns):
        out[(h, mu)] = (got, np.array([spherical_column(h, mu, RAYLEIGH_H), spherical_column(h, mu, MIE_H)]))
    return out


@pytest.mark.parametrize("altitude", LUT_ALTITUDES)
def test_spherical_transmittance_rayleigh_blue(lut_columns, altitude):
    errors = [abs(math.exp(-RAYLEIGH_BETA[2] * got[0]) - math.exp(-RAYLEIGH_BETA[2] * ref[0]))
              for (h, _), (got, ref) in lut_columns.items() if h == altitude]
    print(f"h = {altitude:g} m: {len(errors)} rays, max |ΔT_blue| = {max(errors):.2e}")
    assert max(errors) <= 1e-3


# The table interpolates log(column): with linear interpolation of the columns themselves, Mie columns from
# 10 km and 60 km (rows 0.8–2 Mie scale heights apart) were 1.5–5% too large.
@pytest.mark.parametrize(("component", "altitude"), [
    (c, h) for c in ("rayleigh", "mie") for h in LUT_ALTITUDES])
def test_spherical_column_density(lut_columns, component, altitude):
    index = 0 if component == "rayleigh" else 1
    k = COMPONENT_EXTINCTION[component]
    rel = [abs(got[index] / ref[index] - 1.0) for (h, _), (got, ref) in lut_columns.items()
           if h == altitude and k * ref[index] >= TINY_OPTICAL_DEPTH]
    print(f"{component} h = {altitude:g} m: {len(rel)} rays not tiny, max relative error "
          f"{max(rel, default=0):.2e}")
    assert rel, "no ray with a non-negligible column"
    assert max(rel) <= 1e-2
