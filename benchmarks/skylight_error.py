"""Skylight on fog: the error of `"multiple"` (Hillaire's table with the sky's light, `scatter_jax.skylight`)
against the project's path tracer, for the default scene's atmosphere and height fog.

The default scene (data/scenes/default.json: spherical earth atmosphere, height fog of scale height 60 m,
HG g = 0.6, sun 6.6° high) with a black ground (the path tracer's ground is black) seen by two small cameras
30 m above the ground: one looking toward the sun's azimuth (the fog's lit, forward-scattering side) and
one away from it (its shaded side, where single scattering leaves the fog dark and the sky lights it). For
each: relative RMSE of single and multiple scattering against the path tracer (all orders, float64), and
the share of the radiance that multiple scattering adds. Writes benchmarks/results/skylight_error.{json,md}.
Usage:
    python benchmarks/skylight_error.py [--spp 8192]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax  # noqa: E402
from scatter_jax.integrate._pathtrace import pathtrace_layers  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def skylight_document(view: str, width=8, height=6) -> dict:
    """The default scene with a black ground and a small camera looking toward or away from the sun."""
    with open(ROOT / "data" / "scenes" / "default.json", encoding="utf-8") as f:
        doc = json.load(f)
    doc = copy.deepcopy(doc)
    doc["media"][0]["ground_albedo"] = 0.0
    sun = np.asarray(doc["lights"][0]["to_light"], float)
    azimuth = math.atan2(sun[1], sun[0]) + (0.0 if view == "toward_sun" else math.pi)
    position = [0.0, 0.0, 30.0]
    # 2° below to 6° above the horizon: the fog near the ground and the clear sky above it.
    look_at = [1000 * math.cos(azimuth), 1000 * math.sin(azimuth), 30.0 + 1000 * math.tan(math.radians(2.0))]
    doc["camera"] = {"position": position, "look_at": look_at, "fov_y_deg": 8.0, "width": width,
                     "height": height}
    doc["render"] = {"scattering": "multiple", "samples": 128, "supersample": 2}
    return doc


def measure(view: str, spp: int) -> dict:
    doc = skylight_document(view)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    start = time.perf_counter()
    traced = pathtrace_layers(scene, spp, seed=3)
    seconds = time.perf_counter() - start
    reference = np.asarray(traced["radiance"])
    noise = math.sqrt(float(np.mean(traced["variance"]))) / math.sqrt(float(np.mean(reference ** 2)))
    multiple = np.asarray(scatter_jax.render(scene))
    single = np.asarray(scatter_jax.render(scene, scattering="single"))

    def rmse(image):
        return float(np.sqrt(np.mean((image - reference) ** 2)) / np.sqrt(np.mean(reference ** 2)))

    return {"view": view, "spp": spp, "path_tracer_s": seconds, "reference_noise": noise,
            "rmse_single": rmse(single), "rmse_multiple": rmse(multiple),
            "multiple_over_single": (multiple.mean(axis=(0, 1)) / single.mean(axis=(0, 1))).tolist(),
            "reference_over_single": (reference.mean(axis=(0, 1)) / single.mean(axis=(0, 1))).tolist()}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spp", type=int, default=8192)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    rows = []
    for view in ("toward_sun", "away_from_sun"):
        row = measure(view, args.spp)
        print(json.dumps(row), flush=True)
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "skylight_error.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = ["| view | single: rel. RMSE | multiple (LUT + skylight): rel. RMSE | path tracer / single (R, G, B) | "
             "multiple / single (R, G, B) | reference noise |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['view'].replace('_', ' ')} | {r['rmse_single']:.1%} | {r['rmse_multiple']:.1%} | "
                     + ", ".join(f"{v:.2f}" for v in r["reference_over_single"]) + " | "
                     + ", ".join(f"{v:.2f}" for v in r["multiple_over_single"]) + f" | {r['reference_noise']:.1%} |")
    (args.out / "skylight_error.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
