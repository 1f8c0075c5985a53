"""The "lut" multiple-scattering method (Hillaire 2020's table, `scatter_jax.multiple_lut`) and skylight.

Checked against what it does not share code with: a float64 nested quadrature of one table entry written
here, the project's path tracer (cached converged sky references made by benchmarks/make_sky_reference.py,
and small path-traced fog images), closed forms, and finite differences.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, composite_gauss_legendre, relative_rmse
from test_march import phase_np

import scatter_jax
from scatter_jax.integrate._pathtrace import pathtrace_layers
from scatter_jax.multiple import _lut as multiple_lut
from scatter_jax.multiple import _methods as multiple_methods
from scatter_jax.multiple import _skylight as skylight

ROOT = Path(__file__).resolve().parents[1]
SKY_REFERENCE = ROOT / "tests" / "data" / "plane_parallel_sky_reference.npz"
sys.path.insert(0, str(ROOT / "benchmarks"))

RAYLEIGH_BETA = np.array([5.802e-6, 13.558e-6, 33.1e-6])
RAYLEIGH_H = 8000.0
MIE_BETA, MIE_ABSORPTION, MIE_H, MIE_G = 3.996e-6, 0.444e-6, 1200.0, 0.8
TOP_M = 100e3
MAX_RAY_M = 2.0e6


def _plane_parallel_media(albedo):
    doc = {"camera": {"position": [0, 0, 2], "look_at": [0, 1, 2], "width": 1, "height": 1},
           "media": [{"kind": "earth_atmosphere", "shape": "plane_parallel", "ozone": None,
                      "ground_albedo": albedo}],
           "lights": [{"kind": "directional", "to_light": [0, 0, 1]}]}
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    return tuple(m.prepare() for m in scene.media)


def _optical_depth(h, nu, t):
    """Closed-form view optical depth (…, 3) from altitude h along cos zenith ν ≠ 0 over distance t."""
    out = 0.0
    for k, scale in ((RAYLEIGH_BETA, RAYLEIGH_H), (np.full(3, MIE_BETA + MIE_ABSORPTION), MIE_H)):
        # ∫ e^{−z/H} dt = H e^{−h/H} (1 − e^{−tν/H}) / ν, with expm1 for the small rises of level rays.
        column = scale * math.exp(-h / scale) * -np.expm1(-t * nu / scale) / nu
        out = out + column[..., None] * k
    return out


def _sun_transmittance(z, mu_s):
    col_r = RAYLEIGH_H * (np.exp(-z / RAYLEIGH_H) - math.exp(-TOP_M / RAYLEIGH_H))
    col_m = MIE_H * (np.exp(-z / MIE_H) - math.exp(-TOP_M / MIE_H))
    return np.exp(-(col_r[..., None] * RAYLEIGH_BETA + (col_m * (MIE_BETA + MIE_ABSORPTION))[..., None]) / mu_s)


def reference_entry(h, mu_s, albedo, n_nu=96, n_phi=720):
    """(Ψ_ms, J_h, J_z, Q_hh, Q_aa, Q_hz) (6, 3) of the plane-parallel sky at altitude h for a unit sun of cos zenith μ_s > 0,
    by float64 quadrature: Gauss–Legendre in ν on each hemisphere, the midpoint rule in azimuth, composite
    Gauss–Legendre along each ray (t on geometric panels), closed-form transmittances; Mie by Cornette–Shanks,
    Rayleigh's phase, the lit Lambertian ground. The same model as the table (first scattering with the media's
    phases, the series 1/(1 − f_ms) on Ψ, J and Q, f_ms with the ground's return a·T), none of its code."""
    x, w = np.polynomial.legendre.leggauss(n_nu)
    nus = np.concatenate([0.5 * (x - 1.0), 0.5 * (x + 1.0)])
    nu_weights = np.concatenate([0.5 * w, 0.5 * w])
    phis = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    sin_s = math.sqrt(1 - mu_s * mu_s)
    psi = np.zeros(3)
    first = np.zeros((2, 3))  # along x (the sun's azimuth) and z
    second = np.zeros((3, 3))  # Q_xx, Q_yy, Q_xz
    fraction = np.zeros(3)
    for nu, weight in zip(nus, nu_weights):
        t_end = min((TOP_M - h) / nu if nu > 0 else h / -nu, MAX_RAY_M)
        breaks = np.concatenate([[0.0], np.geomspace(1e-2, t_end, 120)])
        t, tw = composite_gauss_legendre(breaks, 8)
        z = h + t * nu
        view = np.exp(-_optical_depth(h, nu, t))
        sun = _sun_transmittance(z, mu_s)
        rho_r, rho_m = np.exp(-z / RAYLEIGH_H), np.exp(-z / MIE_H)
        a_r = tw @ (view * sun * rho_r[:, None])  # (3,)
        a_m = tw @ (view * sun * rho_m[:, None])
        sigma_s = rho_r[:, None] * RAYLEIGH_BETA + (rho_m * MIE_BETA)[:, None]
        fraction += weight / 2 * (tw @ (view * sigma_s))
        ground = np.zeros(3)
        if nu < 0:
            to_ground = np.exp(-_optical_depth(h, nu, t_end))
            ground = to_ground * albedo / math.pi * mu_s * _sun_transmittance(np.asarray(0.0), mu_s)
            fraction += weight / 2 * to_ground * albedo  # the ground's return of isotropic unit radiance
        sin_nu = math.sqrt(max(1 - nu * nu, 0.0))
        cos_theta = sin_nu * np.cos(phis) * sin_s + nu * mu_s  # ω·l
        radiance = (RAYLEIGH_BETA * a_r) * phase_np({"kind": "rayleigh"}, cos_theta)[:, None] + \
            (MIE_BETA * a_m) * phase_np({"kind": "cornette_shanks", "g": MIE_G}, cos_theta)[:, None] + ground
        mean_phi = radiance.mean(axis=0)
        psi += weight / 2 * mean_phi
        first[0] += weight / 2 * sin_nu * (np.cos(phis)[:, None] * radiance).mean(axis=0)
        first[1] += weight / 2 * nu * mean_phi
        cos_phi, sin_phi = np.cos(phis)[:, None], np.sin(phis)[:, None]
        second[0] += weight / 2 * ((sin_nu ** 2 * cos_phi ** 2 - 1.0 / 3.0) * radiance).mean(axis=0)
        second[1] += weight / 2 * ((sin_nu ** 2 * sin_phi ** 2 - 1.0 / 3.0) * radiance).mean(axis=0)
        second[2] += weight / 2 * (sin_nu * nu * cos_phi * radiance).mean(axis=0)
    series = 1.0 / (1.0 - fraction)
    return np.concatenate([(psi * series)[None], first * series, second * series], axis=0)


