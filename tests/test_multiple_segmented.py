"""The segmented multiple scattering (scatter_jax.multiple_segmented) against closed forms, float64 quadratures
written here, the project's path tracer and finite differences; order resolution (scatter_jax.multiple).

The path-traced references are at 16×12 pixels with enough paths that their own relative noise is below 2%;
the error compared with the 5% bound is the RMSE with that noise taken out in quadrature,
sqrt(max(rmse² − noise², 0)). Those of the two cases `make test` runs (65536 and 16384 paths per pixel: 115 s
and 29 s of the suite) and of the street lamp (56 s) are read from `tests/data/segmented_path_traced.npz`, written by
`python tests/test_multiple_segmented.py --build-cache` with the scene document each was traced from: a
changed scene is traced again in the test, and the slow test `test_cached_path_traced_references_are_current`
traces them again and compares. Every other reference is traced in its test.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, pinhole_directions, relative_error

import scatter_jax
from scatter_jax import multiple
from scatter_jax.integrate._pathtrace import pathtrace_layers
from scatter_jax.multiple import _segmented as ms

WIDTH, HEIGHT = 16, 12
REFERENCE_NOISE_CEILING = 0.02
ACCURACY = 0.05  # the bound on the relative RMSE
PATH_TRACED = Path(__file__).resolve().parent / "data" / "segmented_path_traced.npz"


def box_doc(beta, absorption=0.0, phase=None, camera="outside", lights=None, width=WIDTH, height=HEIGHT,
            multiple_options=None):
    doc = {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": width,
                      "height": height},
           "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": beta,
                      "absorption": absorption, "phase": phase or {"kind": "hg", "g": 0.5}}],
           "lights": lights or [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1, 1, 1]}],
           "render": {"samples": 128, "supersample": 2, "scattering": "multiple",
                      "multiple": multiple_options or {}}}
    if camera == "inside":
        doc["camera"].update(position=[0, 0, 0], look_at=[1, 2, 0.3])
    return doc


# ------------------------------------------------------------------------------------------- closed forms

def _ball_quadrature(d, a):
    """∫_ball 1/|x − y|² dV with x at distance d from the centre: the angular integral about the ball's centre
    in closed form, ∫dΩ/|x − y|² = (2π/(d r)) ln((d + r)/|d − r|), then Gauss–Legendre in r on panels graded
    geometrically toward the logarithmic singularity at r = d."""
    breaks = {0.0, a}
    if 0 < d < a:
        for k in range(1, 40):
            breaks |= {d - d * 2.0 ** -k, min(d + (a - d) * 2.0 ** -k, a)}
        breaks.add(d)
    breaks = np.array(sorted(breaks))
    x, w = np.polynomial.legendre.leggauss(30)
    total = 0.0
    for lo, hi in zip(breaks[:-1], breaks[1:]):
        r = 0.5 * (hi + lo) + 0.5 * (hi - lo) * x
        total += np.sum(0.5 * (hi - lo) * w * r * np.log((d + r) / np.abs(d - r)))
    return 2.0 * math.pi / d * total


@pytest.mark.parametrize("ratio", [0.0, 0.3, 0.9, 1.2, 1.61, 2.5, 6.0, 40.0])
def test_ball_kernel_matches_quadrature(ratio):
    a = 3.0
    d = ratio * a
    expected = 4.0 * math.pi * a if d == 0 else _ball_quadrature(d, a)
    value = float(ms.ball_kernel(jnp.asarray(d, jnp.float64), jnp.asarray(a, jnp.float64)))
    assert value == pytest.approx(expected, rel=1e-6)
    if ratio > 2:  # far away it tends to the point source V/d²
        assert value == pytest.approx(4.0 / 3.0 * math.pi * a ** 3 / d ** 2, rel=0.5 * ratio ** -2)


def test_phase_legendre_coefficients():
    l = np.arange(9)
    coefficients = jax.jit(lambda phase: ms.phase_legendre_coefficients(phase, jnp.float64, degree=8))
    for g in (0.0, 0.5, 0.8, -0.3):
        hg = coefficients(scatter_jax.media._phase.HenyeyGreensteinPhase(g=jnp.asarray(g)))
        np.testing.assert_allclose(hg, (2 * l + 1) * g ** l / (4 * math.pi), atol=1e-12)
    # Rayleigh is exactly P_0 + P_2/2 times 1/(4π); the series reproduces it.
    rayleigh = coefficients(scatter_jax.media._phase.RayleighPhase())
    expected = np.zeros(l.shape)
    expected[0], expected[2] = 1 / (4 * math.pi), 0.5 / (4 * math.pi)
    np.testing.assert_allclose(rayleigh, expected, atol=1e-13)
    # Cornette–Shanks: its mean cosine, 3g(4 + g²)/(5(2 + g²)), is p_1·4π/3.
    g = 0.7
    cs = coefficients(scatter_jax.media._phase.CornetteShanksPhase(g=jnp.asarray(g)))
    assert float(cs[1]) * 4 * math.pi / 3 == pytest.approx(3 * g * (4 + g * g) / (5 * (2 + g * g)), rel=1e-9)
    assert float(cs[0]) == pytest.approx(1 / (4 * math.pi), rel=1e-10)


def test_angular_basis_obeys_the_addition_theorem():
    """Σ_m B_lm(ω) B_lm(ω') = P_l(ω·ω') for each degree, and the basis is orthogonal on the sphere with
    ∫B_lm² dΩ = 4π/(2l + 1) (a Lebedev-free check: Gauss–Legendre × uniform azimuth)."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 50, 3))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    ba, bb = np.asarray(ms.angular_basis(jnp.asarray(a))), np.asarray(ms.angular_basis(jnp.asarray(b)))
    mu = np.sum(a * b, axis=-1)
    legendre = [np.ones_like(mu), mu, 0.5 * (3 * mu ** 2 - 1), 0.5 * (5 * mu ** 3 - 3 * mu)]
    start = 0
    for l in range(ms.SH_DEGREE + 1):
        block = slice(start, start + 2 * l + 1)
        np.testing.assert_allclose(np.sum(ba[:, block] * bb[:, block], axis=-1), legendre[l], atol=1e-12)
        start += 2 * l + 1
    x, w = np.polynomial.legendre.leggauss(20)
    phi = (np.arange(40) + 0.5) / 40 * 2 * np.pi
    m, ph = np.meshgrid(x, phi, indexing="ij")
    s = np.sqrt(1 - m ** 2)
    u = np.stack([s * np.cos(ph), s * np.sin(ph), m], axis=-1).reshape(-1, 3)
    weights = (w[:, None] * np.full(phi.shape, 2 * np.pi / 40)).reshape(-1)
    basis = np.asarray(ms.angular_basis(jnp.asarray(u)))
    gram = np.einsum("q,qk,qm->km", weights, basis, basis)
    degrees = np.concatenate([[l] * (2 * l + 1) for l in range(ms.SH_DEGREE + 1)])
    np.testing.assert_allclose(gram, np.diag(4 * np.pi / (2 * degrees + 1)), atol=1e-12)


