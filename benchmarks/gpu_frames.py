"""Frame times on whatever device JAX sees (run by benchmarks/gpu.sh): the default scene at 1280×720 and
1920×1080, 64 and 256 samples, single scattering, float32; median of 5 after compilation; FPS beside the
paper's Table I (GTX 1060, Unity shaders). Imports only what the render path needs (jax, equinox, jaxtyping,
numpy): no colour-science, OpenEXR, jaxopt or emcee. Blur rows are added when the renderer has a blur.

    python benchmarks/gpu_frames.py [--dry] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import jax

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]
PAPER_FPS = {(1280, 720, 64): 89.5, (1920, 1080, 64): 46.4}  # Table I; 46.4 and 24.3 (256) are with blur


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dry", action="store_true", help="tiny sizes, for a CPU check of the script")
    parser.add_argument("--out", default=".")
    args = parser.parse_args()
    # The dry run checks the script on the CPU (tests/test_render_path.py): one tiny size, one repeat.
    sizes = ((64, 36),) if args.dry else ((1280, 720), (1920, 1080))
    repeats = 1 if args.dry else 5
    document = json.loads((ROOT / "data/scenes/default.json").read_text())
    rows = []
    for width, height in sizes:
        document["camera"].update(width=width, height=height)
        scene = sj.load_scene(document)
        for samples in (64, 256):
            start = time.perf_counter()
            sj.render(scene, samples=samples).block_until_ready()
            first = time.perf_counter() - start
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                sj.render(scene, samples=samples).block_until_ready()
                times.append(time.perf_counter() - start)
            median = statistics.median(times)
            rows.append({"width": width, "height": height, "samples": samples, "blur": False,
                         "frame_s": median, "fps": 1.0 / median, "compile_s": max(first - median, 0.0),
                         "paper_fps": PAPER_FPS.get((width, height, samples))})
            print(json.dumps(rows[-1]), flush=True)
    result = {"device": str(jax.devices()[0]), "platform": jax.devices()[0].platform,
              "jax": jax.__version__, "rows": rows}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "gpu_frames.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
