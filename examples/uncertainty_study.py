"""MCMC (emcee) of β and g (or any fitted parameters) for one target image: posterior, τ, a corner plot.

The default target is bundled: data/targets/box_fog_noisy_32x24.exr, the box-fog scene (data/scenes/
box_fog.json) rendered at 32×24 with 2% Gaussian relative noise (seed 0); it is recreated if missing.
The camera is resized to the target's size. The walkers start around the least-squares optimum
(`fitting.fit` with weights 1/σ, σ taken at the target; its Gauss–Newton σ is the "laplace_std" of the
summary). With noise relative to the model (the default, how the bundled target was made) the posterior's
mode is not exactly that optimum: σ_i = s·I_i(θ) and the −Σ ln σ_i term move it (for the bundled target g
by about 1 σ); --relative-to target makes the two coincide.

Writes into --out (default out/uncertainty): chain.h5 (an emcee HDFBackend, group "mcmc"; emcee reads it), summary.json
and corner.png (both atomically), run.json (the settings, checked on resume: a different run needs another
--out), fit.json (the least-squares optimum, reused on resume). A run that is stopped
(Ctrl-C, SIGTERM) ends after the step in progress and leaves the chain resumable; running the same
command again continues it. Without --quick the chain runs until it is longer than 50 τ and τ changed by
less than 1% between checks (or --max-steps); --quick adds --steps steps (default 300) and says in the
summary whether the chain has converged.

    python examples/uncertainty_study.py --quick --out out/uq      # 30–45 s on 2 CPU cores
    python examples/uncertainty_study.py --out out/uq_full         # until converged
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import fitting  # noqa: E402
import scatter_jax as sj  # noqa: E402
from fitting import uncertainty as U  # noqa: E402
from scatter_jax.io._images import atomic_write, read_exr, write_exr  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENE = ROOT / "data" / "scenes" / "box_fog.json"
DEFAULT_TARGET = ROOT / "data" / "targets" / "box_fog_noisy_32x24.exr"
BUNDLED = {"width": 32, "height": 24, "noise": 0.02, "seed": 0, "truth": {"beta": 0.015, "g": 0.55}}
EXIT_SIGNAL = {signal.SIGINT: 130, signal.SIGTERM: 143}


def scene_document(path, width=None, height=None, samples=None):
    with open(path, encoding="utf-8") as f:
        document = json.load(f)
    if width:
        document["camera"].update(width=int(width), height=int(height))
    if samples:
        document.setdefault("render", {})["samples"] = int(samples)
    return document


def make_bundled_target(path=DEFAULT_TARGET):
    """The bundled target: box_fog.json at 32×24, radiance × (1 + 0.02 n), n ~ N(0, 1) (numpy seed 0)."""
    scene = sj.load_scene(scene_document(DEFAULT_SCENE, BUNDLED["width"], BUNDLED["height"]), dtype=jnp.float64)
    clean = np.asarray(sj.render(scene), float)
    rng = np.random.default_rng(BUNDLED["seed"])
    noisy = clean * (1.0 + BUNDLED["noise"] * rng.standard_normal(clean.shape))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_exr(path, noisy, None, None)
    return noisy


def atomic_json(path, data):
    text = json.dumps(data, indent=2, default=lambda x: x.item() if isinstance(x, np.generic) else str(x)) + "\n"
    atomic_write(path, ".json", lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))


def atomic_figure(fig, path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, ".png", lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def corner_plot(flat, names, optimum, truth, title, paths):
    import matplotlib

    matplotlib.use("Agg")
    import corner
    import matplotlib.pyplot as plt

    labels = {"beta": "β (m⁻¹)", "g": "g", "rho": "ρ", "absorption": "absorption (m⁻¹)"}
    truths = [truth.get(n) for n in names] if truth else None
    fig = corner.corner(flat, labels=[labels.get(n, n) for n in names], quantiles=[0.16, 0.5, 0.84],
                        show_titles=True, title_fmt=".4g", truths=truths, truth_color="tab:red")
    axes = np.asarray(fig.axes).reshape(len(names), len(names))
    for i, v in enumerate(optimum):
        axes[i, i].axvline(v, color="tab:blue", ls="--", lw=1)
    fig.suptitle(title, fontsize=8, y=1.04)
    for p in paths:
        atomic_figure(fig, p)
    plt.close(fig)


def parse_init(text):
    out = {}
    for item in filter(None, (s.strip() for s in (text or "").split(","))):
        key, _, value = item.partition("=")
        out[key.strip()] = float(value)
    return out


def main(argv=None):
    """Parse, then run with SIGINT/SIGTERM deferred to the end of the current step."""
    stop = {"signal": None}

    def on_signal(signum, frame):
        stop["signal"] = signum
        signal.signal(signum, signal.SIG_DFL)  # a second one ends the process at once
        print(f"\n{signal.Signals(signum).name}: stopping after this step (the chain stays resumable)",
              file=sys.stderr)

    previous = {s: signal.signal(s, on_signal) for s in EXIT_SIGNAL}
    try:
        return study(argv, stop)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def study(argv, stop):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default=str(DEFAULT_TARGET), help="target EXR (default: the bundled one)")
    p.add_argument("--scene", default=str(DEFAULT_SCENE))
    p.add_argument("--free", default="beta,g", help="comma-separated parameters (beta, g, rho, ...)")
    p.add_argument("--noise", default="relative", choices=U.NOISE_KINDS)
    p.add_argument("--sigma", type=float, default=0.02, help="σ: a fraction (relative) or radiance (absolute)")
    p.add_argument("--relative-to", default="model", choices=U.RELATIVE_TO)
    p.add_argument("--floor", type=float, default=0.0, help="absolute σ added in quadrature")
    p.add_argument("--samples", type=int, help="render samples per ray (default: the scene's)")
    p.add_argument("--init", default="", help="fit start, e.g. beta=0.01,g=0.3 (default: the scene's)")
    p.add_argument("--walkers", type=int, help="ensemble size (default 16 with --quick, else 32)")
    p.add_argument("--quick", action="store_true", help="a short chain of --steps steps")
    p.add_argument("--steps", type=int, help="steps to add (default: 300 with --quick; else until converged)")
    p.add_argument("--max-steps", type=int, default=20000, help="cap on the chain's length (full runs)")
    p.add_argument("--check-every", type=int, default=100, help="steps between τ checks")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "out" / "uncertainty"))
    p.add_argument("--figure", action="append", default=[], help="also write the corner plot here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    began = time.perf_counter()


    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    free = [s.strip() for s in args.free.split(",") if s.strip()]
    bundled = Path(args.target).resolve() == DEFAULT_TARGET.resolve()
    if bundled and not DEFAULT_TARGET.exists():
        print(f"creating the bundled target {DEFAULT_TARGET}")
        make_bundled_target()
    target = np.asarray(read_exr(args.target)["radiance"], float)
    height, width = target.shape[:2]
    scene = sj.load_scene(scene_document(args.scene, width, height, args.samples), dtype=jnp.float64)
    noise = U.Noise(args.sigma, args.noise, args.relative_to, args.floor)
    walkers = args.walkers or (16 if args.quick else 32)
    steps = args.steps if args.steps is not None else (300 if args.quick else None)
    settings = {"target": os.path.abspath(args.target), "scene": os.path.abspath(args.scene), "free": free,
                "noise": {"kind": args.noise, "sigma": args.sigma, "relative_to": args.relative_to,
                          "floor": args.floor},
                "samples": scene.options.samples, "walkers": walkers, "seed": args.seed, "init": args.init}
    run_file = out / "run.json"
    chain_file = out / "chain.h5"
    if chain_file.exists() and run_file.exists():
        previous = json.loads(run_file.read_text())
        if previous != settings:
            changed = sorted(k for k in settings if previous.get(k) != settings[k])
            print(f"error: {chain_file} holds a chain with other settings ({', '.join(changed)}); "
                  "choose another --out or delete it", file=sys.stderr)
            return 2
    atomic_json(run_file, settings)

    log_posterior = U.LogPosterior(scene, target, free, noise=noise)
    print(f"target {args.target} ({width}×{height}, {log_posterior.n_pixels} values), free {', '.join(free)}, "
          f"noise {args.noise} σ={args.sigma:g}, {walkers} walkers on {len(log_posterior.devices)} device(s)")

    fit_file = out / "fit.json"
    cached = json.loads(fit_file.read_text()) if fit_file.exists() else None
    if cached is not None and cached.get("settings") == settings and chain_file.exists():
        fit = cached
        print("least-squares optimum from fit.json")
    else:
        result = fitting.fit(scene, target, free, weights=log_posterior.fit_weights(), init=parse_init(args.init))
        fit = {"settings": settings, "optimum": {n: float(np.mean(result.params[n])) for n in free},
               "laplace_std": {n: result.std.get(n) for n in free}, "converged": bool(result.converged),
               "degeneracy": result.degeneracy, "time_s": result.time_s}
        atomic_json(fit_file, fit)
    optimum = np.asarray([fit["optimum"][n] for n in free], float)
    laplace = fit["laplace_std"]
    print("optimum " + ", ".join(f"{n}={v:.6g} ± {laplace[n] if laplace[n] is not None else float('nan'):.3g}"
                                 for n, v in zip(free, optimum)) + f" (fit {fit['time_s']:.1f} s)")

    backend = U.hdf_backend(chain_file, name="mcmc")
    resumed = bool(chain_file.exists() and backend.initialized and backend.iteration > 0)
    if resumed:
        if backend.shape != (walkers, len(free)):
            print(f"error: {chain_file} holds {backend.shape[0]} walkers × {backend.shape[1]} parameters",
                  file=sys.stderr)
            return 2
        print(f"resuming {chain_file} at step {backend.iteration}")
        initial = None
    else:
        backend.reset(walkers, len(free))
        scale = np.asarray([laplace[n] if laplace[n] else 1e-3 * max(abs(v), 1e-3)
                            for n, v in zip(free, optimum)])
        initial = U.initial_walkers(log_posterior, optimum, 0.5 * scale, walkers, seed=args.seed)
    sampler = U.make_sampler(log_posterior, walkers, backend=backend)
    if stop["signal"] is not None:
        print("stopped before sampling; run the same command to start", file=sys.stderr)
        return EXIT_SIGNAL[stop["signal"]]

    if stop["signal"] is None:
        outcome = U.run_chain(sampler, log_posterior, initial, seed=args.seed, steps=steps,
                              max_steps=args.max_steps, check_every=args.check_every,
                              progress=not args.no_progress, should_stop=lambda: stop["signal"] is not None)
    if stop["signal"] is not None:
        print(f"stopped at step {backend.iteration}; run the same command to resume", file=sys.stderr)
        return EXIT_SIGNAL[stop["signal"]]

    summary = U.summarise(backend, free, outcome.tau, laplace)
    rate = outcome.evaluations / log_posterior.eval_time_s if log_posterior.eval_time_s else float("nan")
    summary.update({
        "converged": outcome.converged,
        "convergence": "chain longer than 50 τ and τ changed by < 1% over the last "
                       f"{args.check_every} steps",
        "quick": bool(args.quick), "walkers": walkers, "new_steps": outcome.new_steps, "resumed": resumed,
        "optimum": dict(zip(free, optimum.tolist())), "fit_converged": fit["converged"],
        "degeneracy": fit["degeneracy"],
        "noise": settings["noise"], "target": settings["target"], "size": [width, height],
        "samples": scene.options.samples, "devices": len(log_posterior.devices),
        "log_prob_evaluations": outcome.evaluations, "log_prob_per_s": rate,
        "compilations": log_posterior.traces, "chain_time_s": outcome.time_s,
        "render": log_posterior.render_metadata,
        "time_s": time.perf_counter() - began,
    })
    if bundled:
        summary["truth"] = {k: v for k, v in BUNDLED["truth"].items() if k in free}
    flat = backend.get_chain(discard=summary["discarded"], flat=True)
    title = (f"{width}×{height} px, {args.noise} noise σ={args.sigma:g}; {summary['steps']} steps × {walkers} "
             f"walkers, {'converged' if outcome.converged else 'NOT converged'}\n"
             f"{'red: truth, ' if bundled else ''}blue dashed: least-squares optimum")
    corner_plot(flat, free, optimum, summary.get("truth"), title, [out / "corner.png", *args.figure])
    summary["time_s"] = time.perf_counter() - began
    atomic_json(out / "summary.json", summary)
    for n in free:
        q = summary["params"][n]
        lap = q["laplace_std"]
        print(f"{n}: median {q['median']:.6g}  [{q['p16']:.6g}, {q['p84']:.6g}]  half-width "
              f"{(q['p84'] - q['p16']) / 2:.3g}  laplace σ {lap if lap is not None else float('nan'):.3g}  "
              f"τ {summary['tau'][n] if summary['tau'][n] is not None else float('nan'):.1f}")
    print(f"{summary['steps']} steps ({outcome.new_steps} new), acceptance {summary['acceptance']:.2f}, "
          f"{'converged' if outcome.converged else 'not converged'}; {rate:.0f} log-prob/s; "
          f"{summary['time_s']:.1f} s; wrote {out}/summary.json, corner.png, chain.h5")
    return 0


if __name__ == "__main__":
    sys.exit(main())
