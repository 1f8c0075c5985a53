"""Mitsuba 3 versions of scatter_jax's box-fog scenes, for the reference comparisons.

A scatter_jax scene document (one `box_fog` medium, directional, point or spot lights, a pinhole camera, black
background) becomes a Mitsuba scene dict for `mi.load_dict` in the `scalar_rgb` variant:

- integrator `volpath` with `max_depth=2`: camera → one scattering event → light, i.e. single scattering
  in Mitsuba's depth counting (depth 1 is the directly visible emitters, of which there are none here);
- sensor `perspective` (`fov_axis="y"`, the same look-at frame, `near_clip` = the camera's `near`, box
  pixel filter), inside the medium when the camera is inside the box;
- the box as a `cube` (the unit cube [−1, 1]³ scaled and translated) with a `null` BSDF and a `homogeneous`
  interior: `sigma_t` = (β + absorption)·ρ, `albedo` = β/(β + absorption), per RGB channel;
- each light as a Mitsuba emitter (`emitter_dict`: directional, point or spot).

Phases: `hg` and `isotropic` map to Mitsuba's plugins of the same name, `rayleigh` to `rayleigh`, and
`cornette_shanks` to a `tabphase` table. Mitsuba's `tabphase` takes its values on a uniform grid of cos θ from
−1 to 1 in the *physics* convention (cos θ = 1 is forward scattering, the convention of scatter_jax's phase
functions), linearly interpolated and normalised by Mitsuba; `tabphase_values` writes such a table.

Mitsuba is imported only inside the functions, so this module imports without it.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import relative_rmse as relative_rmse  # noqa: E402  (tests/helpers.py, the one home; re-exported)

# Mitsuba's renders of the CI cases (`ci`-marked tests in tests/reference), cached by
# benchmarks/make_mitsuba_ci_references.py: live they cost a minute each. Keyed by the SHA-256 of the case
# (document, spp, seeds, options): a case whose scene changes misses the cache and renders live.
RENDER_CACHE = Path(__file__).resolve().parents[1] / "data" / "mitsuba_ci_renders.npz"
# Set to a folder, live renders are also written there (one .npy per case) for that script to pack.
RECORD_ENV = "SCATTER_JAX_RECORD_MITSUBA"

# Points of a tabphase table: linear interpolation of a g = 0.7 Cornette–Shanks lobe on this grid is
# accurate to ~1e-5 relative (the lobe's width in cos θ is ~(1 − g)²/g ≈ 0.13).
TABPHASE_POINTS = 4001


def require_mitsuba():
    """Mitsuba in its `scalar_rgb` variant (the one that works on these machines), or skip the calling
    test module: the `reference` extra may be absent, or built without that variant."""
    import pytest

    mi = pytest.importorskip("mitsuba")
    try:
        mi.set_variant("scalar_rgb")
    except Exception as error:  # noqa: BLE001 - a build without the variant
        pytest.skip(f"mitsuba scalar_rgb variant unavailable: {error}", allow_module_level=True)
    return mi


def cornette_shanks(mu, g):
    """3(1 − g²)/(8π(2 + g²)) · (1 + μ²)/(1 + g² − 2gμ)^1.5 (sr⁻¹), μ = cos θ, g > 0 forward."""
    mu = np.asarray(mu, float)
    return (3.0 * (1.0 - g * g) / (8.0 * math.pi * (2.0 + g * g))
            * (1.0 + mu * mu) / (1.0 + g * g - 2.0 * g * mu) ** 1.5)


def henyey_greenstein(mu, g):
    """(1 − g²)/(4π(1 + g² − 2gμ)^1.5) (sr⁻¹), μ = cos θ, g > 0 forward."""
    mu = np.asarray(mu, float)
    return (1.0 - g * g) / (4.0 * math.pi * (1.0 + g * g - 2.0 * g * mu) ** 1.5)


def rayleigh(mu):
    mu = np.asarray(mu, float)
    return 3.0 / (16.0 * math.pi) * (1.0 + mu * mu)


def tabphase_values(phase, points=TABPHASE_POINTS, reverse=False):
    """A `tabphase` `values` string: phase(μ) on μ = linspace(−1, 1, points) (`reverse`: μ from 1 to −1,
    the wrong orientation, for the convention check)."""
    mu = np.linspace(-1.0, 1.0, points)
    if reverse:
        mu = mu[::-1]
    return ",".join(f"{v:.9g}" for v in phase(mu))


def phase_dict(phase_doc, tabulate=False, reverse=False):
    """Mitsuba phase dict for a scatter_jax `phase` section. `tabulate`: a `tabphase` even for hg and
    rayleigh (to check the table's convention against Mitsuba's own plugins)."""
    phase_doc = phase_doc or {"kind": "isotropic"}
    kind = phase_doc.get("kind", "isotropic")
    g = float(phase_doc.get("g", 0.0))
    if kind == "cornette_shanks" or tabulate:
        function = {"cornette_shanks": lambda mu: cornette_shanks(mu, g),
                    "hg": lambda mu: henyey_greenstein(mu, g),
                    "rayleigh": rayleigh,
                    "isotropic": lambda mu: np.full_like(mu, 1.0 / (4.0 * math.pi))}[kind]
        return {"type": "tabphase", "values": tabphase_values(function, reverse=reverse)}
    if kind == "hg":
        return {"type": "hg", "g": g}
    if kind in ("rayleigh", "isotropic"):
        return {"type": kind}
    raise ValueError(f"phase kind {kind!r}")


def _rgb(value):
    values = np.broadcast_to(np.asarray(value, float), (3,))
    return [float(v) for v in values]


def camera_inside(doc):
    camera, box = doc["camera"], doc["media"][0]
    return all(lo < p < hi for p, lo, hi in zip(camera["position"], box["min"], box["max"]))


def mitsuba_scene_dict(doc, max_depth=2, spp=1024, tabulate=False, reverse_table=False):
    """The Mitsuba scene dict of a scatter_jax box-fog scene document (see the module docstring)."""
    import mitsuba as mi

    (medium,) = doc["media"]
    if medium["kind"] != "box_fog":
        raise ValueError("only box_fog scenes have a Mitsuba counterpart here")
    camera = doc["camera"]
    if camera.get("kind", "pinhole") != "pinhole":
        raise ValueError("only pinhole cameras")
    rho = float(medium.get("rho", 1.0))
    beta = np.asarray(_rgb(medium["beta"]))
    absorption = np.asarray(_rgb(medium.get("absorption", 0.0)))
    sigma_t = (beta + absorption) * rho
    albedo = beta / (beta + absorption)
    lo = np.asarray(medium["min"], float)
    hi = np.asarray(medium["max"], float)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    transform = mi.ScalarTransform4f()

    fog = {"type": "homogeneous", "id": "fog",
           "albedo": {"type": "rgb", "value": [float(a) for a in albedo]},
           "sigma_t": {"type": "rgb", "value": [float(s) for s in sigma_t]},
           "scale": 1.0,
           "phase": phase_dict(medium.get("phase"), tabulate=tabulate, reverse=reverse_table)}
    sensor = {"type": "perspective", "fov": float(camera["fov_y_deg"]), "fov_axis": "y",
              "near_clip": float(camera.get("near", 0.1)), "far_clip": float(camera.get("far", 1e6)),
              "to_world": transform.look_at(origin=_rgb(camera["position"]), target=_rgb(camera["look_at"]),
                                            up=_rgb(camera.get("up", [0, 0, 1]))),
              "film": {"type": "hdrfilm", "width": int(camera["width"]), "height": int(camera["height"]),
                       "rfilter": {"type": "box"}, "pixel_format": "rgb"},
              "sampler": {"type": "independent", "sample_count": int(spp)}}
    if camera_inside(doc):
        sensor["medium"] = {"type": "ref", "id": "fog"}
    scene = {"type": "scene",
             "integrator": {"type": "volpath", "max_depth": int(max_depth)},
             "fog": fog,
             "sensor": sensor,
             "box": {"type": "cube",
                     "to_world": transform.translate(_rgb(centre)) @ transform.scale(_rgb(half)),
                     "bsdf": {"type": "null"},
                     "interior": {"type": "ref", "id": "fog"}}}
    for i, light in enumerate(doc["lights"]):
        scene[f"light_{i}"] = emitter_dict(light, lo, hi)
    return scene


def emitter_dict(light, box_min, box_max):
    """The Mitsuba emitter of a scatter_jax light lighting the box [box_min, box_max].

    - `directional` (no visible disk) → `directional` with `direction` = −to_light, the same `irradiance`;
    - `point` → `point` with the same `intensity` (W/sr);
    - `spot` → `spot` with `cutoff_angle` = `beam_width` = half_angle_deg (Mitsuba's falloff between the two
      angles vanishes: a hard edge) and the same `intensity` (Mitsuba's is the W/sr at the centre, constant
      out to `beam_width`), pointed along `direction`.

    Mitsuba's point and spot lights have no `range`: the light's must reach every corner of the box (for a
    spot, its cone height along the axis must exceed every corner's), or this raises.
    """
    import mitsuba as mi

    kind = light["kind"]
    if kind == "directional":
        if "angular_radius_deg" in light:
            raise ValueError("only directional lights without a visible disk")
        to_light = np.asarray(light["to_light"], float)
        to_light = to_light / np.linalg.norm(to_light)
        return {"type": "directional", "direction": [float(-c) for c in to_light],
                "irradiance": {"type": "rgb", "value": _rgb(light["irradiance"])}}
    position = np.asarray(light["position"], float)
    corners = np.array([[x, y, z] for x in (box_min[0], box_max[0]) for y in (box_min[1], box_max[1])
                        for z in (box_min[2], box_max[2])], float) - position
    intensity = {"type": "rgb", "value": _rgb(light["intensity"])}
    if kind == "point":
        if np.linalg.norm(corners, axis=1).max() >= float(light["range"]):
            raise ValueError("the point light's range must enclose the box (Mitsuba's point has none)")
        return {"type": "point", "position": [float(c) for c in position], "intensity": intensity}
    if kind == "spot":
        axis = np.asarray(light["direction"], float)
        axis = axis / np.linalg.norm(axis)
        if (corners @ axis).max() >= float(light["range"]):
            raise ValueError("the spot light's range must exceed the box along its axis (Mitsuba's has none)")
        # Any up vector not parallel to the axis: the cone is symmetric about it.
        up = [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0]
        angle = float(light["half_angle_deg"])
        return {"type": "spot", "intensity": intensity, "cutoff_angle": angle, "beam_width": angle,
                "to_world": mi.ScalarTransform4f().look_at(origin=_rgb(position), target=_rgb(position + axis),
                                                           up=up)}
    raise ValueError(f"light kind {kind!r}")


def render_key(doc, spp, seeds, scene_options) -> str:
    """The cache key of a case: the SHA-256 of its document, spp, seeds and Mitsuba scene options."""
    text = json.dumps({"doc": doc, "spp": int(spp), "seeds": [int(s) for s in seeds], "options": scene_options},
                      sort_keys=True, default=float)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@functools.cache
def _cached_renders() -> dict:
    if not RENDER_CACHE.exists():
        return {}
    with np.load(RENDER_CACHE) as data:
        return {key: data[key] for key in data.files}


def mitsuba_renders(doc, spp, seeds=(0, 1), **scene_options):
    """Mitsuba's independent renders of `doc`, one per seed with `spp // len(seeds)` samples per pixel each:
    (n, H, W, 3), from `RENDER_CACHE` where the case is there, else rendered (and recorded under
    `$SCATTER_JAX_RECORD_MITSUBA` if set)."""
    key = render_key(doc, spp, seeds, scene_options)
    record = os.environ.get(RECORD_ENV)
    cached = None if record else _cached_renders().get(key)  # recording renders every case anew
    if cached is not None:
        return np.asarray(cached, float)
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    scene = mi.load_dict(mitsuba_scene_dict(doc, spp=spp, **scene_options))
    each = max(1, spp // len(seeds))
    images = np.stack([np.asarray(mi.render(scene, seed=seed, spp=each), float) for seed in seeds])
    if record:
        np.save(Path(record) / f"{key}.npy", images.astype(np.float32))
    return images


def render_mitsuba(doc, spp, seeds=(0, 1), **scene_options):
    """Mitsuba's image of `doc` (H, W, 3), the mean of renders with `spp // len(seeds)` samples per pixel
    each (`mitsuba_renders`), and its relative noise: the expected relative RMSE of that mean about its
    expectation, estimated from the spread of the renders (for two, ‖a − b‖/2 relative to the mean image)."""
    images = mitsuba_renders(doc, spp, seeds, **scene_options)
    mean = images.mean(axis=0)
    n = len(images)
    # Var(mean) = Var(one)/n; the sample variance over the n renders estimates Var(one).
    variance = images.var(axis=0, ddof=1).mean() if n > 1 else np.nan
    scale = math.sqrt(np.mean(mean ** 2))
    noise = math.sqrt(variance / n) / scale if scale > 0 else math.nan
    return mean, noise


def mean_difference(a, b):
    """Per-channel relative difference of the image means, (mean(a) − mean(b))/mean(b), shape (3,)."""
    a = np.asarray(a, float).reshape(-1, 3).mean(axis=0)
    b = np.asarray(b, float).reshape(-1, 3).mean(axis=0)
    return (a - b) / b


def box_fog_doc(camera="outside", phase=None, beta=0.015, absorption=0.002, width=32, height=24):
    """The box_fog.json scene (data/scenes) at a small resolution, optionally with the camera inside the box
    (at the origin, looking at (1, 2, 0.3)), another phase or another β."""
    doc = {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "up": [0, 0, 1],
                      "fov_y_deg": 50, "width": width, "height": height},
           "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50],
                      "beta": beta, "absorption": absorption, "rho": 1.0,
                      "phase": copy.deepcopy(phase) if phase else {"kind": "hg", "g": 0.55}}],
           "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
           "render": {"samples": 64, "scattering": "single", "supersample": 1, "jitter": "none", "seed": 0}}
    if camera == "inside":
        doc["camera"]["position"] = [0, 0, 0]
        doc["camera"]["look_at"] = [1, 2, 0.3]
    elif camera != "outside":
        raise ValueError(camera)
    return doc
