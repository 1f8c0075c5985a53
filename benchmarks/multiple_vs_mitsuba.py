"""Speed against error: the segmented multiple scattering against Mitsuba 3's volumetric path tracer.

The test box of issue 5 (box fog [−50, 50]³ m, HG g = 0.5, τ = 3, albedo 1, directional light, camera outside;
tests/reference/mitsuba_scenes.box_fog_doc) at WIDTH×HEIGHT pixels. Reference: Mitsuba 3.9.1 `volpath`
(max_depth = −1, scalar_rgb) at REFERENCE_SPP paths per pixel over several seeds; its own noise is estimated
from the seeds' spread and taken out of every error in quadrature. Then, each timed as the median of REPEATS
runs (wall clock, after one warm-up render for scatter_jax, whose compilation is reported apart):

- scatter_jax, `"scattering": "multiple"` (default method and options), at 32, 64 and 128 samples,
  supersample 2, float32;
- Mitsuba `volpath` at MITSUBA_SPP paths per pixel (one seed each), the same scene.

Relative RMSE over all pixels and channels. Writes benchmarks/results/multiple_vs_mitsuba.{json,md}.
Usage: `python benchmarks/multiple_vs_mitsuba.py` (needs the `reference` extra: mitsuba==3.9.1).
"""

from __future__ import annotations

import json
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import scatter_jax as sj  # noqa: E402
from tests.reference.mitsuba_scenes import box_fog_doc, mitsuba_scene_dict, relative_rmse  # noqa: E402

WIDTH, HEIGHT = 64, 48
REFERENCE_SPP = 16384
REFERENCE_SEEDS = (101, 102, 103, 104)
MITSUBA_SPP = (16, 64, 256, 1024, 4096)
SAMPLES = (32, 64, 128)
REPEATS = 3


def document():
    doc = box_fog_doc("outside", phase={"kind": "hg", "g": 0.5}, beta=0.03, absorption=0.0, width=WIDTH,
                      height=HEIGHT)
    doc["lights"][0]["irradiance"] = [1.0, 1.0, 1.0]
    doc["render"].update(scattering="multiple", samples=128, supersample=2)
    return doc


def main():
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    doc = document()
    scene_mi = mi.load_dict(mitsuba_scene_dict(doc, spp=REFERENCE_SPP, max_depth=-1))
    start = time.perf_counter()
    each = REFERENCE_SPP // len(REFERENCE_SEEDS)
    images = np.stack([np.asarray(mi.render(scene_mi, seed=s, spp=each), float) for s in REFERENCE_SEEDS])
    reference_time = time.perf_counter() - start
    reference = images.mean(axis=0)
    scale = math.sqrt(np.mean(reference ** 2))
    reference_noise = math.sqrt(images.var(axis=0, ddof=1).mean() / len(images)) / scale

    def error(image):
        rmse = relative_rmse(image, reference)
        return math.sqrt(max(rmse * rmse - reference_noise ** 2, 0.0))

    rows = []
    scene = sj.load_scene(doc, dtype=jnp.float32)
    for samples in SAMPLES:
        start = time.perf_counter()
        image = np.asarray(sj.render(scene, samples=samples).block_until_ready(), float)
        first = time.perf_counter() - start
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            sj.render(scene, samples=samples).block_until_ready()
            times.append(time.perf_counter() - start)
        rows.append({"method": f"scatter_jax multiple, {samples} samples", "time_s": statistics.median(times),
                     "first_render_s": first, "error": error(image)})
        print(rows[-1], flush=True)
    for spp in MITSUBA_SPP:
        times, errors = [], []
        for seed in range(REPEATS):
            start = time.perf_counter()
            image = np.asarray(mi.render(scene_mi, seed=seed, spp=spp), float)
            times.append(time.perf_counter() - start)
            errors.append(error(image))
        rows.append({"method": f"Mitsuba volpath, {spp} spp", "time_s": statistics.median(times),
                     "error": statistics.median(errors)})
        print(rows[-1], flush=True)
    machine = f"{platform.processor() or platform.machine()}, {jax.device_count()} JAX device(s) " \
              f"({jax.default_backend()}), JAX {jax.__version__}, Mitsuba {mi.__version__} scalar_rgb"
    results = {"width": WIDTH, "height": HEIGHT, "reference_spp": REFERENCE_SPP,
               "reference_noise": reference_noise, "reference_time_s": reference_time, "machine": machine,
               "rows": rows}
    out = ROOT / "benchmarks" / "results"
    (out / "multiple_vs_mitsuba.json").write_text(json.dumps(results, indent=1))
    lines = [f"Box fog (HG 0.5, τ 3, albedo 1, camera outside, directional light), {WIDTH}×{HEIGHT}; error: "
             f"relative RMSE against Mitsuba volpath at {REFERENCE_SPP} spp (its noise {reference_noise:.4f} "
             f"taken out); time: median of {REPEATS} renders, wall clock. {machine}.", "",
             "| method | time per frame (s) | relative RMSE |", "|---|---|---|"]
    lines += [f"| {r['method']} | {r['time_s']:.3f} | {r['error']:.4f} |" for r in rows]
    (out / "multiple_vs_mitsuba.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
