r"""Multiple scattering: the options of `render.multiple` and the field every method builds.

With `render.scattering: "multiple"` the view march's source gains the light scattered more than once,
$S_{ms}(\mathbf x, \boldsymbol\omega) = \sum_c \beta_c\rho_c(\mathbf x)\int p_c\,L_{ms}\,d\omega'$ — the sum of the orders
v ≥ 2 of the paper's Eq. 7–9 — which the ray then integrates exactly as the single-scattering source.

A method is built once per frame from the scene's traced numbers (before the rays are marched: its tables are
constants of the march) and answers one question per march sample, `source(position, direction, densities)`
(all of a ray's samples at once: `ray_source`); a method may add a per-ray part after the march for the whole
frame (`frame_correction`, called by the render with every view ray).
Which method serves which medium, its grid and its number of orders are static: they are decided when the scene
is loaded, so a fit or an MCMC run that varies β, g, ρ compiles once.

- `"segmented"`: the paper's sec. III.B, voxels of averaged density gathering order v − 1 from their neighbours
  (`multiple_segmented`); also, on a box around each one's reach, the point and spot lights in a height fog.
- `"lut"`: Hillaire 2020's isotropic multiple-scattering table with the geometric series 1/(1 − f_ms)
  (`multiple_lut`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from scatter_jax.multiple import _lut as multiple_lut
from scatter_jax.multiple import _segmented as multiple_segmented
from scatter_jax.multiple import _skylight as skylight
from scatter_jax.multiple._segmented import FogRegion, delta_m_phase, region_box, serves_region
from scatter_jax.multiple._source import (
    DEFAULT_TRACED_ORDERS,
    MultipleOptions,
    MultipleSource,
    SumOfSources,
    unresolved_orders,
)


def unserved_lights(media, lights, options: MultipleOptions) -> list[tuple[int, int]]:
    """(medium index, light index) of the positional lights whose multiple scattering in a height fog is left
    out: the altitude table (`multiple_lut`) is lit by directional lights only, so with `method: "lut"` no
    region (`multiple_segmented.region_box`) computes it. (In the earth atmosphere a light's range holds too
    little air to matter.)"""
    if options.method == "segmented":
        return []
    return [(i, k) for i, medium in enumerate(media) for k, light in enumerate(lights)
            if serves_region(medium, light)]


def lut_sources(scene, media, options: MultipleOptions) -> list:
    """The altitude table's sources (layered media), and per bounded fog either its voxel table (method "lut")
    or, under the segmented method, its skylight (the sky's light scattered into it; none without a sky)."""
    sky, sources = multiple_lut.build(scene, media, options)
    if options.method == "segmented" and options.orders != 1:
        sources = sources + skylight.build(scene, media, options, sky)
    return sources


def prepare_multiple(scene, media) -> MultipleSource | None:
    """The multiple-scattering source of a scene (None under single scattering or where no medium needs one).

    `media` are the prepared media (`Medium.prepare()`), in the scene's order. Called inside the jitted render.
    """
    if scene.options.scattering != "multiple":
        return None
    options = scene.options.multiple
    parts = []
    parts.extend(multiple_segmented.build(scene, media, options))
    parts.extend(lut_sources(scene, media, options))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else SumOfSources(tuple(parts))


# The most orders `orders: 0` resolves to: past it the geometric tail is left out (it is below the tolerance
# only where the albedo × collision probability q is below 1 − tolerance^(1/32)).
MAX_RESOLVED_ORDERS = 32


def order_ratio(medium) -> float | None:
    r"""An estimate of q, the ratio of order v + 1's radiance to order v's, for a bounded medium (None for
    the others, which the segmented method does not serve).

    $q = \varpi\,(1 - P_{esc})$, in the δ-M scaled medium: the albedo (the largest channel's) times the probability that light scattered
    inside the box collides again before leaving it, with Wigner's rational approximation of the escape
    probability of a uniform isotropic source in a convex body, $P_{esc} = 1/(1 + \sigma_t\bar\ell)$, $\bar\ell =
    4V/S$ the box's mean chord (a cube of side s: 2s/3). Grid fog uses its mean density. An estimate: higher
    orders, concentrated deeper in the box, escape less, so their true ratio is somewhat larger.
    """
    if medium.confined:  # a `FogRegion`
        size = np.asarray(medium.box_max, float) - np.asarray(medium.box_min, float)
        if np.any(size <= 0.0):
            return 0.0
        # Its mean density over heights through the box's middle (a height fog varies in z alone).
        fractions = np.stack([np.full(16, 0.5), np.full(16, 0.5), (np.arange(16) + 0.5) / 16], axis=-1)
        points = np.asarray(medium.box_min, float) + fractions * size
        rho = float(np.mean(np.asarray(medium.profile(jnp.asarray(points, medium.box_min.dtype)), float)))
        return _box_ratio(medium, rho, size)
    if not medium.is_bounded:
        return None
    rho = float(np.asarray(medium.rho))
    if medium.is_heterogeneous:  # a grid fog: its mean node density
        rho *= float(np.mean(np.asarray(medium.density, float)))
    size = np.asarray(medium.box_max, float) - np.asarray(medium.box_min, float)
    return _box_ratio(medium, rho, size)


def _box_ratio(medium, rho, size) -> float:
    """`order_ratio` for a box of sides `size` (m) of the medium's phase and coefficients at density `rho`."""
    ((beta, absorption, phase),) = medium.components()
    # The segmented method's orders are those of the δ-M scaled medium (σ_s' = (1 − f)σ_s): fewer for a
    # forward-peaked phase, whose forward fraction f goes on unscattered.
    forward = float(delta_m_phase(phase, jnp.float32)[2])
    beta = np.asarray(beta, float) * (1.0 - forward)
    extinction = beta + np.asarray(absorption, float)
    volume = float(np.prod(size))
    area = 2.0 * float(size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    chord = 4.0 * volume / area
    albedo = np.where(extinction > 0, beta / np.where(extinction > 0, extinction, 1.0), 0.0)
    tau = extinction * rho * chord
    return float(np.max(albedo * tau / (1.0 + tau)))


def orders_for_ratio(q: float, tolerance: float) -> int:
    """The highest order V such that order V + 1 adds less than `tolerance` of orders 1..V together, when
    each order is q times the one before: the smallest V with q^V / Σ_{v<V} q^v < tolerance (1: single
    scattering suffices)."""
    total = 0.0
    for v in range(1, MAX_RESOLVED_ORDERS + 1):
        total += q ** (v - 1)
        if q ** v < tolerance * total:
            return v
    return MAX_RESOLVED_ORDERS


def resolve_orders(options: MultipleOptions, media, lights=(), geometry=()) -> MultipleOptions:
    """`options` with `resolved` set, one highest order per medium: `orders` itself where it is given (> 0),
    else chosen from the medium's optical thickness and albedo (`order_ratio`, `orders_for_ratio`); 1 (no
    multiple scattering built) where the medium is optically thin. Media the segmented method does not serve
    get `orders` (0: their method decides). `resolved_regions` the same for each positional light's region of
    a height fog (from `lights` and the ground in `geometry`, which bound the region).

    Called when the scene is loaded (`scene.parse_scene`, `scene.with_render_options`), from the media's
    values then: the result is static, so a fit or an MCMC run that varies β, g, ρ never recompiles — and a
    fit that moves β or ρ far (a much thicker or thinner fog) may leave the resolved orders stale (too few or
    more than needed); reload the scene, or set `render.multiple.orders`, to choose again.
    """
    resolved = []
    for medium in media:
        if options.orders > 0:
            resolved.append(options.orders)
            continue
        try:
            q = order_ratio(medium)
        except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):  # under a trace
            q = None
            if medium.is_bounded:
                resolved.append(DEFAULT_TRACED_ORDERS)
                continue
        resolved.append(options.orders if q is None else orders_for_ratio(q, options.tolerance))
    return dataclasses.replace(options, resolved=tuple(resolved),
                               resolved_regions=_resolve_regions(options, media, lights, geometry))


def _resolve_regions(options, media, lights, geometry) -> tuple:
    """`resolved_regions` (see `MultipleOptions`): per medium and light, the orders of its region."""
    table = []
    for medium in media:
        row = []
        for light in lights:
            if options.method != "segmented" or not serves_region(medium, light):
                row.append(1)
                continue
            try:
                region = FogRegion(medium, *region_box(medium, light, geometry))
                q = order_ratio(region)
            except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
                row.append(unresolved_orders(options))
                continue
            if q <= 0.0:
                row.append(1)  # the reach lies outside the fog
            else:
                row.append(options.orders if options.orders > 0 else orders_for_ratio(q, options.tolerance))
        table.append(tuple(row))
    return tuple(table)