def test_delta_m_phase():
    """δ-M of HG g: f = g^{L+1}; the scaled moments (g^l − f)/(1 − f) reproduce the phase's moments l ≤ L as
    f + (1 − f)χ'_l; isotropic and Rayleigh phases (no moments above 2) have f = 0 and are unchanged."""
    for g in (0.0, 0.5, 0.8):
        p_k, chi_k, f = ms.delta_m_phase(scatter_jax.media._phase.HenyeyGreensteinPhase(g=jnp.asarray(g)), jnp.float64)
        assert float(f) == pytest.approx(g ** (ms.SH_DEGREE + 1), abs=1e-12)
        degrees = np.concatenate([[l] * (2 * l + 1) for l in range(ms.SH_DEGREE + 1)])
        np.testing.assert_allclose(f + (1 - f) * np.asarray(chi_k), g ** degrees, atol=1e-12)
        np.testing.assert_allclose(p_k, np.asarray(chi_k) * (2 * degrees + 1) / (4 * np.pi), atol=1e-14)
    _, chi_k, f = ms.delta_m_phase(scatter_jax.media._phase.RayleighPhase(), jnp.float64)
    assert float(f) == pytest.approx(0.0, abs=1e-13)
    assert float(chi_k[4]) == pytest.approx(0.1, abs=1e-12)


def test_direction_products_of_far_voxels_tend_to_the_centre_direction():
    """⟨B_k B_k'⟩ over a source voxel: far away it is B_k B_k' at the centre's direction (the difference falls
    as 1/d²); its l = 0 entry is 1 at any distance (the weights are normalised); the face neighbour, which
    spans ±45°, differs from its centre's direction by far more."""
    spacing = jnp.asarray([10.0, 10.0, 10.0], jnp.float64)
    for offset, low, high in (((1, 0, 0), 0.1, 0.5), ((6, 3, -2), 0.0, 1e-2), ((30, -20, 12), 0.0, 3e-4)):
        o = np.asarray(offset, float)
        products = np.asarray(ms.direction_products(jnp.asarray(o), spacing))
        b = np.asarray(ms.angular_basis(jnp.asarray(o / np.linalg.norm(o))))
        assert products[0, 0] == pytest.approx(1.0, abs=1e-12)
        assert low < np.max(np.abs(products - np.outer(b, b))) < high


def _six_dimensional_kernel(offset, spacing, sigma, nodes=8):
    """(1/V)∫∫ e^{−σr}/r² B_kB_k'(û) over two voxels at `offset` (cells): Gauss–Legendre in all six coordinates
    (smooth where the voxels do not touch); (K, K)."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    grid = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5
    weight = np.prod(np.stack(np.meshgrid(w, w, w, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5, axis=-1)
    u = ((np.asarray(offset, float) + grid[:, None, :] - grid[None, :, :]) * spacing).reshape(-1, 3)
    pair_weight = (weight[:, None] * weight[None, :]).reshape(-1)
    r = np.linalg.norm(u, axis=-1)
    basis = np.asarray(ms.angular_basis(jnp.asarray(u / r[:, None])))
    f = pair_weight * np.exp(-sigma * r) / r ** 2 * np.prod(spacing)
    return np.einsum("p,pk,pm->km", f, basis, basis)


def test_near_field_kernels_match_a_six_dimensional_quadrature():
    """The exact near kernels (`near_field_kernels`, the receiver averaged over its voxel like the source) of
    flat 3:3:1 voxels, against a six-dimensional Gauss–Legendre quadrature written here, on offsets whose voxels
    do not touch (there that quadrature converges): within 0.15% of the kernel's size, every product."""
    spacing = np.array([6.0, 6.0, 2.0])
    sigma = 0.15
    kernels = np.asarray(ms.near_field_kernels(jnp.asarray(spacing), jnp.asarray([sigma])))[..., 0]
    offsets = [tuple(o) for o in ms._near_field_offsets()]
    for offset in ((0, 0, 2), (0, 2, 3), (2, 1, 0), (3, 3, 3), (1, 0, 3)):
        reference = _six_dimensional_kernel(offset, spacing, sigma, nodes=8)
        exact = kernels[offsets.index(offset)]
        assert np.max(np.abs(exact - reference)) < 1.5e-3 * reference[0, 0], offset


