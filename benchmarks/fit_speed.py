"""The time of a sky fit from import to answer: the project's against the straightforward fit a user could write.

The fit: the earth atmosphere's Mie β and g (ρ fixed) to the Hošek–Wilkie sky of turbidity 4 with the sun at
30°, seen by a `--size`² fisheye camera 2 m above the ground (as `examples/hosek_fit_table.py`), one exposure
per channel, from β = 1.6·10⁻⁵ m⁻¹ and g = 0.75, Levenberg–Marquardt to the same `rtol`/`atol` (1e-6):

- `project_single`, `project_multiple`: `fitting.fit(scene, target, ("beta", "g"), exposure="rgb")` with the
  scene's `render.scattering` single or multiple (64 samples, the project's defaults otherwise);
- `straightforward`: what a user writes with the tutorial marcher (`benchmarks/baselines/tutorial_marcher.py`,
  `--straightforward-steps` uniform midpoint steps, 16 light steps, single scattering): the scene's Mie β and
  g set with `eqx.tree_at`, the exposure as three more parameters, `optimistix.least_squares` with
  `optimistix.LevenbergMarquardt`, the whole solve under one `jax.jit`. Its steps: 128, the fewest of 64, 128,
  256 whose fitted β and g are within 1% of the project's single-scattering fit (the issue's "same fitted
  values"; one run each on the 2-core AMD EPYC: β 2.9% above the project's at 64, 0.6% below at 128, 1.5%
  below at 256 — the project's 64 samples are themselves ~2% from the converged β).

Each fit runs in a fresh process (`--one NAME`), timed from before its first import to the answer (the
process's own clock), `--repeats` times, interleaved; the median is reported with the fitted values. Each is
timed twice over: *cold*, JAX's persistent compilation cache in a new empty folder (the first fit of a scene
shape: everything compiles), and *warm*, the cache a first untimed run of the same fit filled (what a second
`scatter-fit` of the same shape gets: the CLI keeps the cache on; the straightforward code gets it too where
its user turns the cache on). That a second `scatter-fit` compiles nothing is `tests/test_fitting.py`'s
`test_second_cli_fit_compiles_nothing`.

    python benchmarks/fit_speed.py [--repeats 3] [--size 32] [--straightforward-steps 128]

Writes benchmarks/results/fit_speed.json.
"""

import time

BEGAN = time.perf_counter()  # before the imports: "from import to answer"

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("project_single", "project_multiple", "straightforward")
TURBIDITY, ELEVATION_DEG, ALBEDO = 4, 30, 0.1
BETA0, G0, TOLERANCE, MAX_STEPS = 1.6e-5, 0.75, 1e-6, 60


def document(size, scattering):
    e = math.radians(ELEVATION_DEG)
    return {"camera": {"kind": "fisheye", "position": [0, 0, 2], "look_at": [0, 0, 10], "up": [0, 1, 0],
                       "fov_deg": 180, "width": size, "height": size},
            "media": [{"kind": "earth_atmosphere", "ground_albedo": ALBEDO}],
            "lights": [{"kind": "directional", "to_light": [0.0, math.cos(e), math.sin(e)]}],
            "render": {"samples": 64, "scattering": scattering}}


def one(name, size, steps, cache):
    import jax
    import numpy as np

    if cache:  # as scatter_jax.cli.enable_compilation_cache, in the folder given
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

    import scatter_jax as sj
    from fitting.targets import hosek_wilkie_target

    scattering = "multiple" if name == "project_multiple" else "single"
    scene = sj.load_scene(document(size, scattering))
    target = hosek_wilkie_target(f"hosek:turbidity={TURBIDITY},albedo={ALBEDO}", scene)
    if name.startswith("project"):
        import fitting

        result = fitting.fit(scene, target, ("beta", "g"), exposure="rgb", init={"beta": BETA0, "g": G0},
                             max_steps=MAX_STEPS, rtol=TOLERANCE)  # atol: 1e-6, its default
        beta, g, fit_steps = float(np.mean(result.params["beta"])), float(result.params["g"]), int(result.steps)
    else:
        beta, g, fit_steps = straightforward(scene, target, steps)
    return {"name": name, "beta": beta, "g": g, "steps": fit_steps, "seconds": time.perf_counter() - BEGAN}


