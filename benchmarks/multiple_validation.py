"""A validation campaign for the multiple-scattering methods (issue 15, item 1).

Scenes no single box can pass by luck: `DRAWN` scenes drawn once, with the fixed seed `SEED` and no redraws,
from the distribution written in `draw_scenes` (below), the user's measured failing scenes as fixed scenes
(`fixed_scenes`), and a stress set beyond the distribution (`stress_scenes`). Every scene is a scene document
(the JSON of docs/scene_file.md) at WIDTH×HEIGHT pixels, 128 samples, supersample 2, float32.

**The distribution** (`draw_scenes`; τ is the optical thickness, the largest channel's where β is coloured):

- 18 *box fogs under a directional light*: the box 100 × 100 × 100/f m with f log-uniform in [1, 4] (cube to
  4:4:1 slab, z the short axis); τ along the short axis log-uniform in [0.1, 5]; albedo uniform in [0.5, 1];
  phase HG g ∈ U[−0.3, 0.9] (probability 1/2), Cornette–Shanks g ∈ U[0.5, 0.9] (1/4) or Rayleigh with
  coloured β ∝ λ⁻⁴ at 680/550/440 nm (1/4); the light's direction uniform on the whole sphere (behind the fog
  too: the camera then looks toward it); the camera outside (probability 0.7: at 1–1.6× the distance where the
  box's bounding sphere fills a 50° view, from a direction uniform in elevation −20°…70°, looking at the
  centre) or inside (0.3: uniform in the inner 80% of the box, looking level ±30°, 60° view);
- 10 *small boxes with a point or spot light* (probability 1/2 each): the box 20 × 20 × 20/f m, f in [1, 4],
  τ, albedo, phase as above; the lamp inside the box (probability 0.6, uniform in its inner 60%) or outside
  (1–2 box sizes from the centre); a point light's range 1.5× the box's diagonal, a spot's half angle
  U[15°, 45°], its axis toward the box's centre (outside) or random in the lower hemisphere (inside), its range
  2× the diagonal; the camera outside or inside as above;
- 6 *height fogs with a lamp*: base 0, scale height U[5, 30] m, a black ground (albedo 0: the path tracer's
  ground is black) at z = 0; a point or spot light at 2–12 m, range R ∈ U[15, 50] m; τ = σ_t(z = 0)·R
  log-uniform in [0.1, 5], albedo and phase as above; the camera at 1.5–5 m, 0.8–2 R from the lamp, looking at
  it;
- 6 *skies*: plane-parallel (probability 2/3) or spherical earth atmosphere (Rayleigh, Mie, no ozone), haze
  `mie.rho` log-uniform in [1, 10] (Mie τ 0.005–0.05), Mie phase Cornette–Shanks g ∈ U[0.7, 0.85] or HG
  g ∈ U[0.6, 0.85], ground albedo U[0, 0.3] for plane-parallel skies and 0 for spherical ones (no reference
  here lights a spherical planet's ground), the sun at elevation U[3°, 60°], the camera 2 m above the ground,
  a 40° pinhole at elevation U[5°, 35°], azimuth U[0°, 180°] from the sun.

**References.** Box and height fogs and spherical skies: the project's path tracer (`pathtrace_layers`, all
orders), run in calls of `CALL_SPP` paths per pixel with fresh seeds, alternating between two independent
halves, until the noise of the mean estimated from the halves, rms(A − B)/2 / rms((A + B)/2), is below
`TARGET_NOISE` (or the scene's time cap is reached; the stress set's target is 3%, enough to test its means).
Plane-parallel skies: DISORT (PythonicDISORT in a separate venv, `benchmarks/multiple_validation_disort.py`),
when its cached result is there. References are cached one file per scene in
`benchmarks/results/multiple_validation_refs/` (float32), with the scene's document: a changed scene is rebuilt,
the others are kept, and `--batch K` builds batch K only, so the set can be built a batch at a time.

**Report** (`--report`): per method (`single`, the default `segmented`, `lut` where `multiple_lut.build` gives
the scene a source) the relative RMSE against the reference (`tests/helpers.py::relative_rmse`) with the
reference's noise taken out in quadrature, sqrt(max(e² − n², 0)); its median, 90th percentile and worst over the
campaign (the drawn scenes), each channel's image-mean bias, and the error against τ, g, albedo and the view
angle to the light; the fixed and stress scenes separately. `--time` measures each scene's cost: the default
method's time over single scattering's at 320×180, 128 samples, supersample 1 (median of 3 renders after a
warm-up), cached in multiple_validation_times.json, which the report reads. `--mitsuba` adds Mitsuba 3
`volpath` cross-checks of box-fog scenes. Writes benchmarks/results/multiple_validation.{json,md,png}.

Usage:
    python benchmarks/multiple_validation.py --list
    python benchmarks/multiple_validation.py --batch 0 [--batch 1 ...]    # build references
    python benchmarks/multiple_validation.py --time [--scene NAME ...]   # cost ratios, cached
    python benchmarks/multiple_validation.py --report
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from helpers import pinhole_directions, relative_rmse  # noqa: E402  (tests/helpers.py: the one home of relative RMSE)

RESULTS = ROOT / "benchmarks" / "results"
REFS = RESULTS / "multiple_validation_refs"
SEED = 15
DRAWN = 40
WIDTH, HEIGHT = 32, 24
SAMPLES = 128
SUPERSAMPLE = 2
# Sub-pixel rays per axis of the methods' renders where the reference is Mitsuba's: its box filter averages the
# whole pixel, the path tracer and the scenes' supersample 2 a 2×2 stratified set, so a box's edge pixels
# differed by up to 28% at 2 (box16: 8.0% off at 2, 1.7% at 8, the interior within 1% at both). The path-traced
# references share the scenes' 2×2 rays and are compared at 2.
MITSUBA_SUPERSAMPLE = 8
CALL_SPP = 1024
TARGET_NOISE = 0.01
STRESS_NOISE = 0.03
TIME_CAP_S = 240.0  # per scene; a scene stopped by it reports its (larger) noise
LAMP_TIME_CAP_S = 150.0  # point and spot lights: the collision estimator's 1/r² has unbounded variance
STRESS_TIME_CAP_S = 150.0
BATCH_SIZE = 10
INCONCLUSIVE_NOISE = 0.05  # a reference noisier than this is reported but left out of the statistics
RAYLEIGH_COLOUR = tuple((440.0 / wavelength) ** 4 for wavelength in (680.0, 550.0, 440.0))  # β ∝ λ⁻⁴, blue 1
TIME_WIDTH, TIME_HEIGHT, TIME_SAMPLES, TIME_REPEATS = 320, 180, 128, 3


# ----------------------------------------------------------------------------------------------------------
# Scene documents

def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _direction(elevation_deg, azimuth_deg):
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    return [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]


def _render():
    return {"samples": SAMPLES, "supersample": SUPERSAMPLE, "scattering": "multiple"}


def _camera(position, look_at, fov, width=WIDTH, height=HEIGHT):
    position, look_at = np.asarray(position, float), np.asarray(look_at, float)
    forward = _unit(look_at - position)
    up = [0.0, 0.0, 1.0] if abs(forward[2]) < 0.99 else [0.0, 1.0, 0.0]
    return {"position": [round(float(x), 4) for x in position], "look_at": [round(float(x), 4) for x in look_at],
            "up": up, "fov_y_deg": fov, "width": width, "height": height}


def _phase(kind, g):
    if kind == "rayleigh":
        return {"kind": "rayleigh"}
    return {"kind": kind, "g": round(float(g), 4)}


def _coefficients(sigma_t, albedo, kind):
    if kind == "rayleigh":
        sigma = [sigma_t * c for c in RAYLEIGH_COLOUR]
        return [albedo * s for s in sigma], [(1.0 - albedo) * s for s in sigma]
    return albedo * sigma_t, (1.0 - albedo) * sigma_t


def box_scene(size, flat, tau, albedo, kind, g, light, camera, long_axis_tau=False):
    """A box fog size × size × size/flat centred at the origin; τ along the short axis (or the long one)."""
    half = np.array([size, size, size / flat]) / 2.0
    sigma_t = tau / (size if long_axis_tau else size / flat)
    beta, absorption = _coefficients(sigma_t, albedo, kind)
    medium = {"kind": "box_fog", "min": [float(-x) for x in half], "max": [float(x) for x in half],
              "beta": beta, "absorption": absorption, "phase": _phase(kind, g)}
    return {"camera": camera, "media": [medium], "lights": [light], "render": _render()}


def outside_camera(half, elevation_deg, azimuth_deg, distance_factor, fov=50.0):
    radius = float(np.linalg.norm(half))
    distance = distance_factor * radius / math.sin(math.radians(fov / 2))
    return _camera(distance * np.asarray(_direction(elevation_deg, azimuth_deg)), [0.0, 0.0, 0.0], fov)


def inside_camera(position, elevation_deg, azimuth_deg, fov=60.0):
    position = np.asarray(position, float)
    return _camera(position, position + 10.0 * np.asarray(_direction(elevation_deg, azimuth_deg)), fov)


def directional(to_light):
    return {"kind": "directional", "to_light": [round(float(x), 5) for x in _unit(to_light)],
            "irradiance": [1.0, 1.0, 1.0]}


def point_light(position, range_m, intensity=100.0):
    return {"kind": "point", "position": [round(float(x), 4) for x in position],
            "intensity": [intensity] * 3, "range": round(float(range_m), 4)}


def spot_light(position, direction, half_angle_deg, range_m, intensity=100.0):
    return {"kind": "spot", "position": [round(float(x), 4) for x in position],
            "direction": [round(float(x), 5) for x in _unit(direction)], "half_angle_deg": round(half_angle_deg, 3),
            "range": round(float(range_m), 4), "intensity": [intensity] * 3}


def sky_scene(shape, haze, mie_kind, g, ground_albedo, sun_elevation_deg, view_elevation_deg, view_azimuth_deg,
              fov=40.0):
    position = np.array([0.0, 0.0, 2.0])
    look = position + 1000.0 * np.asarray(_direction(view_elevation_deg, view_azimuth_deg))
    medium = {"kind": "earth_atmosphere", "shape": shape, "ozone": None, "ground_albedo": round(ground_albedo, 4),
              "mie": {"rho": round(haze, 4), "phase": _phase(mie_kind, g)}}
    return {"camera": _camera(position, look, fov), "media": [medium],
            "lights": [{"kind": "directional", "to_light": _direction(sun_elevation_deg, 0.0)}], "render": _render()}


def height_fog_scene(scale_height, tau, albedo, kind, g, lamp_kind, lamp_height, range_m, camera_height,
                     camera_distance, camera_azimuth_deg, spot_tilt_deg=0.0, half_angle_deg=35.0):
    sigma_t = tau / range_m
    beta, absorption = _coefficients(sigma_t, albedo, kind)
    medium = {"kind": "height_fog", "beta": beta, "absorption": absorption, "base": 0.0,
              "scale_height": round(scale_height, 4), "phase": _phase(kind, g)}
    lamp = np.array([0.0, 0.0, lamp_height])
    if lamp_kind == "point":
        light = point_light(lamp, range_m)
    else:
        light = spot_light(lamp, _direction(-90.0 + spot_tilt_deg, camera_azimuth_deg + 180.0), half_angle_deg,
                           range_m)
    a = math.radians(camera_azimuth_deg)
    position = [camera_distance * math.cos(a), camera_distance * math.sin(a), camera_height]
    return {"camera": _camera(position, lamp, 60.0), "media": [medium], "lights": [light],
            "geometry": [{"kind": "ground", "height": 0.0, "albedo": 0.0}], "render": _render()}


# ----------------------------------------------------------------------------------------------------------
# The scene list

def _draw_phase(rng):
    u = rng.uniform()
    if u < 0.5:
        return "hg", float(rng.uniform(-0.3, 0.9))
    if u < 0.75:
        return "cornette_shanks", float(rng.uniform(0.5, 0.9))
    return "rayleigh", None


def _draw_camera(rng, half):
    if rng.uniform() < 0.7:
        return "outside", outside_camera(half, rng.uniform(-20, 70), rng.uniform(0, 360), rng.uniform(1.0, 1.6))
    position = rng.uniform(-0.8, 0.8, 3) * half
    return "inside", inside_camera(position, rng.uniform(-30, 30), rng.uniform(0, 360))


def _random_unit(rng):
    z = rng.uniform(-1, 1)
    a = rng.uniform(0, 2 * math.pi)
    s = math.sqrt(1 - z * z)
    return np.array([s * math.cos(a), s * math.sin(a), z])


def draw_scenes():
    """The campaign's drawn scenes: (name, parameters, document), drawn once from `SEED`, never redrawn."""
    rng = np.random.default_rng(SEED)
    scenes = []
    for i in range(18):
        flat = float(np.exp(rng.uniform(0, math.log(4))))
        tau = float(np.exp(rng.uniform(math.log(0.1), math.log(5))))
        albedo = float(rng.uniform(0.5, 1.0))
        kind, g = _draw_phase(rng)
        to_light = _random_unit(rng)
        half = np.array([50.0, 50.0, 50.0 / flat])
        where, camera = _draw_camera(rng, half)
        doc = box_scene(100.0, flat, tau, albedo, kind, g, directional(to_light), camera)
        scenes.append((f"box{i:02d}", dict(family="box", flat=flat, tau=tau, albedo=albedo, phase=kind, g=g,
                                          camera=where, light="directional"), doc))
    for i in range(10):
        flat = float(np.exp(rng.uniform(0, math.log(4))))
        tau = float(np.exp(rng.uniform(math.log(0.1), math.log(5))))
        albedo = float(rng.uniform(0.5, 1.0))
        kind, g = _draw_phase(rng)
        half = np.array([10.0, 10.0, 10.0 / flat])
        diagonal = 2 * float(np.linalg.norm(half))
        lamp_kind = "point" if rng.uniform() < 0.5 else "spot"
        inside = rng.uniform() < 0.6
        if inside:
            lamp = rng.uniform(-0.6, 0.6, 3) * half
            axis = _random_unit(rng)
            axis[2] = -abs(axis[2])
        else:
            lamp = _random_unit(rng) * rng.uniform(1.0, 2.0) * 20.0
            axis = -lamp
        if lamp_kind == "point":
            light = point_light(lamp, 1.5 * diagonal)
        else:
            light = spot_light(lamp, axis, float(rng.uniform(15, 45)), 2.0 * diagonal)
        where, camera = _draw_camera(rng, half)
        doc = box_scene(20.0, flat, tau, albedo, kind, g, light, camera)
        scenes.append((f"lamp{i:02d}", dict(family="box_lamp", flat=flat, tau=tau, albedo=albedo, phase=kind, g=g,
                                           camera=where, light=lamp_kind, lamp="inside" if inside else "outside"),
                       doc))
    for i in range(6):
        scale_height = float(rng.uniform(5, 30))
        tau = float(np.exp(rng.uniform(math.log(0.1), math.log(5))))
        albedo = float(rng.uniform(0.5, 1.0))
        kind, g = _draw_phase(rng)
        lamp_kind = "point" if rng.uniform() < 0.5 else "spot"
        lamp_height = float(rng.uniform(2, 12))
        range_m = float(rng.uniform(15, 50))
        camera_height = float(rng.uniform(1.5, 5))
        distance = float(rng.uniform(0.8, 2.0)) * range_m
        azimuth = float(rng.uniform(0, 360))
        tilt = float(rng.uniform(0, 40))
        half_angle = float(rng.uniform(20, 50))
        doc = height_fog_scene(scale_height, tau, albedo, kind, g, lamp_kind, lamp_height, range_m, camera_height,
                               distance, azimuth, tilt, half_angle)
        scenes.append((f"hfog{i:02d}", dict(family="height_fog_lamp", tau=tau, albedo=albedo, phase=kind, g=g,
                                           scale_height=scale_height, light=lamp_kind, camera="outside"), doc))
    for i in range(6):
        shape = "plane_parallel" if rng.uniform() < 2 / 3 else "sphere"
        haze = float(np.exp(rng.uniform(0, math.log(10))))
        mie_kind = "cornette_shanks" if rng.uniform() < 0.5 else "hg"
        g = float(rng.uniform(0.7, 0.85) if mie_kind == "cornette_shanks" else rng.uniform(0.6, 0.85))
        ground = float(rng.uniform(0, 0.3)) if shape == "plane_parallel" else 0.0
        sun = float(rng.uniform(3, 60))
        view_el, view_az = float(rng.uniform(5, 35)), float(rng.uniform(0, 180))
        doc = sky_scene(shape, haze, mie_kind, g, ground, sun, view_el, view_az)
        scenes.append((f"sky{i:02d}", dict(family="sky", shape=shape, haze=haze, tau=0.0048 * haze, albedo=None,
                                          phase="mie_" + mie_kind, g=g, ground_albedo=ground, sun_elevation=sun,
                                          camera="outside", light="directional"), doc))
    assert len(scenes) == DRAWN
    return scenes


