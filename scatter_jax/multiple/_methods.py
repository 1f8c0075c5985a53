r"""Multiple scattering: the options of `render.multiple` and the field every method builds.

With `render.scattering: "multiple"` the view march's source gains the light scattered more than once,
$S_{ms}(\mathbf x, \boldsymbol\omega) = \sum_c \beta_c\rho_c(\mathbf x)\int p_c\,L_{ms}\,d\omega'$ — the sum of the orders
v ≥ 2 of the paper's Eq. 7–9 — which the ray then integrates exactly as the single-scattering source.

A method is built once per frame from the scene's traced numbers (before the rays are marched: its tables are
constants of the march) and answers one question per march sample, `source(position, direction, densities)`
(all of a ray's samples at once: `ray_source`); a method may add a per-ray part after the march for the whole
frame (`frame_correction`, called by the render with every view ray).
Which method serves which medium, its grid and its number of orders are static: they are decided when the scene
is loaded, from its values, and a fit or an MCMC run decides them again for the whole range of β, g, ρ it may
visit (`resolve_orders_over`), so that it compiles once and its orders hold wherever it goes. `describe`
names the choices for the render's metadata.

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
    medium_grid,
    medium_orders,
    region_orders,
    table_grid,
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
    scattering suffices); `MAX_RESOLVED_ORDERS` where even that many do not reach it (`exceeds_cap`)."""
    total = 0.0
    for v in range(1, MAX_RESOLVED_ORDERS + 1):
        total += q ** (v - 1)
        if q ** v < tolerance * total:
            return v
    return MAX_RESOLVED_ORDERS


def exceeds_cap(q: float, tolerance: float) -> bool:
    """Whether a medium of order ratio q needs more than `MAX_RESOLVED_ORDERS` orders for `tolerance`: the
    cap binds and `orders_for_ratio` returns it short (the geometric tail, `render.multiple.tail`, then adds
    the rest as a series)."""
    total = sum(q ** (v - 1) for v in range(1, MAX_RESOLVED_ORDERS + 1))
    return not q ** MAX_RESOLVED_ORDERS < tolerance * total


_TRACED = (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError)


def _medium_orders(options, medium) -> tuple[int, bool]:
    """(orders, whether the cap bound) of one medium (see `resolve_orders`)."""
    if options.orders > 0:
        return options.orders, False
    try:
        q = order_ratio(medium)
    except _TRACED:  # under a trace
        return (DEFAULT_TRACED_ORDERS if medium.is_bounded else options.orders), False
    if q is None:
        return options.orders, False
    return orders_for_ratio(q, options.tolerance), exceeds_cap(q, options.tolerance)


def _region_orders(options, medium, light, geometry) -> tuple[int, bool]:
    """(orders, whether the cap bound) of the region of a height fog lit by a positional light."""
    if options.method != "segmented" or not serves_region(medium, light):
        return 1, False
    try:
        region = FogRegion(medium, *region_box(medium, light, geometry))
        q = order_ratio(region)
    except _TRACED:
        return unresolved_orders(options), False
    if q <= 0.0:
        return 1, False  # the reach lies outside the fog
    if options.orders > 0:
        return options.orders, False
    return orders_for_ratio(q, options.tolerance), exceeds_cap(q, options.tolerance)


def resolve_orders(options: MultipleOptions, media, lights=(), geometry=()) -> MultipleOptions:
    """`options` with `resolved` set, one highest order per medium: `orders` itself where it is given (> 0),
    else chosen from the medium's optical thickness and albedo (`order_ratio`, `orders_for_ratio`); 1 (no
    multiple scattering built) where the medium is optically thin. Media the segmented method does not serve
    get `orders` (0: their method decides). `resolved_regions` the same for each positional light's region of
    a height fog (from `lights` and the ground in `geometry`, which bound the region).

    Called when the scene is loaded (`scene.parse_scene`, `scene.with_render_options`), from the media's
    values then: the result is static, so a render that varies β, g, ρ never recompiles. A fit or an MCMC
    run chooses them again for the whole range it may visit (`resolve_orders_over`, called by
    `fitting.fit_views` and `fitting.uncertainty.LogPosterior` with the media at the corners of their box),
    so that it neither recompiles nor leaves them stale when β or ρ moves far from the scene's values.
    """
    resolved, _ = resolve_orders_over(options, [media], lights, geometry)
    return resolved


