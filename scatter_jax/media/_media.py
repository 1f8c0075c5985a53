r"""Participating media: box fog, height fog and the earth atmosphere.

Each medium is a sum of *components*, each with a scattering coefficient $\beta_c$ (m⁻¹, per channel), an
absorption coefficient $a_c$ (m⁻¹), a phase function (or none, for a purely absorbing component) and a
dimensionless density profile $\rho_c(\mathbf x)$; $\sigma_{s} = \sum_c \beta_c\rho_c$ and
$\sigma_t = \sum_c (\beta_c + a_c)\rho_c$. A fog's density ratio ρ (the paper's β_sc = β·ρ, after Eq. 4) is part
of its profile. Overlapping media add their coefficients.

A medium answers four questions about a ray: where it is (`view_interval`), how dense its components are at a
point (`densities`), their column densities toward a directional light (`columns_toward`), and whether the
ground stops the ray (`ground_distance`, `blocks_light`). All distances in metres, z up.
"""

from __future__ import annotations

from typing import ClassVar, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from scatter_jax.geometry._intersect import altitude_above_planet, ray_box, ray_sphere_about_planet, safe_reciprocal
from scatter_jax.media import _transmittance as tr
from scatter_jax.media._phase import Phase, RayleighPhase

# A column along a path that never leaves an unbounded medium (see `transmittance.slant_column`).
UNBOUNDED_COLUMN = 1e30
MAJORANT_PIECES = 16  # the path tracer's majorant pieces along a ray, per heterogeneous medium

# The numbers a fit may address in a medium: scene-path name → attribute path (see `scene.parameters`).
FOG_FIT_FIELDS = {"beta": "beta", "absorption": "absorption", "rho": "rho", "phase.g": "phase.g"}
MIE_FIT_FIELDS = {"mie.beta": "mie_beta", "mie.absorption": "mie_absorption", "mie.rho": "mie_rho",
                  "mie.phase.g": "mie_phase.g"}


def max_extinction(beta, absorption):
    """max over channels of β + a (m⁻¹ per unit density)."""
    return jnp.max(beta + absorption)


def _lower_end_warp(low_first, fractions):
    """Fractions crowded quadratically toward the lower (denser) end of an interval (as march.py)."""
    return jnp.where(low_first, fractions ** 2, 1.0 - (1.0 - fractions) ** 2)


class Medium(eqx.Module):
    """Interface shared by the media (see the module docstring).

    What the integrators ask a medium instead of its type (static class constants, overridden by the media):
    `is_bounded` (fog in an axis-aligned box `box_min`, `box_max` (m) of density ratio `rho`: the voxel
    methods' media), `is_heterogeneous` (its density varies inside that box: `profile`, a grid `density`),
    `is_layered` (horizontally homogeneous: the altitude table's media), `has_ground` (a ground that ends
    rays and reflects light: `ground_albedo` (c,), `ground_normal`; its altitude and zenith frame the
    altitude table), `positional_regions` (a point or spot light's multiple scattering in it is computed on
    a box around the light's reach), `confined` (a stand-in that sees an unbounded medium over a box, as
    multiple scattering's `FogRegion`; no scene medium) and `fit_fields` (what a fit may address in it).
    """

    # "uniform": view samples evenly spaced; "dense_low": crowded toward the lower end of the interval,
    # where an exponential profile is densest (a static choice, part of the compiled structure).
    sample_spacing: ClassVar[str] = "uniform"
    is_bounded: ClassVar[bool] = False
    is_heterogeneous: ClassVar[bool] = False
    is_layered: ClassVar[bool] = False
    has_ground: ClassVar[bool] = False
    positional_regions: ClassVar[bool] = False
    confined: ClassVar[bool] = False
    fit_fields: ClassVar[Mapping[str, str]] = {}

    def components(self) -> tuple[tuple[Array, Array, Phase | None], ...]:
        """((β_c, a_c, phase_c), ...): per-channel coefficients (m⁻¹) and phase of each component."""
        raise NotImplementedError

    def densities(self, position) -> tuple[Array, ...]:
        raise NotImplementedError

    def columns_toward(self, position, to_light) -> tuple[Array, ...]:
        """Column density (m) of each component from `position` along unit `to_light` to infinity."""
        raise NotImplementedError

    def columns_between(self, position, to_light, distance):
        """Column densities (m) over the segment from `position` to `distance` along `to_light` (toward a
        point or spot light). This default takes the density at the segment's middle: exact for a homogeneous
        medium and accurate where the segment is short against the profile's scale height (a lamp in the
        atmosphere); box and height fog override it with closed forms."""
        middle = position + 0.5 * distance * to_light
        return tuple(rho * distance for rho in self.densities(middle))

    def view_interval(self, origin, direction):
        raise NotImplementedError

    def altitude(self, position):
        return position[2]

    def ground_distance(self, origin, direction):
        return jnp.asarray(jnp.inf, origin.dtype)

    def blocks_light(self, position, to_light):
        return jnp.asarray(False)

    def prepare(self) -> "Medium":
        """Precompute what a render needs (tables) from the traced parameters; identity by default."""
        return self

    def majorant(self, origin, direction, t0, t1):
        """(starts, ends, values): a piecewise-constant bound (m⁻¹) on max_λ σ_t over [t0, t1] (m) of the ray
        (the path tracer's delta tracking)."""
        raise NotImplementedError(f"pathtrace: no majorant for {type(self).__name__}")


