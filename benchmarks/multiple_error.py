"""Error report of the multiple-scattering methods against converged path-traced references (issue 5, item 5).

Box fog [−50, 50]³ m seen from outside (camera at (0, −120, 10) looking at the centre), lit by a directional
light (to_light (0.3, −0.5, 0.8), irradiance 1), for optical thickness τ = σ_t · 100 m ∈ {0.3, 1, 3, 10} ×
albedo ∈ {0.5, 0.9, 0.99} × HG g ∈ {0, 0.5, 0.8}, at WIDTH×HEIGHT pixels (small, so that references are
affordable). Methods, all with 128 samples and supersample 2, float32:

- `single`: single scattering only;
- `segmented-1` … `segmented-4`: the segmented method with exactly 1 (= single) to 4 orders (`tail: false`);
- `segmented`: the default (`orders: 0` resolved per scene, geometric tail on);
- `lut`: Hillaire's LUT method, where `multiple_lut.build` gives box fog a source (else left out).

Relative RMSE over all pixels and channels against `pathtrace(scene, REFERENCE_SPP, supersample=2)`; the
reference's own noise (its estimated relative RMSE) is reported with it, so an error near it is noise.
References are cached in `benchmarks/results/multiple_error_references.npz` with their scene parameters, so a
rerun of the methods is quick (`--refresh` recomputes them). Time per frame: the median of `REPEATS` renders
after a warm-up (wall clock, on the CPU the table names). Writes multiple_error.json, .md and
docs/multiple_error.png. Usage: `python benchmarks/multiple_error.py [--refresh]`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import scatter_jax as sj
from scatter_jax.integrate._pathtrace import pathtrace_layers

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from helpers import relative_rmse  # noqa: E402  (tests/helpers.py: the one home of relative RMSE)
from render_times import machine_description  # noqa: E402  (benchmarks/ is the script's folder)

RESULTS = ROOT / "benchmarks" / "results"
TAUS = (0.3, 1.0, 3.0, 10.0)
ALBEDOS = (0.5, 0.9, 0.99)
GS = (0.0, 0.5, 0.8)
WIDTH, HEIGHT = 16, 12
REFERENCE_SPP = 32768
SAMPLES = 128
SUPERSAMPLE = 2
REPEATS = 3
SIDE_M = 100.0


def scene_document(tau, albedo, g):
    sigma_t = tau / SIDE_M
    return {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": WIDTH,
                       "height": HEIGHT},
            "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": albedo * sigma_t,
                       "absorption": (1.0 - albedo) * sigma_t, "phase": {"kind": "hg", "g": g}}],
            "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 1.0, 1.0]}],
            "render": {"samples": SAMPLES, "supersample": SUPERSAMPLE, "scattering": "multiple"}}


def key(tau, albedo, g):
    return f"tau{tau:g}_albedo{albedo:g}_g{g:g}"


def references(refresh):
    path = RESULTS / "multiple_error_references.npz"
    cached = {} if refresh or not path.exists() else dict(np.load(path))
    for tau in TAUS:
        for albedo in ALBEDOS:
            for g in GS:
                k = key(tau, albedo, g)
                params = np.array([tau, albedo, g, WIDTH, HEIGHT, REFERENCE_SPP, SUPERSAMPLE], float)
                if k in cached and np.array_equal(cached.get(k + "_params"), params):
                    continue
                scene = sj.load_scene(scene_document(tau, albedo, g), dtype=jnp.float32)
                start = time.perf_counter()
                layers = pathtrace_layers(scene, REFERENCE_SPP, supersample=SUPERSAMPLE)
                image = np.asarray(layers["radiance"], float)
                noise = float(np.sqrt(np.asarray(layers["variance"], float).mean()) / np.sqrt(np.mean(image ** 2)))
                print(f"reference {k}: noise {noise:.4f}, {time.perf_counter() - start:.1f} s", flush=True)
                cached[k] = image
                cached[k + "_params"] = params
                cached[k + "_noise"] = np.array(noise)
                np.savez_compressed(path, **cached)
    return cached


def timed(scene, **options):
    image = np.asarray(sj.render(scene, **options), float)
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        sj.render(scene, **options).block_until_ready()
        times.append(time.perf_counter() - start)
    return image, statistics.median(times)


def methods(scene):
    listing = {"single": dict(scattering="single")}
    for orders in (1, 2, 3, 4):
        listing[f"segmented-{orders}"] = dict(multiple={"orders": orders, "tail": False})
    listing["segmented"] = dict(multiple={})
    from scatter_jax.multiple import _lut as multiple_lut

    lut_scene = sj.scene.with_render_options(scene, multiple={"method": "lut"})
    media = tuple(medium.prepare() for medium in lut_scene.media)
    if multiple_lut.build(lut_scene, media, lut_scene.options.multiple):
        listing["lut"] = dict(multiple={"method": "lut"})
    return listing


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--refresh", action="store_true", help="recompute the path-traced references")
    args = parser.parse_args()
    refs = references(args.refresh)
    rows = []
    for tau in TAUS:
        for albedo in ALBEDOS:
            for g in GS:
                k = key(tau, albedo, g)
                scene = sj.load_scene(scene_document(tau, albedo, g), dtype=jnp.float32)
                reference = refs[k]
                row = {"tau": tau, "albedo": albedo, "g": g, "reference_noise": float(refs[k + "_noise"]),
                       "resolved_orders": scene.options.multiple.resolved[0], "error": {}, "time_s": {}}
                for name, options in methods(scene).items():
                    image, seconds = timed(scene, samples=SAMPLES, supersample=SUPERSAMPLE, **options)
                    row["error"][name] = relative_rmse(image, reference)
                    row["time_s"][name] = seconds
                print(k, {n: round(e, 4) for n, e in row["error"].items()}, flush=True)
                rows.append(row)
    names = list(rows[0]["error"])
    summary = {"width": WIDTH, "height": HEIGHT, "samples": SAMPLES, "supersample": SUPERSAMPLE,
               "reference_spp": REFERENCE_SPP, "methods": names, "rows": rows}
    (RESULTS / "multiple_error.json").write_text(json.dumps(summary, indent=1))
    lines = [f"Relative RMSE against the path tracer ({REFERENCE_SPP} spp, its own noise in the 'ref. noise' "
             f"column), box fog {WIDTH}×{HEIGHT}, {SAMPLES} samples, supersample {SUPERSAMPLE}; time per frame "
             f"(median wall clock, {machine_description()}) in the last columns.", "",
             "| τ | albedo | g | ref. noise | orders (auto) | " + " | ".join(names) + " | "
             + " | ".join(f"t {n} (ms)" for n in ("single", "segmented")) + " |",
             "|" + "---|" * (5 + len(names) + 2)]
    for row in rows:
        lines.append(f"| {row['tau']:g} | {row['albedo']:g} | {row['g']:g} | {row['reference_noise']:.3f} | "
                     f"{row['resolved_orders']} | " + " | ".join(f"{row['error'][n]:.3f}" for n in names)
                     + " | " + " | ".join(f"{1e3 * row['time_s'][n]:.0f}" for n in ("single", "segmented")) + " |")
    (RESULTS / "multiple_error.md").write_text("\n".join(lines) + "\n")
    plot(rows, names)


def plot(rows, names):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(GS), figsize=(4 * len(GS), 3.6), sharey=True)
    for ax, g in zip(axes, GS):
        for name in names:
            for albedo, style in zip(ALBEDOS, (":", "--", "-")):
                picked = [r for r in rows if r["g"] == g and r["albedo"] == albedo]
                ax.plot([r["tau"] for r in picked], [r["error"][name] for r in picked], style, marker="o",
                        markersize=3, color=f"C{names.index(name)}",
                        label=name if albedo == ALBEDOS[-1] else None)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.axhline(0.05, color="grey", linewidth=0.8)
        ax.set_title(f"HG g = {g:g} (albedo 0.5 dotted, 0.9 dashed, 0.99 solid)", fontsize=8)
        ax.set_xlabel("optical thickness τ of the 100 m box")
    axes[0].set_ylabel("relative RMSE vs path tracer")
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "multiple_error.png", dpi=120)


if __name__ == "__main__":
    main()
