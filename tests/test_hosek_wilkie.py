"""The Hošek–Wilkie 2012 sky model (`scatter_jax.hosek_wilkie`).

- an independent float64 NumPy implementation, written here from the data README's formula and the reference
  code's interpolation (four (turbidity, albedo) corners, `int_turbidity == 10` skips the upper level),
  against the module to 1e-10 (RGB and spectral);
- shapes, dtypes, zero at and below the horizon (with finite gradients there);
- gradients in turbidity and albedo against central finite differences (float64);
- out-of-range parameters: `ValueError` when concrete, a runtime error under `jit`;
- jit + vmap against a Python loop;
- physical sanity: brighter towards the sun, the zenith bluer than the horizon at high sun.

Mitsuba 3's `sunsky` is compared in tests/reference/test_mitsuba_sunsky.py.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # also done by conftest.py; harmless twice

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from scatter_jax.sky import hosek_wilkie as hw  # noqa: E402


def _direction(elevation_deg, azimuth_deg):
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


SUN_30 = _direction(30.0, 40.0)

# View directions above the horizon, none within 2° of the suns used below.
VIEWS = np.stack([
    _direction(e, a)
    for e, a in [(90.0, 0.0), (60.0, 0.0), (45.0, 200.0), (20.0, 90.0), (10.0, 40.0), (5.0, 300.0),
                 (1.0, 120.0), (0.2, 220.0), (35.0, 45.0), (75.0, 170.0)]
])


# --------------------------------------------------------------------------------------------------
# An independent implementation (NumPy, float64)
# --------------------------------------------------------------------------------------------------


def _load_tables():
    with np.load(hw.DATA_PATH) as f:
        return {k: f[k] for k in f.files}


TABLES = _load_tables()


def _bezier(control_points, elevation):
    """Quintic Bézier over 6 control points (axis 0) at t = (elevation / (π/2))^(1/3)."""
    t = (elevation / (math.pi / 2.0)) ** (1.0 / 3.0)
    out = 0.0
    for k in range(6):
        out = out + math.comb(5, k) * t**k * (1.0 - t) ** (5 - k) * control_points[k]
    return out


def _cooked(table, turbidity, albedo, elevation):
    """The reference code's `CookConfiguration`: table (10, 2, 6, ...) → (...)."""
    int_turbidity = int(turbidity)
    rem = turbidity - int_turbidity
    res = (1.0 - albedo) * (1.0 - rem) * _bezier(table[int_turbidity - 1, 0], elevation)
    res = res + albedo * (1.0 - rem) * _bezier(table[int_turbidity - 1, 1], elevation)
    if int_turbidity == 10:
        return res
    res = res + (1.0 - albedo) * rem * _bezier(table[int_turbidity, 0], elevation)
    res = res + albedo * rem * _bezier(table[int_turbidity, 1], elevation)
    return res


def _reference(directions, sun, turbidity, albedo, kind="rgb"):
    """F(θ, γ)·L_M from the README, per direction (loops), (n, C)."""
    sun = np.asarray(sun, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    elevation = math.asin(sun[2])
    params = _cooked(TABLES[f"sky_params_{kind}"], turbidity, albedo, elevation)  # (C, 9)
    mean_radiance = _cooked(TABLES[f"sky_rad_{kind}"], turbidity, albedo, elevation)  # (C,)
    out = []
    for d in directions:
        cos_theta = d[2]
        if cos_theta <= 0.0:
            out.append(np.zeros(len(mean_radiance)))
            continue
        gamma = math.acos(max(-1.0, min(1.0, float(np.dot(d, sun)))))
        row = []
        for c in range(len(mean_radiance)):
            A, B, C, D, E, F, G, I, H = params[c]
            chi = (1.0 + math.cos(gamma) ** 2) / (1.0 + H**2 - 2.0 * H * math.cos(gamma)) ** 1.5
            value = (1.0 + A * math.exp(B / (cos_theta + 0.01))) * (
                C + D * math.exp(E * gamma) + F * math.cos(gamma) ** 2 + G * chi + I * math.sqrt(cos_theta))
            row.append(value * mean_radiance[c])
        out.append(row)
    return np.array(out)


CASES = [  # (turbidity, albedo, sun elevation °, sun azimuth °)
    (1.0, 0.0, 0.0, 10.0),
    (2.0, 0.3, 30.0, 40.0),
    (3.7, 0.55, 12.0, 250.0),
    (4.5, 1.0, 70.0, 0.0),
    (9.3, 0.1, 45.0, 120.0),
    (10.0, 0.8, 89.0, 200.0),
    (6.0, 0.5, 90.0, 0.0),
]


@pytest.mark.parametrize("turbidity, albedo, elevation, azimuth", CASES)
@pytest.mark.parametrize("kind", ["rgb", "spectral"])
def test_matches_independent_implementation(kind, turbidity, albedo, elevation, azimuth):
    sun = _direction(elevation, azimuth)
    fn = hw.radiance if kind == "rgb" else hw.spectral_radiance
    ours = np.asarray(fn(jnp.asarray(VIEWS), jnp.asarray(sun), turbidity, albedo))
    ref = _reference(VIEWS, sun, turbidity, albedo, kind)
    assert ours.dtype == np.float64
    np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=0.0)


