"""Hard cases: the ends of the parameter ranges, extreme geometry, thick media, float32 against float64.

Every case renders a tiny image (4×3, 16 samples per medium) and checks that the image and its gradients in
β, g and ρ are finite; where the function is smooth the gradients must match central finite differences
(float64). All cases of one kind share one scene structure (its numbers are traced), so each structure
compiles once: box fog with HG, box fog with Cornette–Shanks, height fog, the spherical and the
plane-parallel earth atmosphere. What each case gets is said beside it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import pinhole_directions

import scatter_jax
from scatter_jax.media._media import EarthAtmosphere

WIDTH, HEIGHT, SAMPLES = 4, 3, 16
PLANET_M, TOP_M = 6360e3, 6460e3
FD_RTOL = 1e-5
# float32 against float64, per pixel: each of a ray's SAMPLES segments adds a term of ≲ 8 roundings (exp, the
# phase, the products), so the sum's worst-case relative error is 8·SAMPLES·u (Higham's bound for recursive
# summation, u = 2⁻²⁴), ≈ 7.6e-6 here; measured 2.5e-7–1.4e-6 under every XLA CPU ISA (test_float32_isa.py).
F32_RTOL = 8 * SAMPLES * 2.0 ** -24
_WEIGHTS = np.random.default_rng(11).uniform(0.5, 1.5, size=(HEIGHT, WIDTH, 3))


def _unit(elevation_deg, azimuth_deg=0.0):
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    return [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]


def _toward(position, elevation_deg, azimuth_deg=0.0, distance=1000.0):
    return [p + distance * d for p, d in zip(position, _unit(elevation_deg, azimuth_deg))]


def _document(media, position, look_at, sun_elevation_deg, fov=40.0, near=0.1, sun_azimuth_deg=20.0,
              to_light=None):
    to_light = _unit(sun_elevation_deg, sun_azimuth_deg) if to_light is None else [float(x) for x in to_light]
    return {"camera": {"position": [float(x) for x in position], "look_at": [float(x) for x in look_at],
                       "fov_y_deg": fov, "width": WIDTH, "height": HEIGHT, "near": near},
            "media": media,
            "lights": [{"kind": "directional", "to_light": to_light}],
            "render": {"samples": SAMPLES}}


def box_doc(g=0.5, phase="hg", beta=0.02, rho=1.0, half=50.0, position=(0.0, -120.0, 10.0), look_at=(0, 0, 0),
            near=0.1, sun=40.0, sun_azimuth=30.0, to_light=None):
    medium = {"kind": "box_fog", "min": [-half] * 3, "max": [half] * 3, "beta": [beta, 0.8 * beta, 0.6 * beta],
              "absorption": 0.1 * beta, "rho": rho, "phase": {"kind": phase, "g": g}}
    return _document([medium], position, look_at, sun, near=near, sun_azimuth_deg=sun_azimuth, to_light=to_light)


def height_fog_doc(beta=0.002, rho=1.0, g=0.6, position=(0.0, 0.0, 10.0), view_elevation=-2.0, sun=20.0):
    medium = {"kind": "height_fog", "beta": [beta, 0.9 * beta, 0.8 * beta], "absorption": 0.05 * beta,
              "rho": rho, "scale_height": 50.0, "top": 500.0, "phase": {"kind": "hg", "g": g}}
    return _document([medium], position, _toward(position, view_elevation), sun, fov=30.0)


def earth_doc(shape, sun=10.0, position=(0.0, 0.0, 2.0), view_elevation=3.0, fov=30.0, g=0.8, rho=1.0):
    medium = {"kind": "earth_atmosphere", "shape": shape,
              "mie": {"rho": rho, "phase": {"kind": "cornette_shanks", "g": g}}}
    return _document([medium], position, _toward(position, view_elevation), sun, fov=fov)


def _fields(scene):
    """Getters of the traced (β, g, ρ) of the scene's first medium."""
    if isinstance(scene.media[0], EarthAtmosphere):
        return (lambda s: s.media[0].mie_beta, lambda s: s.media[0].mie_phase.g, lambda s: s.media[0].mie_rho)
    return (lambda s: s.media[0].beta, lambda s: s.media[0].phase.g, lambda s: s.media[0].rho)


def _params(scene):
    return tuple(get(scene) for get in _fields(scene))


