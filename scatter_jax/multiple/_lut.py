r"""Multiple scattering, the "lut" method: Hillaire 2020's isotropic multiple-scattering table.

Hillaire ("A Scalable and Production Ready Sky and Atmosphere Rendering Technique", EGSR 2020, sec. 5.5)
approximates all orders ≥ 2 at a point $\mathbf x$ lit by a directional light of unit irradiance by

$$\Psi_{ms} = \frac{L_{2^{nd}order}}{1 - f_{ms}}, \qquad
L_{2^{nd}order} = \frac{1}{4\pi}\int_{4\pi} L'(\mathbf x, \boldsymbol\omega)\,d\omega, \qquad
f_{ms} = \frac{1}{4\pi}\int_{4\pi} L_f(\mathbf x, \boldsymbol\omega)\,d\omega$$

(his Eq. 5–9) with, along the ray from $\mathbf x$ in direction $\boldsymbol\omega$ to its end $\mathbf p$,
$L' = \int T(\mathbf x, \mathbf y)\,\sigma_s(\mathbf y)\,p_u\,E\,T_{sun}(\mathbf y)\,dt + T(\mathbf x, \mathbf p)
\frac{a}{\pi}E\,(\mathbf n\cdot\mathbf l)^+ T_{sun}(\mathbf p)$ (the light scattered once, with the isotropic
phase $p_u = 1/4\pi$, plus the lit ground of albedo a where the ray hits it) and
$L_f = \int T\,\sigma_s\,dt + T(\mathbf x, \mathbf p)\,a$ (the fraction of an isotropic, unit radiance that
one more scattering returns; the ground term is ours, see below).
The geometric series $1/(1 - f_{ms})$ sums the orders beyond the second, assuming each returns the same
fraction as the second. The view march's source gains $\sigma_s(\mathbf x)\,E\,\Psi_{ms}$ (isotropic: its
phase is not applied at $\mathbf x$), Hillaire's Eq. 10–11.

Four changes to Hillaire's recipe, measured against the path tracer and DISORT (docs/multiple_scattering.md,
docs/multiple_validation.md), none adding a dimension to the table:

- the light's first scattering toward $\mathbf x$ uses the media's own phase functions,
  $\sum_c\beta_c\rho_c\,p_c(\boldsymbol\omega\cdot\mathbf l)$, instead of $p_u$ (a low sun's sky is lit mostly
  along the horizon, where the Rayleigh phase is 12% above isotropic: this brings a 5° sun's sky from
  4.6–5.8% to 3.3–3.6% relative RMSE; `FIRST_SCATTERING = "isotropic"` restores Hillaire's choice);
- the table keeps the first moment $\mathbf J = \frac{1}{4\pi}\int\boldsymbol\omega\,L'\,d\omega$ of the
  second order's radiance, scaled by the same series, so that the radiance arriving at $\mathbf x$ is
  $L \approx \Psi_{ms} + 3\mathbf J\cdot\boldsymbol\omega$ and each component scatters it toward the camera with
  its phase to first order, $\beta_c\rho_c\,(\Psi_{ms} + 3 g_{1,c}\,\mathbf d\cdot\mathbf J)^+$ with $g_{1,c}$ the
  phase's mean cosine (0 for isotropic and Rayleigh phases, whose source is Hillaire's). A forward-scattering
  fog seen from the sun's side is otherwise twice too bright;
- and its second moment $Q_{ij} = \frac{1}{4\pi}\int(\omega_i\omega_j - \delta_{ij}/3)L'\,d\omega$ (three numbers
  per entry: in the sun's vertical plane $Q_{hh}$, $Q_{aa}$, $Q_{hz}$), so that
  $L \approx \Psi + 3\mathbf J\cdot\boldsymbol\omega + \frac{15}{2}\boldsymbol\omega\cdot Q\boldsymbol\omega$ and each
  component adds $\frac{15}{2}\chi_{2,c}\,\mathbf d\cdot Q\mathbf d$ ($\chi_2$ the phase's second Legendre moment,
  `Phase.second_moment`): the sky's light arrives mostly along the horizon, where a forward Mie lobe seen
  along the horizon picks it up. Against DISORT, a plane-parallel sky looking away from a 38° sun (campaign
  sky00) went from 6.1% to 2.3% (the multiple part at the horizon from 25% to 8% dark), the sky over a
  ground of albedo 0.3 from 2.6% to 1.7%;
- $L_f$ counts the ground: a unit isotropic radiance gives it the irradiance π, which it returns as radiance
  a, so a direction that ends on the ground adds $T(\mathbf x, \mathbf p)\,a$ and the series sums the
  ground's inter-reflection with the air (Hillaire's $f_{ms}$ has the air alone: a plane-parallel sky over a
  ground of albedo 0.3 was 10.0% from DISORT, its blue 12% dark; with it 6.9%, 6% dark;
  `GROUND_IN_SERIES = False` restores his).

The ground under the layered media is lit by the table's sky as well as by the lights: its irradiance from
the radiance $\Psi + 3\mathbf J\cdot\boldsymbol\omega + \frac{15}{2}\boldsymbol\omega\cdot Q\boldsymbol\omega$ over
the upper hemisphere is $\pi\Psi + 2\pi\,\mathbf n\cdot\mathbf J + \frac{15\pi}{8}\mathbf n\cdot Q\mathbf n$ (`SkyAverage.irradiance`, `AltitudeSource.ground_irradiance`;
the view march adds $a/\pi$ of it where a ray ends on the ground). Without it the ground seen below the
horizon was 13–35% dark against DISORT, the bluer the darker (`GROUND_SKYLIGHT = False` leaves it out).

The sphere integrals use `render.multiple.directions` directions of a Fibonacci sphere (equal-area, each
weighted 1/N; Hillaire uses 64, as an 8×8 grid). Each direction is marched like a view ray
(`march.segment_boundaries`: every medium's interval split into `MARCH_STEPS` segments, the source constant
and integrated exactly in each) from $\mathbf x$ to the ground or the media's end.

Two tables, both built per frame from the scene's traced numbers (differentiable in β, ρ, g; no recompile,
their sizes are static):

- `AltitudeLUT`, for the horizontally homogeneous media (the earth atmosphere, spherical or plane-parallel,
  and height fog, alone or together): Ψ_ms over (altitude, cos sun zenith), a 32×32 table as Hillaire's per
  layered medium over its own altitudes, at unit irradiance, so one table serves every directional light.
  Its march uses all these media's σ_s, σ_t: the table of an atmosphere with a height fog holds the sky's light on the fog (the skylight, `skylight.py`)
  and the fog's light on the air.
- `VoxelLUT`, for bounded fog (`BoxFog`, `GridFog`) with `render.multiple.method: "lut"`: Ψ_ms at the
  `grid`³ voxel centres, marched to the box's boundary, lit by every light of the scene (directional, point
  and spot, through all media), read trilinearly. Under an atmosphere or a height fog the sky's mean radiance
  at the voxel (from the `AltitudeLUT`) enters each direction's $L'$ at the box boundary, attenuated by the
  box, so the fog is lit by the sky too and that light is scattered on by the same series.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from scatter_jax.integrate._march import (
    MAX_RAY_LENGTH_M,
    light_transmittance,
    segment_boundaries,
    segment_mean_transmittance,
)
from scatter_jax.media._media import EarthAtmosphere
from scatter_jax.multiple._source import MultipleSource, medium_orders, table_grid

LUT_ALTITUDES = 32  # altitude rows of each layered medium's table (Hillaire: 32)
LUT_COS_ZENITHS = 32  # cos sun zenith nodes over [−1, 1] (Hillaire: 32)
MARCH_STEPS = 20  # segments per medium along each direction of the sphere integral (Hillaire: 20)
VOXEL_MARCH_STEPS = 16  # segments along each direction from a voxel to the box's boundary
# Entries (table cells) computed at once: each holds `directions` rays of a few tens of samples.
LUT_BATCH = 64
# A height fog without ground extends downward for ever; below its base it is homogeneous and its radiance
# settles within a few mean free paths, so its table starts this many scale heights below the base.
FOG_DEPTH_SCALE_HEIGHTS = 10.0
_INV_4PI = 1.0 / (4.0 * math.pi)
# The phase of the light's first scattering toward x (static; read when a render is traced):
# "media": the media's own phases (the default: they cost no more, the table still depends on (h, μ_s) only,
# and they bring a low sun's sky from 6% to 4% of the path tracer); "isotropic": Hillaire's p_u everywhere;
# "smooth": p_u for HG and Cornette–Shanks phases only, whose peaks 64 directions do not resolve (better for
# the shaded side of a height fog, far worse for forward fog seen from the sun's side). Measurements of all
# three: docs/multiple_scattering.md.
FIRST_SCATTERING = "media"
# Whether J is scaled by the series 1/(1 − f_ms) as Ψ is (the orders beyond the second as anisotropic as
# it) or left at the second order's (those orders isotropic). Against the path tracer, for HG g = 0.8 fog
# seen from the sun's side, the first is 27% too dark, the second 54% too bright; skies barely notice.
MOMENT_SERIES = True
# Whether f_ms counts the ground's return a·T of an isotropic unit radiance (the module's docstring; Hillaire's
# has the air alone).
GROUND_IN_SERIES = True
# Whether the ground is lit by the sky's radiance of orders ≥ 1 (`AltitudeSource.ground_irradiance`) as well
# as by the lights.
GROUND_SKYLIGHT = True


def fibonacci_sphere(n: int) -> np.ndarray:
    """n unit directions (n, 3) of a Fibonacci sphere: equal areas, so each stands for 4π/n sr."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def _coefficients(media, densities):
    """σ_s (c,) and σ_t (c,) of `media` from their density tuples (any leading shape broadcast)."""
    sigma_s = 0.0
    sigma_t = 0.0
    for medium, rho in zip(media, densities):
        for (beta, absorption, phase), density in zip(medium.components(), rho):
            density = jnp.asarray(density)[..., None]
            sigma_t = sigma_t + (beta + absorption) * density
            if phase is not None:
                sigma_s = sigma_s + beta * density
    return sigma_s, sigma_t