def test_coefficients_match_independent_implementation():
    params, mean_radiance = hw.sky_coefficients(jnp.asarray(SUN_30), 4.5, 0.3)
    elevation = math.radians(30.0)
    np.testing.assert_allclose(params, _cooked(TABLES["sky_params_rgb"], 4.5, 0.3, elevation), rtol=1e-12)
    np.testing.assert_allclose(mean_radiance, _cooked(TABLES["sky_rad_rgb"], 4.5, 0.3, elevation), rtol=1e-12)


def test_control_points_at_the_ends():
    """Sun on the horizon: control point 0; at the zenith: control point 5 (integer T, albedo 0 or 1)."""
    _, rad0 = hw.sky_coefficients(jnp.array([1.0, 0.0, 0.0]), 3.0, 0.0)
    np.testing.assert_allclose(rad0, TABLES["sky_rad_rgb"][2, 0, 0], rtol=1e-12)
    _, rad5 = hw.sky_coefficients(jnp.array([0.0, 0.0, 1.0]), 7.0, 1.0)
    np.testing.assert_allclose(rad5, TABLES["sky_rad_rgb"][6, 1, 5], rtol=1e-12)
    np.testing.assert_array_equal(hw.WAVELENGTHS_NM, TABLES["wavelengths_nm"])


# SHA-256 of the packaged tables and their licence (as copied from the shared data folder).
TABLES_SHA256 = "595a091a913402ad198f298933976d782c688458b7f4cd6ea862ed74f1550191"
LICENSE_SHA256 = "035fce773acc40e73f20076caa26b04a87310193e5b6826e694e350cf502c245"
# The shared data folder sits beside the repository (in development and in CI).
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "hosek_wilkie"


def test_table_copy_is_the_shared_one():
    """The packaged tables are the recorded ones, with their licence; where the shared copy is present beside
    the repository, the packaged files are byte for byte its."""
    packaged = hw.DATA_PATH.read_bytes()
    licence = hw.DATA_PATH.parent / "LICENSE.hosek_wilkie"
    assert hashlib.sha256(packaged).hexdigest() == TABLES_SHA256
    assert licence.is_file() and hashlib.sha256(licence.read_bytes()).hexdigest() == LICENSE_SHA256
    if (SHARED / "hosek_wilkie_2012.npz").is_file():
        assert (SHARED / "hosek_wilkie_2012.npz").read_bytes() == packaged
    if (SHARED / "LICENSE").is_file():
        assert (SHARED / "LICENSE").read_bytes() == licence.read_bytes()


# --------------------------------------------------------------------------------------------------
# Shapes, dtypes, horizon
# --------------------------------------------------------------------------------------------------


def test_shapes_and_dtypes():
    dirs = np.broadcast_to(VIEWS, (4, 2) + VIEWS.shape)
    out = hw.radiance(jnp.asarray(dirs, jnp.float32), jnp.asarray(SUN_30, jnp.float32), 3.0, 0.3)
    assert out.shape == (4, 2, len(VIEWS), 3) and out.dtype == jnp.float32
    out = hw.spectral_radiance(jnp.asarray(dirs), jnp.asarray(SUN_30), 3.0, 0.3)
    assert out.shape == (4, 2, len(VIEWS), 11) and out.dtype == jnp.float64
    assert hw.radiance(jnp.asarray(VIEWS[0]), SUN_30, 3.0, 0.3).shape == (3,)
    # float32 agrees with float64 to float32 precision
    r32 = hw.radiance(jnp.asarray(VIEWS, jnp.float32), jnp.asarray(SUN_30, jnp.float32),
                      np.float32(3.3), np.float32(0.3))
    r64 = hw.radiance(jnp.asarray(VIEWS), jnp.asarray(SUN_30), 3.3, 0.3)
    np.testing.assert_allclose(r32, r64, rtol=2e-5)


