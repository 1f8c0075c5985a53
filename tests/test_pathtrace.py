"""The Monte Carlo path tracer (`scatter_jax.pathtrace`): its sampling routines, single scattering against the
ray-marcher, energy conservation, and what multiple scattering adds.

Every comparison is within Monte Carlo noise estimated from the paths' own sample variance (`variance` of
`pathtrace_layers`: the variance of each pixel's mean): image means within 4σ, per-pixel z-scores of RMS ≲ 1.
The images are tiny (6×4, 8×6) and the path tracer runs in float32; the module takes ~1 min on 2 CPU cores.
"""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax
from scatter_jax.integrate import _pathtrace as pt
from scatter_jax.media._phase import CornetteShanksPhase, HenyeyGreensteinPhase, IsotropicPhase, RayleighPhase

BOX_FOG = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 50,
               "width": 6, "height": 4},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": 0.015,
               "absorption": 0.002, "rho": 1.0, "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 64, "supersample": 1},
}


def box_fog(**changes):
    doc = copy.deepcopy(BOX_FOG)
    for path, value in changes.items():
        section, key = path.split(".")
        target = doc["media"][0] if section == "medium" else doc[section]
        target[key] = value
    return doc


def load(doc, dtype=jnp.float32):
    return scatter_jax.load_scene(doc, dtype=dtype)


def compare_with_noise(ours, variance, reference):
    """(mean z-scores per channel, RMS of per-pixel z-scores, relative RMSE, expected relative noise)."""
    ours, variance, reference = (np.asarray(a, float) for a in (ours, variance, reference))
    pixels = ours.shape[0] * ours.shape[1]
    mean_sigma = np.sqrt(variance.reshape(-1, 3).sum(axis=0)) / pixels
    mean_z = (ours - reference).reshape(-1, 3).mean(axis=0) / mean_sigma
    lit = variance > 0
    # A pixel no path lights (variance 0) must be exactly what the reference says (0).
    assert np.all(np.abs(ours - reference)[~lit] <= 1e-6 * np.abs(reference).max())
    z_rms = float(np.sqrt(np.mean(((ours - reference)[lit]) ** 2 / variance[lit])))
    scale = np.sqrt(np.mean(reference ** 2))
    rmse = float(np.sqrt(np.mean((ours - reference) ** 2)) / scale)
    noise = float(np.sqrt(variance.mean()) / scale)
    return mean_z, z_rms, rmse, noise


def assert_within_noise(ours, variance, reference, label=""):
    mean_z, z_rms, rmse, noise = compare_with_noise(ours, variance, reference)
    print(f"\n{label}: mean z {np.array2string(mean_z, precision=2)}, z RMS {z_rms:.2f}, "
          f"relative RMSE {rmse:.4f} (noise {noise:.4f})")
    assert np.all(np.abs(mean_z) < 4.0), f"image means differ by {mean_z} σ"
    assert z_rms < 1.6, f"per-pixel z-scores have RMS {z_rms:.2f}"
    assert rmse < 1.6 * noise + 0.003
    assert noise < 0.05  # the comparison means something


# ----------------------------------------------------------------------------- sampling routines


@pytest.mark.parametrize("phase", [HenyeyGreensteinPhase(g=jnp.asarray(0.55)),
                                   HenyeyGreensteinPhase(g=jnp.asarray(-0.3)),
                                   HenyeyGreensteinPhase(g=jnp.asarray(0.95)),
                                   HenyeyGreensteinPhase(g=jnp.asarray(0.0)),
                                   CornetteShanksPhase(g=jnp.asarray(0.7)),
                                   RayleighPhase(), IsotropicPhase()],
                         ids=["hg0.55", "hg-0.3", "hg0.95", "hg0", "cs0.7", "rayleigh", "isotropic"])
