"""The β–ρ degeneracy with both free: the posterior ridge β·ρ = const, and what breaks it.

The box fog's scattering coefficient is β·ρ and its absorption coefficient absorption·ρ. With absorption 0
an image depends on β·ρ alone: the likelihood is constant along the ridge β·ρ = c and the posterior there is
the prior. Absorption > 0 (fixed, known) adds an observable — extinction (β + absorption)·ρ differs from
scattering β·ρ — and so does a prior on ρ. For each case the log-posterior of `fitting.uncertainty`
(relative noise 2%, 32×24) is evaluated on a grid in u = ln(β·ρ), w = ln ρ (vmapped, a few thousand
renders per case), which resolves the narrow ridge; the posterior density in (u, w) is p(β, ρ)·β·ρ.
Writes docs/uncertainty_beta_rho.png and a JSON table (--json).

    python examples/study_beta_rho.py     # about 2–4 minutes on 2 CPU cores
"""

from __future__ import annotations

import argparse
import json
import math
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
BETA, RHO = 0.015, 1.0
NOISE = 0.02
CASES = [  # label, absorption, prior on ρ
    ("absorption 0, uniform ρ prior", 0.0, None),
    ("absorption 0, ρ ~ N(1, 0.1²)", 0.0, (1.0, 0.1)),
    ("absorption 0.002 (13% of β)", 0.002, None),
    ("absorption 0.0005 (3% of β)", 0.0005, None),
]


def scene_with(absorption, width, height, samples):
    document = json.loads(SCENE.read_text())
    document["camera"].update(width=width, height=height)
    document["render"]["samples"] = samples
    document["media"][0].update(absorption=absorption, beta=BETA, rho=RHO)
    return sj.load_scene(document, dtype=jnp.float64)


def grid_posterior(posterior, u, w):
    uu, ww = np.meshgrid(u, w, indexing="ij")
    beta, rho = np.exp(uu - ww), np.exp(ww)
    thetas = np.stack([beta.ravel(), rho.ravel()], axis=1)
    log_p = posterior(thetas).reshape(uu.shape) + uu  # + ln(β ρ): the density in (u, w)
    return uu, ww, log_p