def test_zero_at_and_below_the_horizon_with_finite_gradients():
    below = jnp.array([[1.0, 0.0, 0.0], [0.0, 0.6, -0.8], [0.0, 0.0, -1.0], [0.8, 0.0, -0.6]])
    sun = jnp.asarray(SUN_30)
    for fn in (hw.radiance, hw.spectral_radiance):
        assert np.all(np.asarray(fn(below, sun, 3.0, 0.3)) == 0.0)

    def total(dirs, t, a):
        return jnp.sum(hw.radiance(dirs, sun, t, a))

    dirs = jnp.concatenate([below, jnp.asarray(VIEWS), sun[None]])  # incl. straight at the sun
    grads = jax.grad(total, argnums=(0, 1, 2))(dirs, 3.3, 0.3)
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))
    assert np.all(np.asarray(grads[0][: len(below)]) == 0.0)


# --------------------------------------------------------------------------------------------------
# Gradients
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("turbidity, albedo", [(1.3, 0.2), (3.7, 0.55), (6.2, 0.9), (9.8, 0.05)])
@pytest.mark.parametrize("kind", ["rgb", "spectral"])
def test_gradients_match_finite_differences(kind, turbidity, albedo):
    fn = hw.radiance if kind == "rgb" else hw.spectral_radiance
    dirs, sun = jnp.asarray(VIEWS), jnp.asarray(_direction(25.0, 70.0))
    weights = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, (len(VIEWS), 3 if kind == "rgb" else 11)))

    def f(t, a):
        return jnp.sum(weights * fn(dirs, sun, t, a))

    g_t, g_a = jax.grad(f, argnums=(0, 1))(turbidity, albedo)
    h = 1e-6
    fd_t = (f(turbidity + h, albedo) - f(turbidity - h, albedo)) / (2 * h)
    fd_a = (f(turbidity, albedo + h) - f(turbidity, albedo - h)) / (2 * h)
    assert np.isfinite(g_t) and np.isfinite(g_a)
    np.testing.assert_allclose(g_t, fd_t, rtol=1e-6, atol=1e-9 * abs(float(f(turbidity, albedo))))
    np.testing.assert_allclose(g_a, fd_a, rtol=1e-6, atol=1e-9 * abs(float(f(turbidity, albedo))))


def test_gradients_at_the_ends_of_the_range_are_finite():
    dirs, sun = jnp.asarray(VIEWS), jnp.asarray(SUN_30)

    def f(t, a):
        return jnp.sum(hw.radiance(dirs, sun, t, a))

    for t, a in [(1.0, 0.0), (10.0, 1.0), (5.0, 0.5)]:
        g = jax.grad(f, argnums=(0, 1))(t, a)
        assert all(np.isfinite(np.asarray(x)) for x in g)
    # at T = 10 the gradient is the last segment's slope (one-sided)
    h = 1e-6
    g10 = jax.grad(f)(10.0, 0.3)
    np.testing.assert_allclose(g10, (f(10.0, 0.3) - f(10.0 - h, 0.3)) / h, rtol=1e-4)


# --------------------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "turbidity, albedo, sun, message",
    [
        (11.0, 0.3, SUN_30, "turbidity 11 is outside [1, 10]"),
        (0.5, 0.3, SUN_30, "turbidity 0.5 is outside [1, 10]"),
        (float("nan"), 0.3, SUN_30, "turbidity nan is outside"),
        (3.0, -0.1, SUN_30, "albedo -0.1 is outside [0, 1]"),
        (3.0, 1.2, SUN_30, "albedo 1.2 is outside [0, 1]"),
        (3.0, 0.3, _direction(-5.0, 0.0), "sun elevation -5° is outside [0°, 90°]"),
        (np.float32(12.0), 0.3, SUN_30, "turbidity 12 is outside"),
        (jnp.asarray(12.0), 0.3, SUN_30, "turbidity 12 is outside"),
    ],
)
def test_out_of_range_raises_value_error(turbidity, albedo, sun, message):
    for fn in (hw.radiance, hw.spectral_radiance):
        with pytest.raises(ValueError, match="^hosek_wilkie: " + message.replace("[", r"\[").replace("]", r"\]")) as e:
            fn(jnp.asarray(VIEWS), sun, turbidity, albedo)
        assert "\n" not in str(e.value)


def test_non_scalar_parameters_are_rejected():
    with pytest.raises(ValueError, match="turbidity must be a scalar"):
        hw.radiance(jnp.asarray(VIEWS), SUN_30, jnp.array([2.0, 3.0]), 0.3)
    with pytest.raises(ValueError, match="sun_direction must have shape"):
        hw.radiance(jnp.asarray(VIEWS), SUN_30[:2], 3.0, 0.3)