@pytest.mark.parametrize("altitude, mu_s", [(500.0, 0.3), pytest.param(6000.0, 0.1, marks=pytest.mark.slow)])
def test_table_entry_matches_nested_quadrature(altitude, mu_s):
    """One entry of the altitude table (2048 directions, the table's march; Ψ, J and the second moment Q)
    against the float64 quadrature."""
    media = _plane_parallel_media(0.3)
    sphere = jnp.asarray(multiple_lut.fibonacci_sphere(2048))
    entry = np.asarray(jax.jit(lambda h, mu: multiple_lut.altitude_entry(media, h, mu, sphere))(
        jnp.asarray(altitude), jnp.asarray(mu_s)))
    expected = reference_entry(altitude, mu_s, 0.3)
    np.testing.assert_allclose(entry[0], expected[0], rtol=0.015)
    # The first and second moments, relative to Ψ (their size as a fraction of the mean radiance is what the
    # source sees).
    np.testing.assert_allclose(entry[1:], expected[1:], atol=0.015 * float(np.max(expected[0])))
    assert np.max(np.abs(expected[1:3])) > 0.05 * np.max(expected[0])  # the moments are not negligible here
    assert np.max(np.abs(expected[3:])) > 0.05 * np.max(expected[0])


def test_table_is_built_from_its_entries_and_read_at_its_nodes():
    media = _plane_parallel_media(0.0)
    lut = multiple_lut.build_altitude_lut(media, 16, jnp.float64)
    i, j = 3, 20
    nodes = lut.nodes(0)
    np.testing.assert_allclose(np.asarray(nodes)[[0, -1]], [0.0, TOP_M])
    mus = jnp.linspace(-1.0, 1.0, multiple_lut.LUT_COS_ZENITHS)
    h, mu = nodes[i], mus[j]
    sphere = jnp.asarray(multiple_lut.fibonacci_sphere(16))
    entry = jax.jit(lambda h, mu: multiple_lut.altitude_entry(media, h, mu, sphere))(h, mu)
    table = lut.tables[0]
    np.testing.assert_allclose(np.asarray(table[i, j]), np.asarray(entry), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(lut.lookup(h, mu)), np.asarray(entry), rtol=1e-10)
    # Between nodes: bilinear in (x, μ) with h = h_top x², so at the midpoint in x and μ the mean of the
    # four corners.
    x_mid = (i + 0.5) / (multiple_lut.LUT_ALTITUDES - 1)
    mu_mid = 0.5 * (mus[j] + mus[j + 1])
    corners = table[i:i + 2, j:j + 2].mean(axis=(0, 1))
    np.testing.assert_allclose(np.asarray(lut.lookup(TOP_M * x_mid ** 2, mu_mid)), np.asarray(corners), rtol=1e-9)


