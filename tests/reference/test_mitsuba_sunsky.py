"""`scatter_jax.sky.hosek_wilkie.radiance` against Mitsuba 3's `sunsky` emitter (scalar_rgb, sky only).

What Mitsuba 3.9.1 computes (include/mitsuba/render/sunsky.h, src/emitters/sunsky.cpp): in RGB variants it
loads `sky_params_rgb` / `sky_rad_rgb` from `data/sunsky/sunsky_datasets.bin` (the same RGB tables as ours, no
spectral → RGB conversion for the sky), interpolates them linearly in turbidity and albedo
(`bilinear_interp`) and with the quintic Bézier in t = cbrt(η / (π/2)) (`bezier_interp`), evaluates
F(θ, γ)·L_M (`eval_sky`), and returns ``sky_scale · F · L_M · MI_CIE_Y_NORMALIZATION`` with
``MI_CIE_Y_NORMALIZATION = 1 / 106.7502593994140625``, in float32. With ``sun_scale = 0`` the sun disk is off.

Each configuration (turbidity × albedo × sun elevation) fits one scale factor s by least squares over all
directions and channels, s = Σ m·o / Σ o², then requires max |s·o − m| / |m| ≤ 0.1% over directions above
1° elevation; the scale must be 1/106.75 · sky_scale in every configuration (to 1e-5, float32).
Evaluation is per direction through ``emitter.eval(si)`` with ``si.wi = −d`` (Mitsuba's world is z-up for
`sunsky`, like ours). `spectral_radiance` is also checked against `scalar_spectral` at the 11 table wavelengths,
where Mitsuba returns ``sky_scale · F · L_M`` (no normalisation). About 10 s for the module.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

pytestmark = pytest.mark.reference

mi = pytest.importorskip("mitsuba")
try:
    mi.set_variant("scalar_rgb")
except Exception as error:  # noqa: BLE001 - a build without the variant
    pytest.skip(f"mitsuba scalar_rgb variant unavailable: {error}", allow_module_level=True)

import jax.numpy as jnp  # noqa: E402

from scatter_jax.sky import hosek_wilkie as hw  # noqa: E402

# Max relative deviation after the fitted scale. Both sides evaluate the model in float32 (Mitsuba's scalar_rgb
# and scalar_spectral are float32): a quintic Bézier blend in turbidity and elevation of nine coefficients, then
# Eq. 9's products of exponentials, some 30 roundings each, so a few hundred ulps between two implementations
# that order them differently: 2e-5 ≈ 340 ulps (measured 1.0e-6–3.3e-6 in RGB, 5.7e-6–7.9e-6 spectral).
TOLERANCE = 2e-5
SCALE_TOLERANCE = 1e-5  # the fitted scale vs sky_scale / 106.75
SUN_AZIMUTH_DEG = 35.0

TURBIDITIES = (2.0, 4.5, 8.0)
ALBEDOS = (0.0, 0.3)
SUN_ELEVATIONS_DEG = (5.0, 30.0, 70.0)


def _direction(elevation_deg, azimuth_deg):
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1)


def _view_directions():
    """Elevations 1°…90° × azimuths every 20° (plus a ring around each sun: added per case)."""
    elevations = np.array([1.0, 2.0, 4.0, 7.0, 12.0, 20.0, 30.0, 45.0, 60.0, 75.0, 89.0])
    azimuths = np.arange(0.0, 360.0, 20.0) + 3.0
    e, a = np.meshgrid(elevations, azimuths, indexing="ij")
    return np.concatenate([_direction(e.ravel(), a.ravel()), [[0.0, 0.0, 1.0]]])


def _near_sun(sun_elevation_deg):
    """Directions 0.5°–15° from the sun (above 1° elevation)."""
    out = []
    for offset in (0.5, 2.0, 5.0, 15.0):
        for k in range(6):
            phi = 2.0 * math.pi * k / 6.0
            e = sun_elevation_deg + offset * math.sin(phi)
            a = SUN_AZIMUTH_DEG + offset * math.cos(phi) / max(math.cos(math.radians(sun_elevation_deg)), 0.1)
            if e >= 1.0:
                out.append(_direction(e, a))
    return np.array(out)


def _mitsuba_sky(directions, sun, turbidity, albedo, sky_scale):
    emitter = mi.load_dict({
        "type": "sunsky",
        "sun_direction": [float(x) for x in sun],
        "turbidity": float(turbidity),
        "albedo": float(albedo),
        "sun_scale": 0.0,
        "sky_scale": float(sky_scale),
    })
    si = mi.SurfaceInteraction3f()
    out = np.empty((len(directions), 3))
    for i, d in enumerate(directions):
        si.wi = mi.Vector3f(*(-d))
        out[i] = np.array(emitter.eval(si))
    return out


def _compare(turbidity, albedo, sun_elevation_deg, sky_scale):
    sun = _direction(sun_elevation_deg, SUN_AZIMUTH_DEG)
    dirs = np.concatenate([_view_directions(), _near_sun(sun_elevation_deg)])
    ours = np.asarray(hw.radiance(jnp.asarray(dirs), jnp.asarray(sun), turbidity, albedo), dtype=np.float64)
    theirs = _mitsuba_sky(dirs, sun, turbidity, albedo, sky_scale)
    scale = float(np.sum(theirs * ours) / np.sum(ours * ours))
    deviation = float(np.max(np.abs(scale * ours - theirs) / np.abs(theirs)))
    return scale, deviation


CONFIGS = list(itertools.product(TURBIDITIES, ALBEDOS, SUN_ELEVATIONS_DEG))
_RESULTS: dict = {}


@pytest.mark.parametrize("turbidity, albedo, sun_elevation", CONFIGS)
def test_matches_mitsuba_sunsky_up_to_one_scale(turbidity, albedo, sun_elevation):
    scale, deviation = _compare(turbidity, albedo, sun_elevation, sky_scale=1.0)
    _RESULTS[(turbidity, albedo, sun_elevation)] = (scale, deviation)
    print(f"T={turbidity} a={albedo} sun={sun_elevation}°: scale·106.75 = {scale / hw.MITSUBA_RGB_SCALE:.7f}, "
          f"max rel. deviation {deviation:.2e}")
    assert deviation <= TOLERANCE
    assert scale == pytest.approx(hw.MITSUBA_RGB_SCALE, rel=SCALE_TOLERANCE)


def test_sky_scale_multiplies():
    scale, deviation = _compare(3.0, 0.3, 45.0, sky_scale=2.5)
    assert deviation <= TOLERANCE
    assert scale == pytest.approx(2.5 * hw.MITSUBA_RGB_SCALE, rel=SCALE_TOLERANCE)


def test_horizon_and_below():
    """Below the horizon both are 0; exactly on it Mitsuba keeps cos θ = 0 (finite) and we return 0."""
    sun = _direction(30.0, SUN_AZIMUTH_DEG)
    dirs = np.array([[0.0, 0.6, -0.8], [0.0, 0.0, -1.0]])
    assert np.all(_mitsuba_sky(dirs, sun, 3.0, 0.3, 1.0) == 0.0)
    assert np.all(np.asarray(hw.radiance(jnp.asarray(dirs), jnp.asarray(sun), 3.0, 0.3)) == 0.0)


# Mitsuba's spectral `eval` interpolates channels floor(n) and floor(n) + 1, n = (λ − 320 nm) / 40 nm, and reads
# both even at λ = 720 nm (n = 10), where channel 11 lies past its 11-channel tables: that out-of-bounds read is
# weighted by 0, but 0 · NaN = NaN when the memory there holds a NaN or an inf (85 and 795 of 3000 fresh emitters
# gave a non-finite value at 720 nm in two runs here, none at 720 − 1e-3 nm: benchmarks/mitsuba_sunsky_720nm.py;
# CI failed on it). So the last wavelength is queried a hair inside the table, where
# Mitsuba's value is 2.5e-5 of the way from channel 10 back to channel 9: a change far below TOLERANCE.
LAST_WAVELENGTH_INSET_NM = 1e-3


def _mitsuba_query_wavelength(channel: int) -> float:
    wavelength = float(hw.WAVELENGTHS_NM[channel])
    return wavelength - LAST_WAVELENGTH_INSET_NM if channel == len(hw.WAVELENGTHS_NM) - 1 else wavelength


@pytest.mark.parametrize("turbidity, albedo, sun_elevation", [(2.0, 0.0, 5.0), (4.5, 0.3, 30.0), (8.0, 0.3, 70.0)])
def test_spectral_matches_mitsuba_scalar_spectral(turbidity, albedo, sun_elevation):
    """`spectral_radiance` against `scalar_spectral` at the table wavelengths: the same, scale 1 (no Y norm).

    Switches the variant for the duration of the test and restores the previous one.
    """
    previous = mi.variant()
    try:
        try:
            mi.set_variant("scalar_spectral")
        except Exception as error:  # noqa: BLE001 - a build without the variant
            pytest.skip(f"mitsuba scalar_spectral variant unavailable: {error}")
        sun = _direction(sun_elevation, SUN_AZIMUTH_DEG)
        dirs = np.concatenate([_view_directions()[::3], _near_sun(sun_elevation)])
        ours = np.asarray(hw.spectral_radiance(jnp.asarray(dirs), jnp.asarray(sun), turbidity, albedo))
        emitter = mi.load_dict({"type": "sunsky", "sun_direction": [float(x) for x in sun],
                                "turbidity": turbidity, "albedo": albedo, "sun_scale": 0.0})
        si = mi.SurfaceInteraction3f()
        theirs = np.empty_like(ours)
        groups = [list(range(k, min(k + 4, 11))) for k in range(0, 11, 4)]  # 4 wavelengths per eval
        for i, d in enumerate(dirs):
            si.wi = mi.Vector3f(*(-d))
            for group in groups:
                wavelengths = [_mitsuba_query_wavelength(j) for j in group]
                wavelengths += [wavelengths[0]] * (4 - len(wavelengths))  # padding inside the table
                si.wavelengths = mi.Spectrum(wavelengths)
                theirs[i, group] = np.array(emitter.eval(si))[: len(group)]
    finally:
        mi.set_variant(previous)
    deviation = float(np.max(np.abs(ours - theirs) / np.abs(theirs)))
    print(f"spectral T={turbidity} a={albedo} sun={sun_elevation}°: max rel. deviation {deviation:.2e} (scale 1)")
    assert deviation <= TOLERANCE