def _isotropic_first(phase) -> bool:
    """Whether the first scattering toward x takes the isotropic phase instead of `phase` (static)."""
    if FIRST_SCATTERING == "isotropic":
        return True
    if FIRST_SCATTERING == "smooth":
        return phase.peaked
    return False


def _march_direction(media, shadowing, lights, position, direction, steps, t_limit, background):
    r"""One direction of the sphere integral: $(L'$ (c,), $L_f$ (c,)$)$.

    `media` are marched (their σ_s scatters, their σ_t attenuates the ray); `shadowing` are the media between
    a sample and each light. `lights` light the samples; `t_limit` ends the ray
    (the ground is found here); `background(transmittance) -> (c,)` adds what lies beyond (in this
    direction: it is called inside the direction's vmap).
    """
    t_ground = jnp.asarray(jnp.inf, position.dtype)
    for medium in media:
        t_ground = jnp.minimum(t_ground, medium.ground_distance(position, direction))
    t_end = jnp.minimum(t_ground, t_limit)
    zero = jnp.zeros((), position.dtype)
    positional = tuple(light for light in lights if light.positional)
    boundaries = segment_boundaries(media, positional, position, direction, zero, t_end, steps)
    t_a, t_b = boundaries[:-1], boundaries[1:]
    length = t_b - t_a
    points = position + (0.5 * (t_a + t_b))[:, None] * direction
    densities = jax.vmap(lambda p: tuple(m.densities(p) for m in media))(points)
    sigma_s, sigma_t = _coefficients(media, densities)
    optical_depth = sigma_t * length[:, None]
    cumulative = jnp.cumsum(optical_depth, axis=0)
    transmittance_before = jnp.exp(-(cumulative - optical_depth))
    weight = transmittance_before * length[:, None] * segment_mean_transmittance(optical_depth)  # ∫ T ds over each segment

    radiance = 0.0
    for light in lights:
        def scattered(p, rho, light=light):
            """E T_light Σ_c β_c ρ_c p_c(ω·l) at one sample: the light scattered once toward x."""
            to_light, irradiance, distance = light.arriving(p)
            t_light = light_transmittance(shadowing, p, to_light, distance if light.positional else None)
            phased = 0.0
            for medium, medium_rho in zip(media, rho):
                for (beta, _, phase), density in zip(medium.components(), medium_rho):
                    if phase is not None:
                        p_c = _INV_4PI if _isotropic_first(phase) else phase.between(direction, to_light)
                        phased = phased + beta * density * p_c
            return irradiance * t_light * phased
        radiance = radiance + jnp.sum(weight * jax.vmap(scattered)(points, densities), axis=0)
    fraction = jnp.sum(weight * sigma_s, axis=0)
    transmittance_end = jnp.exp(-cumulative[-1])

    hits_ground = jnp.isfinite(t_ground) & (t_ground <= t_limit)
    point = position + jnp.where(hits_ground, t_ground, 0.0) * direction
    for medium in media:
        if medium.has_ground:
            normal = medium.ground_normal(point)
            irradiance = 0.0
            for light in lights:
                to_light, arriving_irradiance, distance = light.arriving(point)
                cosine = jnp.maximum(jnp.dot(normal, to_light), 0.0)
                t_light = light_transmittance(shadowing, point, to_light, distance if light.positional else None)
                irradiance = irradiance + arriving_irradiance * cosine * t_light
            radiance = radiance + jnp.where(hits_ground, transmittance_end * medium.ground_albedo / math.pi
                                            * irradiance, 0.0)
            if GROUND_IN_SERIES:
                # A unit isotropic radiance over the sky gives the ground an irradiance π, which it sends back
                # up as radiance a: the ground returns the fraction a of it along this direction, as the
                # medium returns ∫T σ_s (its inter-reflection with the air, summed by the same series).
                fraction = fraction + jnp.where(hits_ground, transmittance_end * medium.ground_albedo, 0.0)
    if background is not None:
        radiance = radiance + background(transmittance_end)
    return radiance, fraction