def _with_params(scene, params):
    return eqx.tree_at(lambda s: tuple(get(s) for get in _fields(s)), scene, tuple(params))


@eqx.filter_jit
def _loss_image_grads(scene, weights):
    """Σ weights·image, the image, and the loss's gradients in (β, g, ρ): one compilation per structure."""

    def loss(params):
        layers = scatter_jax.render_layers(_with_params(scene, params))
        return jnp.sum(weights * layers["radiance"]), layers

    (value, layers), grads = jax.value_and_grad(loss, has_aux=True)(_params(scene))
    return value, layers, grads


def _load(document, dtype=jnp.float64):
    # The normalised document would be a static (hashed) part of the jitted function's input: drop it.
    return dataclasses.replace(scatter_jax.load_scene(document, dtype=dtype), document=None)


def evaluate(document, dtype=jnp.float64, layers_out=None):
    """(scene, loss, image, grads) with every number checked finite and the image non-negative; the
    transmittance layer goes into `layers_out` if given."""
    scene = _load(document, dtype)
    value, layers, grads = _loss_image_grads(scene, jnp.asarray(_WEIGHTS, dtype))
    image = np.asarray(layers["radiance"])
    if layers_out is not None:
        layers_out["transmittance"] = np.asarray(layers["transmittance"])
    grads = tuple(np.asarray(g) for g in grads)
    assert image.dtype == np.dtype(dtype)
    assert np.all(np.isfinite(image)), image
    assert np.all(image >= 0.0), image.min()
    for name, grad in zip("β g ρ".split(), grads):
        assert np.all(np.isfinite(grad)), (name, grad)
    return scene, float(value), image, grads


def check_finite_differences(scene, value, grads, rtol=FD_RTOL, step=1e-6):
    """Central differences of the loss along β (a relative step along β itself), g and ρ (absolute steps)."""
    params = _params(scene)
    weights = jnp.asarray(_WEIGHTS, params[0].dtype)
    directions = (params[0], jnp.ones_like(params[1]), jnp.ones_like(params[2]))
    for index, (name, grad, direction) in enumerate(zip("β g ρ".split(), grads, directions)):
        def at(h):
            moved = list(params)
            moved[index] = params[index] + h * direction
            return float(_loss_image_grads(_with_params(scene, moved), weights)[0])

        numeric = (at(step) - at(-step)) / (2.0 * step)
        analytic = float(np.sum(grad * np.asarray(direction)))
        tolerance = rtol * abs(analytic) + 1e-9 * abs(value) + 1e-300
        assert abs(numeric - analytic) <= tolerance, (name, analytic, numeric)


def check_float32(document, image64, rtol=F32_RTOL, image32=None):
    """float32 renders the scene within `rtol` of float64 (per pixel, floored at 1e-6 of the brightest);
    `image32` if the caller rendered it already."""
    if image32 is None:
        _, _, image32, _ = evaluate(document, jnp.float32)
    floor = 1e-6 * float(np.max(image64)) + 1e-30
    error = np.max(np.abs(image32 - image64) / np.maximum(np.abs(image64), floor))
    assert error <= rtol, error


# --- Phases at the ends of their ranges ----------------------------------------------------------------------

# Cornette–Shanks over [-0.75, 0.99] (the paper's range): a lit, finite image; gradients match differences.
@pytest.mark.parametrize("g", [-0.75, -0.5, 0.0, 0.9, 0.99])
def test_cornette_shanks_range_ends(g):
    scene, value, image, grads = evaluate(box_doc(g=g, phase="cornette_shanks"))
    assert image.max() > 0
    check_finite_differences(scene, value, grads)