def test_near_field_kernels_sum_to_the_infinite_medium():
    """Σ over every offset of a voxel's kernels is ∫ e^{−σr}/r² dV = 4π/σ in an unbounded medium (each point
    of the receiver sees all of space): the exact near kernels (the voxel's own among them, where the ball
    kernel is 38% too large) plus the far ones by the centre distance, cubic and 4:4:1 voxels, σh = 1.5."""
    for spacing in (np.array([2.0, 2.0, 2.0]), np.array([4.0, 4.0, 1.0])):
        sigma = 1.5 / spacing.max()
        near = np.asarray(ms.near_field_kernels(jnp.asarray(spacing), jnp.asarray([sigma])))[:, 0, 0, 0]
        octant = ms._near_field_offsets()
        multiplicity = 2.0 ** np.sum(octant > 0, axis=-1)  # the mirrored offsets
        total = float(np.sum(near * multiplicity))
        r = np.arange(-40, 41)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
        far = offsets[np.any(np.abs(offsets) > ms.NEAR_FIELD_CELLS, axis=-1)]
        d = np.linalg.norm(far * spacing, axis=-1)
        total += float(np.sum(np.prod(spacing) * np.exp(-sigma * d) / d ** 2))
        assert total == pytest.approx(4.0 * np.pi / sigma, rel=2e-3), spacing


def test_unscaled_operator_scatters_what_the_escape_probability_says():
    """Energy without the energy-conserving scale: the unscaled operator's row sums (the fraction of each
    voxel's isotropic emission scattered again) equal ϖ(1 − P_esc) of `escape_probability` (the box's
    escape by ray marching, other code) in a flat 3:3:1 box on 10³: mean within 0.5%, every voxel within 3%.
    (With the ball kernels this box's operator scattered 1.2× the light, and the scale darkened it.)"""
    doc = box_doc(0.03, 0.006, {"kind": "hg", "g": 0.0})
    doc["media"][0].update(min=[-60, -60, -20], max=[60, 60, 20])
    medium = scatter_jax.load_scene(doc, dtype=jnp.float64).media[0].prepare()
    voxels = ms._Voxels(medium, 10)
    ((b, a, phase),) = medium.components()
    p_k, chi_k, _ = ms.delta_m_phase(phase, jnp.float64)
    sigma_s = voxels.density[:, None] * b
    sigma_t = voxels.density[:, None] * (b + a)

    @jax.jit
    def both():
        gather = ms._convolution_operator(voxels, sigma_s, sigma_t, b + a, p_k, chi_k, None)
        uniform = jnp.zeros((10 ** 3, 16, 3), jnp.float64).at[:, 0, :].set(1.0)
        return gather(uniform)[:, 0, 0], (b / (b + a))[0] * (1.0 - ms.escape_probability(voxels, medium, b + a)[:, 0])

    scattered, expected = (np.asarray(y) for y in both())
    assert np.mean(scattered) == pytest.approx(np.mean(expected), rel=5e-3)
    np.testing.assert_allclose(scattered, expected, rtol=0.03)


def _operator_inputs(grid, beta=0.03, absorption=0.005, g=0.6):
    scene = scatter_jax.load_scene(box_doc(beta, absorption, {"kind": "hg", "g": g}), dtype=jnp.float64)
    medium = scene.media[0]
    voxels = ms._Voxels(medium, grid)
    ((b, a, phase),) = medium.components()
    sigma_s = voxels.density[:, None] * b
    extinction = b + a
    sigma_t = voxels.density[:, None] * extinction
    p_k, chi_k, _ = ms.delta_m_phase(phase, jnp.float64)
    s = ms._light_order_one(voxels, scene.media, scene.lights[0], p_k, medium, jnp.zeros_like(b))
    return scene, voxels, sigma_s, sigma_t, extinction, p_k, chi_k, s


@pytest.mark.parametrize("neighbours", [0, 26])
def test_convolution_equals_pair_gather(neighbours, monkeypatch):
    """The FFT convolution (homogeneous box, directional light) is the same sum as the pair gather, and the
    pair gather is the same with its geometry cached or recomputed in small blocks (bounded memory)."""
    stencil = ms._stencil(5, neighbours)

    @jax.jit
    def both():
        scene, voxels, sigma_s, sigma_t, extinction, p_k, chi_k, s = _operator_inputs(5)
        direct = ms._gather_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil)(s)
        fft = ms._convolution_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil)(s)
        return direct, fft

    direct, fft = both()
    np.testing.assert_allclose(fft, direct, rtol=1e-9, atol=1e-12 * float(jnp.max(jnp.abs(direct))))
    monkeypatch.setattr(ms, "CACHED_PAIR_TERMS", 0)
    monkeypatch.setattr(ms, "GATHER_PAIRS", 200)

    @jax.jit
    def blocked():
        _, voxels, sigma_s, sigma_t, extinction, p_k, chi_k, s = _operator_inputs(5)
        return ms._gather_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil)(s)

    np.testing.assert_allclose(blocked(), direct, rtol=1e-12, atol=1e-15)


