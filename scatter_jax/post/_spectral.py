"""Spectral helpers: wavelength grids, spectrum → sRGB weights, scattering spectra.

Everything here is plain numpy. The functions build constant tables (weights,
coefficients, irradiances) *before* JAX tracing; callers convert the results
with `jnp.asarray`.

## Conventions

- Wavelengths are in **nanometres**, passed as a 1-D numpy array.
- Coefficients (β) are in **m⁻¹**; solar irradiance in **W m⁻² nm⁻¹**.
- **RGB mode.** Each colour channel is the spectral value at one representative
  wavelength, `RGB_WAVELENGTHS_NM = (680, 550, 440)` nm for (R, G, B), following
  Bruneton (2017). RGB-valued quantities are ordered (R, G, B) on the last axis.
- **Spectral mode.** `n` wavelengths at the centres of `n` equal bins spanning
  380–780 nm (`wavelengths_nm`), each of width Δλ = 400/n nm. A radiance
  `L` of shape (..., n) becomes linear sRGB (D65 white) as
  `L @ spectral_to_linear_srgb(wavelengths)`; a flat spectrum of value c maps
  to rgb ≈ (c, c, c), i.e. the equal-energy illuminant E is the white.

## References

- CIE 15:2004, *Colorimetry* (CIE 1931 2° standard observer), via
  colour-science (`colour.MSDS_CMFS`, `colour.XYZ_to_RGB`).
- E. Bruneton, "A Qualitative and Quantitative Evaluation of 8 Clear Sky
  Models", IEEE TVCG 23(12), 2017 (RGB wavelengths, solar irradiance and
  Rayleigh defaults of its reference implementation).
- S. Hillaire, "A Scalable and Production Ready Sky and Atmosphere Rendering
  Technique", Computer Graphics Forum 39(4) (EGSR), 2020.
- E. R. Peck and K. Reeder, "Dispersion of Air", J. Opt. Soc. Am. 62(8),
  958–962, 1972.
- A. Bucholtz, "Rayleigh-scattering calculations for the terrestrial
  atmosphere", Applied Optics 34(15), 2765–2773, 1995 (N = 2.546899e25 m⁻³
  at 288.15 K, 101325 Pa).
- A. Ångström, "On the atmospheric transmission of sun radiation and on dust
  in the air", Geografiska Annaler 11, 156–166, 1929.
"""

from __future__ import annotations

import operator

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "RGB_WAVELENGTHS_NM",
    "LAMBDA_MIN_NM",
    "LAMBDA_MAX_NM",
    "wavelengths_nm",
    "spectral_to_linear_srgb",
    "rayleigh_scattering_coefficient",
    "angstrom",
    "rgb_to_spectral",
    "solar_spectral_irradiance",
]

RGB_WAVELENGTHS_NM: np.ndarray = np.array([680.0, 550.0, 440.0])
"""Representative wavelengths (nm) of the R, G, B channels (Bruneton 2017)."""

LAMBDA_MIN_NM: float = 380.0
"""Lower end of the spectral-mode wavelength range (nm)."""

LAMBDA_MAX_NM: float = 780.0
"""Upper end of the spectral-mode wavelength range (nm)."""

_CMFS_NAME = "CIE 1931 2 Degree Standard Observer"
_SOLAR_TEMPERATURE_K = 5778.0
_SUN_RADIUS_M = 6.957e8
_AU_M = 1.495978707e11


def _as_wavelengths(wavelengths_nm: ArrayLike) -> np.ndarray:
    """Validate and return wavelengths as a 1-D float64 array (nm)."""
    wl = np.asarray(wavelengths_nm, dtype=np.float64)
    if wl.ndim != 1 or wl.size == 0:
        raise ValueError(f"wavelengths_nm must be a non-empty 1-D array, got shape {wl.shape}")
    if not np.all(np.isfinite(wl)) or np.any(wl <= 0.0):
        raise ValueError("wavelengths_nm must be finite and positive")
    return wl


def wavelengths_nm(n: int) -> np.ndarray:
    """Centres of `n` equal bins spanning 380–780 nm.

    **Arguments:**

    - `n`: number of bins, at least 3.

    **Returns:**

    Array of shape (n,), `380 + (i + 1/2) · 400/n` nm for i = 0 … n−1.
    """
    n = operator.index(n)
    if n < 3:
        raise ValueError(f"n must be >= 3, got {n}")
    width = (LAMBDA_MAX_NM - LAMBDA_MIN_NM) / n
    return LAMBDA_MIN_NM + width * (np.arange(n, dtype=np.float64) + 0.5)


