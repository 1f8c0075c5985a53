r"""The Hošek–Wilkie (2012) analytic sky model: sky-dome radiance for a clear sky.

L. Hošek and A. Wilkie, "An Analytic Model for Full Spectral Sky-Dome Radiance", ACM TOG 31(4), 2012
(https://cgg.mff.cuni.cz/projects/SkylightModelling/). The coefficient tables are the published ones
(BSD-3, see `scatter_jax/_data/LICENSE.hosek_wilkie`), as repackaged by Mitsuba 3's `sunsky` emitter, stored in
`scatter_jax/_data/hosek_wilkie_2012.npz` (the sky only: no solar disk).

## The model

For a view direction at zenith angle θ and angle γ to the sun, in each channel,

$$F(\theta,\gamma) = \bigl(1 + A\,e^{B/(\cos\theta + 0.01)}\bigr)
  \bigl(C + D\,e^{E\gamma} + F\cos^2\gamma + G\,\chi(H,\gamma) + I\sqrt{\cos\theta}\bigr),\qquad
  \chi(H,\gamma) = \frac{1 + \cos^2\gamma}{(1 + H^2 - 2H\cos\gamma)^{3/2}},$$

and the radiance is $L = F(\theta,\gamma)\,L_M$, with $L_M$ the table's mean radiance. The nine
parameters A…I and $L_M$ depend on the sun elevation η, the turbidity T and the ground albedo a:

- elevation: a quintic Bézier (Bernstein) curve over 6 control points,
  weights $\binom5k t^k (1-t)^{5-k}$ with $t = (\eta/(\pi/2))^{1/3}$;
- turbidity: linear between the integer levels 1…10 (segment [k, k+1] for T in [k, k+1); T = 10 uses
  the last segment with weight 1 on level 10, as the reference code does);
- albedo: linear between the tables for a = 0 and a = 1.

This is `arhosekskymodel_GetRadianceInternal` × `radiances[channel]` of the reference code
(ArHosekSkyModel.c), and what Mitsuba 3's `sunsky` evaluates for the sky.

## Units and Mitsuba

`radiance` returns F·L_M from the RGB tables in the model's raw units, no extra scale. Mitsuba 3's
`sunsky` emitter in RGB mode uses the same RGB tables and returns ``sky_scale · F · L_M ·
MI_CIE_Y_NORMALIZATION`` with ``MI_CIE_Y_NORMALIZATION = 1 / 106.7502593994140625``
(`MITSUBA_RGB_SCALE` here): multiply our RGB by it to get Mitsuba's values.
`spectral_radiance` returns F·L_M over the tables' 11 wavelengths (`WAVELENGTHS_NM`, 320…720 nm).

## Conventions

`directions` are unit vectors (..., 3) in a z-up frame; `sun_direction` is a unit (3,) vector (it is
normalised here). Directions at or below the horizon (z ≤ 0) give 0, with finite gradients.
`turbidity` and `albedo` are scalars (use `jax.vmap` for batches); the result is differentiable in both
(piecewise linear in turbidity: at an integer level the gradient is that of the segment above it, at T = 10
that of [9, 10]) and in the directions and the sun direction (except at sun elevation 0, where
t ∝ η^(1/3) has an infinite derivative). Out-of-range parameters (T outside [1, 10], a outside [0, 1], sun elevation
outside [0°, 90°]) raise `ValueError` when concrete, and an `equinox.error_if` runtime error when traced.
The computation runs in the floating dtype of the inputs (float32 unless given float64).
"""

from __future__ import annotations

import functools
import math
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

__all__ = [
    "WAVELENGTHS_NM",
    "TURBIDITY_RANGE",
    "ALBEDO_RANGE",
    "MITSUBA_RGB_SCALE",
    "DATA_PATH",
    "radiance",
    "spectral_radiance",
    "sky_coefficients",
]

DATA_PATH: Path = Path(str(resources.files("scatter_jax") / "_data" / "hosek_wilkie_2012.npz"))
"""The coefficient tables (see the shared README for their layout)."""