def _sphere_integral(media, shadowing, lights, position, directions, steps, t_limit, background=None,
                     series=True):
    r"""The moments (10, c) at `position`: Ψ_ms (the means of L' and L_f over the directions and the series,
    Eq. 5–9), the first moment $\mathbf J = \frac{1}{4\pi}\int \boldsymbol\omega\,L'\,d\omega$ (x, y, z) and
    the second $Q_{ij} = \frac{1}{4\pi}\int(\omega_i\omega_j - \delta_{ij}/3)\,L'\,d\omega$ (xx, yy, zz, xy, xz, yz).

    `t_limit(direction)` is where each direction's march ends at the latest (m); `background(transmittance,
    direction)` what lies beyond it. `series` False keeps the second order alone (`orders: 2`).
    """
    def one(d):
        beyond = None if background is None else (lambda transmittance: background(transmittance, d))
        return _march_direction(media, shadowing, lights, position, d, steps, t_limit(d), beyond)

    radiance, fraction = jax.vmap(one)(directions)
    second_order = jnp.mean(radiance, axis=0)
    # The mean over 4π of L_f: (1/4π)∫ L_f dω (Hillaire's code: Σ L_f · (4π/N) · p_u).
    f_ms = jnp.mean(fraction, axis=0)
    # f_ms < 1 for any medium that absorbs or lets light escape; the clamp only guards a degenerate albedo-1
    # medium without boundaries (an infinite series).
    series = 1.0 / (1.0 - jnp.minimum(f_ms, 0.999)) if series else 1.0
    psi = second_order * series
    first_moment = jnp.mean(directions[:, :, None] * radiance[:, None, :], axis=0)
    # The second moment Q_ij = (1/4π)∫(ω_iω_j − δ_ij/3) L' dω: xx, yy, zz, xy, xz, yz.
    pairs = np.array([[0, 0], [1, 1], [2, 2], [0, 1], [0, 2], [1, 2]])
    outer = directions[:, pairs[:, 0]] * directions[:, pairs[:, 1]] - jnp.asarray(
        np.where(pairs[:, 0] == pairs[:, 1], 1.0 / 3.0, 0.0), directions.dtype)
    second_moment = jnp.mean(outer[:, :, None] * radiance[:, None, :], axis=0)
    if MOMENT_SERIES:
        first_moment = first_moment * series
        second_moment = second_moment * series
    return jnp.concatenate([psi[None], first_moment, second_moment], axis=0)