def test_gather_of_uniform_isotropic_field_is_the_collision_probability():
    """One gather of S = 1 (isotropic, albedo 1) at the box's centre voxel returns the probability that light
    leaving it isotropically collides before escaping: 1 − ⟨e^{−σ_t ℓ(ω)}⟩, ℓ the distance to the box's
    surface (a float64 quadrature over directions here)."""
    for grid, beta in ((9, 0.02), (9, 0.06)):
        @jax.jit
        def gathered():
            _, voxels, sigma_s, sigma_t, extinction, p_k, chi_k, s = _operator_inputs(grid, beta, 0.0, 0.0)
            uniform = jnp.zeros_like(s).at[:, 0, :].set(1.0)
            return ms._convolution_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, None)(uniform)

        out = gathered()
        centre = (grid // 2) * (grid * grid + grid + 1)
        # Directions on a Gauss–Legendre × uniform-azimuth grid of the sphere; the centre voxel is the box's.
        x, w = np.polynomial.legendre.leggauss(200)
        phi = (np.arange(400) + 0.5) / 400 * 2 * np.pi
        mu, ph = np.meshgrid(x, phi, indexing="ij")
        sin = np.sqrt(1 - mu ** 2)
        u = np.stack([sin * np.cos(ph), sin * np.sin(ph), mu], axis=-1)
        distance = (50.0 / np.maximum(np.abs(u), 1e-300)).min(axis=-1)
        escape = np.sum(w[:, None] * np.exp(-beta * distance)) / (2 * 400)
        assert float(out[centre, 0, 0]) == pytest.approx(1.0 - escape, rel=0.03)


# ------------------------------------------------------------------------------------------ order choice

def test_orders_for_ratio():
    assert multiple.orders_for_ratio(0.005, 0.01) == 1
    assert multiple.orders_for_ratio(0.5, 0.01) == 6  # 0.5^6 / Σ_{v<6} 0.5^v = 0.0079 < 0.01 < 0.016
    assert multiple.orders_for_ratio(0.999, 0.01) == multiple.MAX_RESOLVED_ORDERS
    q = 0.7
    v = multiple.orders_for_ratio(q, 0.02)
    assert q ** v < 0.02 * sum(q ** k for k in range(v))
    assert q ** (v - 1) >= 0.02 * sum(q ** k for k in range(v - 1))


def test_orders_resolved_at_load_and_thin_fog_builds_nothing():
    thick = scatter_jax.load_scene(box_doc(0.03))
    thin = scatter_jax.load_scene(box_doc(0.0001))  # q = 0.006 < tolerance 0.03
    given = scatter_jax.load_scene(box_doc(0.03, multiple_options={"orders": 3}))
    assert thick.options.multiple.resolved[0] >= 5
    assert thin.options.multiple.resolved == (1,)
    assert given.options.multiple.resolved == (3,)
    # Wigner's escape estimate in the δ-M scaled medium: q = ϖ' τ̄'/(1 + τ̄'), τ̄' = σ_t' · 2s/3 for a cube of
    # side s, σ_s' = (1 − f)σ_s with f = g^{L+1} (HG g = 0.5, albedo 1).
    scaled = 0.03 * (1.0 - 0.5 ** (ms.SH_DEGREE + 1)) * 200.0 / 3.0
    assert multiple.order_ratio(thick.media[0]) == pytest.approx(scaled / (1.0 + scaled), rel=1e-5)
    # A thin fog builds no source: "multiple" renders exactly the single-scattering image.
    assert ms.build(thin, thin.media, thin.options.multiple) == []
    np.testing.assert_array_equal(scatter_jax.render(thin), scatter_jax.render(thin, scattering="single"))
    # Render-option overrides resolve again (from the same media).
    assert scatter_jax.scene._parse.with_render_options(thick, samples=16).options.multiple.resolved == \
        thick.options.multiple.resolved


# ---------------------------------------------------------------------------------- against the tracer

def _light_pixel_mask(doc, position):
    camera = doc["camera"]
    directions, _ = pinhole_directions(camera["position"], camera["look_at"], [0, 0, 1], camera["fov_y_deg"],
                                       camera["width"], camera["height"])
    to_light = np.asarray(position, float) - np.asarray(camera["position"], float)
    i, j = np.unravel_index(np.argmax(directions @ (to_light / np.linalg.norm(to_light))), directions.shape[:2])
    mask = np.ones(directions.shape[:2], bool)
    mask[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = False
    return mask


# Lights in front of the box (in clear air, where the tracer's next-event estimates near the light are not
# noisy), in view of the camera.
POINT = {"kind": "point", "position": [30, -65, 20], "intensity": [3000, 3000, 3000], "range": 1000}
SPOT = {"kind": "spot", "position": [-40, -70, 60], "direction": [0.4, 0.7, -0.6], "half_angle_deg": 30,
        "intensity": [6000, 6000, 6000], "range": 1000}

CASES = {
    # name: (β, absorption, phase, camera, lights, spp)
    "outside-hg0.5-tau3-albedo1": (0.03, 0.0, {"kind": "hg", "g": 0.5}, "outside", None, 16384),
    "inside-rayleigh-tau2-albedo0.95": (0.019, 0.001, {"kind": "rayleigh"}, "inside", None, 16384),
    "outside-cs0.6-tau2-albedo0.9": (0.018, 0.002, {"kind": "cornette_shanks", "g": 0.6}, "outside", None,
                                     32768),
    "inside-hg0.5-tau3-albedo1": (0.03, 0.0, {"kind": "hg", "g": 0.5}, "inside", None, 16384),
    "outside-hg0.8-tau4-albedo1": (0.04, 0.0, {"kind": "hg", "g": 0.8}, "outside", None, 65536),
    "inside-hg0.8-tau4-albedo1": (0.04, 0.0, {"kind": "hg", "g": 0.8}, "inside", None, 98304),
    "inside-cs0.8-tau4-albedo0.9": (0.036, 0.004, {"kind": "cornette_shanks", "g": 0.8}, "inside", None, 131072),
    "point-hg0.3-tau2-albedo0.95": (0.019, 0.001, {"kind": "hg", "g": 0.3}, "outside", [POINT], 16384),
    "point-hg0.8-tau2-albedo0.95": (0.019, 0.001, {"kind": "hg", "g": 0.8}, "outside", [POINT], 393216),
    "spot-cs0.8-tau3-albedo0.95": (0.0285, 0.0015, {"kind": "cornette_shanks", "g": 0.8}, "outside", [SPOT],
                                   524288),
    "spot-hg0.3-tau2-albedo0.95": (0.019, 0.001, {"kind": "hg", "g": 0.3}, "outside", [SPOT], 16384),
}
FAST = {"outside-hg0.5-tau3-albedo1", "outside-hg0.8-tau4-albedo1"}


# Known gaps (strict, so that the day one passes its mark must go).
KNOWN_GAPS = {}


def _marks(name):
    marks = [] if name in FAST else [pytest.mark.slow]
    if name in KNOWN_GAPS:
        marks.append(pytest.mark.xfail(strict=True, reason=KNOWN_GAPS[name]))
    return marks


def _case_doc(name):
    beta, absorption, phase, camera, lights, spp = CASES[name]
    return box_doc(beta, absorption, phase, camera, lights), spp


def _street_lamp_doc():
    from conftest import scene_document

    doc = scene_document("fig10_street")
    doc.pop("geometry")
    doc["lights"] = [{k: v for k, v in doc["lights"][0].items() if k != "shadow_map_resolution"}]
    doc["camera"].update(width=12, height=8, position=[0.5, -12.0, 2.2], look_at=[-5.5, 0.0, 3.0])
    doc["render"] = {"scattering": "multiple", "samples": 128, "supersample": 2}
    return doc


# The cached references: name → (document, paths per pixel, dtype, path-tracer keywords).
def _traced_cases():
    cases = {name: (*_case_doc(name), "float32", {"supersample": 2}) for name in sorted(FAST)}
    cases["street_lamp"] = (_street_lamp_doc(), 8192, "float64", {"seed": 4})
    return cases


def _trace(name):
    """(radiance, variance, truncated paths) of cached case `name` by the path tracer."""
    doc, spp, dtype, keywords = _traced_cases()[name]
    layers = pathtrace_layers(scatter_jax.load_scene(doc, dtype=jnp.dtype(dtype)), spp, **keywords)
    return (np.asarray(layers["radiance"], dtype), np.asarray(layers["variance"], dtype),
            int(np.asarray(layers["truncated"]).sum()))


def _key(name):
    doc, spp, dtype, keywords = _traced_cases()[name]
    return json.dumps({"document": doc, "spp": spp, "dtype": dtype, **keywords}, sort_keys=True)


def _reference(name):
    """The cached reference of `name` where it was traced from this very document, else traced now."""
    if PATH_TRACED.exists():
        with np.load(PATH_TRACED) as cache:
            if f"{name}/key" in cache and str(cache[f"{name}/key"]) == _key(name):
                return cache[f"{name}/radiance"], cache[f"{name}/variance"], int(cache[f"{name}/truncated"])
    return _trace(name)


def build_cache():
    arrays = {}
    for name in _traced_cases():
        radiance, variance, truncated = _trace(name)
        arrays.update({f"{name}/key": np.array(_key(name)), f"{name}/radiance": radiance,
                       f"{name}/variance": variance, f"{name}/truncated": np.array(truncated)})
    np.savez_compressed(PATH_TRACED, **arrays)


@pytest.mark.slow
@pytest.mark.parametrize("name", [*sorted(FAST), "street_lamp"])
def test_cached_path_traced_references_are_current(name):
    """Traced again, a cached reference agrees with the cache within the two tracings' noise (the same paths on
    this machine; another CPU's rounding may turn some)."""
    with np.load(PATH_TRACED) as cache:
        assert str(cache[f"{name}/key"]) == _key(name), "rebuild: the scene changed"
        cached = cache[f"{name}/radiance"].astype(float)
    radiance, variance, _ = _trace(name)
    scale = np.sqrt(np.mean(cached ** 2))
    noise = np.sqrt(2 * variance.mean()) / scale
    assert np.sqrt(np.mean((radiance - cached) ** 2)) / scale <= max(3 * noise, 1e-6)


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in CASES])
def test_matches_path_tracer(name):
    doc, _ = _case_doc(name)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    reference, variance, truncated = _reference(name)
    reference, variance = np.asarray(reference, float), np.asarray(variance, float)
    image = np.asarray(scatter_jax.render(scene), float)
    single = np.asarray(scatter_jax.render(scene, scattering="single"), float)
    mask = np.ones(reference.shape[:2], bool)
    light = doc["lights"][0]  # box_doc's directional light unless the case names a lamp
    if light["kind"] != "directional":
        mask = _light_pixel_mask(doc, light["position"])
    scale = np.sqrt(np.mean(reference[mask] ** 2))
    noise = float(np.sqrt(variance[mask].mean()) / scale)
    rmse = float(np.sqrt(np.mean((image[mask] - reference[mask]) ** 2)) / scale)
    single_rmse = float(np.sqrt(np.mean((single[mask] - reference[mask]) ** 2)) / scale)
    error = math.sqrt(max(rmse * rmse - noise * noise, 0.0))
    print(f"\n{name}: relative RMSE {rmse:.4f} (reference noise {noise:.4f}, without it {error:.4f}); single "
          f"scattering {single_rmse:.4f}; orders {scene.options.multiple.resolved}")
    assert truncated == 0
    assert noise < REFERENCE_NOISE_CEILING, "raise spp"
    assert single_rmse > 3 * ACCURACY  # multiple scattering matters in this scene
    assert error <= ACCURACY