def resolve_orders_over(options: MultipleOptions, candidates, lights=(), geometry=()) \
        -> tuple[MultipleOptions, list[tuple[str, int]]]:
    """`resolve_orders` for a range of values: `candidates` is a list of media tuples (the same media, in the
    scene's order, at several values of their parameters, e.g. the corners of a fit's box); each medium (and
    region) gets the most orders any candidate needs. Returns the options and, where the cap
    (`MAX_RESOLVED_ORDERS`) binds, (what — `media[i]` or `media[i] lit by lights[k]` —, the index of the
    first candidate that needs more), for the caller to say so."""
    candidates = list(candidates)
    resolved, regions, capped = None, None, []
    for c, media in enumerate(candidates):
        mediums = [_medium_orders(options, medium) for medium in media]
        table = [[_region_orders(options, medium, light, geometry) for light in lights] for medium in media]
        orders = [o for o, _ in mediums]
        region_table = [[o for o, _ in row] for row in table]
        for i, (_, cap) in enumerate(mediums):
            if cap and not any(what == f"media[{i}]" for what, _ in capped):
                capped.append((f"media[{i}]", c))
        for i, row in enumerate(table):
            for k, (_, cap) in enumerate(row):
                what = f"media[{i}] lit by lights[{k}]"
                if cap and not any(w == what for w, _ in capped):
                    capped.append((what, c))
        if resolved is None:
            resolved, regions = orders, region_table
        else:
            resolved = [max(a, b) for a, b in zip(resolved, orders)]
            regions = [[max(a, b) for a, b in zip(r0, r1)] for r0, r1 in zip(regions, region_table)]
    return (dataclasses.replace(options, resolved=tuple(resolved or ()),
                                resolved_regions=tuple(tuple(row) for row in (regions or ()))), capped)


def describe(options, media, lights=()) -> dict:
    """What the render computes, for its metadata (the EXR header, RESULT.json, `scatter_jax.render_metadata`):
    `scattering`; under multiple scattering also `method`, `orders` per medium (the highest order built: 1 is
    none, single scattering only; "series" where the table's geometric series 1/(1 − f_ms) sums all orders,
    the altitude table's and the "lut" voxel table's), `region_orders` per medium and light (segmented: a
    positional light's region in a height fog; 1 where none is built), `tail`, `tolerance` and the table
    sizes: `grid` (voxels per axis per medium, segmented or voxel table; None where none), `neighbours`, `directions` (the lut method's
    sphere integrals) and `altitude_table` ([altitudes, cos sun zeniths], where a layered medium takes it)."""
    if options.scattering != "multiple":
        return {"scattering": options.scattering}
    m = options.multiple
    orders = []
    for index, medium in enumerate(media):
        if medium.is_bounded:
            built = medium_orders(m, index)
            if m.method == "lut" and built != 1:
                built = "series" if m.orders != 2 else 2
        elif medium.is_layered:
            built = 1 if m.orders == 1 else ("series" if m.orders != 2 else 2)
        else:
            built = 1
        orders.append(built)
    if m.orders == 1:
        orders = [1] * len(media)
    regions = [[region_orders(m, i, k) if m.method == "segmented" and serves_region(medium, light) else 1
                for k, light in enumerate(lights)] for i, medium in enumerate(media)]
    # Voxels per axis per medium: the segmented grid or the lut method's voxel table (None: no grid).
    grids = [(medium_grid(m, medium) if m.method == "segmented" else table_grid(m)) if medium.is_bounded else None
             for medium in media]
    out = {"scattering": "multiple", "method": m.method, "orders": orders, "region_orders": regions,
           "tail": m.tail, "tolerance": m.tolerance, "grid": grids, "neighbours": m.neighbours,
           "directions": m.directions}
    if any(medium.is_layered for medium in media) and m.orders != 1:
        out["altitude_table"] = [multiple_lut.LUT_ALTITUDES, multiple_lut.LUT_COS_ZENITHS]
    return out