# HG at ±0.999, looking across the fog, and from inside it with one pixel's centre exactly toward the sun
# (cos θ = 1: the forward peak, p ≈ 1.6e5 sr⁻¹ at g = 0.999, the backward minimum at −0.999): finite,
# gradients match differences; float32 near float64 even at the peak. There the value's condition number in g
# is |d ln p/dg| = |1/(1 + g) + 2/(1 − g)| (2001 at 0.999, 1001 at −0.999), and the scene's g is itself rounded
# to float32 (|δg| = 1.3e-8 at ±0.999), so float32 can hold the peak to κ·|δg| (2.6e-5, 1.3e-5) plus the
# march's F32_RTOL; asserted at twice that (measured 1.35e-5 and 2.6e-5 under every ISA, κ·|δg| itself; 15–27% before 1 − cos θ
# was formed as |d − l|²/2).
@pytest.mark.parametrize("toward_sun", [False, True], ids=["across", "toward_sun"])
@pytest.mark.parametrize("g", [-0.999, 0.999])
def test_henyey_greenstein_range_ends(g, toward_sun):
    if toward_sun:
        position, look_at = (0.0, -30.0, 0.0), (10.0, 0.0, 20.0)
        directions, _ = pinhole_directions(position, look_at, (0, 0, 1), 40.0, WIDTH, HEIGHT)
        document = box_doc(g=g, position=position, look_at=look_at, to_light=directions[1, 1])
    else:
        document = box_doc(g=g)
    scene, value, image, grads = evaluate(document)
    assert image.max() > 0
    check_finite_differences(scene, value, grads)
    if toward_sun:
        kappa = abs(1.0 / (1.0 + g) + 2.0 / (1.0 - g))  # p(cos θ = 1) = (1 + g)/(4π(1 − g)²)
        delta_g = abs(float(np.float32(g)) - g)
        check_float32(document, image, rtol=2.0 * (kappa * delta_g + F32_RTOL))


# --- The sun from below the horizon to the zenith ------------------------------------------------------------

SUN_ELEVATIONS = [-10.0, -0.5, 0.0, 0.5, 90.0]


# Plane-parallel: the flat ground shadows everything for a sun at or below 0° (night: exactly black, zero
# gradients); 0.5° is a dim dusk, 90° the bright noon sky.
@pytest.mark.parametrize("sun", SUN_ELEVATIONS)
def test_sun_elevation_plane_parallel(sun):
    scene, value, image, grads = evaluate(earth_doc("plane_parallel", sun=sun))
    if sun <= 0:
        assert np.all(image == 0) and all(np.all(g == 0) for g in grads)
    else:
        assert image.min() > 0
        check_finite_differences(scene, value, grads)


# Sphere: at −10° the camera on the ground sees a faint twilight (the upper air is still lit, about 1e-3 of
# the noon sky); at −0.5° and 0° a bright twilight; never NaN. Gradients match differences at every elevation.
@pytest.mark.parametrize("sun", SUN_ELEVATIONS)
def test_sun_elevation_sphere(sun):
    scene, value, image, grads = evaluate(earth_doc("sphere", sun=sun))
    assert image.max() > 0
    if sun == -10.0:
        assert image.max() < 1e-3
    check_finite_differences(scene, value, grads)


# Height fog has no planet: a light at or below the horizon must cross the infinite layer, so the fog is black
# (its own shadow); above the horizon it is lit.
@pytest.mark.parametrize("sun", SUN_ELEVATIONS)
def test_sun_elevation_height_fog(sun):
    scene, value, image, grads = evaluate(height_fog_doc(sun=sun))
    if sun <= 0:
        assert np.all(image == 0)
    else:
        assert image.max() > 0
        check_finite_differences(scene, value, grads)


# Box fog has no ground: a sun below the horizon lights it from below like any other direction.
@pytest.mark.parametrize("sun", [-10.0, 0.0, 90.0])
def test_sun_elevation_box_fog(sun):
    scene, value, image, grads = evaluate(box_doc(sun=sun))
    assert image.max() > 0
    check_finite_differences(scene, value, grads)


# --- Cameras on the ground, at the top, above it; rays tangent to the planet and to the top ------------------

CAMERAS = {
    # name: (position, view elevation in degrees, fov)
    "ground_up": ((0.0, 0.0, 0.0), 10.0, 30.0),
    "ground_level": ((0.0, 0.0, 0.0), 0.0, 1.0),  # the middle row is level, along the ground
    "top_level": ((0.0, 0.0, 100e3), 0.0, 30.0),  # on the top of the atmosphere (100 km)
    "top_down": ((0.0, 0.0, 100e3), -30.0, 30.0),
    "above_down": ((0.0, 0.0, 300e3), -60.0, 40.0),  # above the atmosphere, looking down through it
}


# Finite everywhere, gradients match differences; the rows that leave the atmosphere are black.
@pytest.mark.parametrize("shape", ["sphere", "plane_parallel"])
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_camera_positions(shape, camera):
    position, elevation, fov = CAMERAS[camera]
    scene, value, image, grads = evaluate(earth_doc(shape, position=position, view_elevation=elevation, fov=fov))
    assert image.max() > 0
    check_finite_differences(scene, value, grads)


