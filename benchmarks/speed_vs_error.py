"""Speed against error: time per frame and relative RMSE against a converged float64 reference.

For each scene — the default sky (earth atmosphere over a height fog), the paper's Fig. 7 box fogs lit by the
sun, a point light and a spot light, and a thick box fog (optical thickness 10) — over sample counts, jitter on and off and interval
clipping on and off: median time per frame of `--repeats` renders after compilation (compile time apart),
the process's peak RSS for each scene (each scene runs in its own subprocess), and the relative RMSE against
the same scene rendered in float64 with `REFERENCE_SAMPLES` samples. Multiple scattering is added here when the
renderer has it.

    python benchmarks/speed_vs_error.py [--quick] [--out benchmarks/results]

Writes results.json, pareto.png (error against time, log–log) and speed_vs_error.md (included in README).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REFERENCE_SAMPLES = 4096
# (jitter, blur): plain segment centres; blue-noise jitter; blue-noise jitter with the bilateral blur.
VARIANTS = (("none", None), ("blue", None), ("blue", {"sigma": 1.5, "depth_sigma": 5.0}))


def scene_documents():
    def load(name, width, height, **camera):
        document = json.loads((ROOT / "data/scenes" / f"{name}.json").read_text())
        document["camera"].update(width=width, height=height, **camera)
        document.get("render", {}).pop("jitter", None)  # the variants below set jitter and blur
        document.get("render", {}).pop("blur", None)
        return document

    thick = load("box_fog", 96, 72, far=400.0)
    thick["media"][0].update(beta=0.1, absorption=0.0)  # optical thickness 10 across the box
    # far = 400 m gives the unclipped baseline (the whole near–far range) a finite range to march.
    return {"default_sky": load("default", 160, 90),
            "fig7a_directional": load("fig7a_directional", 96, 72, far=400.0),
            "fig7b_point": load("fig7b_point", 96, 72, far=400.0),
            "fig7c_spot": load("fig7c_spot", 96, 72, far=400.0),
            "thick_fog": thick}


def timed_render(scene, repeats, **options):
    """`(image, median s per frame of `repeats` renders after the first, compile s)`: the first render's
    time less that median."""
    import scatter_jax as sj

    start = time.perf_counter()
    image = sj.render(scene, **options).block_until_ready()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        sj.render(scene, **options).block_until_ready()
        times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return image, median, max(first - median, 0.0)


def worker(name, sample_counts, repeats):
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import scatter_jax as sj
    sys.path.insert(0, str(ROOT / "tests"))
    from helpers import relative_rmse  # tests/helpers.py: the one home of relative RMSE

    document = scene_documents()[name]
    reference = np.asarray(sj.render(sj.load_scene(document, dtype=jnp.float64), samples=REFERENCE_SAMPLES,
                                     chunk_rays=1024))  # small chunks: the reference does not set the peak RSS
    scene = sj.load_scene(document)  # float32, as users render
    rows = []
    for clipping in (True, False):
        for jitter, blur in VARIANTS:
            for samples in sample_counts:
                image, median, compile_s = timed_render(
                    scene, repeats, samples=samples, jitter=jitter, interval_clipping=clipping, blur=blur)
                rows.append({"scene": name, "samples": samples, "jitter": jitter, "blur": blur is not None,
                             "interval_clipping": clipping,
                             "scattering": "single", "time_s": median, "compile_s": compile_s,
                             "relative_rmse": float(relative_rmse(np.asarray(image, float), reference))})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps({"rows": rows, "peak_rss_gib": peak}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="three sample counts, three repeats")
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results"))
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--samples", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, [int(s) for s in args.samples.split(",")], args.repeats)
        return
    sample_counts = (8, 32, 128) if args.quick else (8, 16, 32, 64, 128, 256)
    repeats = args.repeats or (3 if args.quick else 5)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from render_times import machine_description

    results = {"machine": machine_description(), "reference_samples": REFERENCE_SAMPLES, "repeats": repeats,
               "scenes": {}}
    for name in scene_documents():
        done = subprocess.run([sys.executable, __file__, "--worker", name, "--samples",
                               ",".join(map(str, sample_counts)), "--repeats", str(repeats)],
                              capture_output=True, text=True, check=True)
        results["scenes"][name] = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"{name}: peak RSS {results['scenes'][name]['peak_rss_gib']:.2f} GiB", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    write_plot(results, out / "pareto.png")
    (out / "speed_vs_error.md").write_text(table(results))
    print(table(results))


def write_plot(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["scenes"])
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4))
    for ax, name in zip(axes, names):
        rows = results["scenes"][name]["rows"]
        for clipping in (True, False):
            for (jitter, blur), style in zip(VARIANTS, ("-o", "--s", ":^")):
                sel = [r for r in rows if r["interval_clipping"] == clipping and r["jitter"] == jitter
                       and r["blur"] == (blur is not None)]
                ax.loglog([1e3 * r["time_s"] for r in sel], [100 * r["relative_rmse"] for r in sel], style,
                          label=f"clip {'on' if clipping else 'off'}, jitter {jitter}{' + blur' if blur else ''}")
                for r in sel:
                    ax.annotate(str(r["samples"]), (1e3 * r["time_s"], 100 * r["relative_rmse"]), fontsize=6)
        ax.set_title(name)
        ax.set_xlabel("time per frame (ms)")
        ax.set_ylabel("relative RMSE (%)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(f"Speed against error (single scattering). {results['machine']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(results):
    lines = [f"Machine: {results['machine']}. Median of {results['repeats']} frames after compilation; error: "
             f"relative RMSE against float64 at {results['reference_samples']} samples.", ""]
    for name, scene in results["scenes"].items():
        lines += [f"**{name}** (peak RSS {scene['peak_rss_gib']:.2f} GiB)", "",
                  "| samples | clipping | jitter | blur | time (ms) | compile (s) | rel. RMSE (%) |",
                  "|---|---|---|---|---|---|---|"]
        for r in scene["rows"]:
            lines.append(f"| {r['samples']} | {'on' if r['interval_clipping'] else 'off'} | {r['jitter']} | "
                         f"{'yes' if r['blur'] else 'no'} | "
                         f"{1e3 * r['time_s']:.1f} | {r['compile_s']:.1f} | {100 * r['relative_rmse']:.3f} |")
        lines.append("")
        claim = paper_claim(scene["rows"])
        if claim:
            lines += [claim, ""]
    return "\n".join(lines)


def paper_claim(rows):
    """The paper's claim (Table I): 64 samples with blur match 256 without, faster."""
    def pick(samples, jitter, blur):
        for r in rows:
            if (r["samples"], r["jitter"], r["blur"], r["interval_clipping"]) == (samples, jitter, blur, True):
                return r
    blurred, plain = pick(64, "blue", True), pick(256, "none", False)
    if not (blurred and plain):
        return None
    holds = blurred["relative_rmse"] <= plain["relative_rmse"] and blurred["time_s"] < plain["time_s"]
    return (f"Paper's claim (64 samples + blur ≈ 256 without, faster): 64 + blue jitter + blur "
            f"{100 * blurred['relative_rmse']:.3f}% in {1e3 * blurred['time_s']:.1f} ms; 256 plain "
            f"{100 * plain['relative_rmse']:.3f}% in {1e3 * plain['time_s']:.1f} ms: "
            f"{'holds' if holds else 'does not hold'} here.")


if __name__ == "__main__":
    main()
