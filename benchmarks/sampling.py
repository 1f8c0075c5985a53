"""The paper's sampling strategy, measured: samples × jitter × blur on the Fig. 7 scenes (directional, point, spot).

For each scene (`speed_vs_error.scene_documents`: the presets at 96×72, far = 400 m, their own jitter and
blur removed), every combination of 16/64/256 samples, jitter none/blue and blur off / the paper's blur
(Eq. 23–24: `{"sigma": 1.0, "depth_sigma": 10.0}`, the presets' own) / the same blur demodulated by the light
guide (`"light_sigma": 0.5`, see scatter_jax/blur.py) is rendered in float32 at supersample 1, as the
presets render. Each row gives the median time per frame of `--repeats` renders after a first (compiling)
one, and the relative RMSE against a converged render: float64, 4096 samples, no jitter, the same
supersample (so that the error is that of the sampling along the rays, not of pixel aliasing), checked
against 2048 samples. The error is given over all pixels and without the 3×3 around the brightest
reference pixel (the light, when it is in view), the issue's measure.

The script then says, per scene and blur, whether the paper's claim holds here: 64 samples with blue-noise
jitter and blur at no more error than 256 samples without jitter or blur, and faster.

    python benchmarks/sampling.py [--quick] [--repeats 5] [--out benchmarks/results]

Writes sampling.json and sampling.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from render_times import machine_description  # noqa: E402
from speed_vs_error import scene_documents, timed_render  # noqa: E402

SCENES = ("fig7a_directional", "fig7b_point", "fig7c_spot")
REFERENCE_SAMPLES, CHECK_SAMPLES = 4096, 2048
PAPER_BLUR = {"sigma": 1.0, "depth_sigma": 10.0}
BLURS = {"off": None, "paper": PAPER_BLUR, "guided": dict(PAPER_BLUR, light_sigma=0.5)}


def errors(image, reference, mask):
    """Relative RMSE over all pixels and over `mask`."""
    import numpy as np

    def rmse(a, b):
        return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))

    return rmse(image, reference), rmse(image[mask], reference[mask])


def without_brightest(reference):
    import numpy as np

    luminance = reference.sum(axis=-1)
    i, j = np.unravel_index(np.argmax(luminance), luminance.shape)
    mask = np.ones(luminance.shape, bool)
    mask[max(i - 1, 0): i + 2, max(j - 1, 0): j + 2] = False
    return mask


def measure(name, sample_counts, repeats):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import scatter_jax as sj

    document = scene_documents()[name]
    exact = sj.load_scene(document, dtype=jnp.float64)
    start = time.perf_counter()
    reference = np.asarray(sj.render(exact, samples=REFERENCE_SAMPLES, chunk_rays=1024), float)
    reference_s = time.perf_counter() - start
    check = np.asarray(sj.render(exact, samples=CHECK_SAMPLES, chunk_rays=1024), float)
    mask = without_brightest(reference)
    convergence = errors(check, reference, mask)
    scene = sj.load_scene(document)  # float32, as users render
    rows = []
    for blur_name, blur in BLURS.items():
        for jitter in ("none", "blue"):
            for samples in sample_counts:
                image, median, compile_s = timed_render(scene, repeats, samples=samples, jitter=jitter, blur=blur)
                rmse, masked = errors(np.asarray(image, float), reference, mask)
                rows.append({"samples": samples, "jitter": jitter, "blur": blur_name, "time_s": median,
                             "compile_s": compile_s, "relative_rmse": rmse,
                             "relative_rmse_masked": masked})
                print(name, json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return {"rows": rows, "reference_s": reference_s,
            "convergence": {"relative_rmse": convergence[0], "relative_rmse_masked": convergence[1]},
            "size": [document["camera"]["width"], document["camera"]["height"]]}


def pick(rows, samples, jitter, blur):
    return next(r for r in rows if (r["samples"], r["jitter"], r["blur"]) == (samples, jitter, blur))


def claims(rows):
    """Per blur: does 64 samples + blue jitter + blur reach the error of 256 plain samples, faster?"""
    plain = pick(rows, 256, "none", "off")
    out = {}
    for blur in ("paper", "guided"):
        blurred = pick(rows, 64, "blue", blur)
        faster = blurred["time_s"] < plain["time_s"]
        out[blur] = {key: bool(blurred[key] <= plain[key] and faster)
                     for key in ("relative_rmse", "relative_rmse_masked")}
        out[blur]["faster"] = bool(faster)
    return out


def verdict(name, rows):
    plain = pick(rows, 256, "none", "off")
    parts = []
    for blur, label in (("paper", "the paper's blur"), ("guided", "the guided blur")):
        blurred = pick(rows, 64, "blue", blur)
        holds = claims(rows)[blur]
        away = ""
        if holds["relative_rmse"] != holds["relative_rmse_masked"]:
            away = f" (away from the light it {'holds' if holds['relative_rmse_masked'] else 'does not'})"
        parts.append(
            f"with {label}, 64 samples take {1e3 * blurred['time_s']:.1f} ms at "
            f"{100 * blurred['relative_rmse']:.2f}% ({100 * blurred['relative_rmse_masked']:.2f}% away from the "
            f"light) against {1e3 * plain['time_s']:.1f} ms at {100 * plain['relative_rmse']:.2f}% "
            f"({100 * plain['relative_rmse_masked']:.2f}%) for 256 plain samples: the claim "
            f"{'holds' if holds['relative_rmse'] else 'does not hold'}{away}")
    return f"**{name}**: " + "; ".join(parts) + "."


def table(results):
    lines = [f"Machine: {results['machine']} (loaded; medians of {results['repeats']} frames after compilation). "
             f"Error: relative RMSE against float64 at {REFERENCE_SAMPLES} samples without jitter, over all "
             f"pixels / without the 3×3 around the brightest pixel. Blur: paper = "
             f"`{json.dumps(PAPER_BLUR)}`, guided = the same with `\"light_sigma\": 0.5`.", ""]
    for name, scene in results["scenes"].items():
        c = scene["convergence"]
        lines += [f"**{name}** ({scene['size'][0]}×{scene['size'][1]}; the reference took "
                  f"{scene['reference_s']:.0f} s; {CHECK_SAMPLES} against {REFERENCE_SAMPLES} samples: "
                  f"{100 * c['relative_rmse']:.4f}% / {100 * c['relative_rmse_masked']:.4f}%)", "",
                  "| samples | jitter | blur | time (ms) | compile (s) | rel. RMSE (%) | without light (%) |",
                  "|---|---|---|---|---|---|---|"]
        for r in scene["rows"]:
            lines.append(f"| {r['samples']} | {r['jitter']} | {r['blur']} | {1e3 * r['time_s']:.1f} | "
                         f"{r['compile_s']:.1f} | {100 * r['relative_rmse']:.3f} | "
                         f"{100 * r['relative_rmse_masked']:.3f} |")
        lines += ["", verdict(name, scene["rows"]), ""]
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="16 and 64 samples, one scene, two repeats")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    args = parser.parse_args()
    sample_counts = (16, 64, 256)
    scenes = SCENES
    repeats = args.repeats
    if args.quick:
        scenes, repeats = ("fig7b_point",), 2
    results = {"machine": machine_description(), "repeats": repeats, "reference_samples": REFERENCE_SAMPLES,
               "blurs": BLURS, "scenes": {}}
    for name in scenes:
        results["scenes"][name] = measure(name, sample_counts, repeats)
        results["scenes"][name]["claim_holds"] = claims(results["scenes"][name]["rows"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    suffix = "_quick" if args.quick else ""
    (out / f"sampling{suffix}.json").write_text(json.dumps(results, indent=2))
    (out / f"sampling{suffix}.md").write_text(table(results))
    print(table(results))


if __name__ == "__main__":
    main()