def fixed_scenes():
    """The user's measured failing scenes (issue 15), one each."""
    out = []
    # (1) camera outside a box looking toward the sun behind it, HG 0.8, τ 3.
    half = np.array([50.0, 50.0, 50.0])
    camera = outside_camera(half, 10.0, 200.0, 1.2)
    to_light = -np.asarray(_direction(10.0, 200.0)) + np.array([0.0, 0.0, 0.15])
    out.append(("fixed_toward_sun_hg08", dict(family="box", flat=1.0, tau=3.0, albedo=1.0, phase="hg", g=0.8,
                                             camera="outside", light="directional"),
                box_scene(100.0, 1.0, 3.0, 1.0, "hg", 0.8, directional(to_light), camera)))
    # (2) a spot light inside a small box, CS 0.5, τ 1; a point light in a small box, HG 0.3, τ 1.
    half = np.array([10.0, 10.0, 10.0])
    camera = outside_camera(half, 20.0, 250.0, 1.1)
    out.append(("fixed_spot_small_box_cs05", dict(family="box_lamp", flat=1.0, tau=1.0, albedo=0.9,
                                                 phase="cornette_shanks", g=0.5, camera="outside", light="spot",
                                                 lamp="inside"),
                box_scene(20.0, 1.0, 1.0, 0.9, "cornette_shanks", 0.5,
                          spot_light([0.0, 0.0, 8.0], [0.2, 0.1, -1.0], 30.0, 30.0), camera)))
    out.append(("fixed_point_small_box_hg03", dict(family="box_lamp", flat=1.0, tau=1.0, albedo=0.9, phase="hg",
                                                  g=0.3, camera="outside", light="point", lamp="inside"),
                box_scene(20.0, 1.0, 1.0, 0.9, "hg", 0.3, point_light([2.0, -3.0, 1.0], 40.0), camera)))
    # (3) camera inside a coloured Rayleigh haze, albedo 1, blue τ 3 across the short side, 9 across the long.
    camera = inside_camera([20.0, -30.0, 5.0], 5.0, 60.0, 60.0)
    out.append(("fixed_inside_rayleigh_haze", dict(family="box", flat=3.0, tau=3.0, albedo=1.0, phase="rayleigh",
                                                  g=None, camera="inside", light="directional"),
                box_scene(300.0, 3.0, 3.0, 1.0, "rayleigh", None, directional(_direction(35.0, 120.0)), camera)))
    # (4) HG 0.9 4:4:1 slab seen toward a low sun; a thick τ 10 albedo 0.95 CS cube lit from the side.
    half = np.array([50.0, 50.0, 12.5])
    camera = outside_camera(half, 15.0, 180.0, 1.1)
    out.append(("fixed_slab_hg09_low_sun", dict(family="box", flat=4.0, tau=1.0, albedo=0.95, phase="hg", g=0.9,
                                               camera="outside", light="directional"),
                box_scene(100.0, 4.0, 1.0, 0.95, "hg", 0.9, directional(_direction(8.0, 10.0)), camera)))
    half = np.array([50.0, 50.0, 50.0])
    camera = outside_camera(half, 15.0, 270.0, 1.2)
    out.append(("fixed_thick_cs_cube_side", dict(family="box", flat=1.0, tau=10.0, albedo=0.95,
                                                phase="cornette_shanks", g=0.7, camera="outside",
                                                light="directional"),
                box_scene(100.0, 1.0, 10.0, 0.95, "cornette_shanks", 0.7, directional([1.0, 0.0, 0.05]), camera)))
    # (5) Rayleigh fog with coloured β (blue τ 2), camera outside; CS 0.7, camera inside a flat box.
    camera = outside_camera(half, 20.0, 300.0, 1.2)
    out.append(("fixed_rayleigh_coloured", dict(family="box", flat=1.0, tau=2.0, albedo=0.9, phase="rayleigh",
                                               g=None, camera="outside", light="directional"),
                box_scene(100.0, 1.0, 2.0, 0.9, "rayleigh", None, directional([0.3, -0.5, 0.8]), camera)))
    camera = inside_camera([-20.0, 10.0, 0.0], 0.0, 30.0, 60.0)
    out.append(("fixed_inside_flat_cs07", dict(family="box", flat=4.0, tau=2.0, albedo=0.95,
                                              phase="cornette_shanks", g=0.7, camera="inside", light="directional"),
                box_scene(100.0, 4.0, 2.0, 0.95, "cornette_shanks", 0.7, directional(_direction(50.0, 0.0)),
                          camera)))
    # (6) plane-parallel hazy sky, HG 0.7 Mie τ ≈ 0.05, over a ground of albedo 0.3 (DISORT reference).
    out.append(("fixed_sky_ground03", dict(family="sky", shape="plane_parallel", haze=10.4, tau=0.05, albedo=None,
                                          phase="mie_hg", g=0.7, ground_albedo=0.3, sun_elevation=30.0,
                                          camera="outside", light="directional"),
                sky_scene("plane_parallel", 10.4, "hg", 0.7, 0.3, 30.0, 10.0, 40.0)))
    return out


