"""Render time of the default scene with `"multiple"` (the altitude table of the atmosphere and the height
fog, with the sky's light on the fog) against `"single"`, 320×180, 64 samples, float32, supersample 1.

Median of `--repeats` renders of each (interleaved, so that a change in the machine's load hits both) after
one warm-up each (compile time reported apart), on the CPU JAX sees, with the load average at the start
and end (the CI machine is a shared 2-core Xeon). Also times the table alone (its build, jitted, per
frame). Writes benchmarks/results/multiple_lut_times.{json,md}. Usage:
    python benchmarks/multiple_lut_times.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import equinox as eqx
import jax

import scatter_jax as sj
from scatter_jax.multiple import _lut as multiple_lut

ROOT = Path(__file__).resolve().parents[1]


def _machine() -> str:
    from render_times import machine_description
    return machine_description()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    document = json.loads((ROOT / "data" / "scenes" / "default.json").read_text())
    document["camera"].update(width=320, height=180)
    scene = sj.load_scene(document)
    load_start = os.getloadavg()
    compile_s, times = {}, {"single": [], "multiple": []}
    for mode in times:
        start = time.perf_counter()
        sj.render(scene, samples=64, scattering=mode).block_until_ready()
        compile_s[mode] = time.perf_counter() - start
    for _ in range(args.repeats):
        for mode in times:
            start = time.perf_counter()
            sj.render(scene, samples=64, scattering=mode).block_until_ready()
            times[mode].append(time.perf_counter() - start)

    @eqx.filter_jit
    def table(scene):
        media = tuple(m.prepare() for m in scene.media)
        sky, _ = multiple_lut.build_sky_average(scene, media, sj.scene.MultipleOptions())
        return sky.lut.tables

    jax.block_until_ready(table(scene))
    table_times = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        jax.block_until_ready(table(scene))
        table_times.append(time.perf_counter() - start)
    load_end = os.getloadavg()
    medians = {mode: statistics.median(t) for mode, t in times.items()}
    result = {"machine": _machine(), "load_average_1min": [load_start[0], load_end[0]],
              "repeats": args.repeats, "median_s": medians, "all_s": times,
              "compile_s": {m: max(compile_s[m] - medians[m], 0.0) for m in medians},
              "table_median_s": statistics.median(table_times), "ratio": medians["multiple"] / medians["single"]}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "multiple_lut_times.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"Default scene (atmosphere + height fog), 320×180, 64 samples, float32; median of {args.repeats} "
             f"interleaved renders after compilation. Machine: {result['machine']}; 1-min load average "
             f"{load_start[0]:.1f} → {load_end[0]:.1f}.", "",
             "| scattering | time per frame (s) | compile (s) |", "|---|---|---|"]
    for mode in medians:
        lines.append(f"| {mode} | {medians[mode]:.3f} | {result['compile_s'][mode]:.1f} |")
    lines += ["", f"multiple / single: {result['ratio']:.2f}×; the altitude table alone "
              f"(2 tables of {multiple_lut.LUT_ALTITUDES} altitudes × {multiple_lut.LUT_COS_ZENITHS} sun angles × 64 "
              f"directions): {result['table_median_s']:.3f} s per frame."]
    (args.out / "multiple_lut_times.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