WAVELENGTHS_NM: np.ndarray = np.linspace(320.0, 720.0, 11)
"""The 11 wavelengths (nm) of the spectral tables: 320, 360, …, 720."""
WAVELENGTHS_NM.setflags(write=False)

TURBIDITY_RANGE = (1.0, 10.0)
ALBEDO_RANGE = (0.0, 1.0)

MITSUBA_RGB_SCALE = 1.0 / 106.7502593994140625
"""Mitsuba 3's ``MI_CIE_Y_NORMALIZATION``: its `sunsky` RGB sky radiance is ``sky_scale · this · F · L_M``."""

_N_TURBIDITY = 10
_BEZIER_BINOMIALS = (1.0, 5.0, 10.0, 10.0, 5.0, 1.0)


@functools.lru_cache(maxsize=1)
def _numpy_tables() -> dict[str, np.ndarray]:
    with np.load(DATA_PATH) as f:
        tables = {name: np.asarray(f[name], dtype=np.float64) for name in f.files}
    expected = {
        "sky_params_rgb": (10, 2, 6, 3, 9),
        "sky_rad_rgb": (10, 2, 6, 3),
        "sky_params_spectral": (10, 2, 6, 11, 9),
        "sky_rad_spectral": (10, 2, 6, 11),
    }
    for name, shape in expected.items():
        if name not in tables or tables[name].shape != shape:
            raise ValueError(f"hosek_wilkie: {DATA_PATH}: table {name!r} missing or not of shape {shape}")
    return tables


@functools.lru_cache(maxsize=None)
def _tables(kind: str, dtype_name: str) -> tuple[Array, Array]:
    """(params (10, 2, 6, C, 9), mean radiance (10, 2, 6, C)) as jnp arrays of `dtype_name`."""
    tables = _numpy_tables()
    dtype = jnp.dtype(dtype_name)
    with jax.ensure_compile_time_eval():
        params = jnp.asarray(tables[f"sky_params_{kind}"], dtype=dtype)
        rad = jnp.asarray(tables[f"sky_rad_{kind}"], dtype=dtype)
    return params, rad


# ---------------------------------------------------------------------------------------------------
# Parameter checks
# ---------------------------------------------------------------------------------------------------


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _check_scalar(name: str, value) -> None:
    if np.ndim(value) != 0:
        raise ValueError(f"hosek_wilkie: {name} must be a scalar, got shape {np.shape(value)} (use jax.vmap)")


def _check_range(name: str, value, lo: float, hi: float):
    """`value` as is, having raised ValueError (concrete) or attached an error_if (traced) if outside [lo, hi]."""
    if _is_traced(value):
        outside = ~((value >= lo) & (value <= hi))  # NaN is outside
        return eqx.error_if(value, outside, f"hosek_wilkie: {name} is outside [{lo:g}, {hi:g}]")
    v = float(np.asarray(value))
    if not lo <= v <= hi:
        raise ValueError(f"hosek_wilkie: {name} {v:g} is outside [{lo:g}, {hi:g}]")
    return value


def _check_sun(sun_direction):
    """The normalised sun direction, its elevation (rad) checked to be in [0°, 90°]."""
    if jnp.shape(sun_direction) != (3,):
        raise ValueError(f"hosek_wilkie: sun_direction must have shape (3,), got {jnp.shape(sun_direction)}")
    if _is_traced(sun_direction):
        sun = sun_direction / jnp.linalg.norm(sun_direction)
        outside = ~(sun[2] >= 0.0)  # NaN (e.g. a zero vector) is outside too
        sun = eqx.error_if(sun, outside, "hosek_wilkie: sun elevation is outside [0°, 90°]")
        return sun
    s = np.asarray(sun_direction, dtype=np.float64)
    norm = float(np.linalg.norm(s))
    if not (np.all(np.isfinite(s)) and norm > 0.0):
        raise ValueError(f"hosek_wilkie: sun_direction {s.tolist()} is not a finite non-zero vector")
    if s[2] < 0.0:
        elevation = math.degrees(math.asin(max(-1.0, min(1.0, s[2] / norm))))
        raise ValueError(f"hosek_wilkie: sun elevation {elevation:.6g}° is outside [0°, 90°]")
    sun_direction = jnp.asarray(sun_direction)
    return sun_direction / jnp.linalg.norm(sun_direction)