class BoxFog(Medium):
    """Homogeneous fog in an axis-aligned box: σ_s = β·ρ, σ_a = absorption·ρ inside, nothing outside."""

    box_min: Float[Array, "3"]
    box_max: Float[Array, "3"]
    beta: Float[Array, " c"]
    absorption: Float[Array, " c"]
    rho: Float[Array, ""]
    phase: Phase
    is_bounded: ClassVar[bool] = True
    fit_fields: ClassVar[Mapping[str, str]] = FOG_FIT_FIELDS

    def components(self):
        return ((self.beta, self.absorption, self.phase),)

    def densities(self, position):
        inside = jnp.all((position >= self.box_min) & (position <= self.box_max))
        return (jnp.where(inside, self.rho, 0.0),)

    def columns_toward(self, position, to_light):
        t_enter, t_exit = ray_box(position, to_light, self.box_min, self.box_max)
        return (self.rho * jnp.maximum(t_exit - jnp.maximum(t_enter, 0.0), 0.0),)

    def columns_between(self, position, to_light, distance):
        t_enter, t_exit = ray_box(position, to_light, self.box_min, self.box_max)
        return (self.rho * jnp.maximum(jnp.minimum(t_exit, distance) - jnp.maximum(t_enter, 0.0), 0.0),)

    def view_interval(self, origin, direction):
        return ray_box(origin, direction, self.box_min, self.box_max)

    def majorant(self, origin, direction, t0, t1):
        (beta, absorption, _), = self.components()
        value = max_extinction(beta, absorption) * self.rho
        return t0[None], t1[None], value[None]


def _below_height(origin, direction, top_m):
    """The ray's interval where z ≤ top (one of its ends infinite)."""
    dz = direction[2]
    gap = top_m - origin[2]
    # The distance to the plane takes its sign from the gap alone (gap/|d_z|, not gap/d_z): XLA may evaluate
    # d_z slightly differently in each fusion (0 or ±1e-17 for a level ray), and a branch that saw d_z < 0
    # with a distance that saw d_z = +0 emptied the interval of a ray inside the layer.
    distance = gap * safe_reciprocal(jnp.abs(dz))
    # A level ray (d_z = 0) is below the top along its whole length or nowhere.
    below = gap >= 0
    t_enter = jnp.where(dz > 0, -jnp.inf, jnp.where(dz < 0, -distance, jnp.where(below, -jnp.inf, jnp.inf)))
    t_exit = jnp.where(dz > 0, distance, jnp.where((dz < 0) | below, jnp.inf, -jnp.inf))
    return t_enter, t_exit


