"""The bias of fitting single scattering to a multiply-scattered image: emcee posteriors of β and g, over τ.

Issue 16 (c). For each optical thickness τ along the view (through the middle of a 100 m box fog, HG g = 0.6,
single-scattering albedo 0.9, the sun of data/scenes/box_fog.json), the target is the project's
multiple-scattering render (`"scattering": "multiple"`, the default segmented method, grid 4, all 32 orders)
at the true β and g, plus Gaussian noise of σ = 1% of the image's mean radiance on every pixel value (numpy seed 0). The
absorption is fixed at its true value; β and g are free. Each target is sampled twice with emcee through
`fitting.uncertainty.LogPosterior` (one jitted, vmapped render per half-ensemble): with the model rendering
single scattering, and with the model rendering multiple scattering (its orders chosen for the whole prior
box, `fitting.structure`, so the chain compiles once for it). Priors: β log-uniform on [β/4, 4β], g uniform
on [−0.9, 0.95], for both models.

emcee samples u = (ln β, ln(1 − g)) (the prior kept in (β, g) by the Jacobian): multiple scattering sees
mostly β(1 − g), so its posterior is a ridge (correlation 0.999) curved in (β, g) and nearly straight in u,
where the affine-invariant moves mix it (τ 8 instead of 30–40 in (β, g), at 12×9). The walkers start around
each model's posterior mode, found from 0.5·β and g = 0.3 by a compass search and Newton steps on the
log-posterior itself (`find_mode`: no gradients), spread by its central-difference covariance; the first
`--burn` steps are discarded. Moves: emcee's differential evolution (80%) and its snooker variant (20%).
After `--steps` steps a chain whose
kept length is under 50 τ (emcee's `get_autocorr_time`, quiet) is extended by `--steps` more, up to
`--max-steps`; the JSON says, per chain, the steps, the walkers, τ, the effective sample size and whether
it reached 50 τ.

Reported per τ and model: the posterior mean ± σ of β and g and the offset (mean − truth)/σ, in the
posterior's own σ. The multiple-scattering model is the target's own renderer (the same grid and samples; its
orders are those `fitting.structure` chooses for the prior box, the target has all 32), so its row tests the
sampler and the order choice, not the renderer's accuracy against a reference (docs/multiple_validation.md).
Why all 32 orders in the target: the orders chosen when a scene is loaded (tolerance 3%) give 2 at τ = 0.3,
and that image is 0.7% darker than the converged one, ~12 of its own σ here; a model with more orders then
sits +4.5σ off in β (measured at 12×9).

Writes benchmarks/results/bias_study.json and docs/bias_study.png.

    python examples/bias_single_vs_multiple.py            # about 15 min on 2 shared CPU cores
    python examples/bias_single_vs_multiple.py --quick    # a smaller, shorter run, to try it
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax as sj  # noqa: E402
from fitting import uncertainty as U  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("single", "multiple")
NAMES = ("beta", "g")
LENGTH = 100.0  # m: the view ray's path through the box's middle (the camera looks at its centre)


@dataclass
class Config:
    taus: tuple = (0.3, 0.75, 1.5, 3.0)
    g: float = 0.6
    albedo: float = 0.9
    width: int = 12
    height: int = 9
    samples: int = 16
    grid: int = 4                    # voxels per axis of the segmented method (target and model alike)
    coordinates: str = "reduced"     # the sampler's: "reduced" (ln β, ln(1 − g)) or "linear" (β, g)
    target_orders: int = 32          # the target's orders: all of them (the cap), not the 3% load-time choice
    noise: float = 0.01              # σ per pixel value, as a fraction of the target image's mean
    beta_factor: float = 4.0         # β prior: log-uniform on [β/f, f·β]
    g_prior: tuple = (-0.9, 0.95)
    walkers: int = 8
    steps: int = 250
    burn: int = 50
    max_steps: int = 500
    factor: float = 50.0             # converged: kept steps ≥ factor·τ
    seed: int = 0
    start: dict = field(default_factory=lambda: {"beta": 0.5, "g": 0.3})  # fit start: β as a fraction of truth


def true_beta(tau, albedo):
    """β (scattering) whose extinction β/albedo gives optical thickness τ along the LENGTH m view path."""
    return albedo * tau / LENGTH


def scene_document(config: Config, tau: float, scattering: str) -> dict:
    beta = true_beta(tau, config.albedo)
    return {
        "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 50,
                   "width": config.width, "height": config.height},
        "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": beta,
                   "absorption": beta * (1 - config.albedo) / config.albedo, "rho": 1.0,
                   "phase": {"kind": "hg", "g": config.g}}],
        "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
        "render": {"samples": config.samples, "scattering": scattering, "supersample": 1, "jitter": "none",
                   "multiple": {"grid": config.grid}},
    }


def make_target(config: Config, tau: float):
    """The multiple-scattering render at the truth with `target_orders` orders, its noisy copy and σ
    (absolute, per pixel value)."""
    document = scene_document(config, tau, "multiple")
    document["render"]["multiple"]["orders"] = config.target_orders
    scene = sj.load_scene(document, dtype=jnp.float64)
    clean = np.asarray(sj.render(scene), float)
    sigma = config.noise * float(np.mean(clean))
    rng = np.random.default_rng(config.seed + int(round(1000 * tau)))
    return clean, clean + sigma * rng.standard_normal(clean.shape), sigma, sj.render_metadata(scene)


def chain_stats(chain, burn, factor):
    """Mean, σ, τ, ESS per parameter from the kept part of a (steps, walkers, P) chain."""
    import emcee

    kept = chain[burn:]
    tau = np.asarray(emcee.autocorr.integrated_time(kept, quiet=True), float)
    flat = kept.reshape(-1, kept.shape[-1])
    return {"mean": flat.mean(axis=0), "std": flat.std(axis=0, ddof=1), "tau": tau,
            "ess": flat.shape[0] / tau, "kept_steps": kept.shape[0],
            "converged": bool(np.all(kept.shape[0] >= factor * tau)), "flat": flat}


OFFSETS = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, -1], [1, -1], [-1, 1]], float)


def find_mode(log_prob, start, step=(0.25, 0.1), max_iterations=300, newton=6):
    """The maximum of `log_prob` ((n, 2) → (n,), the sampler's coordinates) and its covariance there, with
    no gradients (the forward-mode Jacobian through the segmented method is NaN in the thinnest fog here,
    τ = 0.3; see docs/fitting.md): a compass search over the 8 axis and diagonal neighbours until the step is
    1e-4, then Newton steps on a central-difference gradient and Hessian (8 points each, at a step of about
    one σ once known), which walk the narrow ridge a compass search crawls along."""
    u = np.asarray(start, float)
    best = float(log_prob(np.vstack([u, u]))[0])
    step = np.asarray(step, float)
    iterations = 0
    while iterations < max_iterations and np.any(step > 1e-4):
        iterations += 1
        candidates = u + step * OFFSETS
        values = log_prob(candidates)
        k = int(np.argmax(values))
        if values[k] > best:
            u, best = candidates[k], float(values[k])
        else:
            step = step / 2
    h = np.array([1e-3, 1e-3])
    covariance = np.diag(h ** 2)
    newton_steps = 0
    for _ in range(newton):
        f = dict(zip(["+0", "-0", "0+", "0-", "++", "--", "+-", "-+"], log_prob(u + h * OFFSETS)))
        gradient = np.array([(f["+0"] - f["-0"]) / (2 * h[0]), (f["0+"] - f["0-"]) / (2 * h[1])])
        hbb = (f["+0"] - 2 * best + f["-0"]) / h[0] ** 2
        hgg = (f["0+"] - 2 * best + f["0-"]) / h[1] ** 2
        hbg = (f["++"] - f["+-"] - f["-+"] + f["--"]) / (4 * h[0] * h[1])
        hessian = np.array([[hbb, hbg], [hbg, hgg]])
        if not (np.all(np.isfinite(hessian)) and np.all(np.linalg.eigvalsh(-hessian) > 0)):
            break  # at a prior edge, or not curved: keep the last covariance
        covariance = np.linalg.inv(-hessian)
        h = np.sqrt(np.diag(covariance))
        proposal = u + covariance @ gradient
        value = float(log_prob(np.vstack([proposal, proposal]))[0])
        if not value > best + 1e-6:
            break
        u, best, newton_steps = proposal, value, newton_steps + 1
    return u, covariance, {"compass_iterations": iterations, "newton_steps": newton_steps,
                           "log_posterior": best}


def _initial(log_prob, mode, covariance, walkers, seed):
    """Walkers from N(mode, covariance/4), each where `log_prob` is finite (inside the prior)."""
    rng = np.random.default_rng(seed)
    chol = np.linalg.cholesky(covariance / 4)
    out = []
    while len(out) < walkers:
        x = mode + rng.standard_normal((walkers, 2)) @ chol.T
        out.extend(x[np.isfinite(log_prob(x))])
    return np.asarray(out[:walkers])


def _reduced_coordinates(posterior):
    """The log-posterior in u = (ln β, ln(1 − g)), with the Jacobian |∂(β, g)/∂u| = β(1 − g) so that the
    prior stays the one stated in (β, g). Multiple scattering sees mostly β(1 − g) (the similarity relation):
    its posterior is a ridge curved in (β, g) and nearly straight in u, where emcee's affine-invariant moves
    mix it in a few steps. Returns (log_prob(u), θ → u, u → θ), each on arrays (..., 2)."""

    def from_u(u):
        u = np.asarray(u, float)
        return np.stack([np.exp(u[..., 0]), 1.0 - np.exp(u[..., 1])], axis=-1)

    def to_u(theta):
        theta = np.asarray(theta, float)
        return np.stack([np.log(theta[..., 0]), np.log1p(-theta[..., 1])], axis=-1)

    def log_prob(u):
        u = np.asarray(u, float)
        out = posterior(from_u(u)) + u[:, 0] + u[:, 1]
        return np.where(np.isnan(out), -np.inf, out)

    return log_prob, to_u, from_u


def run_model(config: Config, tau: float, target, sigma, model: str, progress=False) -> dict:
    """One emcee run of β and g through the `model` scattering; the summary row and the kept samples."""
    import emcee

    began = time.perf_counter()
    beta0 = true_beta(tau, config.albedo)
    scene = sj.load_scene(scene_document(config, tau, model), dtype=jnp.float64)
    priors = {"beta": U.LogUniform(beta0 / config.beta_factor, beta0 * config.beta_factor),
              "g": U.Uniform(*config.g_prior)}
    noise = U.Noise(sigma, "absolute")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        posterior = U.LogPosterior(scene, target, NAMES, noise=noise, priors=priors)
    posterior.set_batch(config.walkers // 2)  # emcee proposes half the ensemble at a time: one compilation
    if config.coordinates == "reduced":
        log_prob, to_u, from_u = _reduced_coordinates(posterior)
    else:
        log_prob, to_u, from_u = posterior, (lambda x: np.asarray(x, float)), (lambda u: np.asarray(u, float))
    mode, covariance, search = find_mode(log_prob, to_u(np.array([config.start["beta"] * beta0, config.start["g"]])))
    initial = _initial(log_prob, mode, covariance, config.walkers, config.seed)
    moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
    sampler = emcee.EnsembleSampler(config.walkers, 2, log_prob, vectorize=True, moves=moves)
    sampling_began = time.perf_counter()
    state = sampler.run_mcmc(initial, config.steps, progress=progress)
    while True:
        stats = chain_stats(from_u(sampler.get_chain()), config.burn, config.factor)
        if stats["converged"] or sampler.iteration + config.steps > config.max_steps:
            break
        state = sampler.run_mcmc(state, config.steps, progress=progress)
    sampling_s = time.perf_counter() - sampling_began
    truth = np.asarray([beta0, config.g])
    row = {"model": model, "render": posterior.render_metadata,
           "steps": int(sampler.iteration), "walkers": config.walkers, "burn": config.burn,
           "acceptance": float(np.mean(sampler.acceptance_fraction)),
           "converged": stats["converged"], "compilations": posterior.traces,
           "coordinates": config.coordinates,
           "mode": {"at": dict(zip(NAMES, from_u(mode).tolist())), **search},
           "warnings": sorted({str(w.message) for w in caught}),
           "time_s": time.perf_counter() - began, "sampling_s": sampling_s,
           "log_prob_evaluations": posterior.evaluations}
    for i, name in enumerate(NAMES):
        mean, std = float(stats["mean"][i]), float(stats["std"][i])
        row[name] = {"truth": float(truth[i]), "mean": mean, "std": std, "offset_sigma": (mean - truth[i]) / std,
                     "relative_offset": (mean - truth[i]) / truth[i],
                     "tau": float(stats["tau"][i]), "ess": float(stats["ess"][i]),
                     # the posterior within 3σ of a prior bound: cut by the prior, not by the image
                     "at_prior_edge": bool(min(mean - posterior.lower[i], posterior.upper[i] - mean) < 3 * std)}
    row["steps_over_tau"] = float(stats["kept_steps"] / np.max(stats["tau"]))
    return row, stats["flat"]


def run_study(config: Config, progress=False, log=print) -> dict:
    """Every τ: the target, then the single- and the multiple-scattering chains. `samples` holds the kept
    posterior samples per (τ, model) (not written to JSON)."""
    began = time.perf_counter()
    cases, samples = [], {}
    for tau in config.taus:
        clean, target, sigma, target_render = make_target(config, tau)
        case = {"tau": tau, "beta": true_beta(tau, config.albedo), "g": config.g,
                "absorption": true_beta(tau, config.albedo) * (1 - config.albedo) / config.albedo,
                "sigma": sigma, "image_mean": float(np.mean(clean)), "target_render": target_render,
                "models": {}}
        for model in MODELS:
            row, flat = run_model(config, tau, target, sigma, model, progress=progress)
            case["models"][model] = row
            samples[(tau, model)] = flat
            log(f"τ={tau:g} {model:8s} β {row['beta']['mean']:.6g} ± {row['beta']['std']:.2g} "
                f"({row['beta']['offset_sigma']:+.1f}σ)  g {row['g']['mean']:.4f} ± {row['g']['std']:.2g} "
                f"({row['g']['offset_sigma']:+.1f}σ)  acc {row['acceptance']:.2f}  τ_ac "
                f"{max(row['beta']['tau'], row['g']['tau']):.1f}  {row['steps']}×{row['walkers']} "
                f"{'converged' if row['converged'] else 'NOT converged'}  {row['time_s']:.0f} s")
        cases.append(case)
    return {"config": asdict(config), "cases": cases, "time_s": time.perf_counter() - began,
            "machine": {"cpu": _cpu_name(), "cpus": _cpus(),
                        "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]},
            "_samples": samples}


def _cpus():
    import os
    return os.cpu_count()


def _cpu_name():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def figure(result: dict, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = result["cases"]
    samples = result["_samples"]
    fig, axes = plt.subplots(2, len(cases), figsize=(3.3 * len(cases), 6.2), squeeze=False)
    colours = {"single": "tab:orange", "multiple": "tab:blue"}
    for j, case in enumerate(cases):
        for i, name in enumerate(NAMES):
            ax = axes[i, j]
            truth = case[name]
            scale = truth if name == "beta" else 1.0
            for model in MODELS:
                x = samples[(case["tau"], model)][:, i] / scale
                row = case["models"][model][name]
                ax.hist(x, bins=40, density=True, histtype="stepfilled", alpha=0.45, color=colours[model],
                        label=f"{model}: {row['offset_sigma']:+.3g}σ")
            ax.axvline(truth / scale, color="k", ls="--", lw=1, label="truth")
            ax.set_yticks([])
            ax.set_xlabel("β / β_true" if name == "beta" else "g")
            ax.legend(fontsize=7, loc="best")
            if i == 0:
                ax.set_title(f"τ = {case['tau']:g}  (β = {case['beta']:.4g} m⁻¹)", fontsize=9)
    config = result["config"]
    fig.suptitle(f"Posteriors of β (top) and g (bottom): a multiple-scattering target ({config['width']}×"
                 f"{config['height']} px, HG g = {config['g']}, albedo {config['albedo']}, noise "
                 f"{config['noise']:.0%} of the mean) sampled with a single- and a multiple-scattering model",
                 fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table(result: dict) -> str:
    lines = ["| τ | true β | true g | model | β mean ± σ | (β − true)/σ | g mean ± σ | (g − true)/σ | "
             "acceptance | τ_ac β, g | steps × walkers (kept/τ) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for case in result["cases"]:
        for model in MODELS:
            r = case["models"][model]
            b, g = r["beta"], r["g"]
            lines.append(
                f"| {case['tau']:g} | {case['beta']:.4g} | {case['g']:g} | {model} | {b['mean']:.5g} ± "
                f"{b['std']:.2g} | {b['offset_sigma']:+.1f} | {g['mean']:.4f} ± {g['std']:.2g} | "
                f"{g['offset_sigma']:+.1f} | {r['acceptance']:.2f} | {b['tau']:.1f}, {g['tau']:.1f} | "
                f"{r['steps']} × {r['walkers']} ({r['steps_over_tau']:.0f}{'' if r['converged'] else ', < 50'}) |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="8×6 px, 2 τ, 150 steps: a try, not the study")
    p.add_argument("--taus", type=float, nargs="*")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--walkers", type=int)
    p.add_argument("--steps", type=int)
    p.add_argument("--burn", type=int)
    p.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "bias_study.json"))
    p.add_argument("--plot", default=str(ROOT / "docs" / "bias_study.png"))
    p.add_argument("--progress", action="store_true")
    args = p.parse_args(argv)
    config = Config()
    if args.quick:
        config = Config(taus=(0.3, 3.0), width=8, height=6, steps=150, burn=30, max_steps=150)
    for key in ("taus", "width", "height", "walkers", "steps", "burn"):
        value = getattr(args, key)
        if value is not None:
            setattr(config, key, tuple(value) if key == "taus" else value)
    result = run_study(config, progress=args.progress)
    out = {k: v for k, v in result.items() if not k.startswith("_")}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2, default=float) + "\n", encoding="utf-8")
    figure(result, args.plot)
    print(table(result))
    print(f"{result['time_s']:.0f} s; wrote {args.json} and {args.plot}")


if __name__ == "__main__":
    main()