def spectral_to_linear_srgb(wavelengths_nm: ArrayLike) -> np.ndarray:
    """Weights turning a sampled spectral radiance into linear sRGB.

    With `W = spectral_to_linear_srgb(wl)` and a radiance `L` of shape
    (..., n) sampled at `wl`, `rgb = L @ W` is linear sRGB (D65).

    Construction: the CIE 1931 2° colour-matching functions (colour-science,
    interpolated at `wl` by colour's own interpolator) are integrated with the
    rectangle rule, bin width Δλ = 400/n nm. Each of x̄, ȳ, z̄ is scaled so
    that the equal-energy spectrum of value 1 gives X = Y = Z = 1 exactly
    (for Y this is the usual normalisation; for X and Z it removes the
    quadrature error of coarse grids, ~1.3 % on Z at n = 16, so that the white
    stays exactly illuminant E). XYZ is then mapped to linear sRGB by
    `colour.XYZ_to_RGB` with a Bradford adaptation from illuminant E to D65,
    so a flat spectrum of value c gives rgb ≈ (c, c, c) (to ~2e-4, the
    rounding of colour's published sRGB matrix and white points).

    **Arguments:**

    - `wavelengths_nm`: 1-D array of n wavelengths (nm), normally
      `wavelengths_nm(n)`.

    **Returns:**

    Array W of shape (n, 3); columns are (R, G, B).
    """
    wl = _as_wavelengths(wavelengths_nm)
    n = wl.shape[0]
    d_lambda = (LAMBDA_MAX_NM - LAMBDA_MIN_NM) / n

    import colour  # only the spectral mode needs colour-science: the RGB render path runs without it

    cmfs = colour.MSDS_CMFS[_CMFS_NAME].copy()
    xyz_bar = np.asarray(cmfs[wl], dtype=np.float64).reshape(n, 3)
    weights_xyz = xyz_bar * d_lambda  # (n, 3): XYZ = L @ weights_xyz
    white = weights_xyz.sum(axis=0)  # XYZ of the flat spectrum L = 1
    if np.any(white <= 0.0):
        raise ValueError("wavelengths do not cover the visible range")
    weights_xyz = weights_xyz / white

    illuminant_e = colour.CCS_ILLUMINANTS[_CMFS_NAME]["E"]
    # XYZ_to_RGB is linear without CCTF encoding: row i of the result is the
    # image of the i-th XYZ basis vector, so rgb_row = xyz_row @ xyz_to_rgb.
    xyz_to_rgb = np.asarray(
        colour.XYZ_to_RGB(
            np.eye(3),
            colour.RGB_COLOURSPACES["sRGB"],
            illuminant=illuminant_e,
            chromatic_adaptation_transform="Bradford",
            apply_cctf_encoding=False,
        ),
        dtype=np.float64,
    )
    return weights_xyz @ xyz_to_rgb


def _peck_reeder_refractivity(wavelengths_nm: np.ndarray) -> np.ndarray:
    """n − 1 of standard dry air (15 °C, 101325 Pa), Peck & Reeder (1972)."""
    sigma2 = (1.0e3 / wavelengths_nm) ** 2  # σ in µm⁻¹
    return 1.0e-8 * (8060.51 + 2480990.0 / (132.274 - sigma2) + 17455.7 / (39.32957 - sigma2))


def rayleigh_scattering_coefficient(
    wavelengths_nm: ArrayLike,
    refractive_index: ArrayLike | None = None,
    number_density_m3: float = 2.546899e25,
) -> np.ndarray:
    """Rayleigh scattering coefficient of air, β_R(λ) in m⁻¹.

    Eq. (1) of the paper integrated over the sphere:
    β_R(λ) = 8π³ (n² − 1)² / (3 N λ⁴), λ in metres, with no King correction
    factor (it would add ≈ 4.8 % at 550 nm, Bucholtz 1995). By default n(λ) is
    that of standard dry air (15 °C, 101325 Pa) from Peck & Reeder (1972),
    (n − 1)·10⁸ = 8060.51 + 2480990/(132.274 − σ²) + 17455.7/(39.32957 − σ²),
    σ = 1/λ in µm⁻¹, and N = 2.546899e25 m⁻³ (same conditions).

    With these standard constants β_R at 680 / 550 / 440 nm is
    (4.627, 10.957, 27.345)e-6 m⁻¹, i.e. 0.798 / 0.808 / 0.826 times
    (about 17–20 % below) the RGB defaults (5.802, 13.558, 33.1)e-6 m⁻¹ used
    by Hillaire (2020) and Bruneton (2017).

    **Arguments:**

    - `wavelengths_nm`: 1-D array of wavelengths (nm).
    - `refractive_index`: refractive index n of the gas, a scalar or an array
      broadcastable to the wavelengths; `None` for Peck & Reeder dry air.
    - `number_density_m3`: molecular number density N (m⁻³).

    **Returns:**

    Array of the same shape as `wavelengths_nm`, β_R in m⁻¹.
    """
    wl = _as_wavelengths(wavelengths_nm)
    if refractive_index is None:
        n_minus_1 = _peck_reeder_refractivity(wl)
        n2_minus_1 = n_minus_1 * (2.0 + n_minus_1)  # n² − 1 without cancellation
    else:
        n = np.broadcast_to(np.asarray(refractive_index, dtype=np.float64), wl.shape)
        n2_minus_1 = n * n - 1.0
    lam_m = wl * 1.0e-9
    return 8.0 * np.pi**3 * n2_minus_1**2 / (3.0 * float(number_density_m3) * lam_m**4)