class _UnitSun(eqx.Module):
    """A directional light of unit irradiance (the table entries' light)."""

    to_light: Float[Array, "3"]
    irradiance: Float[Array, " c"]
    positional = False

    def arriving(self, position):
        return self.to_light, self.irradiance, jnp.asarray(jnp.inf, position.dtype)


# ------------------------------------------------------------------------------------------ altitude table

def _bilinear_rows(table, x, cos_zenith):
    """Bilinear lookup in `table` (n_x, n_mu, …) at row coordinate x ∈ [0, 1] and μ ∈ [−1, 1] (clamped)."""
    n_x = table.shape[0]
    u = jnp.clip(x, 0.0, 1.0) * (n_x - 1)
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n_x - 2)
    fi = u - i
    return _lerp_rows_and_cos_zenith(table, i, fi, cos_zenith)


def _lerp_rows_and_cos_zenith(table, i, fi, cos_zenith):
    """Bilinear in `table` between rows i, i + 1 (weight fi of the second) and over μ ∈ [−1, 1] (clamped)."""
    n_mu = table.shape[1]
    v = jnp.clip(0.5 * (cos_zenith + 1.0), 0.0, 1.0) * (n_mu - 1)
    j = jnp.clip(jnp.floor(v).astype(jnp.int32), 0, n_mu - 2)
    fj = v - j
    low = table[i, j] * (1.0 - fj) + table[i, j + 1] * fj
    high = table[i + 1, j] * (1.0 - fj) + table[i + 1, j + 1] * fj
    return low * (1.0 - fi) + high * fi