# `slow` (make test-all), 21 s: the suite's ten minutes; the stress tests' energy bound and orders' ratio
# (tests/test_multiple_stress.py) hold the same property at the operator.
@pytest.mark.slow
def test_energy_orders_increase_monotonically():
    """Albedo 1: each order adds light (the image grows with the orders), each less than the one before, and
    their sum stays below the path tracer's all-orders image mean (nothing is created)."""
    doc = box_doc(0.02, 0.0, {"kind": "hg", "g": 0.3}, width=8, height=6)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    means = [float(np.mean(scatter_jax.render(scene, samples=32, scattering="single")))]
    for orders in (2, 3, 4):
        means.append(float(np.mean(scatter_jax.render(scene, samples=32,
                                                      multiple={"orders": orders, "tail": False, "grid": 5}))))
    steps = np.diff(means)
    assert np.all(steps > 0)
    assert np.all(np.diff(steps) < 0)
    reference = float(np.mean(pathtrace_layers(scene, 4096, supersample=2)["radiance"]))
    assert means[-1] < reference * 1.02


# -------------------------------------------------------------------------------------- gradients, jit

def _small_scene():
    doc = box_doc([0.03, 0.025, 0.02], 0.002, {"kind": "hg", "g": 0.4}, width=4, height=3,
                  multiple_options={"grid": 4, "orders": 3})
    return scatter_jax.load_scene(doc, dtype=jnp.float64)


