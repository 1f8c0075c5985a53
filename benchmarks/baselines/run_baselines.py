"""Speed against error: the project's marcher against a tutorial marcher and a native loop, in one run.

Prints (and writes, `--out`) a JSON dict:

- `sweeps.earth_sky` (data/scenes/default.json with only its earth atmosphere) and `sweeps.box_fog`
  (data/scenes/box_fog.json): for each sample count, the project's and the tutorial marcher's
  (`tutorial_marcher.py`, 16 light steps) relative RMSE against a converged float64 reference of the project's
  renderer (`--reference-samples`, at the small `--error-size`), and their render times (float32, median of
  `--repeats` interleaved runs after a warm-up) at `--error-size` and at the larger `--time-size`; the
  speedup of the project over the tutorial at equal error (log–log interpolation of the faster method's
  error-vs-time Pareto front at the other's points); checks that the reference is converged and that the
  tutorial converges to it (`convergence`: both at high sample counts, the tutorial with many light steps).
- `native_limit`: `scatter_jax.render` against the fused numba loops (`native_limit.py`: the plain scalar one
  and one vectorised across rays) on the box fog at 320×180, 256 samples: segment evaluations per second
  and time ratios, for several `render.chunk_rays`, with XLA's default flags and with its YNNPACK library
  fusion turned off; their agreement (relative RMSE) in float32 and float64; and the project alone on the
  default scene (no native loop for the atmosphere).

Float64 work runs in a child process (x64 on); all timings run with x64 off, as a user renders. Usage:
    .venv/bin/python benchmarks/baselines/run_baselines.py [--out benchmarks/results/baselines.json] [--quick]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SAMPLES = (8, 16, 32, 64, 128, 256)
NO_YNN_FLAGS = "--xla_cpu_experimental_ynn_fusion_type="


def scene_documents():
    sky = json.loads((ROOT / "data/scenes/default.json").read_text())
    sky["media"] = [m for m in sky["media"] if m["kind"] == "earth_atmosphere"]
    box = json.loads((ROOT / "data/scenes/box_fog.json").read_text())
    return {"earth_sky": sky, "box_fog": box}


def sized(document, size):
    document = copy.deepcopy(document)
    document["camera"].update(width=size[0], height=size[1])
    return document


def parse_size(text):
    w, h = text.lower().split("x")
    return int(w), int(h)


def machine_description():
    """The CPU's name and core count (the same description as benchmarks/render_times.py)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from render_times import machine_description as describe

    return describe().split(", JAX")[0]


# ---------------------------------------------------------------------------------------------------------
# The float64 child: references, the tutorial's error floor at 16 light steps, the convergence check.