def test_phase_sampling_reproduces_the_phase(phase):
    """The weighted samples of cos θ have the phase's distribution: each bin's weight is ∫ 2π p dμ over it,
    the weights average to 1 (∫ p dω = 1) and the weighted mean of cos θ is the phase's mean cosine."""
    n = 400_000
    u = jax.random.uniform(jax.random.key(7), (n,), jnp.float64)
    mu, weight = pt.sample_phase_cos(phase, u)
    mu, weight = np.asarray(mu), np.asarray(weight)
    assert np.all(np.abs(mu) <= 1.0) and np.all(weight > 0)
    edges = np.linspace(-1.0, 1.0, 41)
    fine = np.linspace(-1.0, 1.0, 40 * 2000 + 1)
    density = 2.0 * math.pi * np.asarray(phase(jnp.asarray(fine)))
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(fine))])
    expected = np.diff(np.interp(edges, fine, cumulative))
    index = np.clip(np.digitize(mu, edges) - 1, 0, 39)
    observed = np.bincount(index, weights=weight, minlength=40) / n
    sigma = np.sqrt(np.bincount(index, weights=weight ** 2, minlength=40) / n - observed ** 2 + 1e-12) / math.sqrt(n)
    assert np.all(np.abs(observed - expected) < 5.0 * sigma + 1e-4), np.max(np.abs(observed - expected) / sigma)
    assert abs(weight.mean() - 1.0) < 5.0 * weight.std() / math.sqrt(n) + 1e-9
    mean_cosine = np.sum(np.interp(0.5 * (fine[1:] + fine[:-1]), fine, density) * 0.5 * (fine[1:] + fine[:-1])
                         * np.diff(fine))
    assert abs(np.mean(weight * mu) - mean_cosine) < 5.0 * np.std(weight * mu) / math.sqrt(n)


def test_hg_inverse_cdf_closed_form():
    """sample_hg_cos is the textbook inverse (1 + g² − ((1 − g²)/(1 − g + 2gu))²)/(2g), written without 1/g."""
    g = 0.55
    u = np.linspace(0.0, 0.999, 101)
    textbook = (1 + g * g - ((1 - g * g) / (1 - g + 2 * g * u)) ** 2) / (2 * g)
    np.testing.assert_allclose(np.asarray(pt.sample_hg_cos(jnp.asarray(g), jnp.asarray(u))), textbook, atol=1e-12)
    np.testing.assert_allclose(np.asarray(pt.sample_hg_cos(jnp.asarray(-g), jnp.asarray(u))), -textbook,
                               atol=1e-12)


