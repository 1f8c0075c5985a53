"""Time of `render.scattering: "multiple"` (default method and options) against single scattering.

The issue's bound: no more than 3× the single-scattering time with 128 samples and supersample 2, measured at
64×48 and 320×180. Scenes: the error report's box fog (100 m box, camera outside) at τ = 4, albedo 1,
HG g = 0.8 (the thickest the bound covers: the most orders), lit by a directional light, seen from outside
and from inside (camera at (0, −30, 5): every view ray then takes the near-camera correction); and the same
box lit by a point light. float32. Each configuration is rendered once to compile, then
`REPEATS` times interleaved with the others; the medians of the wall-clock time and of the process CPU time
are reported (the machine is a loaded, shared 2-core Xeon: the CPU time is the steadier of the two). Also the
time that order selection saves (single scattering is marched, `closed_form: false`, as the bound
asks; the closed form's time is reported beside it): the default (orders resolved from the scene) against a fixed 16 orders, and
a thin fog (τ = 0.01, orders resolved to 1), where nothing is built, against 4 forced orders.

Usage: `python benchmarks/multiple_time.py` → benchmarks/results/multiple_time.json
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import jax.numpy as jnp

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 15
POINT = {"kind": "point", "position": [30, -65, 20], "intensity": [3000, 3000, 3000], "range": 1000}


INSIDE = [0, -30, 5]


def document(width, height, tau=4.0, albedo=1.0, g=0.8, lights=None, camera=(0, -120, 10)):
    sigma_t = tau / 100.0
    return {"camera": {"position": list(camera), "look_at": [0, 0, 0], "fov_y_deg": 50, "width": width,
                       "height": height},
            "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": albedo * sigma_t,
                       "absorption": (1 - albedo) * sigma_t, "phase": {"kind": "hg", "g": g}}],
            "lights": lights or [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1, 1, 1]}],
            "render": {"samples": 128, "supersample": 2, "scattering": "multiple"}}


def measure(configurations):
    """{name: (scene, options)} → {name: {"wall_s", "cpu_s"}} (medians), interleaved repeats."""
    for scene, options in configurations.values():
        sj.render(scene, **options).block_until_ready()
    wall = {name: [] for name in configurations}
    cpu = {name: [] for name in configurations}
    for _ in range(REPEATS):
        for name, (scene, options) in configurations.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            sj.render(scene, **options).block_until_ready()
            wall[name].append(time.perf_counter() - start)
            cpu[name].append(time.process_time() - start_cpu)
    return {name: {"wall_s": statistics.median(wall[name]), "cpu_s": statistics.median(cpu[name])}
            for name in configurations}


def main():
    results = {"repeats": REPEATS, "resolutions": {}}
    for width, height in ((64, 48), (320, 180)):
        directional = sj.load_scene(document(width, height), dtype=jnp.float32)
        inside = sj.load_scene(document(width, height, camera=INSIDE), dtype=jnp.float32)
        point = sj.load_scene(document(width, height, lights=[POINT]), dtype=jnp.float32)
        thin = sj.load_scene(document(width, height, tau=0.01), dtype=jnp.float32)
        # Single scattering marched (`closed_form: false`): the bound is against the march; the closed
        # form of a homogeneous box under a directional light is timed beside it.
        march = {"scattering": "single", "closed_form": False}
        configurations = {
            "directional single": (directional, march),
            "directional single, closed form": (directional, {"scattering": "single"}),
            "directional multiple": (directional, {}),
            "directional multiple, 16 orders": (directional, {"multiple": {"orders": 16}}),
            "inside single": (inside, march),
            "inside multiple": (inside, {}),
            "point single": (point, march),
            "point multiple": (point, {}),
            "thin single": (thin, march),
            "thin multiple (nothing built)": (thin, {}),
            "thin multiple, 4 orders": (thin, {"multiple": {"orders": 4}}),
        }
        times = measure(configurations)
        entry = {"times": times, "orders": {"directional": directional.options.multiple.resolved,
                                            "inside": inside.options.multiple.resolved,
                                            "point": point.options.multiple.resolved,
                                            "thin": thin.options.multiple.resolved}}
        for kind in ("wall_s", "cpu_s"):
            entry[f"ratio_directional_{kind}"] = times["directional multiple"][kind] / \
                times["directional single"][kind]
            entry[f"ratio_inside_{kind}"] = times["inside multiple"][kind] / times["inside single"][kind]
            entry[f"ratio_point_{kind}"] = times["point multiple"][kind] / times["point single"][kind]
            entry[f"saved_by_order_choice_{kind}"] = times["directional multiple, 16 orders"][kind] - \
                times["directional multiple"][kind]
            entry[f"saved_thin_{kind}"] = times["thin multiple, 4 orders"][kind] - \
                times["thin multiple (nothing built)"][kind]
        results["resolutions"][f"{width}x{height}"] = entry
        print(f"{width}×{height}: " + json.dumps(entry, indent=1), flush=True)
    out = ROOT / "benchmarks" / "results" / "multiple_time.json"
    out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
