r"""The ray-marcher for single scattering (the paper's Eq. 3–4, 7 and Algorithm 4.1).

Along a view ray $\mathbf x(t) = \mathbf o + t\mathbf d$ the radiance is
$L = \int T(t)\,S(t)\,dt + T(t_{end}) L_{background}$ with the source
$S = \sum_{lights} E_l\,T_l(\mathbf x)\sum_{c} \beta_c\rho_c(\mathbf x)\,p_c(\mathbf d\cdot\mathbf l)$ and
$T(t) = \exp(-\int_0^t \sigma_t)$ (the paper's Eq. 3, with its garbled inner bounds read as camera → x').

Each medium's interval on the ray (clipped to the near plane, the far plane and the ground) is split into
`samples` segments of its own, so a 100 m fog box inside a 2000 km atmosphere path is sampled as finely as the
sky; the segments of all media are merged into one sorted partition of the ray. Within a segment, source and
extinction are taken constant at one point (its centre, or a jittered point) and integrated exactly:
$\int_0^{\Delta} T_0 e^{-\sigma_t s} S\,ds = T_0\,S\,(1 - e^{-\sigma_t\Delta})/\sigma_t$.
A `lax.scan` runs over the segments with (transmittance, radiance) as its carry.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from scatter_jax.geometry._surfaces import first_hit, lambertian_radiance
from scatter_jax.integrate._closed_form import box_single_scattering, closed_form_applies
from scatter_jax.integrate._lanes import fallback_count, over_lanes, split_lanes
from scatter_jax.lights._lights import equiangular_fractions

# Media unbounded along a ray (height fog, plane-parallel atmosphere at the horizon) end this far from the
# camera unless `camera.far` says otherwise; beyond it a near-ground path's optical depth exceeds 10.
MAX_RAY_LENGTH_M = 2.0e6


def segment_mean_transmittance(y):
    """(1 − e^{−y})/y: the mean transmittance over a segment of optical depth y (so ∫T ds = length · T₀ · this),
    stable at y → 0 (series) and with finite gradients on both branches."""
    small = y < 1e-4
    y_safe = jnp.where(small, 1.0, y)
    return jnp.where(small, 1.0 - 0.5 * y + y * y / 6.0, -jnp.expm1(-y_safe) / y_safe)


def light_transmittance(media, position, to_light, distance=None):
    """T (c,) from `position` toward a light through every medium: to infinity for a directional light
    (`distance` None; 0 in the planet's shadow), over `distance` metres for a point or spot light."""
    optical_depth = 0.0
    blocked = jnp.asarray(False)
    for medium in media:
        if distance is None:
            columns = medium.columns_toward(position, to_light)
            blocked = blocked | medium.blocks_light(position, to_light)
        else:
            columns = medium.columns_between(position, to_light, distance)
        for (beta, absorption, _), column in zip(medium.components(), columns):
            optical_depth = optical_depth + (beta + absorption) * column
    return jnp.where(blocked, 0.0, jnp.exp(-optical_depth))


def _light_source(media, densities, light, position, direction, directional_weights):
    """Σ_c β_c ρ_c p_c(cos θ) · E · T_light at one point, for one light."""
    if light.positional:
        to_light, irradiance, distance = light.arriving(position)
        transmittance = light_transmittance(media, position, to_light, distance)
        weights = [tuple(None if phase is None else beta * phase.between(direction, to_light)
                         for beta, _, phase in m.components())
                   for m in media]
    else:
        to_light, irradiance = light.to_light, light.irradiance
        transmittance = light_transmittance(media, position, to_light)
        weights = directional_weights
    scattered = 0.0
    for rho, component_weights in zip(densities, weights):
        for density, weight in zip(rho, component_weights):
            if weight is not None:
                scattered = scattered + weight * density
    return irradiance * transmittance * scattered


def segment_boundaries(media, lights, origin, direction, t_near, t_end, samples, clip_to_media=True,
                        extra_intervals=()):
    """Sorted boundaries of all media's and positional lights' segments: ((K + P + E)·(samples + 1),).

    Each point or spot light's chord is split equiangularly as seen from the light; each of
    `extra_intervals` ((t0, t1) pairs: where a multiple-scattering source lives that neither a medium's nor a
    light's interval covers finely, `multiple.MultipleSource.view_intervals`) evenly.

    `clip_to_media=False` marches every medium over the whole near–far range instead (the paper's baseline
    before its interval reduction, sec. III.C; for benchmarks).
    """
    fractions = jnp.linspace(0.0, 1.0, samples + 1, dtype=origin.dtype)
    pieces = []
    for medium in media:
        if clip_to_media:
            t0, t1 = medium.view_interval(origin, direction)
        else:
            t0, t1 = t_near, t_end
        # Clip both ends into [t_near, t_end]: an interval that is empty or lies beyond the end collapses to
        # zero-length segments inside the marched range (left past t_end, the merged partition would march the
        # other media beyond the ground or the far plane up to it).
        t0 = jnp.minimum(jnp.maximum(t0, t_near), t_end)
        t1 = jnp.minimum(jnp.maximum(t1, t0), t_end)
        if medium.sample_spacing == "dense_low":
            # Crowd samples quadratically toward the lower (denser) end of the interval.
            descending = medium.altitude(origin + t1 * direction) < medium.altitude(origin + t0 * direction)
            warped = jnp.where(descending, 1.0 - (1.0 - fractions) ** 2, fractions ** 2)
        else:
            warped = fractions
        pieces.append(t0 + (t1 - t0) * warped)
    for light in lights:
        if light.positional:
            t0, t1 = light.interval(origin, direction) if clip_to_media else (t_near, t_end)
            t0 = jnp.minimum(jnp.maximum(t0, t_near), t_end)
            t1 = jnp.minimum(jnp.maximum(t1, t0), t_end)
            pieces.append(equiangular_fractions(origin, direction, light.centre(), t0, t1, fractions))
    for t0, t1 in extra_intervals:
        t0 = jnp.minimum(jnp.maximum(t0, t_near), t_end)
        t1 = jnp.minimum(jnp.maximum(t1, t0), t_end)
        pieces.append(t0 + (t1 - t0) * fractions)
    return functools.reduce(merge_sorted, pieces)


def merge_sorted(a, b):
    """The sorted union of two ascending arrays (with repeats): each element's place is its index plus the
    number of the other's elements before it (binary searches), so no comparison sort runs (XLA's CPU sort
    of a ray's 2·(samples + 1) boundaries took 90% of a point light's render)."""
    before_a = jnp.searchsorted(b, a, side="left")   # b's elements < a[i]
    before_b = jnp.searchsorted(a, b, side="right")  # a's elements ≤ b[j]: ties keep a first
    merged = jnp.zeros((a.shape[0] + b.shape[0],), a.dtype)
    merged = merged.at[jnp.arange(a.shape[0]) + before_a].set(a, unique_indices=True)
    return merged.at[jnp.arange(b.shape[0]) + before_b].set(b, unique_indices=True)


def march_ray(media, lights, origin, direction, t_near, t_far, jitter, samples, sky=None, clip_to_media=True,
              multiple=None, geometry=(), shadow_maps=None, closed_form=False):
    """Single-scattered radiance along one ray.

    **Arguments:** `media`, `lights`: tuples of prepared media and lights; `origin`, `direction` (3,), unit
    direction; `t_near`, `t_far`: the marched range (m); `jitter`: where in each segment the source is
    evaluated, in [0, 1) (0.5 = the centre); `samples`: segments per medium (static); `sky`: a prepared sky
    seen by rays that leave the scene, lit by the first light, or None; `multiple`: a
    `multiple.MultipleSource` whose orders ≥ 2 are added to the source, or None (single scattering);
    `geometry`: a tuple of opaque surfaces (geometry.py) that stop the ray, lit as Lambertian reflectors;
    `shadow_maps`: per light a `shadows.ShadowMap` (its in-scattering is zero where the map says shadow) or
    None, or None for no shadows at all (both static in structure: no surfaces, no shadow code);
    `closed_form`: integrate the in-scattering exactly instead of marching it where the scene allows
    (`_closed_form.closed_form_applies`: one homogeneous box fog, directional lights; static).

    **Returns:** `(in_scattered (c,), transmittance (c,), depth, attenuated_background (c,))`: the radiance
    scattered into the ray (the input irradiance's units per sr), the view transmittance to the end of the
    ray, the distance to the ground or a surface (inf where none is hit), and the background (ground,
    surfaces, sky, the sun's
    disk) times that transmittance; their sum is the ray's radiance. A blur treats the first part only.

    `march_rays` computes the same for a batch of rays, faster on a CPU.
    """
    plan = _ray_plan(media, lights, origin, direction, t_near, t_far, jitter, samples, clip_to_media, multiple,
                     geometry)
    if closed_form and closed_form_applies(media, lights, multiple, shadow_maps, clip_to_media):
        radiance, transmittance = box_single_scattering(media[0], lights, origin, direction, t_near,
                                                        plan["t_end"])
    else:
        step = _segment_step(media, lights, shadow_maps, origin, direction, jitter, plan["weights"])
        segments = (plan["boundaries"][:-1], plan["boundaries"][1:])
        if multiple is not None:
            segments = segments + (plan["multiple_source"],)
        init = (jnp.ones((plan["channels"],), origin.dtype), jnp.zeros((plan["channels"],), origin.dtype))
        (transmittance, radiance), _ = jax.lax.scan(lambda carry, segment: (step(carry, segment), None), init,
                                                    segments)
    return _with_background(media, lights, origin, direction, t_far, plan["t_ground"], plan["t_surface"],
                            geometry, shadow_maps, sky, radiance, transmittance, plan["surface"], multiple)


# Segments a `march_rays` loop iteration marches on lanes (`fori_loop`'s unroll): 1 was no faster than the
# vmapped scan; 4 is 1.2–1.6× faster and compiles longer (a test's small render: 23 s → 33 s).
MARCH_UNROLL = 4
# Frames of fewer segment evaluations (rays × samples) than this keep the vmapped scan: there the longer
# compile costs more than lanes save (320×180 at 64 samples is 3.7 M).
LANES_MIN_EVALUATIONS = 2 ** 21


def march_rays(media, lights, origin, directions, t_near, t_far, jitter, samples, sky=None, clip_to_media=True,
               multiple=None, geometry=(), shadow_maps=None, closed_form=False, on_lanes=True):
    """`march_ray` for n rays at once: `directions` (n, 3), `t_near`, `t_far`, `jitter` (n,); returns its four
    results with a leading axis of n.

    Everything before and after the loop over segments is `march_ray`'s, vmapped; the loop runs the same
    per-ray segment step with each ray's scalars as separate (n,) arrays (`_lanes.over_lanes`), which XLA's
    CPU code vectorises across rays where a vmapped `lax.scan` gives it (n, 3) arrays it cannot. A step with
    table lookups (spherical atmospheres, grid fogs, shadow maps, skylight) keeps the vmapped scan, as does
    `on_lanes=False` (static; the render's choice for small frames, `LANES_MIN_EVALUATIONS`). The result is
    `march_ray`'s to rounding (the same operations per ray, fused differently).
    """
    def per_ray(direction, near, far, offset):
        return march_ray(media, lights, origin, direction, near, far, offset, samples, sky, clip_to_media,
                         multiple, geometry, shadow_maps, closed_form)

    if not on_lanes or (closed_form and closed_form_applies(media, lights, multiple, shadow_maps, clip_to_media)):
        return jax.vmap(per_ray)(directions, t_near, t_far, jitter)  # no loop to run on lanes
    channels = media[0].components()[0][0].shape[0]

    def step(inputs, carry, segment):
        direction, offset, weights = inputs
        return _segment_step(media, lights, shadow_maps, origin, direction, offset, weights)(carry, segment)

    # Whether the step runs on lanes is decided from its jaxpr at per-ray shapes, before anything is vmapped.
    dtype = origin.dtype
    first_ray = (directions[0], jitter[0], _directional_weights(media, lights, directions[0]))
    carry_example = (jnp.ones((channels,), dtype),) * 2
    segment_example = (t_near[0], t_far[0]) + (() if multiple is None else (jnp.zeros((channels,), dtype),))
    if fallback_count(step, first_ray, carry_example, segment_example):
        # Table lookups (gathers) and other primitives without a lane rule would run vmapped inside the loop,
        # stacking and splitting the lanes around each: slower than the vmapped scan (measured: a sky fit's
        # render), which such scenes keep.
        return jax.vmap(per_ray)(directions, t_near, t_far, jitter)
    n = directions.shape[0]
    plan = jax.vmap(lambda d, a, b, j: _ray_plan(media, lights, origin, d, a, b, j, samples, clip_to_media,
                                                 multiple, geometry))(directions, t_near, t_far, jitter)
    per_ray_inputs = jax.tree_util.tree_map(lambda x: split_lanes(jnp.moveaxis(x, 0, -1)),
                                            (directions, jitter, plan["weights"]))
    step_on_lanes = over_lanes(step, n)
    boundaries = plan["boundaries"].T  # (K + 1, n): segment i's ends are rows i and i + 1
    source = None if multiple is None else jnp.moveaxis(plan["multiple_source"], 0, -1)  # (K, c, n)

    def body(i, carry):
        segment = (split_lanes(boundaries[i]), split_lanes(boundaries[i + 1]))
        if source is not None:
            segment = segment + (split_lanes(source[i]),)
        lanes = tuple(_object_array(c) for c in carry)
        transmittance, radiance = step_on_lanes(per_ray_inputs, lanes, segment)
        return tuple(transmittance), tuple(radiance)

    ones, zeros = jnp.ones((n,), origin.dtype), jnp.zeros((n,), origin.dtype)
    init = ((ones,) * channels, (zeros,) * channels)
    transmittance, radiance = jax.lax.fori_loop(0, boundaries.shape[0] - 1, body, init, unroll=MARCH_UNROLL)
    transmittance, radiance = jnp.stack(transmittance, -1), jnp.stack(radiance, -1)
    return jax.vmap(lambda d, far, t_ground, t_surface, surface, r, t: _with_background(
        media, lights, origin, d, far, t_ground, t_surface, geometry, shadow_maps, sky, r, t, surface, multiple))(
        directions, t_far, plan["t_ground"], plan["t_surface"], plan["surface"], radiance, transmittance)


def _object_array(lanes):
    cells = np.empty((len(lanes),), object)
    for i, lane in enumerate(lanes):
        cells[i] = lane
    return cells


def _ray_plan(media, lights, origin, direction, t_near, t_far, jitter, samples, clip_to_media, multiple,
              geometry):
    """What a ray's march needs before its loop: where it ends (`t_end`; the ground `t_ground`, a surface
    `t_surface` and that surface's (normal, albedo) or None), the sorted segment `boundaries`, the
    directional lights' β·phase `weights`, and under multiple scattering the orders ≥ 2 at every segment's
    sample point (`multiple_source`, (K, c))."""
    t_ground = jnp.asarray(jnp.inf, origin.dtype)
    for medium in media:
        t_ground = jnp.minimum(t_ground, medium.ground_distance(origin, direction))
    t_surface = jnp.asarray(jnp.inf, origin.dtype)
    surface = None
    if geometry:
        t_surface, surface_normal, surface_albedo = first_hit(geometry, origin, direction)
        surface = (surface_normal, surface_albedo)
    t_end = jnp.minimum(jnp.minimum(jnp.minimum(t_far, t_ground), t_surface), t_near + MAX_RAY_LENGTH_M)
    extra = () if multiple is None else multiple.view_intervals(origin, direction)
    boundaries = segment_boundaries(media, lights, origin, direction, t_near, t_end, samples, clip_to_media,
                                     extra)
    weights = _directional_weights(media, lights, direction)
    plan = {"t_ground": t_ground, "t_surface": t_surface, "surface": surface, "t_end": t_end,
            "boundaries": boundaries, "weights": weights, "channels": media[0].components()[0][0].shape[0]}
    if multiple is not None:
        # Orders ≥ 2 are looked up in their tables for every sample before the loop (vectorised) and enter
        # it as an input: a table lookup inside the loop body splits XLA's fused CPU loop (measured:
        # 3× the single-scattering march; this way +1×).
        t_a, t_b = boundaries[:-1], boundaries[1:]
        positions = origin + (t_a + jitter * (t_b - t_a))[:, None] * direction
        densities = jax.vmap(lambda x: tuple(medium.densities(x) for medium in media))(positions)
        plan["multiple_source"] = multiple.ray_source(positions, direction, densities)
    return plan


def _directional_weights(media, lights, direction):
    """β·p(d·l) per (light, medium, component), constant along the ray for directional lights (None for
    positional lights, which evaluate their phase at every segment, and for components without a phase)."""
    weights = []
    for light in lights:
        if light.positional:
            weights.append(None)
            continue
        weights.append([tuple(None if phase is None else beta * phase.between(direction, light.to_light)
                              for beta, _, phase in m.components())
                        for m in media])
    return weights


def _segment_step(media, lights, shadow_maps, origin, direction, jitter, weights):
    """One segment of the march (Eq. 3–4): `step((transmittance, radiance), (t_a, t_b[, multiple source]))`
    adds the segment's in-scattering, its source taken at `t_a + jitter·(t_b − t_a)` and integrated exactly
    against the segment's extinction, and attenuates the transmittance."""
    channels = media[0].components()[0][0].shape[0]
    dtype = origin.dtype
    maps = shadow_maps if shadow_maps is not None else (None,) * len(lights)

    def step(carry, segment):
        transmittance, radiance = carry
        t_a, t_b = segment[:2]
        length = t_b - t_a
        position = origin + (t_a + jitter * length) * direction
        extinction = jnp.zeros((channels,), dtype)
        densities = []
        for medium in media:
            rho = medium.densities(position)
            densities.append(rho)
            for (beta, absorption, _), density in zip(medium.components(), rho):
                extinction = extinction + (beta + absorption) * density
        source = jnp.zeros((channels,), dtype)
        for light, directional_weights, shadow_map in zip(lights, weights, maps):
            contribution = _light_source(media, densities, light, position, direction, directional_weights)
            if shadow_map is not None:
                contribution = contribution * shadow_map.visibility(position)
            source = source + contribution
        if len(segment) > 2:
            source = source + segment[2]
        optical_depth = extinction * length
        radiance = radiance + transmittance * source * length * segment_mean_transmittance(optical_depth)
        transmittance = transmittance * jnp.exp(-optical_depth)
        return transmittance, radiance

    return step


def _with_background(media, lights, origin, direction, t_far, t_ground, t_surface, geometry, shadow_maps, sky,
                     radiance, transmittance, surface, multiple=None):
    """`march_ray`'s result from the in-scattered radiance and the view transmittance: the ground, surfaces
    (`surface`: their normal and albedo at the hit), the sky and the sun's disk behind them, and the depth.
    With `multiple`, the ground is lit by the sky as well (`MultipleSource.ground_irradiance`)."""
    dtype = origin.dtype
    channels = radiance.shape[-1]
    hits_surface = jnp.isfinite(t_surface) & (t_surface <= t_far) & (t_surface < t_ground)
    hits_ground = jnp.isfinite(t_ground) & (t_ground <= t_far) & ~hits_surface
    background = jnp.zeros((channels,), dtype)

    def transmittance_to_light(x, to_light, distance):
        return light_transmittance(media, x, to_light, distance)

    if geometry:
        surface_normal, surface_albedo = surface
        point = origin + jnp.where(hits_surface, t_surface, 0.0) * direction
        lit = lambertian_radiance(point, surface_normal, surface_albedo, lights, shadow_maps,
                                  transmittance_to_light)
        background = background + jnp.where(hits_surface, lit, 0.0)
    for medium in media:
        if medium.has_ground:
            point = origin + jnp.where(hits_ground, t_ground, 0.0) * direction
            normal = medium.ground_normal(point)
            # Lit like the surfaces (and shadowed by the boxes and heightfields, where there are any).
            lit = lambertian_radiance(point, normal, medium.ground_albedo, lights, shadow_maps,
                                      transmittance_to_light)
            if multiple is not None:
                lit = lit + medium.ground_albedo / jnp.pi * multiple.ground_irradiance(point, normal)
            background = background + jnp.where(hits_ground, lit, 0.0)
    escapes = ~jnp.isfinite(t_ground) & ~jnp.isfinite(t_far) & ~hits_surface
    for light in lights:
        if not light.positional:
            background = background + jnp.where(escapes, light.disk_radiance(direction), 0.0)
    if sky is not None:
        background = background + jnp.where(escapes, sky.radiance(direction, lights[0].to_light), 0.0)
    depth = jnp.where(hits_ground, t_ground, jnp.where(hits_surface, t_surface, jnp.inf))
    return radiance, transmittance, depth, transmittance * background