def straightforward(scene, target, march_steps):
    """The fit as a user writes it with the tutorial marcher, optimistix and equinox."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optimistix as optx

    sys.path.insert(0, str(ROOT))
    from benchmarks.baselines.tutorial_marcher import render_tutorial

    valid = np.all(np.isfinite(target), axis=-1)
    target = jnp.asarray(np.where(valid[..., None], target, 0.0), jnp.float32)
    mask = jnp.asarray(valid, jnp.float32)[..., None]
    scale = jnp.sqrt(jnp.sum(mask * target ** 2) / (3 * jnp.sum(mask)))

    def residuals(x, _):
        log_beta, g, log_exposure = x[0], x[1], x[2:]
        scene_x = eqx.tree_at(lambda s: (s.media[0].mie_beta, s.media[0].mie_phase.g), scene,
                              (jnp.exp(log_beta) * jnp.ones(3, jnp.float32), g))
        image = render_tutorial(scene_x, march_steps, light_steps=16) * jnp.exp(log_exposure)
        return (mask * (image - target) / scale).ravel()

    solver = optx.LevenbergMarquardt(rtol=TOLERANCE, atol=TOLERANCE)
    x0 = jnp.asarray([math.log(BETA0), G0, 0.0, 0.0, 0.0], jnp.float32)

    @jax.jit
    def solve(x):
        solution = optx.least_squares(residuals, solver, x, max_steps=MAX_STEPS, throw=False)
        return solution.value, solution.stats["num_steps"]

    value, steps = solve(x0)
    x = np.asarray(value, float)
    return float(math.exp(x[0])), float(x[1]), int(steps)


def _run(name, size, steps, cache, env):
    command = [sys.executable, __file__, "--one", name, "--size", str(size), "--straightforward-steps",
               str(steps), "--cache", cache]
    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", choices=NAMES, help="run one fit in this process and print its JSON")
    parser.add_argument("--cache", default="", help="with --one: JAX's persistent compilation cache folder")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--straightforward-steps", type=int, default=128)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "fit_speed.json"))
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.size, args.straightforward_steps, args.cache)))
        return
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    runs = {(name, mode): [] for name in NAMES for mode in ("cold", "warm")}
    with tempfile.TemporaryDirectory(prefix="fit_speed_") as scratch:
        warm = {name: str(Path(scratch) / f"warm_{name}") for name in NAMES}
        for name in NAMES:  # fill each warm cache (untimed)
            _run(name, args.size, args.straightforward_steps, warm[name], env)
        for repeat in range(args.repeats):
            for name in NAMES:
                for mode in ("cold", "warm"):
                    cache = warm[name] if mode == "warm" else str(Path(scratch) / f"cold_{name}_{repeat}")
                    runs[name, mode].append(_run(name, args.size, args.straightforward_steps, cache, env))
                    print(mode, runs[name, mode][-1], flush=True)
    summary = {}
    for (name, mode), rows in runs.items():
        summary[f"{name}_{mode}"] = {"median_s": statistics.median(r["seconds"] for r in rows),
                                     "seconds": [r["seconds"] for r in rows], "beta": rows[-1]["beta"],
                                     "g": rows[-1]["g"], "steps": rows[-1]["steps"]}
    for key, s in summary.items():
        base = summary["straightforward_" + key.rsplit("_", 1)[1]]
        s["time_over_straightforward"] = s["median_s"] / base["median_s"]
        s["beta_over_straightforward"] = s["beta"] / base["beta"]
        s["g_minus_straightforward"] = s["g"] - base["g"]
    from render_times import machine_description  # benchmarks/ is the script's folder

    result = {"size": args.size, "repeats": args.repeats, "turbidity": TURBIDITY, "elevation_deg": ELEVATION_DEG,
              "tolerance": TOLERANCE, "straightforward_steps": args.straightforward_steps,
              "machine": machine_description(), "fits": summary}
    Path(args.out).write_text(json.dumps(result, indent=1))
    for key, s in summary.items():
        print(f"{key:24s} median {s['median_s']:6.1f} s  ({s['time_over_straightforward']:.2f}× straightforward)  "
              f"β {s['beta']:.4g}  g {s['g']:.4f}  {s['steps']} steps")


if __name__ == "__main__":
    main()
