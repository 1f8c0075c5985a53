"""Tests of scatter_jax.spectral (plain numpy tables)."""

from __future__ import annotations

import numpy as np
import pytest

from scatter_jax.post import _spectral as spectral

RGB_DEFAULT_RAYLEIGH = np.array([5.802e-6, 13.558e-6, 33.1e-6])  # Bruneton / Hillaire, m^-1
N_STD = 2.546899e25  # m^-3, 288.15 K, 101325 Pa


# --------------------------------------------------------------------------- grid


@pytest.mark.parametrize("n", [3, 16, 64])
def test_wavelengths_bins(n: int) -> None:
    wl = spectral.wavelengths_nm(n)
    width = 400.0 / n
    assert wl.shape == (n,)
    np.testing.assert_allclose(np.diff(wl), width)
    np.testing.assert_allclose(wl[0] - width / 2, 380.0)
    np.testing.assert_allclose(wl[-1] + width / 2, 780.0)


@pytest.mark.parametrize("n", [0, 1, 2, -5])
def test_wavelengths_rejects_small_n(n: int) -> None:
    with pytest.raises(ValueError):
        spectral.wavelengths_nm(n)


def test_rgb_wavelengths() -> None:
    np.testing.assert_array_equal(spectral.RGB_WAVELENGTHS_NM, [680.0, 550.0, 440.0])


# --------------------------------------------------------------------------- colour


@pytest.mark.parametrize("n", [3, 16, 64])
def test_weights_shape(n: int) -> None:
    w = spectral.spectral_to_linear_srgb(spectral.wavelengths_nm(n))
    assert w.shape == (n, 3)
    assert np.all(np.isfinite(w))


@pytest.mark.parametrize("n", [16, 64])
def test_flat_spectrum_is_white(n: int) -> None:
    w = spectral.spectral_to_linear_srgb(spectral.wavelengths_nm(n))
    np.testing.assert_allclose(np.ones(n) @ w, [1.0, 1.0, 1.0], atol=1e-3)
    # Linear: value c gives (c, c, c); works over leading axes.
    radiance = np.full((2, 5, n), 3.5)
    np.testing.assert_allclose(radiance @ w, 3.5, atol=3.5e-3)


@pytest.mark.parametrize("n", [16, 64])
def test_monochromatic_550_is_green(n: int) -> None:
    wl = spectral.wavelengths_nm(n)
    w = spectral.spectral_to_linear_srgb(wl)
    radiance = np.zeros(n)
    radiance[np.argmin(np.abs(wl - 550.0))] = 1.0
    r, g, b = radiance @ w
    assert g > 0.0
    assert g > 2.0 * abs(r)
    assert g > 2.0 * abs(b)


def test_monochromatic_ordering_red_blue() -> None:
    wl = spectral.wavelengths_nm(64)
    w = spectral.spectral_to_linear_srgb(wl)
    red = w[np.argmin(np.abs(wl - 640.0))]
    blue = w[np.argmin(np.abs(wl - 450.0))]
    assert np.argmax(red) == 0
    assert np.argmax(blue) == 2


# --------------------------------------------------------------------------- Rayleigh


def _eq1(wl_nm: np.ndarray, n: float, number_density: float = N_STD) -> np.ndarray:
    """Eq. (1) integrated over the sphere, written out independently."""
    lam = np.asarray(wl_nm) * 1e-9
    return 8 * np.pi**3 * (n**2 - 1) ** 2 / (3 * number_density * lam**4)


def test_rayleigh_formula_with_given_index() -> None:
    wl = spectral.RGB_WAVELENGTHS_NM
    beta = spectral.rayleigh_scattering_coefficient(wl, refractive_index=1.000293)
    np.testing.assert_allclose(beta, _eq1(wl, 1.000293), rtol=1e-12)
    beta2 = spectral.rayleigh_scattering_coefficient(
        wl, refractive_index=1.000293, number_density_m3=2 * N_STD
    )
    np.testing.assert_allclose(beta2, beta / 2, rtol=1e-12)


def test_rayleigh_close_to_constant_index() -> None:
    # n - 1 = 2.93e-4 is dry air at 0 degC; scaled to 15 degC (same density as N_STD).
    n_15c = 1.0 + 2.93e-4 * 273.15 / 288.15
    wl = spectral.RGB_WAVELENGTHS_NM
    beta = spectral.rayleigh_scattering_coefficient(wl)
    ref = _eq1(wl, n_15c)
    np.testing.assert_allclose(beta[1], ref[1], rtol=0.02)  # 550 nm
    np.testing.assert_allclose(beta, ref, rtol=0.03)  # dispersion across 440-680 nm