def test_fog_and_atmosphere_tables_meet_at_the_fog_top():
    """With an atmosphere and a height fog, the fog's table serves up to its top and the atmosphere's above;
    both hold the same field, so the two agree near the fog's top (within interpolation)."""
    doc = _tiny_sky_with_fog()
    doc["media"].insert(0, {"kind": "earth_atmosphere", "shape": "plane_parallel", "ozone": None})
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)
    lut = jax.jit(lambda media: multiple_lut.build_altitude_lut(media, 16, jnp.float64))(media)
    assert lut.quadratic == (False, True)
    np.testing.assert_allclose(float(lut.tops_m[0]), 600.0)
    below = np.asarray(lut.lookup(599.0, 0.3))
    np.testing.assert_allclose(below, np.asarray(_bilinear_at(lut, 0, 599.0, 0.3)), rtol=1e-10)
    above = np.asarray(lut.lookup(601.0, 0.3))
    np.testing.assert_allclose(above, np.asarray(_bilinear_at(lut, 1, 601.0, 0.3)), rtol=1e-10)
    np.testing.assert_allclose(below[0], above[0], rtol=0.1)


def _bilinear_at(lut, k, h, mu):
    return multiple_lut._bilinear_rows(lut.tables[k], lut._row_coordinate(k, h), mu)


def test_fibonacci_sphere_and_mean_cosines():
    d = multiple_lut.fibonacci_sphere(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=0.02)
    np.testing.assert_allclose(d.T @ d / 64, np.eye(3) / 3, atol=0.01)  # second moments of the sphere
    mu, w = composite_gauss_legendre(np.linspace(-1.0, 1.0, 201), 8)
    for kind, g in (("hg", 0.6), ("cornette_shanks", 0.8), ("cornette_shanks", -0.3), ("rayleigh", None)):
        spec = {"kind": kind, "g": g}
        doc_phase = spec if g is not None else {"kind": kind}
        section = scatter_jax.load_scene({"camera": {"position": [0, 0, 0], "look_at": [0, 1, 0]},
                                          "media": [{"kind": "box_fog", "min": [0, 0, 0], "max": [1, 1, 1],
                                                     "beta": 1.0, "phase": doc_phase}],
                                          "lights": [{"kind": "directional", "to_light": [0, 0, 1]}]},
                                         dtype=jnp.float64)
        phase = section.media[0].phase
        expected = 2 * math.pi * np.sum(w * mu * phase_np(spec, mu))
        assert float(multiple_lut.mean_cosine(phase)) == pytest.approx(expected, abs=1e-9)


def _sky_cases():
    with np.load(SKY_REFERENCE) as data:
        return sorted(k[:-len("_document")] for k in data.files if k.endswith("_document"))


# The fisheye's two suns share one compiled render; the pinhole's two run with the slow tests.
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c.startswith("pinhole") else c
                                  for c in _sky_cases()])