class AltitudeLUT(eqx.Module):
    r"""Ψ_ms, the first moment J and the second Q per unit irradiance (sr⁻¹, per channel) over (altitude, cos sun zenith μ_s).

    One table per layered medium, over that medium's altitude range, all computed with every layered medium
    (so each holds the same field): `tables[k][i, j]` holds (Ψ_ms, J_h, J_z, Q_hh, Q_aa, Q_hz) (6, c), the
    components along the horizontal toward the light's azimuth (h), across it (a) and along the local zenith
    (z); the others vanish by symmetry, and Q_zz = −Q_hh − Q_aa. Rows: an atmosphere's altitudes crowd quadratically toward the ground,
    $h = h_{top}x^2$ (its densities fall off with scale heights of 8 and 1.2 km over 100 km); a fog's are
    uniform from its lower end to its top. Columns: μ_s uniform over [−1, 1] (Hillaire's parametrisation).
    `lookup` is bilinear, clamps to a table's ends, and reads the first fog table whose range holds the
    altitude, else the last table (an atmosphere's, where there is one). The rows' maps are inverted in
    closed form, so a lookup needs no search.
    """

    lows_m: tuple
    tops_m: tuple
    tables: tuple
    quadratic: tuple = eqx.field(static=True)  # per table: rows h = low + (top − low)x² (else linear in x)
    stacked: Array | None = None  # the tables concatenated along their rows (what `lookup` reads)

    def nodes(self, k):
        """The altitudes (m) of table k's rows."""
        x = jnp.linspace(0.0, 1.0, self.tables[k].shape[0], dtype=self.tables[k].dtype)
        return self.lows_m[k] + (self.tops_m[k] - self.lows_m[k]) * (x * x if self.quadratic[k] else x)

    def _row_coordinate(self, k, altitude_m):
        span = jnp.maximum(self.tops_m[k] - self.lows_m[k], 1e-9)
        fraction = jnp.clip((altitude_m - self.lows_m[k]) / span, 0.0, 1.0)
        if self.quadratic[k]:
            # sqrt with a finite gradient at 0 (the ground).
            return jnp.sqrt(jnp.maximum(fraction, 1e-12))
        return fraction

    def lookup(self, altitude_m, cos_zenith):
        # One bilinear read of the tables stacked along their rows: choose the table first, then its row.
        sizes = [table.shape[0] for table in self.tables]
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        last = len(sizes) - 1
        row = offsets[last] + self._row_coordinate(last, altitude_m) * (sizes[last] - 1)
        first_row, last_row = jnp.asarray(offsets[last]), jnp.asarray(offsets[last] + sizes[last] - 2)
        for k in range(last - 1, -1, -1):
            inside = altitude_m <= self.tops_m[k]
            row = jnp.where(inside, offsets[k] + self._row_coordinate(k, altitude_m) * (sizes[k] - 1), row)
            first_row = jnp.where(inside, offsets[k], first_row)
            last_row = jnp.where(inside, offsets[k] + sizes[k] - 2, last_row)
        stacked = self.stacked if self.stacked is not None else jnp.concatenate(self.tables)
        i = jnp.clip(jnp.floor(row).astype(jnp.int32), first_row, last_row)
        fi = row - i
        return _lerp_rows_and_cos_zenith(stacked, i, fi, cos_zenith)


def _layered_frame(media):
    """The medium whose altitude and local zenith the altitude table uses: the one with a ground (the
    atmosphere) if there is one."""
    for medium in media:
        if medium.has_ground:
            return medium
    return None


def _altitude_ranges(media):
    """(low, top, quadratic) per table: the fogs' first, the atmosphere's last (see `AltitudeLUT`)."""
    atmosphere = _layered_frame(media)
    ranges = []
    for medium in media:
        if medium.is_layered and not medium.has_ground:  # a height fog
            low = medium.base_m - FOG_DEPTH_SCALE_HEIGHTS * medium.scale_height_m
            if atmosphere is not None:  # the ground at altitude 0 ends the fog
                low = jnp.maximum(low, 0.0)
            ranges.append((low, jnp.maximum(medium.top_m, low), False))
    if atmosphere is not None:
        ranges.append((jnp.zeros_like(atmosphere.top_altitude_m), atmosphere.top_altitude_m, True))
    return ranges


def altitude_entry(media, altitude_m, cos_zenith, sphere, series=True):
    """One table entry (6, c): (Ψ_ms, J_h, J_z, Q_hh, Q_aa, Q_hz) at (0, 0, h) lit by a unit sun of cos zenith μ_s in the x–z
    plane, from the directions `sphere` (n, 3). At (0, 0, h) the planet's local zenith is +z in both shapes,
    and a height fog is flat in z."""
    h, mu = altitude_m, cos_zenith
    dtype = sphere.dtype
    channels = media[0].components()[0][0].shape[0]
    position = jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h])
    sun = _UnitSun(to_light=jnp.stack([jnp.sqrt(jnp.maximum(1.0 - mu * mu, 0.0)), jnp.zeros_like(mu), mu]),
                   irradiance=jnp.ones((channels,), dtype))
    moments = _sphere_integral(media, media, (sun,), position, sphere, MARCH_STEPS,
                               lambda direction: jnp.asarray(MAX_RAY_LENGTH_M, dtype), series=series)
    # Ψ, J_x (toward the sun's azimuth), J_z, Q_xx, Q_yy, Q_xz (J_y, Q_xy, Q_yz vanish by symmetry; Q_zz =
    # −Q_xx − Q_yy).
    return moments[jnp.array([0, 1, 3, 4, 5, 8])]


