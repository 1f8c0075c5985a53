"""Hashes of renders that a pure restructure must leave bitwise unchanged (the layout issue's check).

Renders every scene in data/scenes/ and six more (a Hošek–Wilkie sky, spectral mode, a plane-parallel sky, a
fisheye camera, a box fog seen by the path tracer, a height fog under a sun), each with single and with
multiple scattering, at a reduced size (48 × 27 pixels, 16 samples, so the whole run takes minutes), and
prints one line per render: its name and the SHA-256 of its float32 radiance bytes. Run at two commits on
the same machine and `diff` the outputs: any changed bit shows.

    .venv/bin/python benchmarks/layout_bitwise.py > before.txt   # at the first commit
    .venv/bin/python benchmarks/layout_bitwise.py > after.txt    # at the last
    diff before.txt after.txt

Only the public API is used (`scatter_jax.load_scene`, `scatter_jax.render`, the path tracer), so the
script runs unchanged on either side of a restructure.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import sys
from pathlib import Path

import numpy as np

import scatter_jax

ROOT = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT, SAMPLES = 48, 27, 16


def _path_tracer():
    """The path tracer: `scatter_jax.pathtrace.pathtrace` in the flat layout (a module), else the function
    `scatter_jax.pathtrace` that the package re-exports. Strings, so that no tool rewrites them."""
    try:
        return importlib.import_module("scatter_jax" + ".pathtrace").pathtrace
    except ModuleNotFoundError:
        return importlib.import_module("scatter_jax").pathtrace


def _small(document, width=WIDTH, height=HEIGHT):
    document = copy.deepcopy(document)
    document["camera"]["width"], document["camera"]["height"] = width, height
    render = document.setdefault("render", {})
    render["samples"] = min(int(render.get("samples", 64)), SAMPLES)
    render.pop("supersample", None)
    return document


def _extra_scenes():
    sun = [0.3, 0.8, 0.35]
    pinhole = {"position": [0.0, -150.0, 20.0], "look_at": [0.0, 0.0, 0.0], "fov_y_deg": 40.0,
               "width": WIDTH, "height": HEIGHT}
    box = {"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": [0.02, 0.015, 0.01],
           "absorption": 0.002, "rho": 1.0, "phase": {"kind": "hg", "g": 0.55}}
    sky_camera = {"kind": "fisheye", "position": [0.0, 0.0, 2.0], "look_at": [0.0, 0.0, 1000.0],
                  "up": [0.0, 1.0, 0.0], "fov_deg": 180.0, "width": 24, "height": 24}
    lights = [{"kind": "directional", "to_light": sun}]
    return {
        "hosek_wilkie_sky": {"camera": {"position": [0, 0, 30], "look_at": [0, 1000, 60], "fov_y_deg": 60,
                                        "width": WIDTH, "height": HEIGHT},
                             "media": [{"kind": "height_fog", "beta": 0.0006, "absorption": 2e-5, "rho": 1.0,
                                        "scale_height": 60, "top": 600, "phase": {"kind": "hg", "g": 0.6}}],
                             "lights": lights, "sky": {"kind": "hosek_wilkie", "turbidity": 3.0},
                             "render": {"samples": SAMPLES}},
        "spectral_sphere_sky": {"camera": dict(sky_camera), "media": [{"kind": "earth_atmosphere"}],
                                "lights": lights, "render": {"samples": SAMPLES, "spectral": {"wavelengths": 8}}},
        "plane_parallel_sky": {"camera": dict(sky_camera),
                               "media": [{"kind": "earth_atmosphere", "shape": "plane_parallel"}],
                               "lights": lights, "render": {"samples": SAMPLES}},
        "fisheye_box": {"camera": {**sky_camera, "position": [0.0, 0.0, -20.0]}, "media": [box],
                        "lights": lights, "render": {"samples": SAMPLES}},
        "box_fog": {"camera": pinhole, "media": [box], "lights": lights, "render": {"samples": SAMPLES}},
    }


def main() -> int:
    scenes = {}
    for path in sorted((ROOT / "data" / "scenes").glob("*.json")):
        scenes[path.stem] = (_small(json.loads(path.read_text())), path.parent)
    for name, document in _extra_scenes().items():
        scenes[name] = (document, ROOT)
    tracer = _path_tracer()
    for name, (document, base_dir) in scenes.items():
        for scattering in ("single", "multiple"):
            doc = copy.deepcopy(document)
            doc["render"]["scattering"] = scattering
            blur = doc["render"].get("blur")
            if scattering == "multiple" and isinstance(blur, dict) and blur.get("light_sigma"):
                blur["light_sigma"] = 0.0  # the light guide models single scattering only (a scene error)
            try:
                scene = scatter_jax.load_scene(doc, base_dir=str(base_dir))
                image = np.asarray(scatter_jax.render(scene), np.float32)
                digest = hashlib.sha256(image.tobytes()).hexdigest()[:16]
                print(f"{name:24s} {scattering:8s} render    {digest}  mean {image.mean():.6e}", flush=True)
            except Exception as error:  # a scene this mode does not take: its message is the record
                print(f"{name:24s} {scattering:8s} render    error: {str(error).splitlines()[0]}", flush=True)
        if name in ("box_fog", "fisheye_box", "plane_parallel_sky"):
            scene = scatter_jax.load_scene(_small(document, 16, 9) if name == "box_fog" else document,
                                           base_dir=str(base_dir))
            image = np.asarray(tracer(scene, 8, seed=3), np.float32)
            digest = hashlib.sha256(image.tobytes()).hexdigest()[:16]
            print(f"{name:24s} {'all':8s} pathtrace {digest}  mean {image.mean():.6e}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
