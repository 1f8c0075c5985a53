r"""A Monte Carlo reference: an unbiased volumetric path tracer for the project's media and lights.

`pathtrace(scene, spp)` estimates the radiance of every pixel with all orders of scattering (or at most
`max_bounces`; `max_bounces=1` is single scattering, the quantity `render` computes). It is slow and noisy
next to the ray-marcher, and exists to check it (and to show what multiple scattering adds).

**The estimator.** Each path starts on a camera ray at the camera's near distance (as `render`), then

- *free flight by delta tracking* (Woodcock): a tentative collision is sampled against a majorant
  $\bar\mu(t) \ge \max_\lambda \sigma_{t,\lambda}(\mathbf x(t))$, one for all channels (a *grey* majorant),
  piecewise constant along the ray: per medium, its maximum over the medium's interval on the ray (box fog:
  σ_t itself, so grey box fog has no null collisions; grid fog: σ_t at its densest node) or over
  `MAJORANT_PIECES` pieces of it (height fog: the density at each piece's lowest point; the atmosphere: each
  component's density at the piece's lowest altitude — altitude is convex along a line — and the ozone tent's
  maximum over the piece's altitude range);
  overlapping media add;
- *spectral tracking* (Kutz, Habel, Li and Novák 2017, "Spectral and Decomposition Tracking for Rendering
  Heterogeneous Volumes", its history-aware variant with absorption folded into the scattering weight): at a
  tentative collision with local σ_t (per channel) and σ_n = μ̄ − σ_t, the collision is real with probability
  $P = \langle w\sigma_t\rangle / (\langle w\sigma_t\rangle + \langle w\sigma_n\rangle)$ (⟨·⟩: the sum over
  channels, w the path's per-channel throughput), and the throughput becomes $w\,\sigma_n/(\bar\mu(1-P))$
  at a null collision and $w/(\bar\mu P)$ times the scattering coefficients at a real one (so the albedo
  enters per channel). This is unbiased for chromatic media with one distance sample per path, and reduces to
  plain delta tracking with weight ×albedo in grey media;
- *next-event estimation* to every light at every real collision, with the exact transmittance toward the
  light (`march.light_transmittance`: closed-form columns, so NEE adds no noise from transmittance); all the
  lights are delta lights, so NEE is the only way light enters a path;
- *phase sampling* by importance: a scattering component (Rayleigh, Mie, fog) is chosen in proportion to its
  weighted σ_s, then a direction from its proposal — Henyey–Greenstein by its analytic inverse CDF, Rayleigh
  by its inverse CDF (Cardano), Cornette–Shanks by sampling HG with the same g (reweighted by
  p_CS/p_HG ≤ 1.5), isotropic and any other phase uniformly — weighted by f/pdf with the one-sample
  mixture pdf over components;
- *Russian roulette* after `RUSSIAN_ROULETTE_START` real collisions with survival probability
  min(1, max_λ w_λ) (so a path in a medium of albedo 1 is never killed), and hard caps: `MAX_BOUNCES_CAP`
  real collisions for `max_bounces=None` and `MAX_STEPS` tentative ones always (paths that reach a cap are
  counted as `truncated`: the only bias). A ray also ends `MAX_RAY_LENGTH_M` from where it starts, as in
  `render`.

**Background.** Black: rays that leave the media, reach the far plane or hit an earth atmosphere's ground end
there (the ground and the scene's surfaces, `geometry`, are treated as black: their albedo is ignored, unlike
`render`'s lit ones; boxes and heightfields do shadow the lights in next-event estimation, by an exact ray
cast, so `render`'s shadow maps can be checked against it), and a Hosek–Wilkie
sky is ignored (a warning says so). The sun's disk (a directional light with `angular_radius_deg`) is added to
camera rays that escape, weighted by the view transmittance, as `render` does; scattered paths see the sun only
through NEE (it is a delta light there, as in `render`'s in-scattering).

**Pixels.** A pixel's samples cycle over the `supersample`×`supersample` stratified sub-pixel rays of
`camera.rays` (the pixel `render` computes with the same `supersample`; the scene's by default), so
`pathtrace(..., max_bounces=1)` and `render` estimate the same quantity.

**Vectorisation.** Each pixel's `spp` paths are shared among `ceil(spp / paths_per_lane)` *lanes* (rounded
up to a multiple of the k² sub-pixel rays, so that each lane keeps to one ray: sample s takes ray s mod k²); a
lane runs its paths one after another in one `lax.while_loop` (one iteration = one tentative collision),
starting the next path as soon as one ends (path regeneration), so lanes finish at about the same time and a
vmapped batch does not wait for its single longest path. Lanes are vmapped in chunks of `chunk_rays` with
`lax.map(batch_size=...)`. Random numbers: one key per (pixel, lane) from `jax.random.fold_in` of the seed,
split at every iteration; the image does not depend on `chunk_rays`. The whole tracer is one
`equinox.filter_jit`: compiled once per scene structure and (spp, supersample, chunk_rays, paths_per_lane);
the scene's numbers, the seed and `max_bounces` are traced (single and multiple scattering share a compile).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp

from scatter_jax.geometry._surfaces import first_hit, occluded
from scatter_jax.integrate._march import MAX_RAY_LENGTH_M, light_transmittance
from scatter_jax.media._grid_fog import attach_lights
from scatter_jax.media._media import MAJORANT_PIECES as MAJORANT_PIECES  # re-exported by integrate
from scatter_jax.media._phase import HenyeyGreensteinPhase, RayleighPhase

MAX_BOUNCES_CAP = 256  # real collisions per path when max_bounces is None
MAX_STEPS = 16384  # tentative (real + null) collisions per path
RUSSIAN_ROULETTE_START = 3  # real collisions before Russian roulette starts
DEFAULT_CHUNK_LANES = 8192
DEFAULT_PATHS_PER_LANE = 64

_INV_4PI = 1.0 / (4.0 * math.pi)

_traces = 0


def trace_count() -> int:
    """How many times the path tracer has been traced (compiled) in this process."""
    return _traces


# ----------------------------------------------------------------------------------------------------------
# Phase sampling

def sample_hg_cos(g, u):
    """cos θ ~ Henyey–Greenstein(g) from u ∈ [0, 1) by the analytic inverse CDF (g > 0 forward).

    Written as 1 − cos θ = (1 − g)(1 − u)(s + 1 − g)/(1 − g + 2gu), s = (1 − g²)/(1 − g + 2gu), which has no
    1/g (exact at g = 0: cos θ = 2u − 1) and keeps the forward peak's 1 − cos θ accurate; g < 0 by symmetry.
    """
    a = jnp.abs(g)
    denominator = 1.0 - a + 2.0 * a * u
    s = (1.0 - a * a) / denominator
    one_minus = (1.0 - a) * (1.0 - u) * (s + 1.0 - a) / denominator
    mu = jnp.clip(1.0 - one_minus, -1.0, 1.0)
    return jnp.where(g < 0, -mu, mu)


def sample_rayleigh_cos(u):
    """cos θ ~ (3/16π)(1 + cos²θ) from u ∈ [0, 1): the root of μ³ + 3μ = 8u − 4 (Cardano: μ = A − 1/A,
    A = ∛(s + √(s² + 1)), s = 4u − 2)."""
    s = 4.0 * u - 2.0
    a = jnp.cbrt(s + jnp.sqrt(s * s + 1.0))
    return jnp.clip(a - 1.0 / a, -1.0, 1.0)


def _proposal_sample(kind, g, u):
    if kind == "hg":
        return sample_hg_cos(g, u)
    if kind == "rayleigh":
        return sample_rayleigh_cos(u)
    return 2.0 * u - 1.0


def _proposal_pdf(kind, g, mu):
    if kind == "hg":
        return HenyeyGreensteinPhase(g=g)(mu)
    if kind == "rayleigh":
        return RayleighPhase()(mu)
    return jnp.full_like(mu, _INV_4PI)


def sample_phase_cos(phase, u):
    """(cos θ, weight p(cos θ)/pdf(cos θ)) for one phase function: its importance sample from u ∈ [0, 1)."""
    kind, g = phase.proposal()
    mu = _proposal_sample(kind, g, u)
    return mu, phase(mu) / _proposal_pdf(kind, g, mu)


def rotate_to(direction, cos_theta, u_phi):
    """The unit direction at angle θ from unit `direction`, azimuth 2π·u_phi (Duff et al. 2017's frame)."""
    x, y, z = direction[0], direction[1], direction[2]
    sign = jnp.where(z >= 0, 1.0, -1.0).astype(direction.dtype)
    a = -1.0 / (sign + z)
    b = x * y * a
    e1 = jnp.stack([1.0 + sign * x * x * a, sign * b, -sign * x])
    e2 = jnp.stack([b, sign + y * y * a, -y])
    sin_theta = jnp.sqrt(jnp.maximum(1.0 - cos_theta * cos_theta, 0.0))
    phi = 2.0 * math.pi * u_phi
    new = cos_theta * direction + sin_theta * (jnp.cos(phi) * e1 + jnp.sin(phi) * e2)
    return new / jnp.linalg.norm(new)


# ----------------------------------------------------------------------------------------------------------
# Majorants

def _majorant(media, origin, direction, t_start, t_end):
    """A piecewise-constant majorant of max_λ σ_t along the ray over [t_start, t_end] (pieces may be empty)."""
    pieces = []
    for medium in media:
        a, b = medium.view_interval(origin, direction)
        a = jnp.minimum(jnp.maximum(a, t_start), t_end)
        b = jnp.minimum(jnp.maximum(b, a), t_end)
        pieces.append(medium.majorant(origin, direction, a, b))
    if len(pieces) == 1:
        return pieces[0]
    starts = jnp.concatenate([p[0] for p in pieces])
    ends = jnp.concatenate([p[1] for p in pieces])
    values = jnp.concatenate([p[2] for p in pieces])
    points = jnp.sort(jnp.concatenate([starts, ends]))
    lo, hi = points[:-1], points[1:]
    middle = 0.5 * (lo + hi)
    inside = (middle[:, None] >= starts[None, :]) & (middle[:, None] < ends[None, :])
    return lo, hi, jnp.sum(jnp.where(inside, values[None, :], 0.0), axis=1)


def _free_flight(starts, ends, values, tau):
    """Where the majorant optical depth reaches `tau`: (collides, t, majorant there)."""
    depth = values * jnp.maximum(ends - starts, 0.0)
    cumulative = jnp.cumsum(depth)
    index = jnp.sum(cumulative <= tau)
    collides = index < depth.shape[0]
    i = jnp.minimum(index, depth.shape[0] - 1)
    value = values[i]
    before = cumulative[i] - depth[i]
    t = starts[i] + (tau - before) / jnp.where(value > 0, value, 1.0)
    return collides, jnp.clip(t, starts[i], ends[i]), value


# ----------------------------------------------------------------------------------------------------------
# The path loop

def _scattering_phases(media):
    return [phase for medium in media for (_, _, phase) in medium.components() if phase is not None]


def _coefficients(media, position):
    """σ_t (c,) and the σ_s (c,) of each scattering component at a point."""
    sigma_t = 0.0
    scattering = []
    for medium in media:
        for (beta, absorption, phase), density in zip(medium.components(), medium.densities(position)):
            sigma_t = sigma_t + (beta + absorption) * density
            if phase is not None:
                scattering.append(beta * density)
    return sigma_t, scattering


def _next_event(media, lights, position, direction, scattering, phases, occluders=None):
    """Σ_lights E · T_light · V_light · Σ_k σ_s,k p_k(d·l) at a real collision (the radiance per unit path
    weight); `occluders`: per light a tuple of surfaces that may block it (an exact ray cast), or None."""
    total = 0.0
    for k, light in enumerate(lights):
        to_light, irradiance, distance = light.arriving(position)
        transmittance = light_transmittance(media, position, to_light, distance if light.positional else None)
        if occluders is not None and occluders[k]:
            transmittance = jnp.where(occluded(occluders[k], position, to_light, distance), 0.0, transmittance)
        phase_term = sum(sigma_s * phase.between(direction, to_light) for sigma_s, phase in zip(scattering, phases))
        total = total + irradiance * transmittance * phase_term
    return total


def _safe_divide(a, b):
    return jnp.where(b > 0, a / jnp.where(b > 0, b, 1.0), 0.0)


class _Path(eqx.Module):
    origin: jax.Array
    direction: jax.Array
    t_start: jax.Array
    t_far: jax.Array
    to_sky: jax.Array  # a camera ray with an infinite far plane: it may see the sun's disk
    weight: jax.Array
    radiance: jax.Array
    bounces: jax.Array
    steps: jax.Array


def _trace_lanes(media, lights, origins, directions, near, far, valid, spp, max_bounces, seed, chunk,
                 paths_per_lane, to_output, geometry=(), occluders=None):
    """Per-pixel sums over `spp` paths of each pixel's rays: (Σ L, Σ L², truncated paths, collisions).

    `geometry`: opaque surfaces that end a path like the ground (black); `occluders`: per light the surfaces
    that shadow it in next-event estimation (see `_next_event`).

    `origins`, `directions` (P, S, 3), `near`, `far`, `valid` (P, S): S rays per pixel, cycled by the samples.
    """
    pixels, rays_per_pixel = near.shape
    dtype = origins.dtype
    channels = media[0].components()[0][0].shape[0]
    phases = _scattering_phases(media)
    proposals = [phase.proposal() for phase in phases]
    bounce_limit, unbounded = max_bounces  # traced: (int32 limit, bool "None was asked for")
    lanes = -(-spp // paths_per_lane)
    lanes = rays_per_pixel * -(-lanes // rays_per_pixel)
    root = jax.random.fold_in(jax.random.key(0), seed)
    one = jnp.ones((), dtype)

    def start_path(ray):
        origin, direction, t_near, t_far, ok = ray
        return _Path(origin=origin, direction=direction, t_start=t_near,
                     t_far=jnp.where(ok, jnp.minimum(t_far, t_near + MAX_RAY_LENGTH_M), t_near),
                     to_sky=ok & jnp.isinf(t_far),
                     weight=jnp.where(ok, 1.0, 0.0) * jnp.ones((channels,), dtype),
                     radiance=jnp.zeros((channels,), dtype), bounces=jnp.zeros((), jnp.int32),
                     steps=jnp.zeros((), jnp.int32))

    def step(path, u):
        """One tentative collision: (path after it, path ended, path was truncated, real collision)."""
        origin, direction, weight = path.origin, path.direction, path.weight
        t_ground = jnp.asarray(jnp.inf, dtype)
        for medium in media:
            t_ground = jnp.minimum(t_ground, medium.ground_distance(origin, direction))
        if geometry:
            t_ground = jnp.minimum(t_ground, first_hit(geometry, origin, direction)[0])
        t_end = jnp.minimum(path.t_far, t_ground)
        tau = -jnp.log1p(-u[0])
        collides, t, majorant = _free_flight(*_majorant(media, origin, direction, path.t_start, t_end), tau)
        position = origin + t * direction
        sigma_t, scattering = _coefficients(media, position)
        sigma_n = jnp.maximum(majorant - sigma_t, 0.0)
        real_mass = jnp.sum(weight * sigma_t)
        null_mass = jnp.sum(weight * sigma_n)
        p_real = _safe_divide(real_mass, real_mass + null_mass)
        real = collides & (u[1] < p_real)
        null = collides & ~real

        # A real collision: throughput / (μ̄ P) times the scattering coefficients, NEE, then a new direction.
        w_real = _safe_divide(weight, majorant * p_real)
        counted = path.bounces < bounce_limit
        radiance = path.radiance + jnp.where(real & counted,
                                             w_real * _next_event(media, lights, position, direction,
                                                                  scattering, phases, occluders), 0.0)
        if not phases:  # purely absorbing media: nothing scatters
            scattering = [jnp.zeros((channels,), dtype)]
        choice = jnp.stack([jnp.sum(w_real * sigma_s) for sigma_s in scattering])
        choice = _safe_divide(choice, jnp.sum(choice))
        picked = jnp.sum(jnp.cumsum(choice)[:-1] <= u[2] * jnp.sum(choice)) if len(choice) > 1 else 0
        if len(phases) == 1 and phases[0].exact_proposal:
            # One component sampled exactly: f/pdf = σ_s.
            cos_theta = _proposal_sample(*proposals[0], u[3])
            w_scatter = w_real * scattering[0]
        elif phases:
            candidates = jnp.stack([_proposal_sample(kind, g, u[3]) for kind, g in proposals])
            cos_theta = candidates[picked]
            pdf = sum(c * _proposal_pdf(kind, g, cos_theta) for c, (kind, g) in zip(choice, proposals))
            value = sum(sigma_s * phase(cos_theta) for sigma_s, phase in zip(scattering, phases))
            w_scatter = w_real * _safe_divide(value, pdf)
        else:
            cos_theta = 2.0 * u[3] - 1.0
            w_scatter = jnp.zeros_like(weight)
        new_direction = rotate_to(direction, cos_theta, u[4])
        bounces = path.bounces + real.astype(jnp.int32)
        survival = jnp.where(bounces >= RUSSIAN_ROULETTE_START, jnp.minimum(jnp.max(w_scatter), 1.0), one)
        survives = u[5] < survival
        w_scatter = _safe_divide(w_scatter, survival)
        w_null = weight * _safe_divide(sigma_n, majorant * (1.0 - p_real))

        # The sun's disk, seen through the view ray's (estimated) transmittance.
        escapes = ~collides & path.to_sky & jnp.isinf(t_ground)
        for light in lights:
            if not light.positional:
                radiance = radiance + jnp.where(escapes, weight * light.disk_radiance(direction), 0.0)

        steps = path.steps + 1
        at_limit = real & (bounces >= bounce_limit)
        killed = real & ~survives
        truncated = (steps >= MAX_STEPS) | (at_limit & unbounded)
        ended = ~collides | at_limit | killed | (steps >= MAX_STEPS)
        new = _Path(origin=jnp.where(real, position, origin),
                    direction=jnp.where(real, new_direction, direction),
                    t_start=jnp.where(real, 0.0, jnp.where(null, t, path.t_start)),
                    t_far=jnp.where(real, jnp.asarray(MAX_RAY_LENGTH_M, dtype), path.t_far),
                    to_sky=path.to_sky & ~real,
                    weight=jnp.where(real, w_scatter, jnp.where(null, w_null, weight)),
                    radiance=radiance, bounces=bounces, steps=steps)
        return new, ended, truncated & ended, real

    def lane(index):
        pixel = index // lanes
        lane_index = index % lanes
        # Samples lane_index, lane_index + lanes, ... < spp; lanes is a multiple of the rays per pixel, so
        # a lane's samples all use ray (sample mod rays_per_pixel), the same one.
        count = jnp.maximum(spp - lane_index + lanes - 1, 0) // lanes
        ray_index = lane_index % rays_per_pixel
        ray = (origins[pixel, ray_index], directions[pixel, ray_index], near[pixel, ray_index],
               far[pixel, ray_index], valid[pixel, ray_index])
        key = jax.random.fold_in(jax.random.fold_in(root, pixel), lane_index)
        zeros_out = jnp.zeros((to_output(jnp.zeros((channels,), dtype)).shape[0],), dtype)
        state = dict(path=start_path(ray), key=key, done_paths=jnp.zeros((), jnp.int32),
                     total=zeros_out, squares=zeros_out, truncated=jnp.zeros((), jnp.int32),
                     collisions=jnp.zeros((), jnp.int32))

        def condition(s):
            return s["done_paths"] < count

        def body(s):
            key, sub = jax.random.split(s["key"])
            u = jax.random.uniform(sub, (6,), dtype)
            path, ended, truncated, real = step(s["path"], u)
            contribution = jnp.where(ended, to_output(path.radiance), 0.0)
            done_paths = s["done_paths"] + ended.astype(jnp.int32)
            fresh = start_path(ray)
            path = jax.tree_util.tree_map(lambda a, b: jnp.where(ended, a, b), fresh, path)
            return dict(path=path, key=key, done_paths=done_paths, total=s["total"] + contribution,
                        squares=s["squares"] + contribution * contribution,
                        truncated=s["truncated"] + truncated.astype(jnp.int32),
                        collisions=s["collisions"] + real.astype(jnp.int32))

        s = jax.lax.while_loop(condition, body, state)
        return s["total"], s["squares"], s["truncated"], s["collisions"]

    indices = jnp.arange(pixels * lanes, dtype=jnp.int32)
    total, squares, truncated, collisions = jax.lax.map(lane, indices, batch_size=min(chunk, pixels * lanes))
    reshape = lambda a: a.reshape((pixels, lanes) + a.shape[1:]).sum(axis=1)  # noqa: E731
    return reshape(total), reshape(squares), reshape(truncated), reshape(collisions)


def _statistics(total, squares, truncated, collisions, spp):
    mean = total / spp
    # The variance of the mean: the sample variance of one path's estimate over spp.
    variance = jnp.maximum(squares / spp - mean * mean, 0.0) * (spp / max(spp - 1, 1)) / spp
    return mean, variance, truncated, collisions


def _prepared(scene):
    if scene.sky is not None:
        warnings.warn("pathtrace ignores the sky (its background is black)", stacklevel=3)
    return dataclasses.replace(scene, document=None)


def _bounce_limit(max_bounces):
    """(limit, unbounded) as arrays: traced, so changing max_bounces does not recompile."""
    limit = MAX_BOUNCES_CAP if max_bounces is None else int(max_bounces)
    return jnp.asarray(limit, jnp.int32), jnp.asarray(max_bounces is None)


def _check(spp, max_bounces, chunk_rays, paths_per_lane):
    if int(spp) < 1:
        raise ValueError(f"pathtrace: spp must be at least 1, not {spp}")
    if max_bounces is not None and int(max_bounces) < 0:
        raise ValueError(f"pathtrace: max_bounces must be None or ≥ 0, not {max_bounces}")
    if int(chunk_rays) < 1 or int(paths_per_lane) < 1:
        raise ValueError("pathtrace: chunk_rays and paths_per_lane must be positive")


@eqx.filter_jit
def _pathtrace_image(scene, seed, spp, max_bounces, supersample, chunk, paths_per_lane):
    global _traces
    _traces += 1
    camera = scene.camera
    media = tuple(medium.prepare() for medium in attach_lights(scene.media, scene.lights))
    directions, near, far, valid = camera.rays(supersample)
    height, width, rays_per_pixel = near.shape
    pixels = height * width
    directions = directions.reshape(pixels, rays_per_pixel, 3)
    origins = jnp.broadcast_to(camera.position, directions.shape)
    to_rgb = scene.channels_to_rgb
    to_output = (lambda radiance: radiance) if to_rgb is None else (lambda radiance: radiance @ to_rgb)
    occluders = tuple(tuple(scene.geometry[k] for k in casters) for casters in scene.shadow_casters) or None
    sums = _trace_lanes(media, scene.lights, origins, directions, near.reshape(pixels, -1),
                        far.reshape(pixels, -1), valid.reshape(pixels, -1), spp, max_bounces, seed, chunk,
                        paths_per_lane, to_output, scene.geometry, occluders)
    mean, variance, truncated, collisions = _statistics(*sums, spp)
    return {"radiance": mean.reshape(height, width, -1), "variance": variance.reshape(height, width, -1),
            "truncated": truncated.reshape(height, width), "collisions": collisions.reshape(height, width)}


def pathtrace_layers(scene, spp, max_bounces=None, seed=0, chunk_rays=DEFAULT_CHUNK_LANES, supersample=None,
                     paths_per_lane=DEFAULT_PATHS_PER_LANE) -> dict:
    """The path-traced image and its statistics (see the module docstring):

    `{"radiance": (H, W, 3), "variance": (H, W, 3), "truncated": (H, W), "collisions": (H, W)}`: the mean
    over `spp` paths per pixel (linear, in the lights' irradiance units per sr; spectral channels converted
    to linear sRGB as `render` does), the variance of that mean (the paths' sample variance / spp), how many
    of a pixel's paths reached a cap, and how many real collisions its paths made in all.

    `max_bounces`: real scattering events per path whose light is counted (1: single scattering, like
    `render`; None: unbounded, up to `MAX_BOUNCES_CAP`, with Russian roulette). `supersample`: sub-pixel
    rays per side that the samples cycle over (default: the scene's `render.supersample`). `chunk_rays`:
    lanes vmapped at once; `paths_per_lane`: paths a lane runs one after another.
    """
    _check(spp, max_bounces, chunk_rays, paths_per_lane)
    supersample = scene.options.supersample if supersample is None else int(supersample)
    layers = _pathtrace_image(_prepared(scene), jnp.asarray(seed, jnp.uint32), int(spp),
                              _bounce_limit(max_bounces), supersample, int(chunk_rays), int(paths_per_lane))
    return layers


def pathtrace(scene, spp, max_bounces=None, seed=0, chunk_rays=DEFAULT_CHUNK_LANES, **options) -> jax.Array:
    """Path-traced linear radiance (H, W, 3) of a scene with `spp` paths per pixel (see `pathtrace_layers`)."""
    return pathtrace_layers(scene, spp, max_bounces=max_bounces, seed=seed, chunk_rays=chunk_rays,
                            **options)["radiance"]


@eqx.filter_jit
def _trace_rays(media, lights, origins, directions, near, far, seed, spp, max_bounces, chunk, paths_per_lane):
    media = tuple(medium.prepare() for medium in attach_lights(media, lights))
    rays = origins.shape[0]
    sums = _trace_lanes(media, lights, origins[:, None, :], directions[:, None, :], near[:, None],
                        far[:, None], jnp.ones((rays, 1), bool), spp, max_bounces, seed, chunk, paths_per_lane,
                        lambda radiance: radiance)
    mean, variance, truncated, collisions = _statistics(*sums, spp)
    return {"radiance": mean, "variance": variance, "truncated": truncated, "collisions": collisions}


def trace_rays(scene, origins, directions, spp=1, near=None, far=None, max_bounces=None, seed=0,
               chunk_rays=DEFAULT_CHUNK_LANES, paths_per_lane=DEFAULT_PATHS_PER_LANE) -> dict:
    """Path-traced radiance arriving along arbitrary rays, in the render's channels (no sRGB conversion).

    `origins`, `directions` (N, 3) (unit), `near`, `far` (N,) distances along each ray (default 0 and inf).
    Returns `{"radiance": (N, c), "variance": (N, c), "truncated": (N,), "collisions": (N,)}` as
    `pathtrace_layers` does per pixel (the same paths, without a camera).
    """
    _check(spp, max_bounces, chunk_rays, paths_per_lane)
    scene = _prepared(scene)
    dtype = scene.camera.position.dtype
    origins = jnp.asarray(origins, dtype)
    directions = jnp.asarray(directions, dtype)
    count = origins.shape[0]
    near = jnp.zeros((count,), dtype) if near is None else jnp.broadcast_to(jnp.asarray(near, dtype), (count,))
    far = jnp.full((count,), jnp.inf, dtype) if far is None else jnp.broadcast_to(jnp.asarray(far, dtype),
                                                                                   (count,))
    return _trace_rays(scene.media, scene.lights, origins, directions, near, far, jnp.asarray(seed, jnp.uint32),
                       int(spp), _bounce_limit(max_bounces), int(chunk_rays), int(paths_per_lane))