def test_rotate_to_keeps_the_angle():
    key = jax.random.key(3)
    d = jax.random.normal(key, (1000, 3), jnp.float64)
    d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    d = d.at[0].set(jnp.array([0.0, 0.0, -1.0])).at[1].set(jnp.array([0.0, 0.0, 1.0]))
    u = jax.random.uniform(jax.random.key(4), (1000, 2), jnp.float64)
    mu = 2.0 * u[:, 0] - 1.0
    new = jax.vmap(pt.rotate_to)(d, mu, u[:, 1])
    np.testing.assert_allclose(np.linalg.norm(new, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(np.asarray(new) * np.asarray(d), axis=1), mu, atol=1e-9)


# ----------------------------------------------------------------------------- single scattering = render


def test_single_scattering_matches_render_directional():
    """max_bounces=1 against render(samples=512) in coloured box fog (HG g = 0.55, a directional light): the
    grey majorant leaves null collisions in two channels, which spectral tracking must weigh right."""
    scene = load(box_fog(**{"medium.beta": [0.02, 0.015, 0.01]}))
    reference = scatter_jax.render(scene, samples=512)
    layers = pt.pathtrace_layers(scene, 4096, max_bounces=1, seed=1)
    assert int(layers["truncated"].sum()) == 0
    assert_within_noise(layers["radiance"], layers["variance"], reference, "directional, coloured")


@pytest.mark.parametrize("light", [
    {"kind": "point", "position": [0, 0, 12], "intensity": [400, 330, 250], "range": 45},
    pytest.param({"kind": "spot", "position": [10, 0, 45], "direction": [0, 0, -1], "half_angle_deg": 35,
                  "intensity": [400, 330, 250], "range": 55}, marks=pytest.mark.slow, id="spot"),
], ids=["point", "spot"])
def test_single_scattering_matches_render_positional(light):
    """A point light (and a spot light) inside box fog with a Cornette–Shanks phase (sampled by HG and
    reweighted), the fig. 7b setup at 6×4."""
    doc = box_fog(**{"medium.min": [-60, -60, 0], "medium.max": [60, 60, 60], "medium.beta": 0.012,
                     "medium.absorption": 0.001, "medium.phase": {"kind": "cornette_shanks", "g": 0.6},
                     "camera.position": [0, -140, 12], "camera.look_at": [0, 0, 5]})
    doc["lights"] = [light]
    scene = load(doc)
    reference = scatter_jax.render(scene, samples=512)
    layers = pt.pathtrace_layers(scene, 4096, max_bounces=1, seed=2)
    assert_within_noise(layers["radiance"], layers["variance"], reference, light["kind"])


# ----------------------------------------------------------------------------- energy conservation


def _scattered_power(to_light, sigma_t, half, n=500):
    """E⁻¹ × the power a cube [−half, half]³ scatters out of a directional beam of irradiance E from
    `to_light`: Σ over the faces facing the light |n·l| ∫ (1 − exp(−σ_t ℓ)) dA, ℓ the chord along −l
    (midpoint rule on an n×n grid per face)."""
    grid = (np.arange(n) + 0.5) / n * 2 * half - half
    a, b = (c.ravel() for c in np.meshgrid(grid, grid))
    total = 0.0
    for axis in range(3):
        others = [i for i in range(3) if i != axis]
        points = np.zeros((n * n, 3))
        points[:, axis] = np.sign(to_light[axis]) * half
        points[:, others[0]], points[:, others[1]] = a, b
        with np.errstate(divide="ignore"):
            inverse = 1.0 / -to_light
        exit_t = np.min(np.maximum((-half - points) * inverse, (half - points) * inverse), axis=1)
        total += abs(to_light[axis]) * np.sum(-np.expm1(-sigma_t * exit_t)) * (2 * half / n) ** 2
    return total


@pytest.mark.parametrize("phase", [{"kind": "isotropic"}, {"kind": "hg", "g": 0.55}], ids=["isotropic", "hg"])
def test_energy_conservation_without_absorption(phase):
    """A non-absorbing cube (σ_s = 0.02 m⁻¹, 100 m: optical depth 2 across) in a directional beam: the power
    leaving it, ∫_{S²} ∫_{plane ⊥ ω} L(y, ω) dA dω over all lines, equals the power it scatters out of the
    beam, E ∫ (1 − e^{−σℓ}) dA over its shadow (nothing is absorbed). The lines are sampled uniformly
    (direction on the sphere, point on a disk that covers the cube) and `trace_rays` estimates the radiance
    each carries out of the cube with unlimited bounces. Single scattering alone gives about half."""
    to_light = np.array([0.3, -0.5, 0.8])
    to_light /= np.linalg.norm(to_light)
    half, sigma = 50.0, 0.02
    doc = box_fog(**{"medium.beta": sigma, "medium.absorption": 0.0, "medium.phase": phase})
    doc["lights"] = [{"kind": "directional", "to_light": to_light.tolist(), "irradiance": 1.0}]
    scene = load(doc)
    lines = 32768
    rng = np.random.default_rng(11)
    omega = rng.normal(size=(lines, 3))
    omega /= np.linalg.norm(omega, axis=1, keepdims=True)
    helper = np.where(np.abs(omega[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = np.cross(omega, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(omega, e1)
    radius = half * math.sqrt(3.0)
    r = radius * np.sqrt(rng.random(lines))
    phi = 2 * math.pi * rng.random(lines)
    points = (r * np.cos(phi))[:, None] * e1 + (r * np.sin(phi))[:, None] * e2
    origins, directions = points + 2.0 * radius * omega, -omega
    measure = 4.0 * math.pi * math.pi * radius * radius  # ∫ dω ∫ dA over the sampled lines

    out = pt.trace_rays(scene, origins, directions, spp=16, seed=5)
    radiance = np.asarray(out["radiance"], float)[:, 0]
    assert int(np.asarray(out["truncated"]).sum()) == 0
    power = measure * radiance.mean()
    sigma_power = measure * radiance.std(ddof=1) / math.sqrt(lines)
    expected = _scattered_power(to_light, sigma, half)
    print(f"\n{phase['kind']}: power out / power scattered = {power / expected:.4f} ± {sigma_power / expected:.4f}")
    assert sigma_power / expected < 0.01
    assert abs(power - expected) < 4.0 * sigma_power

    single = pt.trace_rays(scene, origins, directions, spp=4, seed=6, max_bounces=1)
    single_power = measure * np.asarray(single["radiance"], float)[:, 0].mean()
    assert single_power < 0.7 * expected  # measured: 0.51 (isotropic)


# ----------------------------------------------------------------------------- multiple scattering


def test_multiple_scattering_increases_radiance():
    """Thick box fog (σ_s = 0.015 m⁻¹ in a 100 m cube, albedo 0.9, HG g = 0.55): all orders of scattering give
    more than twice the single-scattered image (measured: ×2.4 at 8×6 and 32×24), two orders lie between,
    and one order is the ray-marcher's single scattering."""
    beta = 0.015
    doc = box_fog(**{"medium.beta": beta, "medium.absorption": beta / 0.9 - beta,
                     "camera.width": 8, "camera.height": 6})
    scene = load(doc)
    single = pt.pathtrace_layers(scene, 2048, max_bounces=1, seed=3)
    double = pt.pathtrace_layers(scene, 2048, max_bounces=2, seed=3)
    every = pt.pathtrace_layers(scene, 2048, seed=3)
    mean = {name: np.asarray(layers["radiance"], float).mean() for name, layers in
            (("single", single), ("double", double), ("every", every))}
    ratio = mean["every"] / mean["single"]
    print(f"\nmultiple / single = {ratio:.3f}, two orders / single = {mean['double'] / mean['single']:.3f}")
    assert ratio > 2.0
    assert mean["single"] < mean["double"] < mean["every"]
    assert int(np.asarray(every["truncated"]).sum()) == 0
    reference = scatter_jax.render(scene, samples=512)
    assert_within_noise(single["radiance"], single["variance"], reference, "single, thick fog")


# ----------------------------------------------------------------------------- the rest of the interface


def test_sun_disk_through_the_fog():
    """max_bounces=0 sees only the sun's disk through the view transmittance (delta tracking's estimate of
    it: a path escapes or not): disk radiance × exp(−σ_t ℓ) within binomial noise. The camera looks through
    the cube's centre at the sun behind it (a narrow view, well inside the 5° disk)."""
    position = np.array([0.0, -120.0, 10.0])
    to_light = -position / np.linalg.norm(position)  # camera → cube centre → sun
    doc = box_fog(**{"camera.position": position.tolist(), "camera.look_at": [0.0, 0.0, 0.0],
                     "camera.width": 2, "camera.height": 2, "camera.fov_y_deg": 1.0})
    doc["lights"] = [{"kind": "directional", "to_light": to_light.tolist(), "irradiance": 1.0,
                      "angular_radius_deg": 5.0}]
    scene = load(doc)
    spp = 8192
    image = np.asarray(pt.pathtrace(scene, spp, max_bounces=0, seed=4), float)
    with np.errstate(divide="ignore"):
        t = np.stack([(-50 - position) / to_light, (50 - position) / to_light])
    chord = np.min(t.max(axis=0)) - np.max(t.min(axis=0))
    disk = 1.0 / (2 * math.pi * (1 - math.cos(math.radians(5.0))))
    transmittance = math.exp(-0.017 * chord)
    sigma = math.sqrt(transmittance * (1 - transmittance) / (spp * 4))
    assert abs(image.mean() / disk - transmittance) < 4 * sigma + 1e-3 * transmittance
    # render's view of the disk (plus its in-scattering, ~0.1% of it) is the same.
    rendered = np.asarray(scatter_jax.render(scene, samples=64), float)
    assert abs(image.mean() / rendered.mean() - 1.0) < 4 * sigma / transmittance + 0.003


def test_deterministic_and_independent_of_chunking():
    """The same seed gives the same image whatever the chunking; the seed, max_bounces and the scene's numbers
    are traced (no recompilation), the chunk size is not."""
    scene = load(box_fog(**{"camera.width": 3, "camera.height": 2}))
    a = np.asarray(pt.pathtrace(scene, 256, seed=9))
    b = np.asarray(pt.pathtrace(scene, 256, seed=9, chunk_rays=7))
    traces = pt.trace_count()
    c = np.asarray(pt.pathtrace(scene, 256, seed=10))
    single = np.asarray(pt.pathtrace(scene, 256, seed=9, max_bounces=1))
    denser = load(box_fog(**{"camera.width": 3, "camera.height": 2, "medium.beta": 0.03}))
    d = np.asarray(pt.pathtrace(denser, 256, seed=9))
    assert pt.trace_count() == traces
    assert a.shape == (2, 3, 3) and np.all(np.isfinite(a)) and a.min() > 0
    np.testing.assert_allclose(a, b, rtol=1e-5)
    assert not np.allclose(a, c)
    assert np.all(single < a) and not np.allclose(a, d)
    with pytest.raises(ValueError):
        pt.pathtrace(scene, 0)


# ----------------------------------------------------------------------------- other media (slow)


@pytest.mark.slow
def test_single_scattering_matches_render_spectral():
    doc = box_fog(**{"medium.beta": [0.02, 0.015, 0.01]})
    doc["render"]["spectral"] = {"wavelengths": 8}
    scene = load(doc)
    reference = scatter_jax.render(scene, samples=512)
    layers = pt.pathtrace_layers(scene, 4096, max_bounces=1, seed=1)
    assert layers["radiance"].shape == (4, 6, 3)
    assert_within_noise(layers["radiance"], layers["variance"], reference, "spectral")


HEIGHT_FOG = {"camera": {"position": [0, 0, 5], "look_at": [100, 0, -5], "fov_y_deg": 60, "width": 6,
                         "height": 4, "far": 300.0},
              "media": [{"kind": "height_fog", "beta": [0.004, 0.003, 0.002], "absorption": 0.0005, "base": 0,
                         "scale_height": 10, "top": 100, "phase": {"kind": "hg", "g": 0.3}}],
              "lights": [{"kind": "directional", "to_light": [0.5, 0.2, 0.6], "irradiance": 1.0}]}
ATMOSPHERE = {"camera": {"position": [0, 0, 1000], "look_at": [1000, 0, 1100], "fov_y_deg": 60, "width": 6,
                         "height": 4},
              "media": [{"kind": "earth_atmosphere", "ground_albedo": 0.0}],
              "lights": [{"kind": "directional", "to_light": [0.6, 0.3, 0.3], "irradiance": 1.0}]}


@pytest.mark.slow
@pytest.mark.parametrize("doc", [HEIGHT_FOG, ATMOSPHERE,
                                 dict(ATMOSPHERE, media=[{"kind": "earth_atmosphere", "ground_albedo": 0.0,
                                                          "shape": "plane_parallel"}]),
                                 dict(ATMOSPHERE, media=[ATMOSPHERE["media"][0], HEIGHT_FOG["media"][0]])],
                         ids=["height-fog", "atmosphere", "plane-parallel", "atmosphere+fog"])
def test_single_scattering_matches_render_heterogeneous(doc):
    """Delta tracking against the piecewise majorants of height fog and the atmosphere (and their sum):
    single scattering as render's (black ground: the path tracer's ground absorbs)."""
    scene = load(doc, jnp.float64)
    reference = scatter_jax.render(scene, samples=2048)
    layers = pt.pathtrace_layers(scene, 4096, max_bounces=1, seed=0)
    assert int(layers["truncated"].sum()) == 0
    assert_within_noise(layers["radiance"], layers["variance"], reference, "heterogeneous")