@pytest.mark.parametrize(
    "turbidity, albedo, sun, word",
    [(11.0, 0.3, SUN_30, "turbidity"), (3.0, 1.5, SUN_30, "albedo"), (3.0, 0.3, _direction(-5.0, 0.0), "sun elevation")],
)
def test_out_of_range_raises_under_jit(turbidity, albedo, sun, word):
    f = jax.jit(hw.radiance)
    f(jnp.asarray(VIEWS), jnp.asarray(SUN_30), 3.0, 0.3)  # in range: fine
    with pytest.raises(Exception, match=f"hosek_wilkie: {word} is outside"):
        jax.block_until_ready(f(jnp.asarray(VIEWS), jnp.asarray(sun), turbidity, albedo))


# --------------------------------------------------------------------------------------------------
# jit + vmap
# --------------------------------------------------------------------------------------------------


def test_jit_vmap_matches_loop():
    dirs = jnp.asarray(VIEWS)
    turbidities = jnp.array([1.0, 2.5, 4.5, 7.2, 10.0])
    albedos = jnp.array([0.0, 0.3, 0.6, 0.9, 1.0])
    suns = jnp.stack([jnp.asarray(_direction(e, 30.0 * i)) for i, e in enumerate([0.0, 5.0, 30.0, 70.0, 90.0])])
    batched = jax.jit(jax.vmap(hw.radiance, in_axes=(None, 0, 0, 0)))(dirs, suns, turbidities, albedos)
    assert batched.shape == (5, len(VIEWS), 3)
    for i in range(5):
        expected = hw.radiance(dirs, suns[i], float(turbidities[i]), float(albedos[i]))
        np.testing.assert_allclose(batched[i], expected, rtol=1e-13)
    # vmap over directions and differentiate through jit
    per_dir = jax.jit(jax.vmap(hw.spectral_radiance, in_axes=(0, None, None, None)))(dirs, suns[2], 4.5, 0.3)
    np.testing.assert_allclose(per_dir, hw.spectral_radiance(dirs, suns[2], 4.5, 0.3), rtol=1e-13)
    g = jax.jit(jax.grad(lambda t: jnp.sum(hw.radiance(dirs, suns[2], t, 0.3))))(4.5)
    assert np.isfinite(g)


# --------------------------------------------------------------------------------------------------
# Physical sanity
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("turbidity", [2.0, 5.0, 9.0])
def test_brighter_near_the_sun(turbidity):
    sun = _direction(30.0, 0.0)
    near = hw.radiance(jnp.asarray(_direction(33.0, 0.0)), sun, turbidity, 0.2)
    side = hw.radiance(jnp.asarray(_direction(30.0, 90.0)), sun, turbidity, 0.2)
    away = hw.radiance(jnp.asarray(_direction(30.0, 180.0)), sun, turbidity, 0.2)
    assert np.all(np.asarray(near) > np.asarray(side)) and np.all(np.asarray(near) > np.asarray(away))
    # radiance decreases monotonically with γ along the sun's almucantar (to 90°)
    along = hw.radiance(jnp.stack([jnp.asarray(_direction(30.0, a)) for a in range(3, 90, 6)]), sun, turbidity, 0.2)
    luminance = np.asarray(along) @ np.array([0.2126, 0.7152, 0.0722])
    assert np.all(np.diff(luminance) < 0.0)


def test_zenith_bluer_than_horizon_at_high_sun():
    sun = _direction(60.0, 0.0)
    zenith = np.asarray(hw.radiance(jnp.array([0.0, 0.0, 1.0]), sun, 3.0, 0.1))
    horizon = np.asarray(hw.radiance(jnp.asarray(_direction(2.0, 180.0)), sun, 3.0, 0.1))
    assert zenith[2] / zenith[0] > horizon[2] / horizon[0]
    assert np.all(zenith > 0) and np.all(horizon > 0)
    spec_z = np.asarray(hw.spectral_radiance(jnp.array([0.0, 0.0, 1.0]), sun, 3.0, 0.1))
    spec_h = np.asarray(hw.spectral_radiance(jnp.asarray(_direction(2.0, 180.0)), sun, 3.0, 0.1))
    i440, i680 = list(hw.WAVELENGTHS_NM).index(440.0), list(hw.WAVELENGTHS_NM).index(680.0)
    assert spec_z[i440] / spec_z[i680] > spec_h[i440] / spec_h[i680]