def test_rayleigh_lambda_minus_four() -> None:
    beta_r, _, beta_b = spectral.rayleigh_scattering_coefficient(spectral.RGB_WAVELENGTHS_NM)
    ideal = (680.0 / 440.0) ** 4
    ratio = beta_b / beta_r
    assert ratio > ideal  # dispersion: n - 1 grows towards the blue
    assert abs(ratio / ideal - 1) < 0.10


def test_rayleigh_vs_rgb_defaults() -> None:
    wl = spectral.RGB_WAVELENGTHS_NM
    ratio = spectral.rayleigh_scattering_coefficient(wl) / RGB_DEFAULT_RAYLEIGH
    # Computed: 0.798, 0.808, 0.826 (about 17-20 % below the defaults).
    assert np.all((ratio > 0.79) & (ratio < 0.83)), ratio
    # Independent estimate with the constant 15 degC index.
    independent = _eq1(wl, 1.0 + 2.93e-4 * 273.15 / 288.15) / RGB_DEFAULT_RAYLEIGH
    np.testing.assert_allclose(ratio, independent, rtol=0.03)


def test_rayleigh_shape() -> None:
    wl = spectral.wavelengths_nm(16)
    beta = spectral.rayleigh_scattering_coefficient(wl)
    assert beta.shape == (16,)
    assert np.all(np.diff(beta) < 0)


# --------------------------------------------------------------------------- Angstrom


def test_angstrom() -> None:
    wl = np.array([440.0, 550.0, 680.0])
    beta = spectral.angstrom(2e-5, 1.3, wl)
    np.testing.assert_allclose(beta, 2e-5 * (wl / 550.0) ** -1.3)
    assert beta[1] == pytest.approx(2e-5)
    np.testing.assert_allclose(spectral.angstrom(1.0, 0.0, wl), 1.0)
    many = spectral.angstrom(np.array([1.0, 2.0]), np.array([0.5, 1.5]), wl)
    assert many.shape == (2, 3)
    np.testing.assert_allclose(many[1], 2.0 * (wl / 550.0) ** -1.5)


# --------------------------------------------------------------------------- RGB -> spectrum


def test_rgb_to_spectral_nodes_and_clamp() -> None:
    rgb = np.array([0.3, 0.7, 1.9])  # R, G, B
    wl = np.array([380.0, 400.0, 440.0, 495.0, 550.0, 615.0, 680.0, 700.0, 780.0])
    spec = spectral.rgb_to_spectral(rgb, wl)
    assert spec.shape == (9,)
    assert spec[2] == 1.9 and spec[4] == 0.7 and spec[6] == 0.3
    assert spec[0] == 1.9 and spec[1] == 1.9
    assert spec[7] == 0.3 and spec[8] == 0.3
    assert spec[3] == pytest.approx((1.9 + 0.7) / 2)
    assert spec[5] == pytest.approx((0.7 + 0.3) / 2)


def test_rgb_to_spectral_vectorised() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.uniform(size=(4, 2, 3))
    wl = spectral.wavelengths_nm(16)
    spec = spectral.rgb_to_spectral(rgb, wl)
    assert spec.shape == (4, 2, 16)
    for idx in np.ndindex(4, 2):
        expected = np.interp(wl, [440.0, 550.0, 680.0], rgb[idx][::-1])
        np.testing.assert_allclose(spec[idx], expected, rtol=1e-12)
    back = spectral.rgb_to_spectral(rgb, spectral.RGB_WAVELENGTHS_NM)
    np.testing.assert_array_equal(back, rgb)


def test_rgb_to_spectral_rejects_bad_shape() -> None:
    with pytest.raises(ValueError):
        spectral.rgb_to_spectral(np.ones(4), spectral.wavelengths_nm(8))


# --------------------------------------------------------------------------- Sun


def test_solar_irradiance() -> None:
    e = spectral.solar_spectral_irradiance(spectral.RGB_WAVELENGTHS_NM)
    assert e.shape == (3,)
    assert e[1] == pytest.approx(1.85, rel=0.10)
    np.testing.assert_allclose(e, [1.474, 1.8504, 1.91198], rtol=0.15)


def test_solar_irradiance_total() -> None:
    # Integrated over all wavelengths the blackbody gives sigma T^4 (R/AU)^2 ~ 1361 W m^-2.
    wl = np.linspace(100.0, 100000.0, 200000)
    e = spectral.solar_spectral_irradiance(wl)
    total = np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(wl))
    sigma = 5.670374419e-8
    expected = sigma * 5778.0**4 * (6.957e8 / 1.495978707e11) ** 2
    assert total == pytest.approx(expected, rel=0.01)