class HeightFog(Medium):
    """Fog of density ρ below `base`, ρ·exp(−(z − base)/H) above it up to `top`; unbounded in x and y."""

    beta: Float[Array, " c"]
    absorption: Float[Array, " c"]
    rho: Float[Array, ""]
    base_m: Float[Array, ""]
    scale_height_m: Float[Array, ""]
    top_m: Float[Array, ""]
    phase: Phase
    sample_spacing: ClassVar[str] = "dense_low"
    is_layered: ClassVar[bool] = True
    positional_regions: ClassVar[bool] = True
    fit_fields: ClassVar[Mapping[str, str]] = FOG_FIT_FIELDS

    def components(self):
        return ((self.beta, self.absorption, self.phase),)

    def _profile(self, z):
        above = jnp.exp(-jnp.maximum(z - self.base_m, 0.0) / self.scale_height_m)
        return jnp.where(z <= self.top_m, above, 0.0)

    def _column_above(self, z):
        """∫_z^top profile dz' (m)."""
        h = self.scale_height_m
        cap = jnp.exp(-(self.top_m - self.base_m) / h)
        zc = jnp.clip(z, self.base_m, self.top_m)
        exponential_part = h * (jnp.exp(-(zc - self.base_m) / h) - cap)
        return exponential_part + jnp.maximum(self.base_m - z, 0.0)

    def densities(self, position):
        return (self.rho * self._profile(position[2]),)

    def columns_toward(self, position, to_light):
        z = position[2]
        vertical = self._column_above(z)
        column = tr.slant_column(vertical, to_light[2], UNBOUNDED_COLUMN)
        # Above the top, a horizontal or descending ray may still cross the layer: only a rising one is free.
        clear = (z >= self.top_m) & (to_light[2] >= 0)
        return (self.rho * jnp.where(clear, 0.0, column),)

    def columns_between(self, position, to_light, distance):
        z0 = position[2]
        rise = distance * to_light[2]
        slanted = jnp.abs(rise) > 1e-3 * self.scale_height_m
        # ∫ profile ds = (K(z0) − K(z1))/l_z along a slant; a nearly level segment sees its middle's density.
        slant = (self._column_above(z0) - self._column_above(z0 + rise)) / jnp.where(slanted, to_light[2], 1.0)
        level = self._profile(z0 + 0.5 * rise) * distance
        return (self.rho * jnp.where(slanted, slant, level),)

    def view_interval(self, origin, direction):
        return _below_height(origin, direction, self.top_m)

    def majorant(self, origin, direction, t0, t1):
        fractions = jnp.linspace(0.0, 1.0, MAJORANT_PIECES + 1, dtype=origin.dtype)
        # The profile falls with z, and z is linear along the ray: a piece's maximum is at its lower end.
        low_first = direction[2] >= 0
        s = t0 + (t1 - t0) * _lower_end_warp(low_first, fractions)
        z = origin[2] + s * direction[2]
        z_low = jnp.minimum(z[:-1], z[1:])
        value = max_extinction(self.beta, self.absorption) * self.rho * self._profile(z_low)
        return s[:-1], s[1:], value