def reference_worker(args, out_path):
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import scatter_jax as sj
    from benchmarks.baselines.tutorial_marcher import convergence_check, relative_rmse, render_tutorial

    arrays, info = {}, {}
    for name, document in scene_documents().items():
        scene = sj.load_scene(sized(document, args.error_size), dtype=jnp.float64)
        start = time.perf_counter()
        reference = np.asarray(sj.render(scene, samples=args.reference_samples))
        seconds = time.perf_counter() - start
        half = np.asarray(sj.render(scene, samples=args.reference_samples // 2))
        floor_samples = args.reference_samples // 2
        floor = np.asarray(render_tutorial(scene, floor_samples, args.light_steps))
        arrays[name] = reference
        directions, _, _, _ = scene.camera.rays(1)
        info[name] = {
            "reference": {"samples": args.reference_samples, "width": args.error_size[0],
                          "height": args.error_size[1], "dtype": "float64", "seconds_with_compile": seconds,
                          "relative_rmse_vs_half_samples": relative_rmse(half, reference)},
            "tutorial_error_floor": {"samples": floor_samples, "light_steps": args.light_steps,
                                     "dtype": "float64", "relative_rmse": relative_rmse(floor, reference)},
            "convergence": convergence_check(document, *args.convergence_size, args.convergence_samples,
                                             args.convergence_light_steps),
        }
        if any(l.get("angular_radius_deg") for l in document["lights"]):
            cos_max = float(np.max(np.asarray(directions @ scene.lights[0].to_light)))
            radius = max(l.get("angular_radius_deg", 0) for l in document["lights"])
            info[name]["reference"]["sun_disk_in_a_pixel"] = bool(cos_max >= math.cos(math.radians(radius)))
        print(f"[reference] {name}: {json.dumps(info[name])}", file=sys.stderr, flush=True)
    np.savez(out_path, **arrays)
    Path(str(out_path) + ".json").write_text(json.dumps(info))


# ---------------------------------------------------------------------------------------------------------
# Float32 timings and errors (this process, x64 off).

def interleaved_times(functions, repeats):
    from benchmarks.baselines.native_limit import interleaved_times as timer
    return timer(functions, repeats)


def pareto(points):
    """(error, time) points → the front: sorted by time, each with a lower error than all faster ones."""
    front, best = [], math.inf
    for error, seconds in sorted(points, key=lambda p: p[1]):
        if error < best:
            front.append((error, seconds))
            best = error
    return front


def time_at_error(front, error):
    """Time the front needs for `error` (log–log interpolation), None outside its range."""
    errors = [e for e, _ in front]
    if not front or error > max(errors) or error < min(errors):
        return None
    pts = sorted(front)  # by error, ascending; times descending
    for (e0, t0), (e1, t1) in zip(pts, pts[1:]):
        if e0 <= error <= e1:
            if e1 == e0:
                return min(t0, t1)
            w = (math.log(error) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + w * (math.log(t1) - math.log(t0)))
    return pts[0][1]


def equal_error_speedups(rows, time_key):
    """Speedup of the project over the tutorial at equal error, at each point of either curve that lies in
    the other's error range: tutorial time / project time."""
    project = pareto([(r["project"]["relative_rmse"], r["project"][time_key]) for r in rows])
    tutorial = pareto([(r["tutorial"]["relative_rmse"], r["tutorial"][time_key]) for r in rows])
    points = []
    for r in rows:
        e, t = r["tutorial"]["relative_rmse"], r["tutorial"][time_key]
        tp = time_at_error(project, e)
        if tp is not None:
            points.append({"relative_rmse": e, "at": f"tutorial samples={r['samples']}", "tutorial_s": t,
                           "project_s": tp, "speedup": t / tp})
        e, t = r["project"]["relative_rmse"], r["project"][time_key]
        tt = time_at_error(tutorial, e)
        if tt is not None:
            points.append({"relative_rmse": e, "at": f"project samples={r['samples']}", "tutorial_s": tt,
                           "project_s": t, "speedup": tt / t})
    points.sort(key=lambda p: -p["relative_rmse"])
    speedups = [p["speedup"] for p in points]
    summary = None if not speedups else {
        "geometric_mean": math.exp(statistics.fmean(math.log(s) for s in speedups)),
        "min": min(speedups), "max": max(speedups),
        "error_range": [min(p["relative_rmse"] for p in points), max(p["relative_rmse"] for p in points)]}
    return {"time_key": time_key, "points": points, "summary": summary,
            "note": None if speedups else "the two error ranges do not overlap"}


def sweep(name, document, reference, args):
    import jax.numpy as jnp
    import numpy as np

    import scatter_jax as sj
    from benchmarks.baselines.tutorial_marcher import relative_rmse, render_tutorial

    small = sj.load_scene(sized(document, args.error_size), dtype=jnp.float32)
    large = sj.load_scene(sized(document, args.time_size), dtype=jnp.float32)
    rows = []
    for n in args.samples:
        images = {}

        def kept(key, fn):
            def call():
                images[key] = fn()
                images[key].block_until_ready()
            return call

        small_fns = {
            "project": kept("project", lambda: sj.render(small, samples=n)),
            "tutorial": kept("tutorial", lambda: render_tutorial(small, n, args.light_steps)),
            "tutorial_segment_end": kept("tutorial_segment_end",
                                         lambda: render_tutorial(small, n, args.light_steps, "segment_end")),
        }
        small_times = interleaved_times(small_fns, args.repeats)
        large_fns = {"project": lambda: sj.render(large, samples=n).block_until_ready(),
                     "tutorial": lambda: render_tutorial(large, n, args.light_steps).block_until_ready()}
        large_times = interleaved_times(large_fns, args.repeats)
        row = {"samples": n}
        for key in small_fns:
            row[key] = {"relative_rmse": relative_rmse(np.asarray(images[key]), reference),
                        "time_s_error_size": statistics.median(small_times[key])}
            if key in large_times:
                row[key]["time_s"] = statistics.median(large_times[key])
                row[key]["times_s"] = large_times[key]
        rows.append(row)
        print(f"[sweep] {name} {json.dumps(row)}", file=sys.stderr, flush=True)
    return {
        "error_size": list(args.error_size), "time_size": list(args.time_size), "dtype": "float32",
        "light_steps": args.light_steps, "repeats": args.repeats, "rows": rows,
        "speedup_at_equal_error": equal_error_speedups(rows, "time_s"),
        "speedup_at_equal_error_error_size": equal_error_speedups(rows, "time_s_error_size"),
    }


def native_speed(args, xla_flags, project_only, scene=None):
    """native_limit.compare_speed in a fresh process (x64 off, given XLA_FLAGS); `scene`: a scene file for
    the project only (the native loops take the box fog)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if xla_flags:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + xla_flags).strip()
    command = [sys.executable, "-m", "benchmarks.baselines.native_limit", "--repeats", str(args.native_repeats),
               "--width", str(args.native_size[0]), "--height", str(args.native_size[1]),
               "--samples", str(args.native_samples), "--chunk-rays", args.native_chunk_rays]
    if project_only:
        command.append("--no-native")
    if scene is not None:
        command += ["--scene", str(scene)]
    out = subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])["speed"]


def agreement_worker(out_path):
    import jax
    jax.config.update("jax_enable_x64", True)
    from benchmarks.baselines import native_limit
    box = scene_documents()["box_fog"]
    result = {"small": native_limit.check_agreement(box, 64, 64, 48),
              "benchmark": native_limit.check_agreement(box, 256, 160, 90)}
    Path(out_path).write_text(json.dumps(result))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/baselines.json"))
    parser.add_argument("--samples", default=",".join(map(str, SAMPLES)))
    parser.add_argument("--reference-samples", type=int, default=2048)
    parser.add_argument("--error-size", type=parse_size, default=(64, 36))
    parser.add_argument("--time-size", type=parse_size, default=(160, 90))
    parser.add_argument("--light-steps", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--convergence-size", type=parse_size, default=(32, 18))
    parser.add_argument("--convergence-samples", type=int, default=1024)
    parser.add_argument("--convergence-light-steps", type=int, default=64)
    parser.add_argument("--native-size", type=parse_size, default=(320, 180))
    parser.add_argument("--native-samples", type=int, default=256)
    parser.add_argument("--native-repeats", type=int, default=5)
    parser.add_argument("--native-chunk-rays", default="default,4096,1024,256")
    parser.add_argument("--quick", action="store_true", help="a smoke run: few samples, small images")
    parser.add_argument("--reference-worker", help=argparse.SUPPRESS)
    parser.add_argument("--agreement-worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.samples = tuple(int(s) for s in args.samples.split(","))
    if args.quick:
        args.samples, args.reference_samples = (8, 32), 256
        args.error_size, args.time_size, args.convergence_size = (16, 9), (32, 18), (8, 5)
        args.convergence_samples, args.convergence_light_steps = 128, 32
        args.native_size, args.native_samples, args.native_repeats, args.repeats = (64, 36), 32, 2, 1
    if args.reference_worker:
        return reference_worker(args, args.reference_worker)
    if args.agreement_worker:
        return agreement_worker(args.agreement_worker)

    started = time.perf_counter()
    import jax
    import numpy as np
    result = {"machine": machine_description(), "jax": jax.__version__, "platform": jax.devices()[0].platform,
              "load_average_start": os.getloadavg(),
              "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()
                           if not k.endswith("_worker")}}
    passthrough, skip = [], False
    for a in (argv if argv is not None else sys.argv[1:]):
        if skip:
            skip = False
        elif a == "--out":
            skip = True
        elif not a.startswith("--out="):
            passthrough.append(a)
    with tempfile.TemporaryDirectory() as tmp:
        ref_path = Path(tmp) / "references.npz"
        subprocess.run([sys.executable, str(Path(__file__).resolve()), *passthrough,
                        "--reference-worker", str(ref_path)], check=True, cwd=ROOT)
        references = dict(np.load(ref_path))
        reference_info = json.loads(Path(str(ref_path) + ".json").read_text())
        agreement_path = Path(tmp) / "agreement.json"
        subprocess.run([sys.executable, str(Path(__file__).resolve()), *passthrough,
                        "--agreement-worker", str(agreement_path)], check=True, cwd=ROOT)
        agreement = json.loads(agreement_path.read_text())
    result["seconds_references"] = time.perf_counter() - started

    result["sweeps"] = {}
    for name, document in scene_documents().items():
        result["sweeps"][name] = {**reference_info[name], **sweep(name, document, references[name], args)}

    native = {"agreement": agreement,
              "default_xla_flags": native_speed(args, "", project_only=False),
              "ynn_fusion_off": native_speed(args, NO_YNN_FLAGS, project_only=True),
              # The default scene (earth atmosphere + height fog; no native loop for it): the project's
              # segment rate, counting samples per medium (2 media: 2 × samples merged segments per ray).
              "default_scene_project_only": native_speed(args, "", project_only=True,
                                                         scene=ROOT / "data/scenes/default.json")}
    native["default_scene_project_only"]["segments_per_ray"] = 2 * args.native_samples
    for entry in native["default_scene_project_only"]["methods"].values():
        entry["merged_segment_evaluations_per_s"] = 2 * entry["evaluations_per_s"]
    methods = native["default_xla_flags"]["methods"]
    default_name = next(k for k in methods if k.startswith("project_chunk_rays_"))
    summary = {"project_default_evaluations_per_s": methods[default_name]["evaluations_per_s"],
               "native_scalar_evaluations_per_s": methods["native_scalar"]["evaluations_per_s"],
               "native_simd_evaluations_per_s": methods["native_simd"]["evaluations_per_s"],
               "project_default_time_over_native_scalar": methods[default_name]["time_over_native_scalar"],
               "project_default_time_over_native_simd": methods[default_name]["time_over_native_simd"]}
    for key, entry in methods.items():
        if key.startswith("project_chunk_rays_") and key != default_name:
            summary[f"{key}_time_over_native_simd"] = entry["time_over_native_simd"]
    for key, entry in native["ynn_fusion_off"]["methods"].items():
        summary[f"ynn_off_{key}_evaluations_per_s"] = entry["evaluations_per_s"]
    native["summary"] = summary
    result["native_limit"] = native
    result["load_average_end"] = os.getloadavg()
    result["seconds_total"] = time.perf_counter() - started
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")


if __name__ == "__main__":
    main()