def build_altitude_lut(media, directions: int, dtype, series: bool = True) -> AltitudeLUT:
    """The altitude tables of the layered `media` (prepared), each entry a sphere integral (see the module)."""
    ranges = _altitude_ranges(media)
    mus = jnp.linspace(-1.0, 1.0, LUT_COS_ZENITHS, dtype=dtype)
    sphere = jnp.asarray(fibonacci_sphere(directions), dtype)
    x = jnp.linspace(0.0, 1.0, LUT_ALTITUDES, dtype=dtype)
    altitudes = jnp.concatenate([low + (top - low) * (x * x if quadratic else x) for low, top, quadratic in ranges])
    hh, mm = jnp.meshgrid(altitudes, mus, indexing="ij")
    table = jax.lax.map(lambda args: altitude_entry(media, args[0], args[1], sphere, series),
                        (hh.reshape(-1), mm.reshape(-1)), batch_size=LUT_BATCH)
    table = table.reshape(len(ranges), LUT_ALTITUDES, LUT_COS_ZENITHS, *table.shape[1:])
    return AltitudeLUT(lows_m=tuple(r[0] for r in ranges), tops_m=tuple(r[1] for r in ranges),
                       tables=tuple(table[k] for k in range(len(ranges))),
                       quadratic=tuple(r[2] for r in ranges),
                       stacked=table.reshape(-1, *table.shape[2:]))


def mean_cosine(phase) -> Array | float:
    """The phase function's mean cosine g₁ = ∫ p cosθ dω (its first Legendre moment; 0 for isotropic and
    Rayleigh, g for Henyey–Greenstein, 3g(4 + g²)/(5(2 + g²)) for Cornette–Shanks: `Phase.mean_cosine`)."""
    return phase.mean_cosine()


def in_scattered(betas, cosines, densities, psi, first_moment, direction, second_moment=None, seconds=None):
    r"""$\sum_c \beta_c\rho_c \max(\Psi + 3 g_{1,c}\,\mathbf d\cdot\mathbf J + \frac{15}{2}\chi_{2,c}\,
    \mathbf d\cdot Q\,\mathbf d, 0)$ (c,): the radiance $L \approx \Psi + 3\mathbf J\cdot\boldsymbol\omega +
    \frac{15}{2}\boldsymbol\omega\cdot Q\boldsymbol\omega$ (its Legendre expansion to degree 1, or 2 with the second
    moment Q (3, 3, c)) scattered toward the camera (view direction d) by each component's phase to the same
    degree (Funk–Hecke). `betas`, `cosines`, `seconds`: per medium, per component (β or None, g₁, χ₂);
    `densities` alike."""
    along = jnp.sum(direction[:, None] * first_moment, axis=0)  # d·J (c,)
    quadratic = 0.0 if second_moment is None else jnp.einsum("i,j,ijc->c", direction, direction, second_moment)
    total = 0.0
    seconds = seconds if seconds is not None else [[0.0] * len(b) for b in betas]
    for medium_betas, medium_cosines, medium_seconds, rho in zip(betas, cosines, seconds, densities):
        for beta, g1, chi2, density in zip(medium_betas, medium_cosines, medium_seconds, rho):
            if beta is not None:
                total = total + beta * density * jnp.maximum(psi + 3.0 * g1 * along + 7.5 * chi2 * quadratic, 0.0)
    return total


