"""Render time of the default scene (data/scenes/default.json) at 320×180 and 1280×720 for 16/64/256 samples.

Median of `--repeats` renders after one warm-up (compile time reported apart), float32, on the CPU JAX sees.
Writes a markdown table (and JSON) that README includes. Usage:
    python benchmarks/render_times.py --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, JAX {jax.__version__} on {jax.devices()[0].platform}"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--scene", default=str(ROOT / "data" / "scenes" / "default.json"))
    args = parser.parse_args()
    document = json.loads(Path(args.scene).read_text())
    rows = []
    for width, height in ((320, 180), (1280, 720)):
        document["camera"].update(width=width, height=height)
        scene = sj.load_scene(document)
        for samples in (16, 64, 256):
            start = time.perf_counter()
            sj.render(scene, samples=samples).block_until_ready()
            first = time.perf_counter() - start
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                sj.render(scene, samples=samples).block_until_ready()
                times.append(time.perf_counter() - start)
            median = statistics.median(times)
            rows.append({"width": width, "height": height, "samples": samples, "median_s": median,
                         "compile_s": max(first - median, 0.0), "repeats": args.repeats})
            print(rows[-1], flush=True)
    machine = machine_description()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "render_times.json").write_text(json.dumps({"machine": machine, "scene": args.scene,
                                                       "rows": rows}, indent=2))
    lines = [f"Default scene, single scattering, float32, supersample 1; median of {args.repeats} renders "
             f"after compilation. Machine: {machine}.", "",
             "| resolution | samples | time per frame (s) | compile (s) |", "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['width']}×{r['height']} | {r['samples']} | {r['median_s']:.3f} | {r['compile_s']:.1f} |")
    (out / "render_times.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
