"""Phase functions: normalisation over the sphere, forward/backward asymmetry, limits and dtypes.

Normalisation is 2π ∫_{−1}^{1} p(μ) dμ = 1, by two quadratures written here:

- float64: composite Gauss–Legendre (20 nodes per panel) on geometric panels in x = 1 − μ (μ near +1) and
  y = 1 + μ (μ near −1), from 1e-14 to 1, which resolves a Henyey–Greenstein peak of width (1 − g)² ≈ 1e-6.
- float32: Romberg on grids whose nodes are *exactly* representable in float32 (dyadic panels toward ±1,
  the finest with spacing 2⁻²⁴ = one float32 ulp below 1), so that the only error left is the float32
  evaluation of p, not the rounding of the nodes (a peak 8 ulps wide cannot be integrated on rounded nodes).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import composite_gauss_legendre
from scipy.integrate import romb

from scatter_jax.media._phase import CornetteShanksPhase, HenyeyGreensteinPhase, IsotropicPhase, RayleighPhase

HG_GS = (-0.999, -0.9, -0.5, 0.0, 0.5, 0.9, 0.999)
CS_GS = (-0.75, -0.5, 0.0, 0.5, 0.9, 0.99)


def _gauss_legendre_sphere_rule():
    breaks = np.concatenate([[0.0], np.geomspace(1e-14, 1.0, 141)])
    x, w = composite_gauss_legendre(breaks, order=20)
    return np.concatenate([1.0 - x, -1.0 + x]), np.concatenate([w, w])


_MU64, _W64 = _gauss_legendre_sphere_rule()


def _float32_exact_romberg_grid(levels=12):
    """[(nodes, spacing)] of Romberg panels covering [−1, 1], every node exact in float32."""
    n = 2 ** levels
    panels = [(1.0 - 2.0 ** -levels, 1.0)]
    panels += [(1.0 - 2.0 ** -(j - 1), 1.0 - 2.0 ** -j) for j in range(levels, 1, -1)]
    panels += [(-b, -a) for a, b in panels]
    panels.append((-0.5, 0.5))
    grid = []
    for a, b in panels:
        mu = a + (b - a) * np.arange(n + 1) / n
        assert np.array_equal(mu.astype(np.float32).astype(np.float64), mu)
        grid.append((mu, (b - a) / n))
    return grid


_GRID32 = _float32_exact_romberg_grid()


def sphere_integral_float64(phase) -> float:
    p = np.asarray(phase(jnp.asarray(_MU64, jnp.float64)), np.float64)
    return 2.0 * math.pi * float(np.sum(_W64 * p))


def sphere_integral_float32(phase) -> float:
    total = 0.0
    for mu, dx in _GRID32:
        p = phase(jnp.asarray(mu, jnp.float32))
        assert p.dtype == jnp.float32
        total += romb(np.asarray(p, np.float64), dx)
    return 2.0 * math.pi * total


def _make(kind, g, dtype):
    if kind == "isotropic":
        return IsotropicPhase()
    if kind == "rayleigh":
        return RayleighPhase()
    cls = HenyeyGreensteinPhase if kind == "hg" else CornetteShanksPhase
    return cls(g=jnp.asarray(g, dtype))


CASES = ([("isotropic", None), ("rayleigh", None)] + [("hg", g) for g in HG_GS]
         + [("cornette_shanks", g) for g in CS_GS])
IDS = [kind if g is None else f"{kind}-g{g}" for kind, g in CASES]

# Float32 HG at |g| = 0.999 is the hard case: 1 + g² − 2gμ ≈ 1e-6 near the peak cancels unless it is formed
# as (1 − g)² + 2g(1 − μ) (g ≥ 0) or (1 + g)² − 2g(1 + μ) (g < 0), as phase.py does.
CASES32 = [pytest.param(kind, g, id=i) for (kind, g), i in zip(CASES, IDS)]


@pytest.mark.parametrize(("kind", "g"), CASES, ids=IDS)
def test_normalised_float64(kind, g):
    integral = sphere_integral_float64(_make(kind, g, jnp.float64))
    assert abs(integral - 1.0) <= 1e-6, integral


@pytest.mark.parametrize(("kind", "g"), CASES32)
def test_normalised_float32(kind, g):
    integral = sphere_integral_float32(_make(kind, g, jnp.float32))
    assert abs(integral - 1.0) <= 1e-4, integral


def test_quadratures_resolve_the_sharpest_peak():
    """The test's own rules integrate the exact (float64) HG at g = ±0.999 on both grids."""
    for g in (-0.999, 0.999):
        phase = HenyeyGreensteinPhase(g=jnp.asarray(g, jnp.float64))
        assert abs(sphere_integral_float64(phase) - 1.0) < 1e-9
        total = sum(romb(np.asarray(phase(jnp.asarray(mu)), np.float64), dx) for mu, dx in _GRID32)
        assert abs(2.0 * math.pi * total - 1.0) < 1e-6


@pytest.mark.parametrize("kind", ["hg", "cornette_shanks"])
@pytest.mark.parametrize("g", [0.1, 0.5, 0.75, 0.9, 0.99])
def test_positive_g_scatters_forward(kind, g):
    mu = jnp.asarray([1.0, -1.0, 0.5, -0.5])
    forward, backward, f_half, b_half = np.asarray(_make(kind, g, jnp.float64)(mu))
    assert forward > backward and f_half > b_half
    # g -> -g mirrors the function, p_{-g}(mu) = p_g(-mu): negative g scatters backward.
    np.testing.assert_allclose(np.asarray(_make(kind, -g, jnp.float64)(mu)),
                               np.asarray(_make(kind, g, jnp.float64)(-mu)), rtol=1e-13)