class SkyAverage(eqx.Module):
    """The radiance of orders ≥ 1 arriving at a point from the layered media (no direct light), as its mean
    Ψ and first moment J over the sphere: Σ_l E_l (Ψ_ms, J)(h, μ_l) over the directional lights, from the
    altitude table (in the lights' irradiance units per sr)."""

    lut: AltitudeLUT
    frame: EarthAtmosphere | None
    to_lights: tuple
    irradiances: tuple

    def _local(self, position, to_light):
        """(altitude, cos zenith of the light, local up (3,), unit horizontal toward the light (3,))."""
        if self.frame is None:
            h, up = position[2], jnp.array([0.0, 0.0, 1.0], position.dtype)
        else:
            h, up = self.frame.altitude(position), self.frame.ground_normal(position)
        mu = jnp.dot(up, to_light)
        horizontal = to_light - mu * up
        norm = jnp.sqrt(jnp.dot(horizontal, horizontal))
        # A light at the zenith has no azimuth; its J_h is then 0, so any unit vector serves.
        horizontal = jnp.where(norm > 1e-9, horizontal / jnp.maximum(norm, 1e-9), 0.0)
        return h, mu, up, horizontal

    def moments(self, position):
        """(Ψ (c,), J (3, c), Q (3, 3, c)) at a world position."""
        psi, first, second = 0.0, 0.0, 0.0
        for to_light, irradiance in zip(self.to_lights, self.irradiances):
            h, mu, up, horizontal = self._local(position, to_light)
            across = jnp.cross(up, horizontal)
            entry = self.lut.lookup(h, mu)
            psi = psi + irradiance * entry[0]
            first = first + irradiance * (horizontal[:, None] * entry[1] + up[:, None] * entry[2])
            hh = horizontal[:, None] * horizontal[None, :]
            aa = across[:, None] * across[None, :]
            uu = up[:, None] * up[None, :]
            hu = horizontal[:, None] * up[None, :] + up[:, None] * horizontal[None, :]
            second = second + irradiance * (hh[..., None] * entry[3] + aa[..., None] * entry[4]
                                            - uu[..., None] * (entry[3] + entry[4]) + hu[..., None] * entry[5])
        return psi, first, second

    def radiance(self, position, direction):
        """The sky's radiance arriving from unit `direction` to second order: max(Ψ + 3 J·ω + (15/2) ω·Qω, 0)
        (c,)."""
        psi, first, second = self.moments(position)
        quadratic = jnp.einsum("i,j,ijc->c", direction, direction, second)
        return jnp.maximum(psi + 3.0 * jnp.sum(direction[:, None] * first, axis=0) + 7.5 * quadratic, 0.0)

    def irradiance(self, position, normal):
        r"""The sky's irradiance (c,) on a surface of unit `normal`: that radiance over the hemisphere the
        normal faces, $\int_{\boldsymbol\omega\cdot\mathbf n > 0}(\Psi + 3\mathbf J\cdot\boldsymbol\omega +
        \frac{15}{2}\boldsymbol\omega\cdot Q\boldsymbol\omega)(\boldsymbol\omega\cdot\mathbf n)\,d\omega = \pi\Psi +
        2\pi\,\mathbf n\cdot\mathbf J + \frac{15\pi}{8}\mathbf n\cdot Q\mathbf n$ (Q traceless; clamped at 0)."""
        psi, first, second = self.moments(position)
        quadratic = jnp.einsum("i,j,ijc->c", normal, normal, second)
        return jnp.maximum(jnp.pi * psi + 2.0 * jnp.pi * jnp.sum(normal[:, None] * first, axis=0)
                           + 15.0 * jnp.pi / 8.0 * quadratic, 0.0)


class AltitudeSource(MultipleSource):
    """Σ_c β_c ρ_c(x) Σ_l E_l (Ψ_ms + 3 g₁ d·J) for the layered media (`media_indices` in the scene's order)."""

    sky: SkyAverage
    betas: tuple  # per layered medium, per component: β (c,) or None
    cosines: tuple  # alike: the phases' mean cosines g₁
    seconds: tuple  # alike: their second moments χ₂
    media_indices: tuple = eqx.field(static=True)

    def source(self, position, direction, densities):
        psi, first, second = self.sky.moments(position)
        return in_scattered(self.betas, self.cosines, [densities[i] for i in self.media_indices], psi, first,
                            direction, second, self.seconds)

    def ground_irradiance(self, position, normal):
        # The ground under the layered media is lit by their sky as well as by the lights (Bruneton's and
        # Hillaire's ground irradiance; DISORT's lit ground): without it a ground seen below the horizon was
        # 13–35% dark against DISORT, the bluer the darker.
        if not GROUND_SKYLIGHT:
            return 0.0
        return self.sky.irradiance(position, normal)


def component_betas(medium):
    return tuple(None if phase is None else beta for beta, _, phase in medium.components())


def component_cosines(medium):
    return tuple(0.0 if phase is None else mean_cosine(phase) for _, _, phase in medium.components())


def component_seconds(medium):
    return tuple(0.0 if phase is None else phase.second_moment() for _, _, phase in medium.components())


def build_sky_average(scene, media, options) -> tuple[SkyAverage | None, tuple]:
    """The altitude table of the scene's layered media as a `SkyAverage` (None without any, or without a
    directional light), and the indices of those media."""
    indices = tuple(i for i, m in enumerate(media) if m.is_layered)
    directional = [light for light in scene.lights if not light.positional]
    if not indices or not directional:
        return None, indices
    layered = tuple(media[i] for i in indices)
    dtype = scene.camera.position.dtype
    lut = build_altitude_lut(layered, options.directions, dtype, series=options.orders != 2)
    sky = SkyAverage(lut=lut, frame=_layered_frame(layered), to_lights=tuple(l.to_light for l in directional),
                     irradiances=tuple(l.irradiance for l in directional))
    return sky, indices


# --------------------------------------------------------------------------------------------- voxel table

