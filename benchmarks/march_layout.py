"""What the march's data layout costs: the segment loop on lanes against the vmapped per-ray scan it replaced.

The render marches rays in chunks. Until 2026-12-23 a chunk was `jax.vmap` of `march_ray`, whose loop is a
`lax.scan` over segments with (3,) per-ray state: XLA's CPU code then works on (chunk, 3) arrays, minor axis 3,
and ran each segment as 5–7 kernels (two YNNPACK reductions for the slab test's max/min over x, y, z, an
and-reduction for the inside test, two elementwise kernels) with the carry copied between them. Now a chunk is
`march_rays`: the same per-ray step evaluated on lanes (`scatter_jax/integrate/_lanes.py`), which XLA fuses
into elementwise kernels over (chunk,) arrays.

Timed here, interleaved, median of `--repeats` after a warm-up, float32, `closed_form` off, on box-fog scenes
lit by a directional, a point and a spot light (`benchmarks/baselines/native_limit.py`'s documents):

- `lanes`: `scatter_jax.render` as it is (chunks of `render.chunk_rays`, default 1024 on a CPU);
- `lanes_chunk_N`: the same with `chunk_rays` N;
- `vmapped_scan`: the render with its chunk march replaced by `jax.vmap(march_ray)` (the code before), chunks of
  1024 rays (its measured best on this machine, `docs/ray_march.md`);
- `lanes_2_devices` (with `--devices 2`, run in a subprocess with
  `XLA_FLAGS=--xla_force_host_platform_device_count=2`): the rays split over two CPU devices by
  `jax.shard_map`, each device marching its half on its own thread (XLA runs one CPU program's loop on one
  thread).

    python benchmarks/march_layout.py [--repeats 7] [--size 320x180] [--samples 64,256] [--devices 2]

(It imports `benchmarks/baselines/native_limit.py` for the scenes and the timer: the `bench` extra, numba.)

Writes benchmarks/results/march_layout.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from unittest import mock

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.baselines import native_limit  # noqa: E402
from benchmarks.baselines.native_limit import interleaved_times  # noqa: E402


def documents():
    return native_limit.scene_documents()


def _scene(document, width, height, samples, chunk=None):
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.scene import with_render_options
    document = json.loads(json.dumps(document))
    document["camera"].update(width=width, height=height)
    options = {"samples": samples, "closed_form": False, "jitter": "none", "supersample": 1}
    if chunk:
        options["chunk_rays"] = chunk
    return with_render_options(sj.load_scene(document, dtype=jnp.float32), **options)


def _vmapped_scan(media, lights, origin, directions, *rest):
    """The chunk march before lanes: `march_ray` vmapped over the chunk's rays."""
    import jax

    from scatter_jax.integrate._march import march_ray
    t_near, t_far, jitter, *options = rest
    return jax.vmap(lambda d, a, b, j: march_ray(media, lights, origin, d, a, b, j, *options))(
        directions, t_near, t_far, jitter)


def _sharded(devices):
    """`_render._in_chunks` with the rays split over `devices` CPU devices (`shard_map`)."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import PartitionSpec

    import scatter_jax.pipeline._render as render_module
    chunks = render_module._in_chunks

    def in_chunks(fn, rays, chunk):
        n = rays[0].shape[0]
        pad = (-n) % devices
        rays = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) if pad else x,
                                      rays)
        mesh = jax.make_mesh((devices,), ("rays",), axis_types=(jax.sharding.AxisType.Auto,))
        out = jax.shard_map(lambda r: chunks(fn, r, chunk), mesh=mesh, in_specs=PartitionSpec("rays"),
                            out_specs=PartitionSpec("rays"), check_vma=False)(rays)
        return jax.tree_util.tree_map(lambda x: x[:n], out)

    return in_chunks


def _patched(module, name, value, scene):
    """A timed call: the render of `scene` traced with `module.name` replaced by `value` (the render's jit
    caches by the scene's static options, so each method's scene differs in them)."""
    import scatter_jax as sj

    def call():
        with mock.patch.object(module, name, value):
            return sj.render(scene).block_until_ready()
    return call


def run(width, height, samples_list, repeats, chunks, devices=1):
    import jax
    import numpy as np

    import scatter_jax as sj
    import scatter_jax.pipeline._render as render_module
    rows = []
    for light, document in documents().items():
        for samples in samples_list:
            methods, images = {}, {}
            if devices > 1:
                sharded = _sharded(devices)
                scene = _scene(document, width, height, samples)

                methods[f"lanes_{devices}_devices"] = _patched(render_module, "_in_chunks", sharded, scene)
            else:
                for chunk in chunks:
                    scene = _scene(document, width, height, samples, chunk)
                    name = "lanes" if chunk is None else f"lanes_chunk_{chunk}"
                    methods[name] = (lambda s: lambda: sj.render(s).block_until_ready())(scene)
                scan_scene = _scene(document, width, height, samples, 1024)

                methods["vmapped_scan"] = _patched(render_module, "march_rays", _vmapped_scan, scan_scene)
            for name, fn in methods.items():
                images[name] = np.asarray(fn())
            times = interleaved_times(methods, repeats)
            reference = next(iter(images.values()))
            for name, values in times.items():
                median = statistics.median(values)
                rows.append({"light": light, "width": width, "height": height, "samples": samples,
                             "method": name, "median_s": median, "times_s": values,
                             "segment_evaluations_per_s": width * height * samples / median,
                             "max_relative_difference": float(np.max(np.abs(images[name] - reference))
                                                              / np.max(np.abs(reference)))})
                print(json.dumps({k: rows[-1][k] for k in ("light", "samples", "method", "median_s")}),
                      file=sys.stderr, flush=True)
    return {"cpu": native_limit.machine()["cpu_model"], "cpu_count": os.cpu_count(), "jax": jax.__version__, "devices": jax.device_count(),
            "load_average_after": os.getloadavg(), "repeats": repeats, "rows": rows}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--size", default="320x180")
    parser.add_argument("--samples", default="64,256")
    parser.add_argument("--chunks", default="default,3600", help="chunk_rays values for lanes ('default')")
    parser.add_argument("--devices", type=int, default=1, help="also time the rays split over this many CPU "
                        "devices (a subprocess)")
    parser.add_argument("--child-devices", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/march_layout.json"))
    args = parser.parse_args(argv)
    width, height = (int(x) for x in args.size.split("x"))
    samples = [int(s) for s in args.samples.split(",")]
    chunks = [None if c == "default" else int(c) for c in args.chunks.split(",")]
    if args.child_devices:
        print(json.dumps(run(width, height, samples, args.repeats, chunks, args.child_devices)))
        return
    result = run(width, height, samples, args.repeats, chunks)
    if args.devices > 1:
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={args.devices}")
        child = subprocess.run([sys.executable, __file__, "--repeats", str(args.repeats), "--size", args.size,
                                "--samples", args.samples, "--child-devices", str(args.devices)],
                               env=env, capture_output=True, text=True, check=True)
        result["rows"] += json.loads(child.stdout)["rows"]
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    for row in result["rows"]:
        print(f"{row['light']:12s} {row['samples']:4d} {row['method']:18s} {row['median_s'] * 1e3:8.1f} ms "
              f"{row['segment_evaluations_per_s'] / 1e6:6.0f} M/s  max diff {row['max_relative_difference']:.1e}")


if __name__ == "__main__":
    main()
