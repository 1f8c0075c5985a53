"""How σ(β) and σ(g) scale with image noise and resolution (box fog, β and g free, relative Gaussian noise).

For each resolution W×H and noise level s, the box-fog scene (data/scenes/box_fog.json) is rendered, noise
× (1 + s·n) is added (n ~ N(0, 1), seed fixed), and `fitting.fit` (weights 1/σ, i.e. the Laplace
approximation of `fitting.uncertainty`'s posterior) gives the optimum and its Gauss–Newton σ. One point is
checked by MCMC (emcee, `fitting.uncertainty`): the posterior's 16–84% half-width against the Laplace σ.
A few noise realisations at that point check that the Laplace σ matches the scatter of the optimum.
Writes docs/uncertainty_noise_resolution.png and a JSON table (--json).

    python examples/study_noise_resolution.py            # about 5–10 minutes on 2 CPU cores
    python examples/study_noise_resolution.py --quick    # two resolutions, three noise levels, short MCMC
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import fitting  # noqa: E402
import scatter_jax as sj  # noqa: E402
from fitting import uncertainty as U  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "data" / "scenes" / "box_fog.json"
TRUTH = {"beta": 0.015, "g": 0.55}
FREE = ("beta", "g")


def scene_at(width, height, samples):
    document = json.loads(SCENE.read_text())
    document["camera"].update(width=width, height=height)
    document["render"]["samples"] = samples
    return sj.load_scene(document, dtype=jnp.float64)


def noisy_target(scene, level, seed):
    clean = np.asarray(sj.render(scene), float)
    return clean * (1 + level * np.random.default_rng(seed).standard_normal(clean.shape))


def laplace_fit(scene, target, level):
    posterior = U.LogPosterior(scene, target, FREE, noise=U.Noise(level, "relative"))
    result = fitting.fit(scene, target, FREE, weights=posterior.fit_weights(), init={"beta": 0.01, "g": 0.3})
    return result, posterior


def mcmc_check(scene, target, level, walkers, steps, seed=0):
    result, posterior = laplace_fit(scene, target, level)
    sampler = U.make_sampler(posterior, walkers)
    centre = [result.params[n] for n in FREE]
    start = U.initial_walkers(posterior, centre, [0.5 * result.std[n] for n in FREE], walkers, seed=seed)
    began = time.perf_counter()
    import emcee

    sampler.run_mcmc(emcee.State(start, random_state=np.random.RandomState(seed).get_state()), steps,
                     progress=True)
    elapsed = time.perf_counter() - began
    tau = U.autocorr_time(sampler.get_chain())
    flat = sampler.get_chain(discard=U.burn_in(tau, steps), flat=True)
    out = {"steps": steps, "walkers": walkers, "tau": tau.tolist(), "time_s": elapsed,
           "log_prob_per_s": posterior.evaluations / posterior.eval_time_s,
           "acceptance": float(np.mean(sampler.acceptance_fraction))}
    for i, n in enumerate(FREE):
        p16, p50, p84 = np.percentile(flat[:, i], [16, 50, 84])
        out[n] = {"median": p50, "half_width": (p84 - p16) / 2, "std": float(np.std(flat[:, i])),
                  "laplace_std": result.std[n], "optimum": result.params[n]}
    return out


def slope(x, y):
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--plot", default=str(ROOT / "docs" / "uncertainty_noise_resolution.png"))
    p.add_argument("--json", default=str(ROOT / "out" / "uncertainty_noise_resolution.json"))
    args = p.parse_args()
    sizes = [(16, 12), (32, 24)] if args.quick else [(16, 12), (32, 24), (64, 48)]
    levels = [0.005, 0.02, 0.08] if args.quick else [0.005, 0.01, 0.02, 0.05, 0.1]
    check_size, check_level = (32, 24), 0.02
    realisations = 3 if args.quick else 8
    rows = []
    for width, height in sizes:
        scene = scene_at(width, height, args.samples)
        for level in levels:
            result, posterior = laplace_fit(scene, noisy_target(scene, level, seed=1), level)
            row = {"width": width, "height": height, "pixels": posterior.n_pixels, "noise": level,
                   "converged": bool(result.converged), "time_s": result.time_s,
                   **{f"{n}": result.params[n] for n in FREE}, **{f"std_{n}": result.std[n] for n in FREE}}
            rows.append(row)
            print(f"{width}×{height} noise {level:g}: β = {row['beta']:.6g} ± {row['std_beta']:.3g}, "
                  f"g = {row['g']:.5f} ± {row['std_g']:.3g} ({result.time_s:.1f} s)")

    # Calibration: the Laplace σ against the scatter of the optimum over noise realisations.
    scene = scene_at(*check_size, args.samples)
    estimates, stds = [], []
    for seed in range(100, 100 + realisations):
        result, _ = laplace_fit(scene, noisy_target(scene, check_level, seed), check_level)
        estimates.append([result.params[n] for n in FREE])
        stds.append([result.std[n] for n in FREE])
    estimates, stds = np.asarray(estimates), np.asarray(stds)
    calibration = {n: {"scatter": float(np.std(estimates[:, i], ddof=1)), "mean_laplace_std": float(stds[:, i].mean()),
                       "mean_error": float(estimates[:, i].mean() - TRUTH[n]), "realisations": realisations}
                   for i, n in enumerate(FREE)}
    print("calibration:", json.dumps(calibration))

    check = mcmc_check(scene, noisy_target(scene, check_level, seed=1), check_level, walkers=16,
                       steps=400 if args.quick else 2000)
    print("MCMC check:", json.dumps(check, default=float))

    fits = {}
    for (width, height) in sizes:
        sel = [r for r in rows if r["width"] == width]
        fits[f"{width}x{height}"] = {n: slope([r["noise"] for r in sel], [r[f"std_{n}"] for r in sel]) for n in FREE}
    by_pixels = {}
    for level in levels:
        sel = [r for r in rows if r["noise"] == level]
        by_pixels[str(level)] = {n: slope([r["pixels"] for r in sel], [r[f"std_{n}"] for r in sel]) for n in FREE}
    summary = {"rows": rows, "slope_vs_noise": fits, "slope_vs_pixels": by_pixels, "calibration": calibration,
               "mcmc_check": {"size": list(check_size), "noise": check_level, **check}}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(summary, indent=2, default=float) + "\n")
    print("log-log slope of σ against noise:", json.dumps(fits))
    print("log-log slope of σ against pixel count:", json.dumps(by_pixels))

    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    markers = ["o", "s", "^", "D"]
    for k, (width, height) in enumerate(sizes):
        sel = [r for r in rows if r["width"] == width]
        noise = [r["noise"] for r in sel]
        axes[0].loglog(noise, [r["std_beta"] / TRUTH["beta"] for r in sel], marker=markers[k],
                       label=f"{width}×{height}")
        axes[1].loglog(noise, [r["std_g"] for r in sel], marker=markers[k], label=f"{width}×{height}")
    for ax, n in ((axes[0], "beta"), (axes[1], "g")):
        value = check[n]["half_width"] / (TRUTH["beta"] if n == "beta" else 1.0)
        ax.loglog([check_level], [value], "k*", ms=14, mfc="none", label="MCMC 16–84% half-width")
        value = calibration[n]["scatter"] / (TRUTH["beta"] if n == "beta" else 1.0)
        ax.loglog([check_level], [value], "rx", ms=10, label=f"scatter over {realisations} noise draws")
        ax.set_xlabel("relative noise per pixel s")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("σ(β) / β (Laplace)")
    axes[1].set_ylabel("σ(g) (Laplace)")
    axes[0].set_title("σ(β)/β ∝ s (slope ≈ %.2f)" % np.mean([f["beta"] for f in fits.values()]))
    axes[1].set_title("σ(g) ∝ s (slope ≈ %.2f)" % np.mean([f["g"] for f in fits.values()]))
    for level in levels:
        sel = [r for r in rows if r["noise"] == level]
        axes[2].loglog([r["pixels"] for r in sel], [r["std_beta"] / TRUTH["beta"] / level for r in sel], "o-",
                       label=f"β, s={level:g}")
    for level in levels[:1]:
        sel = [r for r in rows if r["noise"] == level]
        axes[2].loglog([r["pixels"] for r in sel], [r["std_g"] / level for r in sel], "s--", color="gray",
                       label=f"g, s={level:g}")
    pixels = np.asarray(sorted({r["pixels"] for r in rows}), float)
    ref = rows[0]["std_beta"] / TRUTH["beta"] / rows[0]["noise"] * np.sqrt(pixels[0] / pixels)
    axes[2].loglog(pixels, ref, "k:", label="∝ N^-1/2")
    axes[2].set_xlabel("pixel values used N (3 per pixel)")
    axes[2].set_ylabel("σ / s")
    axes[2].set_title("σ ∝ N^%.2f (β), N^%.2f (g)" % (np.mean([f["beta"] for f in by_pixels.values()]),
                                                      np.mean([f["g"] for f in by_pixels.values()])))
    axes[2].grid(True, which="both", alpha=0.3)
    axes[2].legend(fontsize=7, ncol=2)
    fig.suptitle("Box fog, β and g free, relative Gaussian noise: Laplace σ from fitting.fit", fontsize=10)
    fig.tight_layout()
    Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.plot, dpi=110)
    print(f"wrote {args.plot} and {args.json}")


if __name__ == "__main__":
    main()