def angstrom(beta_550: ArrayLike, exponent: ArrayLike, wavelengths_nm: ArrayLike) -> np.ndarray:
    """Ångström (1929) power law for Mie/aerosol coefficients.

    β(λ) = β_550 · (λ / 550 nm)^(−exponent).

    **Arguments:**

    - `beta_550`: coefficient at 550 nm (any unit, e.g. m⁻¹), shape (...).
    - `exponent`: Ångström exponent, shape broadcastable with `beta_550`.
    - `wavelengths_nm`: 1-D array of n wavelengths (nm).

    **Returns:**

    Array of shape (..., n).
    """
    wl = _as_wavelengths(wavelengths_nm)
    beta = np.asarray(beta_550, dtype=np.float64)[..., None]
    alpha = np.asarray(exponent, dtype=np.float64)[..., None]
    return beta * (wl / 550.0) ** (-alpha)


def _rgb_interpolation_matrix(wl: np.ndarray) -> np.ndarray:
    """(3, n) matrix A with spectrum = rgb @ A (piecewise linear, clamped)."""
    nodes = RGB_WAVELENGTHS_NM[::-1]  # (440, 550, 680), increasing for np.interp
    rows = []
    for channel in range(3):  # R, G, B
        unit = np.zeros(3)
        unit[channel] = 1.0
        rows.append(np.interp(wl, nodes, unit[::-1]))
    return np.stack(rows, axis=0)


def rgb_to_spectral(values_rgb: ArrayLike, wavelengths_nm: ArrayLike) -> np.ndarray:
    """A quantity given per RGB channel, as a spectrum.

    Piecewise-linear interpolation in λ through (440 nm, B), (550 nm, G),
    (680 nm, R), held constant below 440 nm and above 680 nm. Used for e.g. a
    fog's β or ozone absorption specified in RGB.

    **Arguments:**

    - `values_rgb`: array of shape (..., 3), channels ordered (R, G, B).
    - `wavelengths_nm`: 1-D array of n wavelengths (nm).

    **Returns:**

    Array of shape (..., n).
    """
    wl = _as_wavelengths(wavelengths_nm)
    values = np.asarray(values_rgb, dtype=np.float64)
    if values.ndim == 0 or values.shape[-1] != 3:
        raise ValueError(f"values_rgb must have a last axis of size 3, got shape {values.shape}")
    return values @ _rgb_interpolation_matrix(wl)


def solar_spectral_irradiance(wavelengths_nm: ArrayLike) -> np.ndarray:
    """Solar spectral irradiance at the top of the atmosphere, W m⁻² nm⁻¹.

    A 5778 K blackbody radiance (`colour.colorimetry.planck_law`, per metre of
    wavelength) times the solid angle factor π (R_sun / 1 AU)², with
    R_sun = 6.957e8 m and 1 AU = 1.495978707e11 m, converted to per nm.

    At 680 / 550 / 440 nm this gives 1.467 / 1.757 / 1.716 W m⁻² nm⁻¹,
    against the project's RGB default (1.474, 1.8504, 1.91198) W m⁻² nm⁻¹
    (Bruneton 2017's measured solar irradiance at those wavelengths), i.e.
    0.995 / 0.949 / 0.897 times it: a blackbody misses the structure of the
    measured spectrum, most visibly its blue excess.

    **Arguments:**

    - `wavelengths_nm`: 1-D array of wavelengths (nm).

    **Returns:**

    Array of the same shape as `wavelengths_nm`.
    """
    wl = _as_wavelengths(wavelengths_nm)
    import colour

    radiance_per_m = np.asarray(
        colour.colorimetry.planck_law(wl * 1.0e-9, _SOLAR_TEMPERATURE_K), dtype=np.float64
    ).reshape(wl.shape)  # W sr⁻¹ m⁻² m⁻¹
    solid_angle = np.pi * (_SUN_RADIUS_M / _AU_M) ** 2
    return radiance_per_m * 1.0e-9 * solid_angle