def test_plane_parallel_sky_within_5_percent_of_path_tracer(case):
    """The issue's done-when: plane-parallel skies (Rayleigh + CS Mie, no ozone, black ground, camera 2 m,
    sun 5° and 40°) with "multiple", 256 samples and supersample 2, within 5% relative RMSE of a converged
    path tracer (cached; multiple scattering adds 45–60% in blue there, so single scattering is far off)."""
    with np.load(SKY_REFERENCE) as data:
        doc = json.loads(str(data[f"{case}_document"]))
        reference = data[f"{case}_radiance"]
        noise = math.sqrt(float(np.mean(data[f"{case}_variance"]))) / math.sqrt(float(np.mean(reference ** 2)))
    assert doc["render"] == {"scattering": "multiple", "samples": 256, "supersample": 2}
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    multiple = np.asarray(scatter_jax.render(scene))
    single = np.asarray(scatter_jax.render(scene, scattering="single"))
    error = relative_rmse(multiple, reference)
    print(f"{case}: multiple {error:.2%}, single {relative_rmse(single, reference):.2%}, "
          f"reference noise {noise:.2%}")
    assert noise < 0.01
    assert relative_rmse(single, reference) > 0.15
    assert error < 0.05


@pytest.mark.slow
def test_regenerated_sky_reference_agrees_with_the_cache(tmp_path):
    """Regenerates the references (benchmarks/make_sky_reference.py, fewer paths) and compares them with the
    cached ones within their noise."""
    import make_sky_reference

    out = tmp_path / "reference.npz"
    sys.argv = ["make_sky_reference.py", "--spp", "16384", "--out", str(out)]
    make_sky_reference.main()
    with np.load(out) as fresh, np.load(SKY_REFERENCE) as cached:
        for case in _sky_cases():
            a, b = fresh[f"{case}_radiance"], cached[f"{case}_radiance"]
            sigma = np.sqrt(fresh[f"{case}_variance"] + cached[f"{case}_variance"])
            assert relative_rmse(a, b) < 0.03
            assert np.mean(np.abs(a - b) <= 4 * sigma + 1e-12) > 0.97


# ------------------------------------------------------------------------------------------- box fog

def _box_doc(light, g=0.0, beta=0.015, absorption=0.0015, width=6, height=5, grid=8):
    return {"camera": {"position": [50, -150, 50], "look_at": [50, 50, 50], "fov_y_deg": 50, "width": width,
                       "height": height},
            "media": [{"kind": "box_fog", "min": [0, 0, 0], "max": [100, 100, 100], "beta": beta,
                       "absorption": absorption, "phase": {"kind": "hg", "g": g}}],
            "lights": [light],
            "render": {"scattering": "multiple", "samples": 128, "supersample": 2,
                       "multiple": {"method": "lut", "grid": grid}}}


SUN = {"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": 1.0}


def test_box_fog_lut_against_path_tracer():
    """The issue's 100 m box of σ_s = 0.015 m⁻¹, albedo 0.9, isotropic, lit by the sun: single scattering is
    40% low, the voxel table within 5% (the path tracer's own noise is about 2%)."""
    scene = scatter_jax.load_scene(_box_doc(SUN), dtype=jnp.float64)
    traced = pathtrace_layers(scene, 4096, seed=11)
    reference = np.asarray(traced["radiance"])
    noise = math.sqrt(float(np.mean(traced["variance"]))) / math.sqrt(float(np.mean(reference ** 2)))
    lut = np.asarray(scatter_jax.render(scene))
    single = np.asarray(scatter_jax.render(scene, scattering="single"))
    error = relative_rmse(lut, reference)
    print(f"box fog: lut {error:.2%}, single {relative_rmse(single, reference):.2%}, noise {noise:.2%}")
    assert noise < 0.03
    assert relative_rmse(single, reference) > 0.3
    assert error < 0.05