class EarthAtmosphere(Medium):
    """Rayleigh, Mie and ozone over a spherical planet (or its plane-parallel approximation).

    Profiles of altitude h: Rayleigh exp(−h/H_R); Mie ρ·exp(−h/H_M); ozone a tent of peak 1 at `ozone_centre`
    and base `ozone_width` (Hillaire 2020). The planet's centre is at (0, 0, −R_g), so the ground is under the
    origin; `plane_parallel` puts flat ground at z = 0 and the top at z = R_t − R_g.
    """

    planet_radius_m: Float[Array, ""]
    top_radius_m: Float[Array, ""]
    rayleigh_beta: Float[Array, " c"]
    rayleigh_scale_height_m: Float[Array, ""]
    mie_beta: Float[Array, " c"]
    mie_absorption: Float[Array, " c"]
    mie_rho: Float[Array, ""]
    mie_scale_height_m: Float[Array, ""]
    mie_phase: Phase
    ozone_absorption: Float[Array, " c"] | None
    ozone_centre_m: Float[Array, ""]
    ozone_width_m: Float[Array, ""]
    ground_albedo: Float[Array, " c"]
    plane_parallel: bool = eqx.field(static=True)
    lut: tr.ColumnDensityLUT | None = None
    sample_spacing: ClassVar[str] = "dense_low"
    is_layered: ClassVar[bool] = True
    has_ground: ClassVar[bool] = True
    fit_fields: ClassVar[Mapping[str, str]] = MIE_FIT_FIELDS

    @property
    def top_altitude_m(self):
        return self.top_radius_m - self.planet_radius_m

    def components(self):
        zero = jnp.zeros_like(self.rayleigh_beta)
        parts = [(self.rayleigh_beta, zero, RayleighPhase()),
                 (self.mie_beta, self.mie_absorption, self.mie_phase)]
        if self.ozone_absorption is not None:
            parts.append((zero, self.ozone_absorption, None))
        return tuple(parts)

    def _profiles(self, h):
        """Unit-ρ densities (…, c) at altitude h: the LUT tabulates these."""
        h = jnp.maximum(h, 0.0)
        parts = [jnp.exp(-h / self.rayleigh_scale_height_m), jnp.exp(-h / self.mie_scale_height_m)]
        if self.ozone_absorption is not None:
            parts.append(tr.tent_density(h, self.ozone_centre_m, self.ozone_width_m))
        return jnp.stack(parts, axis=-1)

    def _with_rho(self, values):
        values = tuple(values)
        return (values[0], self.mie_rho * values[1]) + values[2:]

    def altitude(self, position):
        if self.plane_parallel:
            return position[2]
        return altitude_above_planet(position, self.planet_radius_m)[0]

    def densities(self, position):
        h = self.altitude(position)
        inside = h <= self.top_altitude_m
        profiles = self._profiles(h) * inside
        return self._with_rho(profiles[i] for i in range(profiles.shape[-1]))

    def _cos_zenith(self, position, to_light):
        if self.plane_parallel:
            return to_light[2]
        h, radius = altitude_above_planet(position, self.planet_radius_m)
        return (jnp.dot(position, to_light) + to_light[2] * self.planet_radius_m) / radius

    def columns_toward(self, position, to_light):
        h = self.altitude(position)
        mu = self._cos_zenith(position, to_light)
        if self.plane_parallel:
            top = self.top_altitude_m
            vertical = [tr.exponential_column(h, top, self.rayleigh_scale_height_m),
                        tr.exponential_column(h, top, self.mie_scale_height_m)]
            if self.ozone_absorption is not None:
                c, w = self.ozone_centre_m, self.ozone_width_m
                vertical.append(tr.tent_cumulative(top, c, w) - tr.tent_cumulative(jnp.clip(h, 0.0, top), c, w))
            columns = [tr.slant_column(v, mu, UNBOUNDED_COLUMN) for v in vertical]
        else:
            table = self.lut.lookup(h, mu)
            columns = [table[i] for i in range(table.shape[-1])]
        # Above the top a ray toward the light never re-enters (for the sphere: it could only by descending,
        # which the LUT's clipping handles; such rays are blocked by the planet or pass above the shell).
        return self._with_rho(columns)

    def blocks_light(self, position, to_light):
        """The planet's shadow: the ray toward the light hits the ground."""
        mu = self._cos_zenith(position, to_light)
        if self.plane_parallel:
            return mu <= 0
        h, radius = altitude_above_planet(position, self.planet_radius_m)
        # Horizon: μ_h = −sqrt(1 − (R_g/r)²) = −sqrt(h (r + R_g))/r.
        mu_horizon = -jnp.sqrt(jnp.maximum(h, 0.0) * (radius + self.planet_radius_m)) / radius
        return mu < mu_horizon

    def view_interval(self, origin, direction):
        if self.plane_parallel:
            top = self.top_altitude_m
            t_top_enter, t_top_exit = _below_height(origin, direction, top)
            t_ground_enter, t_ground_exit = _below_height(-origin, -direction, 0.0)  # z ≥ 0
            return jnp.maximum(t_top_enter, t_ground_enter), jnp.minimum(t_top_exit, t_ground_exit)
        t_enter, t_exit, _ = ray_sphere_about_planet(origin, direction, self.planet_radius_m, self.top_radius_m)
        return t_enter, t_exit

    def ground_distance(self, origin, direction):
        if self.plane_parallel:
            descending = (direction[2] < 0) & (origin[2] >= 0)
            # z/|d_z|, not −z/d_z: its sign must not hang on d_z's (see `_below_height`).
            return jnp.where(descending, origin[2] * safe_reciprocal(jnp.abs(direction[2])), jnp.inf)
        t_enter, t_exit, hit = ray_sphere_about_planet(origin, direction, self.planet_radius_m,
                                                       self.planet_radius_m)
        return jnp.where(hit & (t_exit > 0), jnp.maximum(t_enter, 0.0), jnp.inf)

    def ground_normal(self, position):
        if self.plane_parallel:
            return jnp.array([0.0, 0.0, 1.0], position.dtype)
        outward = position + jnp.array([0.0, 0.0, 1.0], position.dtype) * self.planet_radius_m
        return outward / jnp.linalg.norm(outward)

    def prepare(self):
        if self.plane_parallel:
            return self
        lut = tr.build_column_lut(self.planet_radius_m, self.top_radius_m, self._profiles,
                                  self.rayleigh_beta.dtype)
        return eqx.tree_at(lambda m: m.lut, self, lut, is_leaf=lambda x: x is None)

    def majorant(self, origin, direction, t0, t1):
        fractions = jnp.linspace(0.0, 1.0, MAJORANT_PIECES + 1, dtype=origin.dtype)
        altitude = jax.vmap(self.altitude)
        h0 = self.altitude(origin + t0 * direction)
        h1 = self.altitude(origin + t1 * direction)
        s = t0 + (t1 - t0) * _lower_end_warp(h0 <= h1, fractions)
        h_ends = altitude(origin[None, :] + s[:, None] * direction[None, :])
        h_low = jnp.minimum(h_ends[:-1], h_ends[1:])
        h_high = jnp.maximum(h_ends[:-1], h_ends[1:])
        if not self.plane_parallel:
            # |x − c| is convex along a line: inside a piece its minimum is at the clipped closest approach.
            centre = jnp.array([0.0, 0.0, -1.0], origin.dtype) * self.planet_radius_m
            t_closest = jnp.clip(-jnp.dot(origin - centre, direction), s[:-1], s[1:])
            h_low = jnp.minimum(h_low, altitude(origin[None, :] + t_closest[:, None] * direction[None, :]))
        h_low = jnp.maximum(h_low, 0.0)
        components = self.components()
        value = (max_extinction(*components[0][:2]) * jnp.exp(-h_low / self.rayleigh_scale_height_m)
                 + max_extinction(*components[1][:2]) * self.mie_rho
                 * jnp.exp(-h_low / self.mie_scale_height_m))
        if self.ozone_absorption is not None:
            peak = jnp.clip(self.ozone_centre_m, h_low, jnp.maximum(h_high, h_low))
            value = value + (max_extinction(*components[2][:2])
                             * tr.tent_density(peak, self.ozone_centre_m, self.ozone_width_m))
        top = self.top_altitude_m
        value = jnp.where(h_low <= top, value, 0.0)
        return s[:-1], s[1:], value