def voxel_centres(box_min, box_max, n: int):
    """Centres (n, n, n, 3) of the n³ voxels of a box."""
    fractions = (jnp.arange(n, dtype=box_min.dtype) + 0.5) / n
    axes = [box_min[a] + (box_max[a] - box_min[a]) * fractions for a in range(3)]
    return jnp.stack(jnp.meshgrid(*axes, indexing="ij"), axis=-1)


def trilinear_centres(table, box_min, box_max, position):
    """Trilinear interpolation of `table` (n, n, n, c) given at voxel centres; clamped to the outer centres."""
    n = jnp.asarray(table.shape[:3])
    u = (position - box_min) / (box_max - box_min) * n - 0.5
    u = jnp.clip(u, 0.0, n - 1.0)
    i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, jnp.maximum(n - 2, 0))
    f = u - i
    value = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                index = [jnp.minimum(i[a] + step, n[a] - 1) for a, step in enumerate((dx, dy, dz))]
                w = 1.0
                for a, step in enumerate((dx, dy, dz)):
                    w = w * (f[a] if step else 1.0 - f[a])
                value = value + w * table[index[0], index[1], index[2]]
    return value


class VoxelLUT(eqx.Module):
    """Values at the voxel centres of a box: (Ψ_ms, J_x, J_y, J_z) (4, c) for the multiple-scattering table
    (radiance, the lights' units per sr), or any (…) per voxel."""

    box_min: Float[Array, "3"]
    box_max: Float[Array, "3"]
    table: Float[Array, "n n n ..."]

    def lookup(self, position):
        return trilinear_centres(self.table, self.box_min, self.box_max, position)


class VoxelSource(MultipleSource):
    """β ρ(x) (Ψ_ms + 3 g₁ d·J)(x) for one bounded fog (`medium_index` in the scene's order)."""

    lut: VoxelLUT
    betas: tuple
    cosines: tuple
    medium_index: int = eqx.field(static=True)

    def source(self, position, direction, densities):
        moments = self.lut.lookup(position)
        return in_scattered((self.betas,), (self.cosines,), (densities[self.medium_index],), moments[0],
                            moments[1:4], direction)


def build_voxel_lut(fog, media, lights, grid: int, directions: int, sky: SkyAverage | None,
                    series: bool = True) -> VoxelLUT:
    """The voxel table of one bounded fog (prepared), lit by `lights` through all `media` and by the sky."""
    dtype = fog.box_min.dtype
    sphere = jnp.asarray(fibonacci_sphere(directions), dtype)
    centres = voxel_centres(fog.box_min, fog.box_max, grid).reshape(-1, 3)

    def entry(position):
        def background(transmittance, direction):
            return transmittance * sky.radiance(position, direction)
        def to_boundary(direction):
            return jnp.maximum(fog.view_interval(position, direction)[1], 0.0)

        return _sphere_integral((fog,), media, lights, position, sphere, VOXEL_MARCH_STEPS, to_boundary,
                                None if sky is None else background, series)

    table = jax.lax.map(entry, centres, batch_size=LUT_BATCH)
    return VoxelLUT(box_min=fog.box_min, box_max=fog.box_max, table=table.reshape(grid, grid, grid, 10, -1)[..., :4, :])


# ------------------------------------------------------------------------------------------------- build

def build(scene, media, options) -> tuple[SkyAverage | None, list]:
    """The sky's altitude table (None without layered media) and the sources this method contributes for the
    scene's media (a list of `MultipleSource`); the skylight of bounded fogs is `_methods.lut_sources`'.

    The layered media (earth atmosphere, height fog) always take the altitude table: the segmented method
    serves bounded fog only. Bounded fogs take a voxel table when `options.method` is "lut" (with the sky's
    light where there are layered media); under the segmented method the skylight (`_skylight`) lights them.
    `orders`: 1 builds nothing; 2 keeps the second order alone (no series); 0 or more, the whole series (a
    bounded fog whose resolved order is 1, optically thin, is skipped).
    """
    if options.orders == 1:
        return None, []
    series = options.orders != 2
    sources = []
    sky, indices = build_sky_average(scene, media, options)
    if sky is not None:
        sources.append(AltitudeSource(sky=sky, betas=tuple(component_betas(media[i]) for i in indices),
                                      cosines=tuple(component_cosines(media[i]) for i in indices),
                                      seconds=tuple(component_seconds(media[i]) for i in indices), media_indices=indices))
    if options.method == "lut":
        for index, medium in enumerate(media):
            if medium.is_bounded and medium_orders(options, index) != 1:
                lut = build_voxel_lut(medium, media, scene.lights, table_grid(options), options.directions, sky, series)
                sources.append(VoxelSource(lut=lut, betas=component_betas(medium), cosines=component_cosines(medium),
                                           medium_index=index))
    return sky, sources
