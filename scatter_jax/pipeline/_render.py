"""One render: camera rays → per-ray march → sub-pixel average → (spectral → sRGB) → image layers.

`render` is jitted with `equinox.filter_jit`: the scene's arrays are traced and everything else (camera size
and kind, which media and lights, render options) is static. A fit that changes β, g or ρ reuses the compiled
render; `trace_count()` counts compilations, for tests. Memory is bounded by marching the rays in chunks of
`render.chunk_rays` (`lax.map` with a batch size: each chunk is vmapped, chunks run one after another).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from scatter_jax.integrate._march import LANES_MIN_EVALUATIONS, MAX_RAY_LENGTH_M, march_rays
from scatter_jax.lights._shadow_maps import build_shadow_maps
from scatter_jax.media._grid_fog import attach_lights
from scatter_jax.multiple._methods import describe, prepare_multiple
from scatter_jax.post import _noise as noise
from scatter_jax.post._blur import bilateral_blur, light_guide
from scatter_jax.scene._parse import Scene, with_render_options

_traces = 0

def default_chunk_rays() -> int:
    """Rays marched at once when `render.chunk_rays` is 0: 1024 on a CPU, where a chunk's loop state must stay
    in cache (`benchmarks/march_layout.py` times 1024 against 3600: docs/ray_march.md), 65536 on an
    accelerator, which needs wide batches to fill."""
    return 1024 if jax.default_backend() == "cpu" else 65536


def _in_chunks(fn, rays, chunk):
    """`fn` (a function of a batch of rays) over all rays, `chunk` at a time (`lax.map`; the last chunk padded
    with copies of the last ray, its results dropped)."""
    n = rays[0].shape[0]
    if n <= chunk:
        return fn(rays)
    count = -(-n // chunk)
    pad = count * chunk - n

    def padded(x):
        x = jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x
        return x.reshape((count, chunk) + x.shape[1:])

    out = jax.lax.map(fn, jax.tree_util.tree_map(padded, rays))
    return jax.tree_util.tree_map(lambda x: x.reshape((count * chunk,) + x.shape[2:])[:n], out)


def trace_count() -> int:
    """How many times the render has been traced (compiled) in this process."""
    return _traces


def _jitter_offsets(options, height, width, dtype):
    """Where in each segment a pixel evaluates its source: 0.5 (centre) or a per-pixel offset in [0, 1).

    The paper's jitter (sec. III.D) shifts a pixel's sample positions by less than one step; it turns the
    banding of few samples into noise. The same offset serves all of a pixel's sub-pixel rays. The texture
    is made in numpy and passed to the compiled render as an array, so the frames of a sequence
    (`render.frame`, whose golden-ratio offsets keep it free of flicker) share one compilation.
    """
    texture = noise.jitter_texture(options.jitter, height, width, options.seed, options.frame)
    return jnp.asarray(texture, dtype)


@eqx.filter_jit
def _render_layers(scene: Scene, jitter_texture):
    global _traces
    _traces += 1
    options = scene.options
    camera = scene.camera
    # Grid fogs with precomputed light columns tabulate them toward these lights (see grid_fog).
    media = tuple(medium.prepare() for medium in attach_lights(scene.media, scene.lights))
    sky = None if scene.sky is None else scene.sky.prepare(scene.lights[0].to_light)
    # Tables of the light scattered more than once: built once per frame, constants of every ray's march.
    multiple = prepare_multiple(scene, media)
    # Shadow maps (sec. III.E): ray-cast once per frame from each light that has casters; None where none.
    shadow_maps = (build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters,
                                     scene.shadow_map_resolutions) if scene.geometry else None)
    directions, near, far, valid = camera.rays(options.supersample)
    height, width, subsamples = near.shape
    jitter = jnp.broadcast_to(jitter_texture.astype(near.dtype)[..., None], near.shape)

    on_lanes = near.size * options.samples >= LANES_MIN_EVALUATIONS  # static: shapes and options

    def march_chunk(rays):
        direction, t_near, t_far, offset = rays
        return march_rays(media, scene.lights, camera.position, direction, t_near, t_far, offset,
                          options.samples, sky, options.interval_clipping, multiple, scene.geometry, shadow_maps,
                          options.closed_form, on_lanes)

    rays = (directions.reshape(-1, 3), near.reshape(-1), far.reshape(-1), jitter.reshape(-1))
    chunk = options.chunk_rays or default_chunk_rays()
    radiance, transmittance, depth, background = _in_chunks(march_chunk, rays, chunk)
    # Where each march ended: the far plane, the ground or a surface (`depth`), or its longest ray.
    ends = jnp.minimum(jnp.minimum(rays[2], depth), rays[1] + MAX_RAY_LENGTH_M)
    if multiple is not None:
        radiance = radiance + multiple.frame_correction(media, camera.position, rays[0], rays[1], ends, chunk)
    valid = valid.reshape(-1)
    radiance = jnp.where(valid[:, None], radiance, 0.0)
    background = jnp.where(valid[:, None], background, 0.0)
    transmittance = jnp.where(valid[:, None], transmittance, 0.0)
    depth = jnp.where(valid, depth, jnp.inf)

    channels = radiance.shape[-1]
    radiance = radiance.reshape(height, width, subsamples, channels).mean(axis=2)
    background = background.reshape(height, width, subsamples, channels).mean(axis=2)
    transmittance = transmittance.reshape(height, width, subsamples, channels).mean(axis=(2, 3))
    modulation = None
    if options.blur_sigma_px > 0 and options.blur_light_sigma > 0:
        # The light guide of each ray up to where its march ended, averaged over the pixel like the radiance
        # it demodulates.
        modulation = jax.lax.map(
            lambda ray: light_guide(media, scene.lights, camera.position, *ray),
            (directions.reshape(-1, 3), near.reshape(-1), ends), batch_size=chunk)
        modulation = jnp.where(valid, modulation, 0.0).reshape(height, width, subsamples).mean(axis=2)
    depth = depth.reshape(height, width, subsamples).min(axis=2)
    if options.blur_sigma_px > 0:
        # Rays that leave the scene count as one far depth (MAX_RAY_LENGTH_M) for the depth term.
        guide = jnp.minimum(depth, MAX_RAY_LENGTH_M)
        radiance = bilateral_blur(radiance, guide, options.blur_sigma_px, options.blur_depth_sigma_m,
                                  modulation, options.blur_light_sigma if modulation is not None else None)
    radiance = radiance + background
    if scene.channels_to_rgb is not None:
        radiance = radiance @ scene.channels_to_rgb
    if scene.composite is not None:  # colour synthesis (Eq. 25–27), after the physical radiance is formed
        radiance = scene.composite(scene, media, sky, radiance, background, depth)
    return {"radiance": radiance, "transmittance": transmittance, "depth": depth}


def render_layers(scene: Scene, **render_options) -> dict:
    """`{"radiance": (H, W, 3), "transmittance": (H, W), "depth": (H, W)}` for a scene.

    Radiance is linear (no exposure or tone-map), in the lights' irradiance units per steradian.
    Transmittance is the view ray's, averaged over channels (0 where the ray hits nothing visible through a
    fisheye's border). Depth is the distance (m) to the ground or the first surface (`geometry`), inf where the ray
    leaves the scene.
    Keyword arguments override `render.*` keys (`samples=256`, `supersample=2`, ...).
    """
    scene = with_render_options(scene, **render_options)
    options = scene.options
    texture = _jitter_offsets(options, scene.camera.height, scene.camera.width, scene.camera.position.dtype)
    # The frame index only chooses the texture: leave it out of the static options (no recompilation).
    static = dataclasses.replace(options, frame=0)
    return _render_layers(dataclasses.replace(scene, document=None, options=static), texture)


def render(scene: Scene, **render_options) -> jax.Array:
    """Linear radiance (H, W, 3) of a scene; keyword arguments override `render.*` keys."""
    return render_layers(scene, **render_options)["radiance"]


def render_metadata(scene: Scene, **render_options) -> dict:
    """What `render_layers(scene, **render_options)` computes beyond its arrays: `scattering` ("single" or
    "multiple") and, under multiple scattering, the `method`, the `orders` built per medium, the regions'
    `region_orders`, and the table sizes (`grid`, `directions`, ...; `multiple.describe`). Plain Python
    values (JSON-ready); `scatter-render` writes them in the EXR header (`exr_attributes`), `scatter-fit` in
    RESULT.json. Kept apart from `render_layers`, whose result holds arrays only (it may be jitted,
    differentiated, vmapped)."""
    scene = with_render_options(scene, **render_options)
    return describe(scene.options, scene.media, scene.lights)


def exr_attributes(metadata: dict) -> dict:
    """`render_metadata` as EXR string attributes: `scattering`, and `multiple_<key>` for the rest (lists
    as JSON)."""
    import json

    return {("scattering" if key == "scattering" else f"multiple_{key}"):
            value if isinstance(value, str) else json.dumps(value) for key, value in metadata.items()}