def _dip_deg(altitude_m, radius_m):
    """Elevation (negative) of the ray from `altitude_m` tangent to the sphere of `radius_m`."""
    return -math.degrees(math.acos(radius_m / (PLANET_M + altitude_m)))


# Rows 0.17° above and below a tangent ray (fov 0.5°), the middle row within 0.01° of it: the ray grazing the
# ground from 10 km (upper rows pass, lower rows hit the ground), the ray grazing the top of the atmosphere
# from 300 km (upper rows miss the atmosphere: black; lower rows cross a thin shell). Finite, gradients match.
# float32 against float64: a chord of a sphere of radius R by a ray that passes Δ inside it has length
# ≈ 2√(2RΔ), and its relative error from float32's rounding of the ray (u·R absolute) is ≈ u·R/(2Δ), which
# grows without bound toward tangency; at these rows, measured 1.85e-5–1.87e-5 (limb) and 1.84e-3 (top) under
# every XLA CPU ISA (test_float32_isa.py): asserted at 5e-5 and 5e-3, not derived from a bound.
TANGENT_F32_RTOL = {"planet": 5e-5, "top": 5e-3}


@pytest.mark.parametrize("tangent_to", ["planet", "top"])
def test_rays_tangent_to_spheres(tangent_to):
    altitude, radius = (10e3, PLANET_M) if tangent_to == "planet" else (300e3, TOP_M)
    document = earth_doc("sphere", position=(0.0, 0.0, altitude), view_elevation=_dip_deg(altitude, radius),
                         fov=0.5)
    scene, value, image, grads = evaluate(document)
    if tangent_to == "top":
        assert np.all(image[0] == 0) and image[2].max() > 0
    else:
        assert image.min() > 0
    check_finite_differences(scene, value, grads)
    check_float32(document, image, rtol=TANGENT_F32_RTOL[tangent_to])


# A point light inside the box fog whose sphere of influence (its range) the ray of pixel (1, 1) grazes: the
# range is that ray's distance from the light times 1 + δ, so the ray misses the sphere by a relative 1e-6 or
# 1e-9, touches it, or crosses a chord of length 2·sqrt(2δ)·range. The chord's ends come from
# sqrt(r² − |closest|²) near 0 and the equiangular spacing divides by the ray's distance from the light: the
# radiance and its gradients must stay finite and match differences. Only that light shines, so a ray that
# misses the sphere is black.
TANGENT_PIXEL = (1, 1)


def _point_light_doc(range_m, light=(4.0, 0.0, -3.0)):
    document = box_doc()
    document["lights"] = [{"kind": "point", "position": list(light), "intensity": [2e3, 1.8e3, 1.5e3],
                           "range": float(range_m)}]
    return document


def _tangent_range(light=(4.0, 0.0, -3.0)):
    """The distance from the light to the ray of TANGENT_PIXEL (the camera's own pixel-centre direction)."""
    scene = scatter_jax.load_scene(_point_light_doc(1.0, light), dtype=jnp.float64)
    direction = np.asarray(scene.camera.rays(1)[0], float)[TANGENT_PIXEL + (0,)]
    direction = direction / np.linalg.norm(direction)
    offset = np.asarray(light) - np.asarray(scene.camera.position, float)
    return float(np.linalg.norm(offset - np.dot(offset, direction) * direction))


@pytest.mark.parametrize("delta", [-1e-6, -1e-9, 0.0, 1e-9, 1e-6])
def test_rays_tangent_to_point_light_spheres(delta):
    range_m = _tangent_range() * (1.0 + delta)
    assert 5.0 < range_m < 45.0  # the sphere lies inside the box
    scene, value, image, grads = evaluate(_point_light_doc(range_m))
    assert image.max() > 0  # rays through the sphere are lit
    grazing = image[TANGENT_PIXEL]
    if delta < 0:
        assert np.all(grazing == 0), grazing
    elif delta > 1e-7:
        # A chord of 2·sqrt(2δ)·r ≈ 0.06 m at 1/r² ≈ 4e-3 m⁻²: lit, and far dimmer than a ray through the centre.
        assert np.all(grazing > 0) and np.all(grazing < 1e-2 * image.max()), grazing
    check_finite_differences(scene, value, grads)