def test_voxel_table_lookup_of_a_point_light():
    """The lookup at a voxel centre returns its entry, trilinear between centres, clamped outside them; the
    point light's entries are positive and fall off away from the light."""
    light = {"kind": "point", "position": [20, 20, 20], "intensity": 100.0, "range": 500}
    scene = scatter_jax.load_scene(_box_doc(light, grid=4), dtype=jnp.float64)
    fog = scene.media[0].prepare()
    lut = multiple_lut.build_voxel_lut(fog, (fog,), scene.lights, 4, 32, None)
    table = np.asarray(lut.table)
    assert np.all(table[..., 0, :] > 0)
    assert table[0, 0, 0, 0, 0] > table[3, 3, 3, 0, 0]
    centre = multiple_lut.voxel_centres(fog.box_min, fog.box_max, 4)[1, 2, 3]
    np.testing.assert_allclose(np.asarray(lut.lookup(centre)), table[1, 2, 3], rtol=1e-10)
    between = 0.5 * (multiple_lut.voxel_centres(fog.box_min, fog.box_max, 4)[1, 2, 3] +
                     multiple_lut.voxel_centres(fog.box_min, fog.box_max, 4)[2, 2, 3])
    np.testing.assert_allclose(np.asarray(lut.lookup(between)), 0.5 * (table[1, 2, 3] + table[2, 2, 3]),
                               rtol=1e-10)
    # Outside the outer centres the lookup clamps.
    np.testing.assert_allclose(np.asarray(lut.lookup(jnp.array([0.0, 0.0, 0.0]))), table[0, 0, 0], rtol=1e-10)


def test_mean_box_transmittance_matches_quadrature():
    """Skylight's self-shadowing of a box: the mean over the sphere of exp(−σ_t d(ω)) at the cube's centre,
    against a float64 quadrature over the cube's faces (by symmetry, one face: 1/6 of the sphere)."""
    scene = scatter_jax.load_scene(_box_doc(SUN, beta=0.02, absorption=0.0), dtype=jnp.float64)
    fog = scene.media[0]
    shadow = skylight.mean_box_transmittance(fog, 3, 4096)
    # Over the face z = 50 (seen from the centre): ω = (x, y, 50)/r, dω = 50 dx dy / r³.
    x, w = composite_gauss_legendre(np.linspace(-50, 50, 21), 8)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    r = np.sqrt(xx ** 2 + yy ** 2 + 50.0 ** 2)
    face = np.sum(np.outer(w, w) * 50.0 / r ** 3 * np.exp(-0.02 * r))
    expected = 6 * face / (4 * math.pi)
    np.testing.assert_allclose(np.asarray(shadow.table[1, 1, 1]), expected, rtol=2e-3)


# ------------------------------------------------------------------------------------------- skylight

def test_skylight_brightens_the_shaded_side_of_the_default_fog():
    """The default scene's atmosphere and height fog, looking away from the sun (the fog's shaded side): the
    sky's light (in the joint altitude table) lifts the fog well above single scattering; against the path
    tracer, error measured in benchmarks/results/skylight_error.md (a small check here)."""
    from skylight_error import skylight_document

    doc = skylight_document("away_from_sun", width=4, height=3)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    multiple = np.asarray(scatter_jax.render(scene, samples=64, supersample=1))
    single = np.asarray(scatter_jax.render(scene, samples=64, supersample=1, scattering="single"))
    ratio = multiple.mean(axis=(0, 1)) / single.mean(axis=(0, 1))
    print("shaded side, multiple / single:", ratio)
    assert np.all(ratio > 1.1) and ratio[2] > 1.5


def test_bounded_fog_under_atmosphere_gets_skylight_with_either_method():
    doc = _box_doc(SUN, width=3, height=2, grid=4)
    doc["media"].insert(0, {"kind": "earth_atmosphere", "ground_albedo": 0.0})
    doc["lights"] = [{"kind": "directional", "to_light": [0.3, -0.5, 0.3]}]
    doc["render"]["multiple"]["directions"] = 16
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)

    def kinds(options):  # traced abstractly: which sources, without computing their tables
        sources = jax.eval_shape(lambda: multiple_methods.lut_sources(scene, media, options))
        return sorted(type(s).__name__ for s in sources)

    assert kinds(scene.options.multiple) == ["AltitudeSource", "VoxelSource"]
    assert kinds(dataclasses.replace(scene.options.multiple, method="segmented")) == ["AltitudeSource",
                                                                                      "SkylightSource"]

    @jax.jit
    def tables(media):
        # The voxel table with the sky is brighter than without it, by the sky's light through the box.
        sky, _ = multiple_lut.build_sky_average(scene, media, scene.options.multiple)
        with_sky = multiple_lut.build_voxel_lut(media[1], media, scene.lights, 2, 8, sky).table[..., 0, :]
        without = multiple_lut.build_voxel_lut(media[1], media, scene.lights, 2, 8, None).table[..., 0, :]
        return with_sky, without

    with_sky, without = tables(media)
    assert np.all(np.asarray(with_sky) > np.asarray(without))