def _region_scene():
    doc = _height_fog_doc(LAMP, [0, -12, 2], [0, 0, 3], width=4, height=3, samples=16)
    doc["render"]["multiple"]["grid"] = 4
    return scatter_jax.load_scene(doc, dtype=jnp.float64)


@pytest.mark.parametrize("case", ["box", "region"])
def test_gradients_match_central_differences(case):
    """d/dβ (3 channels), d/dg and d/dρ of the multiple-scattering part of a small image against central
    differences: a box fog's, and the part that a spot lamp's region adds in a height fog. One compilation:
    the value and the gradient together (the central differences use the value; compiling the image alone
    as well cost 5 s of the test)."""
    scene = _small_scene() if case == "box" else _region_scene()
    where = lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho)  # noqa: E731
    x0 = np.concatenate([np.ravel(np.asarray(v)) for v in where(scene)])
    weights = jnp.asarray(np.random.default_rng(5).uniform(0.5, 1.5, (3, 4, 3)))

    def multiple_part(x):
        x = jnp.asarray(x, jnp.float64)
        updated = eqx.tree_at(where, scene, (x[:3], x[3], x[4]))
        return jnp.sum(weights * (scatter_jax.render(updated, samples=16)
                                  - scatter_jax.render(updated, samples=16, scattering="single")))

    value_and_grad = jax.jit(jax.value_and_grad(multiple_part))
    grad = np.asarray(value_and_grad(jnp.asarray(x0))[1])
    value = lambda x: value_and_grad(jnp.asarray(x, jnp.float64))[0]  # noqa: E731
    numeric = np.array([central_difference(lambda t, k=k: value(np.where(np.arange(5) == k, t, x0)),
                                           x0[k], 1e-5 * abs(x0[k])) for k in range(5)])
    assert np.all(np.abs(numeric) > 0)
    assert relative_error(grad, numeric) < 1e-5