# A level ray (d_z = 0) inside a layer was given an empty interval (the half-space test took it for a
# descending ray entering at t = +huge), and the camera's 2c/W − 1 made d_z 0 in some of XLA's fusions and
# ±5e-18 in others: the level row came out black. It must be the limit of rays tilted up.
@pytest.mark.parametrize("medium", ["height_fog", "plane_parallel_ground", "plane_parallel_10m"])
def test_level_rays_see_the_layer_they_are_in(medium):
    def document(tilt_deg):
        if medium == "height_fog":
            return height_fog_doc(view_elevation=tilt_deg)
        altitude = 0.0 if medium == "plane_parallel_ground" else 10.0
        return earth_doc("plane_parallel", position=(0.0, 0.0, altitude), view_elevation=tilt_deg, fov=10.0)

    _, _, level, _ = evaluate(document(0.0))
    _, _, tilted, _ = evaluate(document(1e-9))
    assert level[1].min() > 0
    np.testing.assert_allclose(level[1], tilted[1], rtol=1e-5)


# --- Inside fog ----------------------------------------------------------------------------------------------

# Camera inside the box (near plane inside it): every pixel sees fog; gradients match differences.
def test_camera_inside_box_fog():
    scene, value, image, grads = evaluate(box_doc(position=(0.0, 0.0, 0.0), look_at=(10.0, 3.0, 1.0)))
    assert image.min() > 0
    check_finite_differences(scene, value, grads)


# Camera inside the height fog looking up through its top and down into its base.
@pytest.mark.parametrize("view_elevation", [-30.0, 30.0])
def test_camera_inside_height_fog(view_elevation):
    scene, value, image, grads = evaluate(height_fog_doc(position=(0.0, 0.0, 100.0), view_elevation=view_elevation))
    assert image.min() > 0
    check_finite_differences(scene, value, grads)


# --- ρ = 0 exactly -------------------------------------------------------------------------------------------

# No fog (or no Mie): the gradient in g is exactly 0 and finite, in β 0, in ρ finite and nonzero.
@pytest.mark.parametrize("kind", ["box", "height_fog", "sphere", "plane_parallel"])
def test_zero_density(kind):
    document = {"box": lambda: box_doc(rho=0.0), "height_fog": lambda: height_fog_doc(rho=0.0),
                "sphere": lambda: earth_doc("sphere", rho=0.0),
                "plane_parallel": lambda: earth_doc("plane_parallel", rho=0.0)}[kind]()
    scene, value, image, grads = evaluate(document)
    beta_grad, g_grad, rho_grad = grads
    assert g_grad == 0.0 and np.all(beta_grad == 0.0)
    assert rho_grad != 0.0
    if kind in ("box", "height_fog"):
        assert np.all(image == 0)
    check_finite_differences(scene, value, grads)


# --- Optical thickness up to 1e4 -----------------------------------------------------------------------------

# Optical thickness 1e4 across the box (σ_t = 100 m⁻¹ over 100 m) and about 1e4 up through a dense height fog
# (β = 100 m⁻¹): the view transmittance underflows to exactly 0, the image stays finite and non-negative
# (black: a segment-constant source cannot resolve a 1 cm mean free path with 16 samples), the gradients are
# finite (0), in float32 as in float64.
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["f64", "f32"])
@pytest.mark.parametrize("kind", ["box", "height_fog"])
def test_optically_thick(kind, dtype):
    if kind == "box":
        document = box_doc(beta=1e4 / (1.1 * 100.0))
    else:
        document = height_fog_doc(beta=100.0, view_elevation=30.0)
    layers = {}
    evaluate(document, dtype, layers)
    transmittance = layers["transmittance"]
    assert np.all(np.isfinite(transmittance)) and np.all(transmittance >= 0)
    assert np.all(transmittance == 0.0)


# --- Tiny and huge boxes -------------------------------------------------------------------------------------