def _dtype_of(*values) -> jnp.dtype:
    # Lists and tuples become NumPy arrays first (float64, like jnp.asarray of them under x64).
    values = [np.asarray(v) if isinstance(v, (list, tuple)) else v for v in values]
    dtype = jnp.result_type(*values)
    return jnp.dtype(jnp.promote_types(dtype, jnp.float32))


# ---------------------------------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------------------------------


def _interpolate(table: Array, sun_elevation, turbidity, albedo) -> Array:
    """Interpolate `table` (10, 2, 6, ...) in turbidity (linear), albedo (linear), elevation (Bézier)."""
    # Turbidity: segment [lo + 1, lo + 2] (levels are 1-based), lo in 0..8; T = 10 is frac = 1 on lo = 8.
    x = turbidity - 1.0
    lo = jax.lax.stop_gradient(jnp.clip(jnp.floor(x), 0, _N_TURBIDITY - 2))
    frac = x - lo
    lo_i = lo.astype(jnp.int32)
    t_lo = jax.lax.dynamic_index_in_dim(table, lo_i, axis=0, keepdims=False)
    t_hi = jax.lax.dynamic_index_in_dim(table, lo_i + 1, axis=0, keepdims=False)
    by_turbidity = (1.0 - frac) * t_lo + frac * t_hi  # (2, 6, ...)
    by_albedo = (1.0 - albedo) * by_turbidity[0] + albedo * by_turbidity[1]  # (6, ...)
    # Elevation: t = (η / (π/2))^(1/3), quintic Bernstein weights.
    t = jnp.cbrt(jnp.clip(sun_elevation / (0.5 * math.pi), 0.0, 1.0))
    weights = jnp.stack([c * t**k * (1.0 - t) ** (5 - k) for k, c in enumerate(_BEZIER_BINOMIALS)])
    return jnp.tensordot(weights.astype(by_albedo.dtype), by_albedo, axes=(0, 0))


def _safe_norm(v: Array) -> Array:
    n2 = jnp.sum(v * v, axis=-1)
    positive = n2 > 0.0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, n2, 1.0)), 0.0)


def _unit_angle(a: Array, b: Array) -> Array:
    """The angle between unit vectors, atan2(|a × b|, a · b): accurate near 0 and π, finite gradients."""
    return jnp.arctan2(_safe_norm(jnp.cross(a, b)), jnp.sum(a * b, axis=-1))


def _prepare(directions, sun_direction, turbidity, albedo):
    """Checked inputs in a common float dtype: (directions, sun, sun elevation, turbidity, albedo).

    `directions` may be None (coefficients only).
    """
    _check_scalar("turbidity", turbidity)
    _check_scalar("albedo", albedo)
    others = () if directions is None else (directions,)
    dtype = _dtype_of(*others, sun_direction, turbidity, albedo)
    if directions is not None:
        directions = jnp.asarray(directions, dtype=dtype)
        if directions.shape[-1:] != (3,):
            raise ValueError(f"hosek_wilkie: directions must have shape (..., 3), got {directions.shape}")
    turbidity = _check_range("turbidity", turbidity, *TURBIDITY_RANGE)
    albedo = _check_range("albedo", albedo, *ALBEDO_RANGE)
    sun = _check_sun(sun_direction)
    sun = jnp.asarray(sun, dtype=dtype)
    turbidity = jnp.asarray(turbidity, dtype=dtype)
    albedo = jnp.asarray(albedo, dtype=dtype)
    sun_elevation = jnp.arctan2(sun[2], _safe_norm(sun[:2]))
    return dtype, directions, sun, sun_elevation, turbidity, albedo


def _coefficients(kind: str, dtype, sun_elevation, turbidity, albedo) -> tuple[Array, Array]:
    params_table, rad_table = _tables(kind, dtype.name)
    params = _interpolate(params_table, sun_elevation, turbidity, albedo)  # (C, 9)
    mean_radiance = _interpolate(rad_table, sun_elevation, turbidity, albedo)  # (C,)
    return params, mean_radiance


