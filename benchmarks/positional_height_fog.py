"""What a point or spot light's multiple scattering in a height fog would add, which `"multiple"` leaves out
(no method computes it there; loading such a scene warns): the project's path tracer, all orders against one
bounce, and the render's relative RMSE against all orders.

Two scenes, 24×15 pixels, 128 samples, supersample 2, float64, no geometry (the path tracer's ground is black):
the Fig. 10 street's fog (data/scenes/fig10_street.json, σ_s = 0.018 m⁻¹ at the ground, scale height 30 m,
Cornette–Shanks 0.5) with its first spot lamp, and a denser height fog (σ_s = 0.06 m⁻¹, HG 0.5) around a point
light of range 10 m. Means and RMSE over all pixels but the 3×3 around the brightest reference pixel. Writes
benchmarks/results/positional_height_fog.{json,md}. Usage:
    python benchmarks/positional_height_fog.py [--spp 16384]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax  # noqa: E402
from scatter_jax.pathtrace import pathtrace_layers  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RENDER = {"scattering": "multiple", "samples": 128, "supersample": 2}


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


def measure(name: str, doc: dict, spp: int) -> dict:
    with warnings.catch_warnings():  # the warning that this measures what is left out
        warnings.simplefilter("ignore")
        scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    start = time.perf_counter()
    full = pathtrace_layers(scene, spp, seed=1)
    one = pathtrace_layers(scene, spp, max_bounces=1, seed=2)
    seconds = time.perf_counter() - start
    reference, single_reference = np.asarray(full["radiance"]), np.asarray(one["radiance"])
    rendered = np.asarray(scatter_jax.render(scene))
    keep = np.ones(reference.shape[:2], bool)
    i, j = np.unravel_index(np.argmax(reference.sum(-1)), reference.shape[:2])
    keep[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2] = False
    norm = float(np.sqrt(np.mean(reference[keep] ** 2)))

    def rmse(image):
        return float(np.sqrt(np.mean((image[keep] - reference[keep]) ** 2)) / norm)

    noise = float(np.sqrt(np.mean(np.asarray(full["variance"])[keep]))) / norm
    return {"scene": name, "spp": spp, "path_tracer_s": seconds, "reference_noise": noise,
            "all_orders_over_one_bounce": float(reference[keep].mean() / single_reference[keep].mean()),
            "render_over_one_bounce": float(rendered[keep].mean() / single_reference[keep].mean()),
            "rmse_render": rmse(rendered),
            # The reference's own noise taken out in quadrature (as the tests do).
            "rmse_render_noise_out": float(np.sqrt(max(rmse(rendered) ** 2 - noise ** 2, 0.0)))}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spp", type=int, default=16384)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    rows = []
    for name, doc in (("Fig. 10 street, one spot lamp", street()), ("dense height fog, point light", dense_point())):
        row = measure(name, doc, args.spp)
        print(json.dumps(row), flush=True)
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "positional_height_fog.json").write_text(json.dumps(rows, indent=2) + "\n")
    lines = ["| scene | path tracer: all orders / one bounce (image mean) | render / one bounce (mean) | "
             "`\"multiple\"` (single only): rel. RMSE, noise out | reference noise |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['all_orders_over_one_bounce']:.2f} | {r['render_over_one_bounce']:.3f} | "
                     f"{r['rmse_render_noise_out']:.1%} | {r['reference_noise']:.1%} |")
    (args.out / "positional_height_fog.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