def test_no_recompilation_across_beta_g_rho():
    scene = _small_scene()
    scatter_jax.render(scene, samples=16)
    before = scatter_jax.trace_count()
    images = []
    for beta, g, rho in ((0.01, 0.2, 1.0), (0.05, 0.7, 0.5), (0.02, -0.3, 2.0)):
        changed = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho), scene,
                              (jnp.full(3, np.float64(beta)), jnp.asarray(np.float64(g)),
                               jnp.asarray(np.float64(rho))))
        images.append(np.asarray(scatter_jax.render(changed, samples=16)))
    assert scatter_jax.trace_count() == before
    assert not np.allclose(images[0], images[1])


# `slow` (make test-all), 21 s: the suite's ten minutes; `test_convolution_equals_pair_gather` (the operators, to
# 1e-9) and `test_region_equals_a_box_fog_over_the_same_box` (a render through the pair gather) remain.
@pytest.mark.slow
def test_grid_fog_of_constant_density_equals_box_fog():
    """A grid fog of ones takes the pair-gather path (heterogeneous media) with its column averaging; with a
    constant grid both must give the box fog's (FFT) multiple scattering."""
    doc = box_doc(0.03, 0.003, {"kind": "hg", "g": 0.5}, width=6, height=4, multiple_options={"grid": 5})
    box = scatter_jax.load_scene(doc, dtype=jnp.float64)
    grid_doc = dict(doc, media=[dict(doc["media"][0], kind="grid_fog", density=np.ones((3, 3, 3)).tolist())])
    grid = scatter_jax.load_scene(grid_doc, dtype=jnp.float64)
    assert grid.options.multiple.resolved == box.options.multiple.resolved
    a = np.asarray(scatter_jax.render(box, samples=32))
    b = np.asarray(scatter_jax.render(grid, samples=32))
    single = np.asarray(scatter_jax.render(box, samples=32, scattering="single"))
    assert np.max(np.abs(a - single)) > 0.1 * np.max(single)
    np.testing.assert_allclose(b, a, rtol=1e-9)


def test_interpolate_is_the_upsampling_interpolant():
    """`_interpolate` (the near-camera expansion's source) is `_upsample`'s interpolant: equal at the fine
    centres, extrapolation over the half voxel at the faces included."""
    scene = scatter_jax.load_scene(box_doc(0.03), dtype=jnp.float64)
    medium = scene.media[0]
    grid, cells = 5, 15
    values = jnp.asarray(np.random.default_rng(3).normal(size=(grid ** 3, 4)))
    fine = ms._fine_centres(medium, cells)
    np.testing.assert_allclose(ms._interpolate(values, grid, medium, fine), ms._upsample(values, grid, cells,
                                                                                      jnp.float64), rtol=1e-12,
                               atol=1e-12)


@pytest.mark.parametrize("camera", ["inside", "outside"])
def test_frame_correction_is_each_rays_correction_and_skipped_far_from_the_box(camera):
    """The frame-level correction equals every ray's own `ray_correction` (inside the box, where it is not
    zero), and is skipped (the `lax.cond`'s other branch) where the camera is farther than `near_radius` from
    the box, where every ray's correction is zero anyway."""
    scene = scatter_jax.load_scene(box_doc(0.03, 0.0, {"kind": "hg", "g": 0.8}, camera), dtype=jnp.float64)

    @eqx.filter_jit
    def both(scene):
        media = tuple(m.prepare() for m in scene.media)
        source = multiple.prepare_multiple(scene, media)
        directions, near, far, _ = scene.camera.rays(1)
        directions, near, far = directions.reshape(-1, 3), near.reshape(-1), jnp.minimum(far.reshape(-1), 1e4)
        origin = scene.camera.position
        frame = source.frame_correction(media, origin, directions, near, far, 7)
        each = jax.vmap(lambda d, a, b: source.ray_correction(media, origin, d, a, b))(directions, near, far)
        return frame, each, source.camera_near

    frame, each, camera_near = both(scene)
    assert bool(camera_near) == (camera == "inside")
    np.testing.assert_allclose(frame, each, rtol=1e-12, atol=0.0)
    if camera == "inside":
        assert float(jnp.max(jnp.abs(each))) > 0.0
    else:
        assert float(jnp.max(jnp.abs(each))) == 0.0


# ------------------------------------------------------------------ point and spot lights in a height fog

def _height_fog_doc(light, camera_position, look_at, scale_height=30.0, beta=0.02, width=6, height=4,
                    samples=32, orders=0, geometry=None):
    doc = {"camera": {"position": camera_position, "look_at": look_at, "fov_y_deg": 60, "width": width,
                      "height": height},
           "media": [{"kind": "height_fog", "beta": beta, "absorption": 0.1 * beta, "rho": 1.0, "base": 0.0,
                      "scale_height": scale_height, "top": 80.0, "phase": {"kind": "hg", "g": 0.5}}],
           "lights": [light],
           "render": {"samples": samples, "scattering": "multiple", "multiple": {"orders": orders, "grid": 6}}}
    if geometry is not None:
        doc["geometry"] = geometry
    return doc


LAMP = {"kind": "spot", "position": [0.0, 0.0, 7.0], "direction": [0.15, 0.0, -1.0], "half_angle_deg": 40,
        "range": 9.0, "intensity": [900.0, 700.0, 420.0]}


