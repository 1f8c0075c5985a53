"""Render time and error of the Fig. 9 grid-fog preset with exact and with precomputed light columns.

`data/scenes/fig9_grid_fog.json` (an earth atmosphere and a 32×32×10 grid fog lit by a low sun) is rendered
at `--width`×`--height` (default 160×90, a quarter of the preset's pixels, so that the exact mode finishes in
minutes on 2 cores) and 64 samples, float32, with `light_columns` "exact" (every column toward the sun
integrated through the grid) and "precomputed" (tables at twice the grid's resolution, interpolated). Reports
the median of `--repeats` renders after one warm-up (compile time apart), and the precomputed image's relative
RMSE and mean against the exact one. Writes a markdown table and JSON. Usage:

    python benchmarks/grid_fog_times.py --out benchmarks/results
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from pathlib import Path

import jax
import numpy as np

import scatter_jax as sj
from scatter_jax.scene._parse import read_scene_document

ROOT = Path(__file__).resolve().parents[1]
PRESET = ROOT / "data" / "scenes" / "fig9_grid_fog.json"


def _machine():
    from render_times import machine_description  # noqa: PLC0415 (benchmarks/ is the script's folder)

    return machine_description()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=90)
    args = parser.parse_args()

    base = read_scene_document(PRESET)
    base["camera"].update(width=args.width, height=args.height)
    rows, images = [], {}
    for mode in ("exact", "precomputed"):
        document = copy.deepcopy(base)
        document["media"][1]["light_columns"] = mode
        scene = sj.load_scene(document, base_dir=str(PRESET.parent))
        start = time.perf_counter()
        images[mode] = np.asarray(jax.block_until_ready(sj.render(scene)), float)
        first = time.perf_counter() - start
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            jax.block_until_ready(sj.render(scene))
            times.append(time.perf_counter() - start)
        median = statistics.median(times)
        rows.append({"light_columns": mode, "median_s": median, "compile_s": max(first - median, 0.0),
                     "times_s": times})
        print(rows[-1])
    exact, precomputed = images["exact"], images["precomputed"]
    rmse = float(np.sqrt(np.mean((precomputed - exact) ** 2)) / np.sqrt(np.mean(exact ** 2)))
    mean = float(precomputed.mean() / exact.mean() - 1.0)
    result = {"scene": str(PRESET.relative_to(ROOT)), "width": args.width, "height": args.height,
              "samples": base.get("render", {}).get("samples", 64), "machine": _machine(),
              "rows": rows, "precomputed_relative_rmse": rmse, "precomputed_mean_difference": mean}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid_fog_times.json").write_text(json.dumps(result, indent=2))
    lines = [f"Fig. 9 grid fog, {args.width}×{args.height}, {result['samples']} samples, float32; "
             f"median of {args.repeats} renders after a warm-up, on {result['machine']} (a loaded shared "
             "machine: medians).", "",
             "| light columns | render (s) | compile (s) | relative RMSE vs exact | mean vs exact |",
             "|---|---|---|---|---|"]
    for row in rows:
        error = "—" if row["light_columns"] == "exact" else f"{rmse:.4f}"
        difference = "—" if row["light_columns"] == "exact" else f"{mean:+.4f}"
        lines.append(f"| {row['light_columns']} | {row['median_s']:.2f} | {row['compile_s']:.1f} | {error} | "
                     f"{difference} |")
    (out / "grid_fog_times.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