# ------------------------------------------------------------------------------------------- gradients

def _tiny_sky_with_fog():
    return {"camera": {"position": [0, 0, 20], "look_at": [0, 1000, 40], "fov_y_deg": 10, "width": 2, "height": 1},
            "media": [{"kind": "height_fog", "beta": 0.0006, "rho": 1.0, "scale_height": 60, "top": 600,
                       "phase": {"kind": "hg", "g": 0.6}}],
            "lights": [{"kind": "directional", "to_light": [0.3, 1.0, 0.2]}],
            "render": {"scattering": "multiple", "samples": 16, "multiple": {"directions": 8}}}


def test_gradients_match_finite_differences_and_do_not_recompile():
    from scatter_jax.pipeline._render import trace_count

    base = scatter_jax.load_scene(_tiny_sky_with_fog(), dtype=jnp.float64)

    def image_sum(fog_rho, g):
        scene = eqx.tree_at(lambda s: (s.media[0].rho, s.media[0].phase.g), base, (fog_rho, g))
        return jnp.sum(scatter_jax.render(scene))

    rho0, g0 = jnp.asarray(1.0, jnp.float64), jnp.asarray(0.6, jnp.float64)
    # One compilation: the value and the gradient together (the central differences use the value).
    value_and_grads = jax.jit(jax.value_and_grad(image_sum, argnums=(0, 1)))
    grads = value_and_grads(rho0, g0)[1]
    count = trace_count()
    fd_rho = central_difference(lambda r: value_and_grads(jnp.asarray(r, jnp.float64), g0)[0], 1.0, 1e-4)
    fd_g = central_difference(lambda g: value_and_grads(rho0, jnp.asarray(g, jnp.float64))[0], 0.6, 1e-4)
    assert trace_count() == count  # new values, same compiled render
    np.testing.assert_allclose(float(grads[0]), fd_rho, rtol=1e-5)
    np.testing.assert_allclose(float(grads[1]), fd_g, rtol=1e-5)
    assert abs(float(grads[1])) > 0  # g reaches the image through the table's first moment


def test_orders_one_builds_nothing_and_orders_two_drops_the_series():
    doc = _tiny_sky_with_fog()
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)
    options = scene.options.multiple
    assert multiple_methods.lut_sources(scene, media, dataclasses.replace(options, orders=1)) == []
    table = jax.jit(lambda media, orders: multiple_methods.lut_sources(
        scene, media, dataclasses.replace(options, orders=orders))[0].sky.lut.tables[-1], static_argnums=1)
    full, second = table(media, 0), table(media, 2)
    assert np.all(np.asarray(full[..., 0, :]) >= np.asarray(second[..., 0, :]))
    assert np.any(np.asarray(full[..., 0, :]) > 1.001 * np.asarray(second[..., 0, :]))


def _street_document(width=8, height=6, method="lut"):
    """The Fig. 10 street (height fog, spot lights) with multiple scattering, small, without its buildings."""
    from conftest import scene_document

    doc = scene_document("fig10_street")
    doc.pop("geometry")
    doc["lights"] = doc["lights"][:2]
    doc["camera"].update(width=width, height=height)
    doc["render"] = {"scattering": "multiple", "samples": 8, "multiple": {"method": method}}
    return doc