def test_region_box_is_the_reach_cut_at_the_fog_top_and_the_ground():
    scene = scatter_jax.load_scene(_height_fog_doc(LAMP, [0, -12, 2], [0, 0, 3],
                                                   geometry=[{"kind": "ground", "height": 1.0}]),
                                   dtype=jnp.float64)
    low, high = ms.region_box(scene.media[0], scene.lights[0], scene.geometry)
    reach = 9.0 * (1.0 + ms.REGION_MARGIN)
    np.testing.assert_allclose(low, [-reach, -reach, 1.0])
    np.testing.assert_allclose(high, [reach, reach, min(7.0 + reach, 80.0)])
    # A lamp above the fog's top by more than its reach gets no region: nothing is built for it.
    above = dict(LAMP, position=[0.0, 0.0, 80.0 + reach + 1.0])
    far = scatter_jax.load_scene(_height_fog_doc(above, [0, -12, 2], [0, 0, 3]))
    assert far.options.multiple.resolved_regions == ((1,),)
    assert ms.build(far, far.media, far.options.multiple) == []


def test_region_equals_a_box_fog_over_the_same_box(monkeypatch):
    """The region's source (a `FogRegion`: heterogeneous voxels, the pair gather, the fog's own columns,
    confined to its box) against the bounded-fog path (a box fog, the FFT convolution) where the two media are
    the same inside the box: a height fog of nearly constant density (scale height 10⁶ m) and a box fog over
    the region's box (order 1 at the voxel centres for both, `REGION_SUBVOXEL` = `ORDER_ONE_SUBVOXEL` = 1). At
    points inside the box and toward any camera direction their sources must agree; outside it the region's
    is 0."""
    monkeypatch.setattr(ms, "REGION_SUBVOXEL", 1)
    monkeypatch.setattr(ms, "ORDER_ONE_SUBVOXEL", 1)
    camera, look_at = [2.0, -6.0, 5.0], [0.0, 6.0, 4.0]
    fog_doc = _height_fog_doc(LAMP, camera, look_at, scale_height=1e6, orders=3)
    fog = scatter_jax.load_scene(fog_doc, dtype=jnp.float64)
    low, high = (np.asarray(v) for v in ms.region_box(fog.media[0], fog.lights[0]))
    box_doc_ = dict(fog_doc, media=[{"kind": "box_fog", "min": low.tolist(), "max": high.tolist(), "beta": 0.02,
                                     "absorption": 0.002, "phase": {"kind": "hg", "g": 0.5}}])
    box = scatter_jax.load_scene(box_doc_, dtype=jnp.float64)
    build = eqx.filter_jit(lambda scene: ms.build(scene, tuple(m.prepare() for m in scene.media),
                                                  scene.options.multiple))
    (ours,), (theirs,) = build(fog), build(box)
    assert ours.confined and not theirs.confined
    rng = np.random.default_rng(11)
    points = jnp.asarray(low + rng.uniform(0.02, 0.98, (64, 3)) * (high - low))
    directions = rng.normal(size=(64, 3))
    directions = jnp.asarray(directions / np.linalg.norm(directions, axis=1, keepdims=True))
    densities = ((jnp.asarray(1.0, jnp.float64),),)  # the march's density tuple of the one medium

    def sources(source, xs):
        return np.asarray(jax.vmap(lambda x, d: source.source(x, d, densities))(xs, directions))

    expected = sources(theirs, points)
    assert np.all(expected > 0)
    # The height fog's density varies by 3.6e-5 across the box.
    assert relative_error(sources(ours, points), expected) < 1e-5
    outside = points.at[:, 1].set(high[1] + 0.5)
    np.testing.assert_array_equal(sources(ours, outside), 0.0)


@pytest.mark.slow
@pytest.mark.ci
def test_street_lamp_in_height_fog_against_the_path_tracer():
    """The Fig. 10 street's fog around one spot lamp (benchmarks/positional_height_fog.py's scene, smaller):
    the region's image mean within 6% of the path tracer's (all orders), where single scattering is about 30%
    below it. The image mean, not the RMSE: a lamp inside the fog makes the tracer's per-pixel noise high
    (its next-event estimates near the lamp), its mean over the image steady."""
    doc = _street_lamp_doc()
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    reference, variance, _ = _reference("street_lamp")  # 8192 paths per pixel, cached
    mask = _light_pixel_mask(doc, doc["lights"][0]["position"])
    # The standard error of the reference's image mean (pixels independent).
    mean_noise = float(np.sqrt(variance[mask].sum()) / reference[mask].sum())
    image = np.asarray(scatter_jax.render(scene))
    single = np.asarray(scatter_jax.render(scene, scattering="single"))
    ratio = float(image[mask].mean() / reference[mask].mean())
    single_ratio = float(single[mask].mean() / reference[mask].mean())
    print(f"\nstreet lamp: image mean / path tracer {ratio:.4f} (single {single_ratio:.4f}, reference mean noise "
          f"{mean_noise:.4f}); orders {scene.options.multiple.resolved_regions}")
    assert mean_noise < 0.015, "raise spp"
    assert single_ratio < 0.8
    assert abs(ratio - 1.0) < 0.06


if __name__ == "__main__":
    if sys.argv[1:] != ["--build-cache"]:
        sys.exit("usage: python tests/test_multiple_segmented.py --build-cache")
    build_cache()