# A 1 mm box 3 mm from the camera (near plane at 10 µm, β = 1000 m⁻¹) and a 1000 km box seen from 1200 km
# (β = 1e-6 m⁻¹): both lit and finite, gradients match differences, float32 within F32_RTOL of float64.
@pytest.mark.parametrize("size", ["1mm", "1000km"])
def test_tiny_and_huge_boxes(size):
    if size == "1mm":
        document = box_doc(half=5e-4, position=(0.0, -3e-3, 2e-4), beta=1000.0, near=1e-5)
    else:
        document = box_doc(half=5e5, position=(0.0, -1.2e6, 1e5), beta=1e-6)
    scene, value, image, grads = evaluate(document)
    assert image.max() > 0
    check_finite_differences(scene, value, grads)
    check_float32(document, image)


# --- float32 against float64 on ordinary scenes --------------------------------------------------------------

ORDINARY = {
    "box": lambda: box_doc(),
    "height_fog": lambda: height_fog_doc(),
    "sphere": lambda: earth_doc("sphere"),
    "plane_parallel": lambda: earth_doc("plane_parallel"),
}


def _float64_reference(kind, document):
    """(image, grads) in float64. Under test_float32_isa.py's reruns (SCATTER_JAX_FLOAT64_REFERENCES names a
    folder they share) the first rerun to reach a scene saves them and the others read them: float64 differs
    between ISAs by ~1e-15 relative, ten orders below what is compared, and it halves each rerun's compiling."""
    folder = os.environ.get("SCATTER_JAX_FLOAT64_REFERENCES")
    path = Path(folder) / f"{kind}.npz" if folder else None
    if path is not None and path.exists():
        with np.load(path) as saved:
            return saved["image"], tuple(saved[f"grad{i}"] for i in range(3))
    _, _, image, grads = evaluate(document)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_suffix(f".{os.getpid()}.npz")
        np.savez(partial, image=image, **{f"grad{i}": g for i, g in enumerate(grads)})
        os.replace(partial, path)  # whole or not at all for a rerun reading it concurrently
    return image, grads


# Per pixel within F32_RTOL (measured 2.5e-7 to 1.4e-6); float32 gradients within 1e-3 of float64's.
@pytest.mark.parametrize("kind", list(ORDINARY))
def test_float32_matches_float64(kind):
    document = ORDINARY[kind]()
    image64, grads64 = _float64_reference(kind, document)
    _, _, image32, grads32 = evaluate(document, jnp.float32)
    check_float32(document, image64, image32=image32)
    for g32, g64 in zip(grads32, grads64):
        np.testing.assert_allclose(g32, g64, rtol=1e-3, atol=1e-6 * np.max(np.abs(g64)))


# --- Media beyond the end of the ray -------------------------------------------------------------------------

# A fog box beyond the ground (or the far plane) used to leave its empty interval's zero-length segments past
# the end of the ray; merged with the atmosphere's, they made a segment from the ground to the box, and the
# atmosphere was marched under the ground (or past `far`). The rows that end before the box must be those of
# the scene without it.
@pytest.mark.parametrize("end", ["ground", "far_plane"])
def test_media_beyond_the_end_of_the_ray_change_nothing(end):
    def document(box=None):
        doc = earth_doc("plane_parallel", position=(0.0, 0.0, 10.0), view_elevation=-1.0, fov=10.0)
        if end == "far_plane":
            doc["camera"]["far"] = 300.0
        if box is not None:
            doc["media"].append({"kind": "box_fog", "min": box[0], "max": box[1], "beta": 0.01})
        return scatter_jax.load_scene(doc, dtype=jnp.float64)

    if end == "ground":  # under the ground, past where the rows of −1° and −6° hit it
        box = ([5000.0, -100.0, -500.0], [6000.0, 100.0, -400.0])
    else:  # above the ground, past `far`
        box = ([5000.0, -100.0, 0.0], [6000.0, 100.0, 100.0])
    layers = scatter_jax.render_layers(document(box))
    image, depth = np.asarray(layers["radiance"]), np.asarray(layers["depth"])
    without = np.asarray(scatter_jax.render(document()))
    assert np.all(np.isfinite(image)) and image.max() > 0
    # In the sky row of the "ground" case the box's empty interval sits inside the atmosphere's: it splits a
    # segment there (a discretisation change), so compare the rows that hit the ground.
    ended = slice(1, None) if end == "ground" else slice(None)
    if end == "ground":
        assert np.all(np.isfinite(depth[ended])) and np.all(np.isinf(depth[0]))
    np.testing.assert_allclose(image[ended], without[ended], rtol=1e-12)
