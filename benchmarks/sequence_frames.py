"""Time-lapse cost: one compilation for a whole sequence, then the per-frame time.

Renders data/scenes/default.json (earth atmosphere + ground fog) from 05:00 to 24:00 on 21 June at 45° N
with blue-noise jitter (`render.frame` advancing per frame) through `sequence.render_sequence`, and records
the first frame's time (compilation + render), the median of the others, and how many times the render was
traced. Before the jitter texture became a traced input, every frame recompiled (`render.frame` was a static
option), so each frame cost about as much as the first.

    python benchmarks/sequence_frames.py            # writes benchmarks/results/sequence_frames.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=96)
    p.add_argument("--height", type=int, default=54)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--step", default="01:00")
    p.add_argument("--output", type=Path, default=ROOT / "benchmarks" / "results" / "sequence_frames.json")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.pipeline._render import trace_count
    from scatter_jax.pipeline._sequence import render_sequence, sequence_hours

    document = json.loads((ROOT / "data" / "scenes" / "default.json").read_text())
    document["camera"].update(width=args.width, height=args.height)
    document["render"].update(samples=args.samples, jitter="blue")
    document["time"] = {"local": "05:00", "date": "2026-06-21", "latitude_deg": 45.0, "longitude_deg": 7.5,
                        "utc_offset_h": 1.0}
    scene = sj.load_scene(document, dtype=jnp.float32)
    hours = sequence_hours("05:00", "24:00", args.step)
    traces = trace_count()
    times, means = [], []
    start = time.perf_counter()
    for _, _, layers in render_sequence(scene, hours):
        times.append(time.perf_counter() - start)
        means.append(float(np.mean(np.asarray(layers["radiance"]))))
        start = time.perf_counter()
    compilations = trace_count() - traces
    # The old cost: a static option that changes per frame recompiles every frame. `render.seed` is still
    # static, so three frames with distinct seeds show what each frame cost when `render.frame` was.
    from scatter_jax.pipeline._render import render_layers
    from scatter_jax.pipeline._sequence import scene_at

    recompiled = []
    for k in range(3):
        start = time.perf_counter()
        jax.block_until_ready(render_layers(scene_at(scene, 12.0), seed=1000 + k)["radiance"])
        recompiled.append(time.perf_counter() - start)
    result = {
        "scene": "data/scenes/default.json", "width": args.width, "height": args.height,
        "samples": args.samples, "frames": len(hours), "step": args.step,
        "compilations": compilations,
        "first_frame_s": times[0], "median_other_frames_s": float(np.median(times[1:])),
        "median_recompiled_frame_s": float(np.median(recompiled)),
        "frame_times_s": times, "frame_mean_radiance": means,
        "machine": f"{platform.processor() or platform.machine()}, {jax.default_backend()} backend "
                   "(shared 2-core CI-class machine, other jobs running: medians)",
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=1))
    print(f"{len(hours)} frames, {result['compilations']} compilation: first {times[0]:.2f} s, "
          f"median of the others {result['median_other_frames_s']:.3f} s; a frame that recompiles "
          f"{result['median_recompiled_frame_s']:.2f} s -> {args.output}")


if __name__ == "__main__":
    main()