def _evaluate(params: Array, mean_radiance: Array, directions: Array, sun: Array) -> Array:
    """F(θ, γ)·L_M, (..., C); 0 where z ≤ 0 (double-where: finite gradients there)."""
    cos_theta = directions[..., 2]
    above = cos_theta > 0.0
    cos_theta = jnp.where(above, cos_theta, 1.0)[..., None]
    gamma = _unit_angle(directions, sun)[..., None]
    cos_gamma = jnp.cos(gamma)
    cos_gamma2 = cos_gamma * cos_gamma
    A, B, C, D, E, F, G, I, H = (params[:, k] for k in range(9))  # H is stored last
    chi = (1.0 + cos_gamma2) / (1.0 + H * H - 2.0 * H * cos_gamma) ** 1.5
    f = (1.0 + A * jnp.exp(B / (cos_theta + 0.01))) * (
        C + D * jnp.exp(E * gamma) + F * cos_gamma2 + G * chi + I * jnp.sqrt(cos_theta)
    )
    return jnp.where(above[..., None], f * mean_radiance, 0.0)


def radiance_from_coefficients(params: Array, mean_radiance: Array, directions: Array, sun: Array) -> Array:
    """F(θ, γ)·L_M (..., C) from coefficients of `sky_coefficients`: evaluate many directions cheaply once
    the per-sky interpolation is done (the renderer does it once per frame)."""
    return _evaluate(params, mean_radiance, directions, sun)


@functools.partial(jax.jit, static_argnums=0)
def _core(kind, directions, sun, sun_elevation, turbidity, albedo):
    params, mean_radiance = _coefficients(kind, directions.dtype, sun_elevation, turbidity, albedo)
    return _evaluate(params, mean_radiance, directions, sun)


def _radiance(kind, directions, sun_direction, turbidity, albedo):
    _, directions, sun, sun_elevation, turbidity, albedo = _prepare(directions, sun_direction, turbidity, albedo)
    return _core(kind, directions, sun, sun_elevation, turbidity, albedo)


def radiance(
    directions: Float[ArrayLike, "... 3"],
    sun_direction: Float[ArrayLike, "3"],
    turbidity: Float[ArrayLike, ""],
    albedo: Float[ArrayLike, ""],
) -> Float[Array, "... 3"]:
    """Sky radiance, RGB (R, G, B on the last axis), F(θ, γ)·L_M from the RGB tables (raw model units).

    `directions` (..., 3) unit view directions (z up); `sun_direction` (3,) the direction to the sun;
    `turbidity` in [1, 10]; `albedo` (ground) in [0, 1]. Zero at and below the horizon. Multiply by
    `MITSUBA_RGB_SCALE` for the values of Mitsuba 3's `sunsky` emitter (sky_scale = 1).
    """
    return _radiance("rgb", directions, sun_direction, turbidity, albedo)


def spectral_radiance(
    directions: Float[ArrayLike, "... 3"],
    sun_direction: Float[ArrayLike, "3"],
    turbidity: Float[ArrayLike, ""],
    albedo: Float[ArrayLike, ""],
) -> Float[Array, "... 11"]:
    """Spectral sky radiance F(θ, γ)·L_M at the 11 `WAVELENGTHS_NM` (320…720 nm), as `radiance`."""
    return _radiance("spectral", directions, sun_direction, turbidity, albedo)


def sky_coefficients(
    sun_direction: Float[ArrayLike, "3"],
    turbidity: Float[ArrayLike, ""],
    albedo: Float[ArrayLike, ""],
    *,
    spectral: bool = False,
) -> tuple[Float[Array, "C 9"], Float[Array, " C"]]:
    """The interpolated model parameters (C, 9), ordered A B C D E F G I H, and mean radiances L_M (C,).

    C = 3 (RGB) or 11 (`spectral=True`). Same checks and dtype rules as `radiance`.
    """
    dtype, _, _, sun_elevation, turbidity, albedo = _prepare(None, sun_direction, turbidity, albedo)
    return _coefficients("spectral" if spectral else "rgb", dtype, sun_elevation, turbidity, albedo)