def moments(weights, values):
    mean = float(np.sum(weights * values))
    return mean, float(np.sqrt(max(np.sum(weights * (values - mean) ** 2), 0.0)))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=32)
    p.add_argument("--height", type=int, default=24)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--grid", type=int, default=64, help="grid points per axis")
    p.add_argument("--absorption-scan", type=float, nargs="*", default=[0.0, 0.01, 0.03, 0.1, 0.3, 1.0],
                   help="absorption/β values for the Laplace σ(ln ρ) panel")
    p.add_argument("--plot", default=str(ROOT / "docs" / "uncertainty_beta_rho.png"))
    p.add_argument("--json", default=str(ROOT / "out" / "uncertainty_beta_rho.json"))
    args = p.parse_args()
    results = []
    batch = 256
    for label, absorption, rho_prior in CASES:
        scene = scene_with(absorption, args.width, args.height, args.samples)
        clean = np.asarray(sj.render(scene), float)
        target = clean * (1 + NOISE * np.random.default_rng(0).standard_normal(clean.shape))
        priors = {"rho": U.Normal(*rho_prior)} if rho_prior else {}
        posterior = U.LogPosterior(scene, target, ("beta", "rho"), noise=U.Noise(NOISE, "relative"),
                                   priors=priors, batch=batch)
        weights = posterior.fit_weights()
        # β·ρ alone (ρ fixed) is always well determined: centre and width of the u axis.
        product = fitting.fit(scene, target, ("beta",), weights=weights, init={"beta": 0.01})
        u0, su = math.log(product.params["beta"] * RHO), product.std["beta"] / product.params["beta"]
        both = fitting.fit(scene, target, ("beta", "rho"), weights=weights, init={"beta": 0.012, "rho": 1.2})
        if both.std["rho"] is None:  # the ridge: the prior's range of ρ
            hi = posterior.priors[1].hi
            if rho_prior:
                w = np.linspace(math.log(max(rho_prior[0] - 5 * rho_prior[1], 1e-3)),
                                math.log(rho_prior[0] + 5 * rho_prior[1]), args.grid)
            else:
                # β ≤ its prior's top (1000·β₀) bounds ρ below at ~1e-3
                w = np.linspace(math.log(1e-3), math.log(hi), args.grid)
            u = np.linspace(u0 - 6 * su, u0 + 6 * su, args.grid)
        else:
            sw = both.std["rho"] / both.params["rho"]
            sb = both.std["beta"] / both.params["beta"]
            corr = both.correlation[0][1]
            su_marginal = math.sqrt(max(sb ** 2 + sw ** 2 + 2 * corr * sb * sw, su ** 2))
            w0 = math.log(both.params["rho"])
            u0 = math.log(both.params["beta"] * both.params["rho"])
            w = np.linspace(w0 - 6 * sw, w0 + 6 * sw, args.grid)
            u = np.linspace(u0 - 6 * su_marginal, u0 + 6 * su_marginal, args.grid)
        uu, ww, log_p = grid_posterior(posterior, u, w)
        prob = np.exp(log_p - np.max(log_p))
        prob /= prob.sum()
        log_beta = uu - ww
        m_rho, s_rho = moments(prob, np.exp(ww))
        m_w, s_w = moments(prob, ww)
        m_b, s_b = moments(prob, log_beta)
        m_u, s_u = moments(prob, uu)
        cov = float(np.sum(prob * (ww - m_w) * (log_beta - m_b)))
        row = {"case": label, "absorption": absorption, "rho_prior": rho_prior,
               "rho_mean": m_rho, "rho_std": s_rho, "ln_rho_std": s_w, "ln_beta_std": s_b,
               "ln_beta_rho_std": s_u, "corr_ln_beta_ln_rho": cov / (s_w * s_b),
               "beta_rho_mean": float(np.sum(prob * np.exp(uu))),
               "laplace": {"beta": both.params["beta"], "rho": both.params["rho"], "std": both.std,
                           "condition_number": both.condition_number, "degeneracy": both.degeneracy},
               "beta_alone_std_relative": su, "grid": [float(u[0]), float(u[-1]), float(w[0]), float(w[-1])]}
        # The log-likelihood along the ridge (u at its best value): flat when the image sees only β·ρ.
        k = np.unravel_index(np.argmax(log_p), log_p.shape)[0]
        ridge = log_p[k] - uu[k] - np.array(_log_prior(posterior, uu[k], ww[k]))
        ridge = ridge[np.isfinite(ridge)]
        row["ridge_loglik_range"] = float(np.max(ridge) - np.min(ridge))
        results.append({**row, "_grid": (uu, ww, log_p)})
        print(f"{label}: ρ = {m_rho:.4g} ± {s_rho:.3g}, σ(ln β) = {s_b:.3g}, σ(ln βρ) = {s_u:.3g}, "
              f"corr(ln β, ln ρ) = {row['corr_ln_beta_ln_rho']:+.4f}, log-likelihood range along the ridge "
              f"{row['ridge_loglik_range']:.3g} over the grid's ρ; fit: {both.degeneracy or 'identifiable'}")

    # What breaks it, in numbers: the Laplace σ(ln ρ) as absorption grows (fitting.fit, β and ρ free).
    scan = []
    for fraction in args.absorption_scan:
        scene = scene_with(fraction * BETA, args.width, args.height, args.samples)
        clean = np.asarray(sj.render(scene), float)
        target = clean * (1 + NOISE * np.random.default_rng(0).standard_normal(clean.shape))
        weights = U.LogPosterior(scene, target, ("beta", "rho"), noise=U.Noise(NOISE, "relative")).fit_weights()
        fit = fitting.fit(scene, target, ("beta", "rho"), weights=weights, init={"beta": 0.012, "rho": 1.2})
        std = fit.std["rho"]
        scan.append({"absorption_over_beta": fraction, "ln_rho_std": None if std is None else std / fit.params["rho"],
                     "ln_beta_std": None if fit.std["beta"] is None else fit.std["beta"] / fit.params["beta"],
                     "correlation": fit.correlation[0][1], "condition_number": fit.condition_number})
        print(f"absorption/β = {fraction:g}: σ(ln ρ) = {scan[-1]['ln_rho_std']}, condition {fit.condition_number:.3g}")

    fig, axes = plt.subplots(2, 3, figsize=(14, 8.5))
    axes = axes.ravel()
    for ax, r in zip(axes, results):
        uu, ww, log_p = r["_grid"]
        rho, excess = np.exp(ww), 100 * (np.exp(uu) / (BETA * RHO) - 1)
        delta = np.where(np.isfinite(log_p), log_p - np.max(log_p), -np.inf)
        ax.contourf(rho, excess, np.exp(delta), levels=20, cmap="Blues")
        ax.contour(rho, excess, delta, levels=[-4.5, -2.0, -0.5], colors="k", linewidths=0.7)
        ax.axhline(0, color="r", ls="--", lw=0.8, label="β·ρ = 0.015 (truth)")
        ax.axvline(RHO, color="r", ls=":", lw=0.8, label="ρ = 1 (truth)")
        if r["ln_rho_std"] > 0.5:
            ax.set_xscale("log")
        ax.set_xlabel("ρ")
        ax.set_ylabel("β·ρ / 0.015 − 1 (%)")
        ax.set_title(f"{r['case']}\nσ(ln ρ) = {r['ln_rho_std']:.3g}, σ(ln βρ) = {r['ln_beta_rho_std']:.2g}, "
                     f"corr(ln β, ln ρ) = {r['corr_ln_beta_ln_rho']:+.3f}", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
    ax = axes[len(results)]
    for r in results:
        uu, ww, log_p = r["_grid"]
        prob = np.exp(np.where(np.isfinite(log_p), log_p - np.max(log_p), -np.inf))
        marginal = prob.sum(axis=0)
        marginal /= marginal.sum() * (ww[0, 1] - ww[0, 0])
        ax.plot(np.exp(ww[0]), marginal, label=r["case"])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(1e-3, None)
    ax.set_xlabel("ρ")
    ax.set_ylabel("p(ln ρ | image)")
    ax.set_title("marginal posterior of ρ (uniform prior: ∝ ρ, the prior's own shape)", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[len(results) + 1]
    finite = [s_ for s_ in scan if s_["ln_rho_std"] is not None and s_["absorption_over_beta"] > 0]
    ax.loglog([s_["absorption_over_beta"] for s_ in finite], [s_["ln_rho_std"] for s_ in finite], "o-",
              label="Laplace σ(ln ρ), fitting.fit")
    ax.axhline(0.1, color="tab:orange", ls="--", label="a 10% prior on ρ")
    ax.set_xlabel("absorption / β (absorption fixed and known)")
    ax.set_ylabel("σ(ln ρ)")
    ax.set_title("absorption > 0 breaks the ridge (absorption 0: not identifiable)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"β and ρ free: {args.width}×{args.height} box fog, {NOISE:.0%} relative noise, β log-uniform, "
                 "ρ uniform on (0, 10] unless stated; contours at Δ ln p = −0.5, −2, −4.5", fontsize=10)
    fig.tight_layout()
    Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.plot, dpi=100)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"cases": [{k: v for k, v in r.items() if k != "_grid"} for r in results],
                                           "absorption_scan": scan}, indent=2, default=float) + "\n")
    print(f"wrote {args.plot} and {args.json}")


def _log_prior(posterior, u, w):
    beta, rho = np.exp(u - w), np.exp(w)
    return [float(posterior.log_prior(np.array([b, r]))) for b, r in zip(beta, rho)]


if __name__ == "__main__":
    main()