def test_positional_lights_in_height_fog_under_the_lut_method_warn():
    """The altitude table holds no point or spot light's multiple scattering (the segmented method's regions
    do, `multiple_segmented.region_box`): loading such a scene with `method: "lut"` says so, once per light,
    naming the light and the medium; the default method, and a box fog's lights, do not."""
    import warnings

    from scatter_jax.scene._parse import with_render_options

    def said(load):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = load()
        return result, [str(w.message) for w in caught if "multiple scattering" in str(w.message)]

    scene, messages = said(lambda: scatter_jax.load_scene(_street_document()))
    assert len(messages) == 2
    assert messages[0].startswith("render.multiple.method: lights[0] (spot) adds no multiple scattering in "
                                  "media[0] (height_fog) with 'lut'")
    assert messages[1].startswith("render.multiple.method: lights[1] (spot)")
    assert said(lambda: with_render_options(scene, samples=16))[1] == []  # said at load already
    segmented, messages = said(lambda: scatter_jax.load_scene(_street_document(method="segmented")))
    assert messages == [] and all(orders >= 2 for orders in segmented.options.multiple.resolved_regions[0])
    # Switching a loaded scene to "multiple" with the table says it too; to the default method not.
    doc = _street_document(method="segmented")
    doc["render"]["scattering"] = "single"
    single = scatter_jax.load_scene(doc)
    assert len(said(lambda: with_render_options(single, scattering="multiple", multiple={"method": "lut"}))[1]) == 2
    assert said(lambda: with_render_options(single, scattering="multiple"))[1] == []
    from conftest import scene_document

    box = scene_document("fig7b_point")
    box["render"] = {"scattering": "multiple", "samples": 8, "multiple": {"method": "lut"}}
    assert said(lambda: scatter_jax.load_scene(box))[1] == []


def test_cli_prints_the_warning_as_one_line(capsys, monkeypatch, tmp_path):
    from scatter_jax.cli import _render as cli

    (tmp_path / "street.json").write_text(json.dumps(_street_document(4, 3)))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["street.json", "-o", "street.exr"])
    _, err = capsys.readouterr()
    assert exit_info.value.code == 0
    lines = [line for line in err.splitlines() if "multiple scattering" in line]
    assert len(lines) == 2 and all(line.startswith("warning: render.multiple.method: lights[") for line in lines)
    assert "UserWarning" not in err and "Traceback" not in err
    assert (tmp_path / "street.exr").exists()


def test_in_scattered_is_the_phase_integral_of_the_degree_two_radiance():
    """`in_scattered` with Ψ, J and Q equals ∫ p(ω·d) L(ω) dω for L = Ψ + 3J·ω + (15/2)ω·Qω (a Fibonacci sphere
    of 200000 directions here): the Funk–Hecke weights g₁ and χ₂ of HG and Cornette–Shanks phases."""
    from scatter_jax.media._phase import CornetteShanksPhase, HenyeyGreensteinPhase
    rng = np.random.default_rng(3)
    psi = np.array([1.0, 0.7, 0.5])
    first = 0.15 * rng.standard_normal((3, 3))
    q = 0.05 * rng.standard_normal((3, 3, 3))
    q = 0.5 * (q + np.transpose(q, (1, 0, 2)))
    q -= np.eye(3)[:, :, None] * np.trace(q)[None, None, :] / 3.0
    d = np.array([0.3, -0.5, 0.81])
    d /= np.linalg.norm(d)
    omega = np.asarray(multiple_lut.fibonacci_sphere(200000))
    radiance = psi + 3.0 * omega @ first + 7.5 * np.einsum("ni,nj,ijc->nc", omega, omega, q)
    for phase in (HenyeyGreensteinPhase(g=jnp.asarray(0.7)), CornetteShanksPhase(g=jnp.asarray(0.6))):
        # Light arriving from ω scattered toward the camera: the propagation direction −ω turned into −d.
        p = np.asarray(phase(jnp.asarray(omega @ d)))
        expected = 4.0 * np.pi * np.mean(p[:, None] * radiance, axis=0)
        got = multiple_lut.in_scattered(((jnp.ones(3),),), ((phase.mean_cosine(),),), ((1.0,),), jnp.asarray(psi),
                                        jnp.asarray(first), jnp.asarray(d), jnp.asarray(q),
                                        ((phase.second_moment(),),))
        np.testing.assert_allclose(np.asarray(got), expected, rtol=2e-3)
