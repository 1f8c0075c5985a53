"""What shadow lookups cost, and whether skipping a light's work where a whole chunk is in shadow saves time.

The paper (sec. III.E) skips a light's computation at samples in shadow. Under `vmap` a per-lane branch
(`lax.cond` on a batched predicate) becomes a `select` that computes both sides, so per-sample skipping saves
nothing; work is only saved where the predicate is uniform over a batch. This script measures, on the Fig. 8
town (directional sun) and the Fig. 10 street (spot lamps), at a reduced resolution, float32:

1. `render, no shadows`: the scene's render with every light's casters removed (the surfaces still stop rays
   and are lit, but no map is built and the march traces no lookup) — static specialisation;
2. `render, shadow maps`: the normal render (maps built per frame, one filtered lookup per light per sample),
   and `shadow maps alone`: building the maps (ray-casting the casters at each light's resolution);
3. `chunk march, no skip` / `chunk march, skip`: a chunk-synchronous marcher (a `lax.scan` over sample index
   whose step handles all the chunk's rays at that index, so that a `lax.cond` can see the whole chunk): the
   light's transmittance and phase are computed only where some ray of the chunk at that index is lit
   (`lax.cond(any(visibility > 0))`), against the same marcher without the cond. Both march in-scattering only.

Median of `--repeats` timed runs after a warm-up, the variants interleaved round-robin; the machine is a loaded shared 2-core Xeon (other jobs ran),
so the numbers are noisy: compare rows of one run only. Writes benchmarks/results/shadow_skipping.{md,json}.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

import scatter_jax
from scatter_jax.geometry._surfaces import first_hit
from scatter_jax.integrate._march import MAX_RAY_LENGTH_M, _light_source, segment_boundaries, segment_mean_transmittance
from scatter_jax.lights._shadow_maps import build_shadow_maps

ROOT = Path(__file__).resolve().parents[1]


def _scene(name, width, height):
    scene = scatter_jax.load_scene(ROOT / "data" / "scenes" / name)
    camera = dataclasses.replace(scene.camera, width=width, height=height)
    return dataclasses.replace(scene, camera=camera)


def _timed_interleaved(functions, repeats):
    """{name: (median, first call)}: the variants run round-robin, so a change in the machine's load during
    the run falls on all of them alike."""
    first, times = {}, {name: [] for name in functions}
    for name, fn in functions.items():
        start = time.perf_counter()
        jax.block_until_ready(fn())
        first[name] = time.perf_counter() - start
    for _ in range(repeats):
        for name, fn in functions.items():
            start = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - start)
    return {name: (statistics.median(times[name]), first[name]) for name in functions}


def _chunk_marcher(scene, chunk, skip):
    """In-scattered radiance of every camera ray, marched chunk-synchronously (see the module docstring)."""
    samples = scene.options.samples
    scene = dataclasses.replace(scene, document=None)

    @eqx.filter_jit
    def run(scene):
        lights = scene.lights
        media_p = tuple(m.prepare() for m in scene.media)
        maps = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters, scene.shadow_map_resolutions)
        directions, near, far, _ = scene.camera.rays(1)
        directions, near, far = directions.reshape(-1, 3), near.reshape(-1), far.reshape(-1)
        origin = scene.camera.position
        n = directions.shape[0]
        pad = (-n) % chunk
        directions = jnp.concatenate([directions, jnp.broadcast_to(directions[:1], (pad, 3))])
        near = jnp.concatenate([near, jnp.broadcast_to(near[:1], (pad,))])
        far = jnp.concatenate([far, jnp.broadcast_to(far[:1], (pad,))])

        def one_chunk(rays):
            d, t_near, t_far = rays
            t_surface = jax.vmap(lambda di: first_hit(scene.geometry, origin, di)[0])(d)
            t_end = jnp.minimum(jnp.minimum(t_far, t_surface), t_near + MAX_RAY_LENGTH_M)
            bounds = jax.vmap(lambda di, a, b: segment_boundaries(media_p, lights, origin, di, a, b, samples))(
                d, t_near, t_end)
            channels = media_p[0].components()[0][0].shape[0]

            def step(carry, k):
                transmittance, radiance = carry
                t_a, t_b = bounds[:, k], bounds[:, k + 1]
                length = t_b - t_a
                position = origin[None] + (t_a + 0.5 * length)[:, None] * d
                densities = jax.vmap(lambda p: tuple(m.densities(p) for m in media_p))(position)
                extinction = jnp.zeros((d.shape[0], channels), d.dtype)
                for m, rho in zip(media_p, densities):
                    for (beta, absorption, _), density in zip(m.components(), rho):
                        extinction = extinction + (beta + absorption)[None] * density[:, None]
                source = jnp.zeros_like(extinction)
                for light, shadow_map in zip(lights, maps):
                    def lit(position=position, densities=densities, light=light):
                        return jax.vmap(lambda p, di, rho: _light_source(
                            media_p, rho, light, p, di, None if light.positional else [
                                tuple(None if ph is None else b * ph(jnp.dot(di, light.to_light))
                                      for b, _, ph in m.components()) for m in media_p]))(position, d, densities)
                    if shadow_map is None:
                        source = source + lit()
                        continue
                    visibility = jax.vmap(shadow_map.visibility)(position)
                    if skip:
                        part = jax.lax.cond(jnp.any(visibility > 0), lit, lambda: jnp.zeros_like(extinction))
                    else:
                        part = lit()
                    source = source + part * visibility[:, None]
                optical_depth = extinction * length[:, None]
                radiance = radiance + transmittance * source * length[:, None] * segment_mean_transmittance(optical_depth)
                return (transmittance * jnp.exp(-optical_depth), radiance), None

            init = (jnp.ones((d.shape[0], channels), d.dtype), jnp.zeros((d.shape[0], channels), d.dtype))
            (_, radiance), _ = jax.lax.scan(step, init, jnp.arange(bounds.shape[1] - 1))
            return radiance

        rays = (directions.reshape(-1, chunk, 3), near.reshape(-1, chunk), far.reshape(-1, chunk))
        return jax.lax.map(one_chunk, rays).reshape(-1, directions.shape[-1])[:n]

    return lambda: run(scene)


def _shadowed_fraction(scene):
    """The fraction of (ray, sample) pairs of the normal march that the shadow maps put in full shadow."""
    maps = build_shadow_maps(scene.geometry, scene.lights, scene.shadow_casters, scene.shadow_map_resolutions)
    directions, near, far, _ = scene.camera.rays(1)
    origin = scene.camera.position
    media = tuple(m.prepare() for m in scene.media)

    @jax.jit
    def fraction(directions, near, far):
        def one(d, a, b):
            t_end = jnp.minimum(jnp.minimum(b, first_hit(scene.geometry, origin, d)[0]), a + MAX_RAY_LENGTH_M)
            bounds = segment_boundaries(media, scene.lights, origin, d, a, t_end, scene.options.samples)
            mids = origin[None] + (0.5 * (bounds[:-1] + bounds[1:]))[:, None] * d[None]
            return jnp.stack([jax.vmap(m.visibility)(mids) == 0 for m in maps if m is not None]).mean()
        return jax.vmap(one)(directions, near, far).mean()

    return float(fraction(directions.reshape(-1, 3), near.reshape(-1), far.reshape(-1)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=96)
    parser.add_argument("--chunk", type=int, default=256)
    args = parser.parse_args()
    rows = []
    for name in ("fig8_town.json", "fig10_street.json"):
        scene = _scene(name, args.width, args.height)
        no_casters = dataclasses.replace(scene, shadow_casters=tuple(() for _ in scene.lights))
        shadow_fraction = _shadowed_fraction(scene)
        build = eqx.filter_jit(build_shadow_maps)
        plain = _chunk_marcher(scene, args.chunk, skip=False)
        skipping = _chunk_marcher(scene, args.chunk, skip=True)
        results = _timed_interleaved({
            "render, no shadows": lambda: scatter_jax.render(no_casters),
            "render, shadow maps": lambda: scatter_jax.render(scene),
            "shadow maps alone": lambda: build(scene.geometry, scene.lights, scene.shadow_casters,
                                               scene.shadow_map_resolutions),
            "chunk march, no skip": plain,
            "chunk march, skip": skipping}, args.repeats)
        difference = float(jnp.max(jnp.abs(plain() - skipping())))
        for variant, (median, first) in results.items():
            rows.append({"scene": name, "variant": variant, "median_s": median, "first_s": first,
                         "shadowed_sample_fraction": shadow_fraction, "skip_vs_no_skip_max_abs": difference})
            print(f"{name:18s} {variant:22s} median {median:.3f} s (first {first:.1f} s); "
                  f"samples in full shadow {shadow_fraction:.0%}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "shadow_skipping.json").write_text(json.dumps({"width": args.width, "height": args.height,
                                                          "chunk": args.chunk, "rows": rows}, indent=1))
    lines = [f"Shadow lookups and chunk skipping, {args.width}×{args.height}, float32, median of {args.repeats} "
             f"interleaved runs (loaded shared 2-core CPU: expect ±30% noise), chunk {args.chunk} rays for the "
             "chunk marcher. Skip and no-skip images agree to the max abs difference shown.", "",
             "| scene | variant | median (s) | first call incl. compile (s) | samples in full shadow | skip vs "
             "no skip, max abs |",
             "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['variant']} | {r['median_s']:.3f} | {r['first_s']:.1f} | "
                     f"{r['shadowed_sample_fraction']:.0%} | {r['skip_vs_no_skip_max_abs']:.1e} |")
    (out / "shadow_skipping.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
