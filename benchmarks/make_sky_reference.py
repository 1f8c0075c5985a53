"""Converged path-traced references of plane-parallel earth skies, for `tests/test_multiple_lut.py`.

The foundation issue's plane-parallel sky (Rayleigh + Cornette–Shanks Mie, no ozone, black ground, camera 2 m
above the ground) seen by a small fisheye looking up and a small pinhole low over the horizon, with the sun at
5° and 40° elevation, path-traced with every order of scattering (`scatter_jax.pathtrace`, float64,
supersample 2 as the test's render). A sky's paths mostly leave the atmosphere unscattered, so the tracer
needs many paths per pixel: the cached file used the default 131072 (noise of the mean 0.35–0.5%, about
6 min on the loaded 2-core CI machine). Writes
`tests/data/plane_parallel_sky_reference.npz` holding, per case, the scene document (JSON), the radiance, its
variance (of the mean) and the single-scattering-only path-traced radiance. Usage:
    python benchmarks/make_sky_reference.py [--spp 131072] [--out tests/data/plane_parallel_sky_reference.npz]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax  # noqa: E402
from scatter_jax.integrate._pathtrace import pathtrace_layers  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "tests" / "data" / "plane_parallel_sky_reference.npz"
CAMERA_Z = 2.0
SUN_ELEVATIONS_DEG = (5.0, 40.0)

# Fisheye looking up (9×9: zenith to about 2° elevation) and a pinhole low over the horizon, 30° in azimuth
# off the sun (6×4: elevations about 2°–14°).
_LOW_AZ, _LOW_EL = math.radians(30.0), math.radians(8.0)
CAMERAS = {
    "fisheye_up": {"kind": "fisheye", "look_at": [0.0, 0.0, 1000.0], "up": [0.0, 1.0, 0.0], "fov_deg": 180.6,
                   "width": 9, "height": 9},
    "pinhole_low": {"kind": "pinhole", "look_at": [1000 * math.cos(_LOW_EL) * math.cos(_LOW_AZ),
                                                   1000 * math.cos(_LOW_EL) * math.sin(_LOW_AZ),
                                                   CAMERA_Z + 1000 * math.sin(_LOW_EL)],
                    "fov_y_deg": 18.0, "width": 6, "height": 4},
}


def sky_document(camera: str, sun_elevation_deg: float) -> dict:
    e = math.radians(sun_elevation_deg)
    return {"camera": dict(CAMERAS[camera], position=[0.0, 0.0, CAMERA_Z]),
            "media": [{"kind": "earth_atmosphere", "shape": "plane_parallel", "ozone": None, "ground_albedo": 0}],
            "lights": [{"kind": "directional", "to_light": [math.cos(e), 0.0, math.sin(e)]}],
            "render": {"scattering": "multiple", "samples": 256, "supersample": 2}}


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--spp", type=int, default=131072)
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    arrays = {"spp": np.asarray(args.spp)}
    for camera in CAMERAS:
        for sun in SUN_ELEVATIONS_DEG:
            key = f"{camera}_sun{sun:g}"
            doc = sky_document(camera, sun)
            scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
            start = time.perf_counter()
            full = pathtrace_layers(scene, args.spp, seed=1)
            single = pathtrace_layers(scene, max(args.spp // 4, 1), max_bounces=1, seed=2)
            radiance = np.asarray(full["radiance"])
            arrays[f"{key}_document"] = np.asarray(json.dumps(doc))
            arrays[f"{key}_radiance"] = radiance
            arrays[f"{key}_variance"] = np.asarray(full["variance"])
            arrays[f"{key}_single"] = np.asarray(single["radiance"])
            noise = math.sqrt(float(np.mean(np.asarray(full["variance"])))) / math.sqrt(float(np.mean(radiance ** 2)))
            print(f"{key}: {time.perf_counter() - start:.0f} s, relative noise of the mean {noise:.2%}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