def stress_scenes():
    """Beyond the distribution: τ up to 20 along the longest axis, albedo 1, g up to 0.95."""
    out = []
    for i, (flat, tau, kind, g, elevation) in enumerate(((1.0, 20.0, "hg", 0.95, 60.0), (4.0, 20.0, "hg", 0.5, 30.0),
                                                         (2.0, 20.0, "cornette_shanks", 0.9, 80.0),
                                                         (1.0, 12.0, "rayleigh", None, 40.0))):
        half = np.array([50.0, 50.0, 50.0 / flat])
        camera = outside_camera(half, 25.0, 250.0 + 30 * i, 1.2)
        out.append((f"stress{i}", dict(family="box", flat=flat, tau=tau, tau_axis="long", albedo=1.0, phase=kind,
                                       g=g, camera="outside", light="directional"),
                    box_scene(100.0, flat, tau, 1.0, kind, g, directional(_direction(elevation, 30.0 + 50 * i)),
                              camera, long_axis_tau=True)))
    return out


def all_scenes():
    """Every scene with its batch: 0 the fixed scenes, 1–4 the drawn ones (10 each), 5 the stress set."""
    listing = [(0, *s, "fixed") for s in fixed_scenes()]
    for index, scene in enumerate(draw_scenes()):
        listing.append((1 + index // BATCH_SIZE, *scene, "drawn"))
    listing += [(5, *s, "stress") for s in stress_scenes()]
    return [dict(batch=b, name=n, params=p, document=d, group=grp) for b, n, p, d, grp in listing]


def reference_kind(scene):
    medium = scene["document"]["media"][0]
    if medium["kind"] == "earth_atmosphere" and medium["shape"] == "plane_parallel":
        return "disort"
    return "pathtrace"


def view_angle_deg(document):
    """The angle between the camera's forward direction and the direction toward the (first) light."""
    camera = document["camera"]
    position = np.asarray(camera["position"], float)
    forward = _unit(np.asarray(camera["look_at"], float) - position)
    light = document["lights"][0]
    if light["kind"] == "directional":
        toward = _unit(light["to_light"])
    else:
        toward = _unit(np.asarray(light["position"], float) - position)
    return math.degrees(math.acos(float(np.clip(forward @ toward, -1, 1))))


# ----------------------------------------------------------------------------------------------------------
# References

def _canonical(document):
    return json.dumps(document, sort_keys=True)


def load_reference(name, document):
    """The cached reference of a scene if it is there and was built for this very document, else None."""
    path = REFS / f"{name}.npz"
    if not path.exists():
        return None
    data = np.load(path)
    if str(data["document"]) != _canonical(document):
        return None
    return {k: data[k] for k in data.files}


def halves_noise(a, b):
    mean = 0.5 * (a + b)
    return float(np.sqrt(np.mean((a - b) ** 2)) / 2.0 / np.sqrt(np.mean(mean ** 2)))


def build_pathtrace_reference(scene):
    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.integrate._pathtrace import pathtrace_layers

    document = scene["document"]
    atmosphere = document["media"][0]["kind"] == "earth_atmosphere"
    dtype = jnp.float64 if atmosphere else jnp.float32
    if atmosphere:
        jax.config.update("jax_enable_x64", True)
    loaded = sj.load_scene(document, dtype=dtype)
    stress = scene["group"] == "stress"
    target = STRESS_NOISE if stress else TARGET_NOISE
    lamp = document["lights"][0]["kind"] != "directional"
    cap = STRESS_TIME_CAP_S if stress else LAMP_TIME_CAP_S if lamp else TIME_CAP_S
    sums = [0.0, 0.0]
    calls = [0, 0]
    truncated = 0.0
    start = time.perf_counter()
    noise = float("inf")
    seed = 1000
    while True:
        for half in (0, 1):
            layers = pathtrace_layers(loaded, CALL_SPP, supersample=SUPERSAMPLE, seed=seed)
            seed += 1
            sums[half] = sums[half] + np.asarray(layers["radiance"], np.float64)
            truncated += float(np.sum(np.asarray(layers["truncated"])))
            calls[half] += 1
        a, b = sums[0] / calls[0], sums[1] / calls[1]
        noise = halves_noise(a, b)
        elapsed = time.perf_counter() - start
        print(f"  {scene['name']}: {sum(calls) * CALL_SPP} spp, noise {noise:.4f}, {elapsed:.0f} s", flush=True)
        if (noise < target and calls[0] >= 2) or elapsed > cap:
            break
    spp = sum(calls) * CALL_SPP
    return {"radiance": (0.5 * (a + b)).astype(np.float32), "half_a": a.astype(np.float32),
            "half_b": b.astype(np.float32), "noise": np.array(noise), "spp": np.array(spp),
            "seconds": np.array(time.perf_counter() - start), "truncated": np.array(truncated),
            "source": np.array("pathtrace")}


def build_references(batches, names=None):
    REFS.mkdir(parents=True, exist_ok=True)
    for scene in all_scenes():
        if scene["batch"] not in batches or (names and scene["name"] not in names):
            continue
        if reference_kind(scene) != "pathtrace":
            print(f"{scene['name']}: a DISORT reference (benchmarks/multiple_validation_disort.py)")
            continue
        if load_reference(scene["name"], scene["document"]) is not None:
            print(f"{scene['name']}: cached")
            continue
        print(f"{scene['name']} (batch {scene['batch']}): {scene['params']}", flush=True)
        result = build_pathtrace_reference(scene)
        np.savez_compressed(REFS / f"{scene['name']}.npz", document=np.array(_canonical(scene["document"])),
                            **result)


MITSUBA_SPP = 16384  # per half; two halves with seeds 0 and 1


def build_mitsuba(names=None, every_box=False):
    """Mitsuba 3 `volpath` (all orders) of the box-fog scenes that have a path-traced reference (or `names`, or
    with `every_box` all of them): a cross-check of the references, and the reference of a box-fog scene whose
    path-traced one is not built yet; cached as <name>.mitsuba.npz (box pixel filter: Mitsuba averages over
    the pixel, the path tracer over its 2×2 stratified sub-pixel rays). `MITSUBA_SPP` paths per pixel in each
    of two halves (an eighth for the stress set), four times as many if the noise is then above the target (once; directional light, not the
    stress set)."""
    sys.path.insert(0, str(ROOT / "tests" / "reference"))
    import drjit
    from mitsuba_scenes import render_mitsuba

    drjit.set_thread_count(1)  # one core (the machine is shared)

    for scene in all_scenes():
        if (names and scene["name"] not in names) or scene["document"]["media"][0]["kind"] != "box_fog":
            continue
        if load_reference(scene["name"], scene["document"]) is None and not (names or every_box):
            continue
        path = REFS / f"{scene['name']}.mitsuba.npz"
        if path.exists() and str(np.load(path)["document"]) == _canonical(scene["document"]):
            continue
        phase = scene["document"]["media"][0]["phase"]["kind"]
        start = time.perf_counter()
        stress = scene["group"] == "stress"
        target = STRESS_NOISE if stress else TARGET_NOISE
        spp = 2 * (MITSUBA_SPP // 8 if stress else MITSUBA_SPP)  # the stress set's target is 3%
        try:
            image, noise = render_mitsuba(scene["document"], spp, seeds=(0, 1), max_depth=-1,
                                          tabulate=phase == "cornette_shanks")
            if noise > target and scene["document"]["lights"][0]["kind"] == "directional" and not stress:
                spp *= 4
                image, noise = render_mitsuba(scene["document"], spp, seeds=(2, 3), max_depth=-1,
                                              tabulate=phase == "cornette_shanks")
        except ValueError as error:  # a lamp whose range does not hold the box: no Mitsuba counterpart
            print(f"{scene['name']}: no Mitsuba scene ({error})")
            continue
        seconds = time.perf_counter() - start
        print(f"{scene['name']}: Mitsuba noise {noise:.4f}, {seconds:.0f} s", flush=True)
        np.savez_compressed(path, document=np.array(_canonical(scene["document"])),
                            radiance=image.astype(np.float32), noise=np.array(noise), spp=np.array(spp),
                            seconds=np.array(seconds), source=np.array("mitsuba volpath"))


def load_mitsuba(name, document):
    path = REFS / f"{name}.mitsuba.npz"
    if not path.exists() or str(np.load(path)["document"]) != _canonical(document):
        return None
    data = np.load(path)
    return {k: data[k] for k in data.files}


# ----------------------------------------------------------------------------------------------------------
# The methods and the report

def render_scene(document, method, **overrides):
    import jax.numpy as jnp

    import scatter_jax as sj

    scene = sj.load_scene(document, dtype=jnp.float32)
    options = dict(overrides)
    if method == "single":
        options["scattering"] = "single"
    elif method == "lut":
        options["multiple"] = {"method": "lut"}
    return sj.render(scene, **options)


def lut_serves(document):
    """Whether Hillaire's LUT gives this scene's bounded fog a source (as benchmarks/multiple_error.py)."""
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.multiple import _lut as multiple_lut

    if document["media"][0]["kind"] not in ("box_fog", "grid_fog"):
        return False
    scene = sj.scene.with_render_options(sj.load_scene(document, dtype=jnp.float32), multiple={"method": "lut"})
    media = tuple(medium.prepare() for medium in scene.media)
    return bool(multiple_lut.build(scene, media, scene.options.multiple))


def evaluation_supersample(reference):
    """The methods' supersample against `reference`: `MITSUBA_SUPERSAMPLE` for Mitsuba's (box filter),
    `SUPERSAMPLE` (the scenes' own 2×2 rays, the path tracer's) for the others."""
    return MITSUBA_SUPERSAMPLE if str(reference["source"]) == "mitsuba volpath" else SUPERSAMPLE


# Pixels within this many pixel widths (angle at the camera) of a point or spot light are left out of the
# comparison: there the light's own airlight (single scattering's 1/d, the analytic part) is the pixel, and the
# references' collision estimator, whose next-event term near the light is 1/r² (unbounded variance), is not
# converged: lamp07's reference pixel is G 0.73 against B 0.74 where β_G/β_B = 0.41 (one pixel held 97% of its
# squared error, lamp04's 91%). The report gives the errors with those pixels too (`error_with_light_pixels`).
LIGHT_PIXEL_RADIUS = 0.75


def light_pixel_mask(document):
    """(H, W) bool: the pixels compared, False within `LIGHT_PIXEL_RADIUS` pixels of a point or spot light."""
    camera = document["camera"]
    directions, _ = pinhole_directions(np.asarray(camera["position"], float), np.asarray(camera["look_at"], float),
                                       np.asarray(camera.get("up", [0.0, 0.0, 1.0]), float), camera["fov_y_deg"],
                                       camera["width"], camera["height"])
    keep = np.ones(directions.shape[:2], bool)
    pixel = math.radians(camera["fov_y_deg"]) / camera["height"]
    for light in document["lights"]:
        if light["kind"] not in ("point", "spot"):
            continue
        to_light = np.asarray(light["position"], float) - np.asarray(camera["position"], float)
        to_light /= np.linalg.norm(to_light)
        angle = np.arccos(np.clip(directions @ to_light, -1.0, 1.0))
        keep &= angle > LIGHT_PIXEL_RADIUS * pixel
    return keep


def corrected(error, noise):
    return float(math.sqrt(max(error * error - noise * noise, 0.0)))


def evaluate(scene, reference, only=None, old=None):
    """Render the methods and compare them with `reference`; with `only`, render just those methods and take
    the others' figures from `old` (the last report's row for this very document and reference)."""
    document = scene["document"]
    methods = ["single", "segmented"] + (["lut"] if lut_serves(document) else [])
    kept = []
    if only and old:
        kept = [m for m in methods if m not in only and m in old["error"]]
        methods = [m for m in methods if m not in kept]
    row = {"name": scene["name"], "group": scene["group"], "batch": scene["batch"], "params": scene["params"],
           "view_angle_deg": view_angle_deg(document), "reference": str(reference["source"]),
           "reference_noise": float(reference["noise"]), "reference_spp": int(reference.get("spp", 0)),
           "reference_seconds": float(reference.get("seconds", 0.0)), "error": {}, "raw_error": {},
           "channel_bias": {}, "finite": {}}
    ref = np.asarray(reference["radiance"], np.float64)
    keep = light_pixel_mask(document)
    masked = not np.all(keep)
    row["light_pixels_excluded"] = int(np.sum(~keep))
    if masked:
        # The noise of the compared pixels: from the halves where the reference has them; a Mitsuba reference
        # (no halves) is compared raw there (its noise, most of it in the left-out pixels, is not subtracted).
        row["reference_noise_all"] = row["reference_noise"]
        if "half_a" in reference:
            row["reference_noise"] = halves_noise(np.asarray(reference["half_a"], np.float64)[keep],
                                                  np.asarray(reference["half_b"], np.float64)[keep])
    subtracted = row["reference_noise"] if not masked or "half_a" in reference else 0.0
    mitsuba = load_mitsuba(scene["name"], document)
    if mitsuba is not None and row["reference"] != "mitsuba volpath":
        other = np.asarray(mitsuba["radiance"], np.float64)
        both = math.hypot(float(mitsuba["noise"]), row["reference_noise"])
        row["mitsuba"] = {"noise": float(mitsuba["noise"]), "spp": int(mitsuba["spp"]),
                          "pathtrace_vs_mitsuba": corrected(relative_rmse(ref, other), both),
                          "pathtrace_vs_mitsuba_mean": [float(ref[..., c].mean() / other[..., c].mean() - 1)
                                                        for c in range(3)], "error": {}}
    row["supersample"] = evaluation_supersample(reference)
    for method in methods:
        image = np.asarray(render_scene(document, method, supersample=row["supersample"]), np.float64)
        if "mitsuba" in row:
            row["mitsuba"]["error"][method] = corrected(relative_rmse(image, other), float(mitsuba["noise"]))
        raw = relative_rmse(image[keep], ref[keep])
        row["raw_error"][method] = raw
        row["error"][method] = corrected(raw, subtracted)
        if masked:
            row.setdefault("error_with_light_pixels", {})[method] = corrected(relative_rmse(image, ref),
                                                                               row["reference_noise_all"])
        row["channel_bias"][method] = [float(image[..., c].mean() / ref[..., c].mean() - 1.0) for c in range(3)]
        row["finite"][method] = bool(np.all(np.isfinite(image)))
    for method in kept:
        for key in ("error", "raw_error", "channel_bias", "finite"):
            row[key][method] = old[key][method]
        if "mitsuba" in row and method in old.get("mitsuba", {}).get("error", {}):
            row["mitsuba"]["error"][method] = old["mitsuba"]["error"][method]
    return row


def time_scene(document):
    """Default method's time over single scattering's at 320×180, 128 samples, supersample 1."""
    doc = json.loads(json.dumps(document))
    fov = doc["camera"]["fov_y_deg"]
    doc["camera"].update(width=TIME_WIDTH, height=TIME_HEIGHT, fov_y_deg=fov)
    doc["render"].update(samples=TIME_SAMPLES, supersample=1)
    times = {}
    for method in ("single", "segmented"):
        # The single-scattering march's time (issue 15's cost is against it), not its closed form's.
        options = {"closed_form": False} if method == "single" else {}
        render_scene(doc, method, **options).block_until_ready()
        samples = []
        for _ in range(TIME_REPEATS):
            start = time.perf_counter()
            render_scene(doc, method, **options).block_until_ready()
            samples.append(time.perf_counter() - start)
        times[method] = statistics.median(samples)
    return times


def summarise(rows, method):
    picked = [r for r in rows if method in r["error"] and r["reference_noise"] <= INCONCLUSIVE_NOISE]
    errors = np.array([r["error"][method] for r in picked])
    if not len(errors):
        return None
    worst = picked[int(np.argmax(errors))]
    biases = np.array([r["channel_bias"][method] for r in picked])
    return {"scenes": len(picked), "median": float(np.median(errors)), "p90": float(np.percentile(errors, 90)),
            "worst": float(errors.max()), "worst_scene": worst["name"],
            "channel_bias_median": [float(x) for x in np.median(biases, axis=0)],
            "channel_bias_worst": [float(biases[np.argmax(np.abs(biases[:, c])), c]) for c in range(3)]}


TIMES = RESULTS / "multiple_validation_times.json"


def measure_times(names=None):
    """The cost ratio of the scenes (all, or `names`), merged into multiple_validation_times.json."""
    times = json.loads(TIMES.read_text()) if TIMES.exists() else {}
    for scene in all_scenes():
        if names and scene["name"] not in names:
            continue
        canonical = _canonical(scene["document"])
        if scene["name"] in times and times[scene["name"]]["document"] == canonical:
            continue
        measured = time_scene(scene["document"])
        print(f"{scene['name']}: single {measured['single']:.3f} s, segmented {measured['segmented']:.3f} s, "
              f"ratio {measured['segmented'] / measured['single']:.2f}", flush=True)
        times[scene["name"]] = {"document": canonical, "time_s": measured}
        TIMES.write_text(json.dumps(times, indent=1))


def report(names=None, fresh=False, only=None, again=()):
    rows, missing = [], []
    times = json.loads(TIMES.read_text()) if TIMES.exists() else {}
    path = RESULTS / "multiple_validation.json"
    previous = {r["name"]: r for r in json.loads(path.read_text())["rows"]} if path.exists() else {}
    scenes = [s for s in all_scenes() if not names or s["name"] in names]
    for scene in scenes:
        reference = load_reference(scene["name"], scene["document"])
        if reference is None:  # a box fog not path-traced yet: Mitsuba's volpath, where it is there
            reference = load_mitsuba(scene["name"], scene["document"])
        if reference is None:
            missing.append(scene["name"])
            continue
        old = previous.get(scene["name"])
        mitsuba = (load_mitsuba(scene["name"], scene["document"]) is not None
                   and str(reference["source"]) != "mitsuba volpath")
        same = (old and old.get("document") == _canonical(scene["document"])
                and old["reference"] == str(reference["source"])
                and old["reference_noise"] == float(reference["noise"]) and ("mitsuba" in old) == mitsuba
                and old.get("supersample", SUPERSAMPLE) == evaluation_supersample(reference)
                and old.get("light_pixels_excluded", 0) == int(np.sum(~light_pixel_mask(scene["document"]))))
        if not (fresh or scene["name"] in again) and same:
            row = old  # evaluated before against this very reference (--fresh renders again)
        else:
            start = time.perf_counter()
            row = evaluate(scene, reference, only, old if same else None)
            row["evaluation_seconds"] = time.perf_counter() - start
            row["document"] = _canonical(scene["document"])
        timed = times.get(scene["name"])
        if timed and timed["document"] == _canonical(scene["document"]):
            row["time_s"] = timed["time_s"]
            row["cost_ratio"] = timed["time_s"]["segmented"] / timed["time_s"]["single"]
        print(row["name"], {m: round(e, 4) for m, e in row["error"].items()},
              f"noise {row['reference_noise']:.4f}", row.get("cost_ratio", ""), flush=True)
        rows.append(row)
        if not names:  # written after every scene, so that a stopped report leaves a consistent one
            done = {r["name"] for r in rows}
            pending = [s["name"] for s in scenes if s["name"] not in done and s["name"] not in missing]
            write_report(rows, missing + pending)
    if names:  # a partial run: print, keep the full report as it is
        print(json.dumps(summary_groups(rows), indent=1))
    else:
        write_report(rows, missing)


def summary_groups(rows):
    groups = {}
    for group in ("drawn", "fixed", "stress"):
        members = [r for r in rows if r["group"] == group]
        groups[group] = {m: summarise(members, m) for m in ("single", "segmented", "lut")}
    return groups


def cache_seconds():
    """Wall-clock seconds the cached references took, per kind (path tracer, DISORT, Mitsuba)."""
    out = {}
    for path in sorted(REFS.glob("*.npz")):
        data = np.load(path)
        kind = str(data["source"])
        out[kind] = out.get(kind, 0.0) + float(data["seconds"])
    return out


def write_report(rows, missing):
    path = RESULTS / "multiple_validation.json"
    groups = summary_groups(rows)
    ratios = [r["cost_ratio"] for r in rows if "cost_ratio" in r and r["group"] != "stress"]
    summary = {"seed": SEED, "drawn": DRAWN, "width": WIDTH, "height": HEIGHT, "samples": SAMPLES,
               "supersample": SUPERSAMPLE, "target_noise": TARGET_NOISE, "missing_references": missing,
               "reference_cpu_seconds": float(sum(r["reference_seconds"] for r in rows)),
               "cache_seconds": cache_seconds(),
               "groups": groups, "cost_ratio": ({"median": float(np.median(ratios)), "max": float(np.max(ratios)),
                                                 "scenes": len(ratios)} if ratios else None),
               "rows": rows}
    path.write_text(json.dumps(summary, indent=1))
    write_markdown(summary)
    write_docs(summary)
    plot(rows)


def _fmt(x, digits=3):
    return "—" if x is None else f"{x:.{digits}f}"


def _param_text(p):
    bits = [p["family"], f"τ {p['tau']:.3g}" + (" (long axis)" if p.get("tau_axis") == "long" else "")]
    if p.get("albedo") is not None:
        bits.append(f"albedo {p['albedo']:.2f}")
    bits.append(p["phase"] + (f" g {p['g']:.2f}" if p.get("g") is not None else ""))
    if p.get("flat"):
        bits.append(f"flat {p['flat']:.2f}")
    if p.get("ground_albedo") is not None:
        bits.append(f"ground {p['ground_albedo']:.2f}")
    bits.append(f"camera {p['camera']}, {p['light']}" + (f" ({p['lamp']})" if p.get("lamp") else ""))
    return ", ".join(bits)


def write_markdown(summary):
    lines = [f"Multiple-scattering validation campaign (benchmarks/multiple_validation.py): relative RMSE against "
             f"the reference with the reference's noise taken out in quadrature; {summary['width']}×"
             f"{summary['height']} pixels, {summary['samples']} samples, supersample {summary['supersample']}, "
             f"float32. The evaluated scenes' references took {summary['reference_cpu_seconds'] / 3600:.2f} h of one "
             "niced process (wall clock; AMD EPYC, a loaded 2-core machine).", ""]
    noisy = [r["name"] for r in summary["rows"] if r["reference_noise"] > INCONCLUSIVE_NOISE]
    if noisy:
        lines += [f"Inconclusive (reference noise above {INCONCLUSIVE_NOISE:.0%}; in the scene table, left out of "
                  f"the statistics): {', '.join(noisy)}.", ""]
    if summary["missing_references"]:
        lines += ["No reference yet, or not evaluated yet (left out below): "
                  f"{', '.join(summary['missing_references'])}.", ""]
    lines += ["| group | method | scenes | median | 90th pct | worst | worst scene | mean bias R, G, B (median) | "
              "mean bias R, G, B (worst) |", "|---|---|---|---|---|---|---|---|---|"]
    for group, methods in summary["groups"].items():
        for method, s in methods.items():
            if s is None:
                continue
            lines.append(f"| {group} | {method} | {s['scenes']} | {_fmt(s['median'])} | {_fmt(s['p90'])} | "
                         f"{_fmt(s['worst'])} | {s['worst_scene']} | "
                         + ", ".join(f"{100 * b:+.1f}%" for b in s["channel_bias_median"]) + " | "
                         + ", ".join(f"{100 * b:+.1f}%" for b in s["channel_bias_worst"]) + " |")
    if summary["cost_ratio"]:
        c = summary["cost_ratio"]
        lines += ["", f"Cost, segmented / single at {TIME_WIDTH}×{TIME_HEIGHT}, {TIME_SAMPLES} samples, "
                      f"supersample 1 (median of {TIME_REPEATS} after a warm-up), over {c['scenes']} scenes: "
                      f"median {c['median']:.2f}×, worst {c['max']:.2f}×."]
    lines += ["", "| scene | group | parameters | view angle to light | reference (paths per pixel) | ref. noise | "
                  "single | segmented | lut | segmented mean bias R, G, B | cost ratio | path tracer vs Mitsuba |",
              "|" + "---|" * 12]
    for r in summary["rows"]:
        e = r["error"]
        lines.append(f"| {r['name']} | {r['group']} | {_param_text(r['params'])} | {r['view_angle_deg']:.0f}° | "
                     f"{r['reference']} ({r['reference_spp']}) | {r['reference_noise']:.4f} | {_fmt(e.get('single'))} | "
                     f"{_fmt(e.get('segmented'))} | {_fmt(e.get('lut'))} | "
                     + ", ".join(f"{100 * b:+.1f}%" for b in r["channel_bias"]["segmented"])
                     + f" | {_fmt(r.get('cost_ratio'), 2)} | "
                     + (f"{r['mitsuba']['pathtrace_vs_mitsuba']:.3f} (Mitsuba noise {r['mitsuba']['noise']:.3f})"
                        if "mitsuba" in r else "—") + " |")
    (RESULTS / "multiple_validation.md").write_text("\n".join(lines) + "\n")


DOCS = ROOT / "docs" / "multiple_validation.md"
THRESHOLDS = "median ≤ 2%, 90th percentile ≤ 4%, worst ≤ 6%, each channel's mean within 3%"


def write_docs(summary):
    """The results section of docs/multiple_validation.md (between its campaign-results markers)."""
    if not DOCS.exists():
        return
    text = DOCS.read_text()
    start, end = "<!-- campaign-results -->", "<!-- /campaign-results -->"
    if start not in text or end not in text:
        return
    rows = summary["rows"]
    lines = [start, "", "## Results", "",
             f"Measured by `python benchmarks/multiple_validation.py --report` on a 2-core AMD EPYC (family 25 "
             f"model 1, KVM) shared with other work (load average about 10). References: "
             f"{len(rows)} scenes evaluated; the cache's references took "
             + ", ".join(f"{seconds / 3600:.2f} h ({kind})" for kind, seconds in summary["cache_seconds"].items())
             + " of one niced process (wall clock on the loaded machine, an upper bound on their CPU time).", "",
             "Relative RMSE, reference noise taken out; mean bias = image mean / reference's − 1 per channel "
             f"(R, G, B). The issue's bounds for the default method over the drawn scenes: {THRESHOLDS}.", "",
             "| scenes | method | n | median | 90th pct | worst (scene) | mean bias, median | mean bias, worst |",
             "|---|---|---|---|---|---|---|---|"]
    for group, methods in summary["groups"].items():
        for method, s in methods.items():
            if s is None:
                continue
            lines.append(f"| {group} | {method} | {s['scenes']} | {100 * s['median']:.1f}% | {100 * s['p90']:.1f}% | "
                         f"{100 * s['worst']:.1f}% ({s['worst_scene']}) | "
                         + ", ".join(f"{100 * b:+.1f}%" for b in s["channel_bias_median"]) + " | "
                         + ", ".join(f"{100 * b:+.1f}%" for b in s["channel_bias_worst"]) + " |")
    lines += ["", "Per scene (the default method; all methods and parameters in "
              "`benchmarks/results/multiple_validation.md`):", "",
              "| scene | parameters | view angle to light | reference (noise) | single | segmented | lut | "
              "segmented mean bias R, G, B |", "|---|---|---|---|---|---|---|---|"]
    order = sorted(rows, key=lambda r: (r["reference_noise"] > INCONCLUSIVE_NOISE, -r["error"].get("segmented", 0)))
    for r in order:
        e = r["error"]
        flag = " (inconclusive)" if r["reference_noise"] > INCONCLUSIVE_NOISE else ""
        lines.append(f"| {r['name']} | {_param_text(r['params'])} | {r['view_angle_deg']:.0f}° | "
                     f"{r['reference']} ({100 * r['reference_noise']:.1f}%){flag} | {_fmt(e.get('single'))} | "
                     f"{_fmt(e.get('segmented'))} | {_fmt(e.get('lut'))} | "
                     + ", ".join(f"{100 * b:+.1f}%" for b in r["channel_bias"]["segmented"]) + " |")
    cross = [r for r in rows if "mitsuba" in r]
    if cross:
        lines += ["", "Path tracer against Mitsuba `volpath` (both noises taken out; image means R, G, B): "
                  + "; ".join(f"{r['name']} {100 * r['mitsuba']['pathtrace_vs_mitsuba']:.1f}% "
                              f"(Mitsuba noise {100 * r['mitsuba']['noise']:.1f}%; means "
                              + ", ".join(f"{100 * b:+.1f}%" for b in r["mitsuba"]["pathtrace_vs_mitsuba_mean"])
                              + ")" for r in cross) + "."]
    timed = [r for r in rows if "cost_ratio" in r]
    if timed:
        lines += ["", f"Cost (`--time`), segmented / single at {TIME_WIDTH}×{TIME_HEIGHT}, {TIME_SAMPLES} samples, "
                  f"supersample 1, median of {TIME_REPEATS} after a warm-up, single scattering marched (its closed "
                  f"form off), the scenes timed one after another with nothing else running: "
                  + "; ".join(f"{r['name']} {r['cost_ratio']:.2f}× ({r['time_s']['single']:.2f} s → "
                              f"{r['time_s']['segmented']:.2f} s)" for r in timed)
                  + f"; median {np.median([r['cost_ratio'] for r in timed]):.2f}× over {len(timed)} scenes."]
    if summary["missing_references"]:
        lines += ["", f"**Not built or not evaluated yet** ({len(summary['missing_references'])}): "
                  + ", ".join(summary["missing_references"]) + " — resumable with `--batch K` (path tracer), "
                  "`--mitsuba --every-box`, then `--report`."]
    lines += ["", "![error against τ, g, albedo and the view angle](../benchmarks/results/multiple_validation.png)",
              "", end]
    before, rest = text.split(start, 1)
    after = rest.split(end, 1)[1]
    DOCS.write_text(before + "\n".join(lines) + after)


def plot(rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_spec = [("τ", lambda r: r["params"]["tau"], "log"), ("g", lambda r: r["params"].get("g"), "linear"),
                 ("albedo", lambda r: r["params"].get("albedo"), "linear"),
                 ("view angle to the light (°)", lambda r: r["view_angle_deg"], "linear")]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8), sharey=True)
    markers = {"drawn": "o", "fixed": "s", "stress": "^"}
    for ax, (label, getter, scale) in zip(axes, axes_spec):
        for index, method in enumerate(("single", "segmented", "lut")):
            for group, marker in markers.items():
                xs, ys = [], []
                for r in rows:
                    if (r["group"] == group and method in r["error"] and getter(r) is not None
                            and r["reference_noise"] <= INCONCLUSIVE_NOISE):
                        xs.append(getter(r))
                        ys.append(max(r["error"][method], 1e-4))
                ax.scatter(xs, ys, marker=marker, s=14, color=f"C{index}", alpha=0.8,
                           label=f"{method} ({group})" if label == "τ" else None)
        ax.set_xscale(scale)
        ax.set_yscale("log")
        for level in (0.02, 0.06):
            ax.axhline(level, color="grey", linewidth=0.7, linestyle=":")
        ax.set_xlabel(label)
    axes[0].set_ylabel("relative RMSE vs reference (noise removed; 0 drawn at 1e-4)")
    axes[0].legend(fontsize=6, ncol=1)
    fig.suptitle("multiple-scattering validation campaign (circles: drawn, squares: fixed, triangles: stress; "
                 "references noisier than 5% left out; dotted: 2% and 6%)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(RESULTS / "multiple_validation.png", dpi=110)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--list", action="store_true", help="print the scene list and the cache's state")
    parser.add_argument("--batch", type=int, action="append", help="build the references of batch K (repeatable)")
    parser.add_argument("--scene", action="append", help="only these scenes (with --batch or --report)")
    parser.add_argument("--export-skies", metavar="JSON", help="write the DISORT scenes for "
                        "benchmarks/multiple_validation_disort.py")
    parser.add_argument("--fresh", action="store_true", help="with --report: render every scene again (else "
                        "a scene evaluated before against the same reference is taken from the last report)")
    parser.add_argument("--only", action="append", choices=("single", "segmented", "lut"),
                        help="with --report --fresh or --again: render only these methods again, the others' figures taken "
                        "from the last report where the scene and its reference are unchanged (repeatable)")
    parser.add_argument("--again", action="append", default=[], metavar="SCENE",
                        help="with --report: render this scene again (as --fresh for it alone; repeatable)")
    parser.add_argument("--mitsuba", action="store_true", help="build the Mitsuba cross-checks (box fog)")
    parser.add_argument("--every-box", action="store_true", help="with --mitsuba: every box-fog scene")
    parser.add_argument("--report", action="store_true", help="render the methods and write the report")
    parser.add_argument("--time", action="store_true", help="measure the cost ratio of the scenes (all or --scene), cached in multiple_validation_times.json")
    args = parser.parse_args()
    if args.list:
        for scene in all_scenes():
            cached = load_reference(scene["name"], scene["document"]) is not None
            print(scene["batch"], scene["name"], reference_kind(scene), "cached" if cached else "missing",
                  f"view {view_angle_deg(scene['document']):.0f}°", _param_text(scene["params"]))
    if args.export_skies:
        skies = {s["name"]: s["document"] for s in all_scenes() if reference_kind(s) == "disort"}
        Path(args.export_skies).write_text(json.dumps(skies, indent=1))
    if args.batch:
        build_references(set(args.batch), args.scene)
    if args.mitsuba:
        build_mitsuba(args.scene, args.every_box)
    if args.report:
        report(args.scene, args.fresh, args.only, set(args.again))
    if args.time:
        measure_times(args.scene)


if __name__ == "__main__":
    main()
