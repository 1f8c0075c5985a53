"""Point and spot lights in a height fog: the segmented method's regions (`multiple_segmented.region_box`)
against the project's path tracer, with single scattering beside them, and a sweep of the region's margin,
grid and order-1 averaging.

Two scenes, 24×15 pixels, 128 samples, supersample 2, float64, no geometry (the path tracer's ground is black):
the Fig. 10 street's fog (data/scenes/fig10_street.json, σ_s = 0.018 m⁻¹ at the ground, scale height 30 m,
Cornette–Shanks 0.5) with its first spot lamp, and a denser height fog (σ_s = 0.06 m⁻¹, HG 0.5) around a point
light of range 10 m. The reference: the path tracer, all orders, 16384 paths a pixel. Image means and relative
RMSE (the reference's noise taken out in quadrature) over all pixels but the 3×3 around the brightest
reference pixel; the image mean is the steadier number (the per-pixel noise of a point light's paths is high).
Render times: medians of 3 after compilation. Writes benchmarks/results/positional_height_fog.{json,md}.
`--preset-time` instead times the whole Fig. 10 preset (240×150, four spot lamps, its buildings and shadow
maps, float32), single against multiple scattering: benchmarks/results/positional_height_fog_time.json.
`--seam` measures the seam of docs/multiple_scattering.md: the Fig. 10 preset with its first lamp, 120×75, the
largest drop of the multiple-scattering part between neighbouring pixels of row 40, at the fine table's
default `VIEW_UPSAMPLING` and twice it: benchmarks/results/positional_height_fog_seam.json.
Usage:
    python benchmarks/positional_height_fog.py [--spp 16384] [--preset-time] [--seam]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax  # noqa: E402
from scatter_jax.integrate._pathtrace import pathtrace_layers  # noqa: E402
from scatter_jax.multiple import _segmented as multiple_segmented  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RENDER = {"scattering": "multiple", "samples": 128, "supersample": 2}
# (margin in ranges, grid, order 1 averaged over sub-voxel points): the default first.
VARIANTS = [(multiple_segmented.REGION_MARGIN, 8, True), (0.25, 8, True), (0.5, 8, True), (2.0, 8, True),
            (5.0, 8, True), (0.5, 8, False), (1.0, 8, False), (0.5, 12, True), (1.0, 12, True)]


def street() -> dict:
    with open(ROOT / "data" / "scenes" / "fig10_street.json", encoding="utf-8") as f:
        doc = json.load(f)
    doc.pop("geometry")
    doc["lights"] = [{k: v for k, v in doc["lights"][0].items() if k != "shadow_map_resolution"}]
    doc["camera"].update(width=24, height=15, position=[0.5, -12.0, 2.2], look_at=[-5.5, 0.0, 3.0])
    doc["render"] = dict(RENDER)
    return doc


def dense_point() -> dict:
    return {"camera": {"position": [0.0, -20.0, 4.0], "look_at": [0.0, 0.0, 5.0], "up": [0, 0, 1], "fov_y_deg": 60,
                       "width": 24, "height": 15},
            "media": [{"kind": "height_fog", "beta": 0.06, "absorption": 0.0, "rho": 1.0, "base": 0.0,
                       "scale_height": 20.0, "top": 40.0, "phase": {"kind": "hg", "g": 0.5}}],
            "lights": [{"kind": "point", "position": [0.0, 0.0, 6.0], "range": 10.0, "intensity": [100, 100, 100]}],
            "render": dict(RENDER)}


def timed(scene, **options):
    image = np.asarray(scatter_jax.render(scene, **options))
    times = []
    for _ in range(3):
        start = time.perf_counter()
        image = np.asarray(scatter_jax.render(scene, **options))
        times.append(time.perf_counter() - start)
    return image, float(np.median(times))


def measure(name: str, doc: dict, spp: int) -> dict:
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    start = time.perf_counter()
    full = pathtrace_layers(scene, spp, seed=1)
    seconds = time.perf_counter() - start
    reference = np.asarray(full["radiance"])
    keep = np.ones(reference.shape[:2], bool)
    i, j = np.unravel_index(np.argmax(reference.sum(-1)), reference.shape[:2])
    keep[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = False
    norm = float(np.sqrt(np.mean(reference[keep] ** 2)))
    noise = float(np.sqrt(np.mean(np.asarray(full["variance"])[keep]))) / norm

    def scores(image):
        rmse = float(np.sqrt(np.mean((image[keep] - reference[keep]) ** 2)) / norm)
        return {"mean_over_reference": float(image[keep].mean() / reference[keep].mean()),
                "rmse_noise_out": float(np.sqrt(max(rmse ** 2 - noise ** 2, 0.0))), "rmse": rmse}

    single, single_s = timed(scene, scattering="single")
    rows = [{"variant": "single", "render_s": single_s, **scores(single)}]
    defaults = (multiple_segmented.REGION_MARGIN, multiple_segmented.REGION_SUBVOXEL)
    try:
        for margin, grid, averaged in VARIANTS:
            multiple_segmented.REGION_MARGIN = margin
            multiple_segmented.REGION_SUBVOXEL = defaults[1] if averaged else 1
            jax.clear_caches()  # the constants are read when the render is traced: compile it anew
            variant_doc = json.loads(json.dumps(doc))
            variant_doc["render"]["multiple"] = {"grid": grid}
            variant = scatter_jax.load_scene(variant_doc, dtype=jnp.float64)  # resolves the orders anew
            image, render_s = timed(variant)
            rows.append({"variant": f"margin {margin:g}, grid {grid}" + ("" if averaged else ", order 1 at centres"),
                         "orders": variant.options.multiple.resolved_regions[0][0], "render_s": render_s,
                         **scores(image)})
    finally:
        multiple_segmented.REGION_MARGIN, multiple_segmented.REGION_SUBVOXEL = defaults
    return {"scene": name, "spp": spp, "path_tracer_s": seconds, "reference_noise": noise, "rows": rows}


def preset_time(out: Path):
    with open(ROOT / "data" / "scenes" / "fig10_street.json", encoding="utf-8") as f:
        doc = json.load(f)
    doc["render"]["scattering"] = "multiple"
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    result = {"preset": "fig10_street", "size": [doc["camera"]["width"], doc["camera"]["height"]],
              "region_orders": scene.options.multiple.resolved_regions[0]}
    for mode in ("single", "multiple"):
        start = time.perf_counter()
        scatter_jax.render(scene, scattering=mode).block_until_ready()
        result[f"{mode}_first_s"] = time.perf_counter() - start
        result[f"{mode}_s"] = timed(scene, scattering=mode)[1]
    result["ratio"] = result["multiple_s"] / result["single_s"]
    result["machine"] = f"{platform.processor() or platform.machine()}, JAX {jax.__version__} on {jax.default_backend()}"
    out.mkdir(parents=True, exist_ok=True)
    (out / "positional_height_fog_time.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result))


def seam(out: Path):
    with open(ROOT / "data" / "scenes" / "fig10_street.json", encoding="utf-8") as f:
        doc = json.load(f)
    doc["render"]["scattering"] = "multiple"
    doc["lights"] = doc["lights"][:1]
    doc["camera"].update(width=120, height=75)
    default = multiple_segmented.VIEW_UPSAMPLING
    rows = []
    try:
        for upsampling in (default, 2 * default):
            multiple_segmented.VIEW_UPSAMPLING = upsampling
            jax.clear_caches()
            scene = scatter_jax.load_scene(doc)
            part = (np.asarray(scatter_jax.render(scene)) -
                    np.asarray(scatter_jax.render(scene, scattering="single"))).mean(axis=-1)[40]
            part = part / part.max()
            column = int(np.argmin(np.diff(part)))
            # The drop over the four pixels across the steepest step.
            rows.append({"view_upsampling": upsampling, "column": column,
                         "drop_over_4_pixels": float(part[column - 1] - part[column + 3]),
                         "relative_drop": float(1.0 - part[column + 3] / part[column - 1])})
    finally:
        multiple_segmented.VIEW_UPSAMPLING = default
    out.mkdir(parents=True, exist_ok=True)
    (out / "positional_height_fog_seam.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(json.dumps(rows))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spp", type=int, default=16384)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    parser.add_argument("--preset-time", action="store_true")
    parser.add_argument("--seam", action="store_true")
    args = parser.parse_args()
    if args.preset_time:
        preset_time(args.out)
        return
    if args.seam:
        seam(args.out)
        return
    results = []
    for name, doc in (("Fig. 10 street, one spot lamp", street()), ("dense height fog, point light", dense_point())):
        result = measure(name, doc, args.spp)
        print(json.dumps(result), flush=True)
        results.append(result)
    args.out.mkdir(parents=True, exist_ok=True)
    machine = f"{platform.processor() or platform.machine()}, JAX {jax.__version__} on {jax.default_backend()}"
    (args.out / "positional_height_fog.json").write_text(json.dumps({"machine": machine, "results": results},
                                                                    indent=2) + "\n")
    lines = [f"Machine: {machine}. Path tracer {args.spp} paths a pixel; the first multiple row is the default.", ""]
    for result in results:
        lines += [f"**{result['scene']}** (reference noise {result['reference_noise']:.1%}, path tracer "
                  f"{result['path_tracer_s']:.0f} s)", "",
                  "| render | image mean / path tracer | rel. RMSE, noise out | orders | time (s) |",
                  "|---|---|---|---|---|"]
        for row in result["rows"]:
            lines.append(f"| {row['variant']} | {row['mean_over_reference']:.3f} | {row['rmse_noise_out']:.1%} | "
                         f"{row.get('orders', 1)} | {row['render_s']:.2f} |")
        lines.append("")
    (args.out / "positional_height_fog.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        main()