def test_hg_closed_form_values():
    g = 0.55
    mu = np.linspace(-1.0, 1.0, 9)
    expected = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    np.testing.assert_allclose(np.asarray(HenyeyGreensteinPhase(g=jnp.asarray(g))(jnp.asarray(mu))),
                               expected, rtol=1e-13)


def test_cornette_shanks_at_zero_is_rayleigh():
    mu = jnp.linspace(-1.0, 1.0, 101)
    np.testing.assert_allclose(np.asarray(CornetteShanksPhase(g=jnp.asarray(0.0))(mu)),
                               np.asarray(RayleighPhase()(mu)), rtol=1e-14, atol=0)
    np.testing.assert_allclose(np.asarray(RayleighPhase()(mu)), 3.0 / (16 * math.pi) * (1 + np.asarray(mu) ** 2),
                               rtol=1e-14)


def test_hg_at_zero_is_isotropic():
    mu = jnp.linspace(-1.0, 1.0, 11)
    np.testing.assert_allclose(np.asarray(HenyeyGreensteinPhase(g=jnp.asarray(0.0))(mu)),
                               np.full(11, 1 / (4 * math.pi)), rtol=1e-14)


@pytest.mark.parametrize(("kind", "g"), [("isotropic", None), ("rayleigh", None), ("hg", 0.7),
                                         ("cornette_shanks", 0.7)])
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_preserved(kind, g, dtype):
    mu = jnp.linspace(-1.0, 1.0, 7, dtype=dtype)
    out = _make(kind, g, dtype)(mu)
    assert out.dtype == dtype and out.shape == mu.shape


# --- The peak from two directions, in float32 ------------------------------------------------------------

# `Phase.between` forms 1 ∓ cos θ as |d ∓ l|²/2, which for unit vectors near each other carries a relative
# error of a few ulps; `1 − d·l` from a float32 dot product carries an *absolute* error of ~6e-8, which at
# |g| = 0.999 (denominator (1 − |g|)² ≈ 1e-6) is ~10% of the peak. With g the same float32 number in both, the
# float32 value is then within 1.5 × (the denominator's ~4 roundings) + the quotient's 3 ≈ 9 ulps of the exact
# value for those vectors: asserted at 16 ulps (2⁻²⁴ · 16 ≈ 1e-6).
@pytest.mark.parametrize("kind", ["hg", "cornette_shanks"])
@pytest.mark.parametrize("g", [-0.999, -0.9, 0.9, 0.999])
def test_between_holds_the_peak_in_float32(kind, g):
    if kind == "cornette_shanks":
        g = max(g, CS_GS[0])
    g32 = float(np.float32(g))
    rng = np.random.default_rng(5)
    to_light = rng.normal(size=3)
    to_light /= np.linalg.norm(to_light)
    side = np.cross(to_light, rng.normal(size=3))
    side /= np.linalg.norm(side)
    sign = 1.0 if g > 0 else -1.0  # the peak of p's denominator's small term: θ = 0 for g > 0, π for g < 0
    for angle in (0.0, 1e-5, 1e-4, 3e-4, 1e-3, 1e-2, 0.3):
        direction = sign * (math.cos(angle) * to_light + math.sin(angle) * side)
        d32, l32 = direction.astype(np.float32), to_light.astype(np.float32)
        # The exact value for the vectors float32 holds, from their normalised float64 copies.
        d64, l64 = d32.astype(np.float64), l32.astype(np.float64)
        d64, l64 = d64 / np.linalg.norm(d64), l64 / np.linalg.norm(l64)
        exact = float(_make(kind, g32, jnp.float64).between(jnp.asarray(d64), jnp.asarray(l64)))
        value = _make(kind, g32, jnp.float32).between(jnp.asarray(d32), jnp.asarray(l32))
        assert value.dtype == jnp.float32
        assert abs(float(value) / exact - 1.0) <= 16 * 2.0 ** -24, (angle, float(value), exact)


@pytest.mark.parametrize("g", [0.0, 0.5, 0.8, 0.95])
def test_second_moment_against_a_quadrature_written_here(g):
    """χ₂ = ∫ p P₂(cos θ) dω: HG's closed form g², Rayleigh's 1/10, isotropic 0, and Cornette–Shanks's default
    quadrature against composite Gauss–Legendre panels graded toward the forward peak (float64)."""
    hg, cs = HenyeyGreensteinPhase(g=jnp.asarray(g)), CornetteShanksPhase(g=jnp.asarray(g))
    assert float(hg.second_moment()) == pytest.approx(g * g, abs=1e-12)
    assert RayleighPhase().second_moment() == pytest.approx(0.1)
    assert IsotropicPhase().second_moment() == 0.0
    breaks = np.concatenate([[-1.0], 1.0 - np.geomspace(2.0, 1e-6, 60)[1:], [1.0]])
    mu, w = composite_gauss_legendre(breaks, 16)
    reference = 2 * math.pi * np.sum(w * np.asarray(cs(jnp.asarray(mu))) * 0.5 * (3 * mu * mu - 1))
    assert float(cs.second_moment()) == pytest.approx(reference, rel=1e-6)
    # And the generic quadrature on HG (the base class's) agrees with its closed form.
    from scatter_jax.media._phase import Phase
    assert float(Phase.second_moment(hg)) == pytest.approx(g * g, rel=1e-6, abs=1e-12)
