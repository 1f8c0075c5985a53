"""Property tests (hypothesis): valid scenes render, invalid ones are refused, a seed fixes the image.

- Random valid scenes render finite, non-negative images (transmittance in [0, 1], depth ≥ 0).
- Random invalid documents — mutations of valid ones: wrong types, out-of-range numbers, NaN and ±inf,
  unknown keys, missing required keys, empty boxes, `up` parallel to the view — raise `SceneError` (a
  `ValueError`), never another exception.
- The same seed (`render.jitter` "white", `render.seed`) gives the same image bit for bit.

A new scene structure compiles anew, so values are drawn within three fixed structures (box fog with HG
through a pinhole, height fog with Cornette–Shanks through a pinhole, the spherical earth atmosphere through a
fisheye) and only a few random structures are drawn. Images are 4×3 with 8 samples per medium. Examples are
derandomised: the same ones run every time, and so do their compilations.
"""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import scatter_jax
from scatter_jax import SceneError

WIDTH, HEIGHT, SAMPLES = 4, 3, 8
SEED = 7

FAST = settings(max_examples=12, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(FAST, max_examples=4)
MANY = settings(FAST, max_examples=300)


def floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def colours(lo, hi):
    return st.one_of(floats(lo, hi), st.lists(floats(lo, hi), min_size=3, max_size=3))


@st.composite
def unit_vectors(draw, min_z=-1.0):
    v = [draw(floats(-1.0, 1.0)), draw(floats(-1.0, 1.0)), draw(floats(min_z, 1.0))]
    norm = math.sqrt(sum(x * x for x in v))
    return [x / norm for x in v] if norm > 1e-3 else [0.0, 0.0, 1.0]


@st.composite
def cameras(draw, kind="pinhole", position_box=((-300, 300), (-300, 300), (-50, 300)), target=None):
    """A camera in `position_box` looking in a random direction, or at `target` when given."""
    position = [draw(floats(lo, hi)) for lo, hi in position_box]
    forward = draw(unit_vectors())
    if target is not None:
        offset = [t - p for t, p in zip(target, position)]
        norm = math.sqrt(sum(x * x for x in offset))
        forward = [x / norm for x in offset] if norm > 1e-3 else forward
    # `up` must not be parallel to the view: z up unless the view is nearly vertical.
    up = [0.0, 0.0, 1.0] if abs(forward[2]) < 0.95 else [1.0, 0.0, 0.0]
    camera = {"kind": kind, "position": position, "look_at": [p + 100.0 * f for p, f in zip(position, forward)],
              "up": up, "width": WIDTH, "height": HEIGHT, "near": draw(floats(0.0, 5.0))}
    if kind == "pinhole":
        camera["fov_y_deg"] = draw(floats(10.0, 120.0))
    elif kind == "fisheye":
        camera["fov_deg"] = draw(floats(30.0, 360.0))
    return camera


def phases(kind):
    if kind == "hg":
        return st.builds(lambda g: {"kind": "hg", "g": g}, floats(-0.999, 0.999))
    if kind == "cornette_shanks":
        return st.builds(lambda g: {"kind": "cornette_shanks", "g": g}, floats(-0.75, 0.99))
    return st.just({"kind": kind})


# Coefficients are drawn from small positive lower bounds so that most images are lit; zeros are the hard
# cases' business (tests/test_hard_cases.py).
@st.composite
def box_fogs(draw, phase_kind="hg"):
    centre = [draw(floats(-200.0, 200.0)) for _ in range(3)]
    half = [draw(floats(0.5, 300.0)) for _ in range(3)]
    return {"kind": "box_fog", "min": [c - h for c, h in zip(centre, half)],
            "max": [c + h for c, h in zip(centre, half)], "beta": draw(colours(1e-4, 0.5)),
            "absorption": draw(colours(0.0, 0.05)), "rho": draw(floats(0.01, 10.0)),
            "phase": draw(phases(phase_kind))}


@st.composite
def height_fogs(draw, phase_kind="cornette_shanks"):
    base = draw(floats(-100.0, 100.0))
    return {"kind": "height_fog", "beta": draw(colours(1e-5, 0.05)), "absorption": draw(colours(0.0, 0.005)),
            "rho": draw(floats(0.01, 5.0)), "base": base, "scale_height": draw(floats(1.0, 500.0)),
            "top": base + draw(floats(1.0, 3000.0)), "phase": draw(phases(phase_kind))}


@st.composite
def earth_atmospheres(draw, shape="sphere"):
    return {"kind": "earth_atmosphere", "shape": shape,
            "mie": {"beta": draw(colours(0.0, 2e-5)), "rho": draw(floats(0.0, 5.0)),
                    "phase": draw(phases("cornette_shanks"))},
            "ground_albedo": draw(colours(0.0, 1.0))}


@st.composite
def directional_lights(draw, disk=False, min_z=-0.3):
    light = {"kind": "directional", "to_light": draw(unit_vectors(min_z)), "irradiance": draw(colours(0.05, 5.0))}
    if disk:
        light["angular_radius_deg"] = draw(floats(0.1, 20.0))
    return light


def _render_section(jitter="white", seed=SEED, supersample=1):
    return {"samples": SAMPLES, "jitter": jitter, "seed": seed, "supersample": supersample}


# The three fixed structures: only the values vary.
@st.composite
def box_scenes(draw):
    box = draw(box_fogs("hg"))
    centre = [0.5 * (a + b) for a, b in zip(box["min"], box["max"])]
    return {"camera": draw(cameras("pinhole", target=centre)), "media": [box],
            "lights": [draw(directional_lights())], "render": _render_section()}


@st.composite
def height_fog_scenes(draw):
    return {"camera": draw(cameras("pinhole", ((-300, 300), (-300, 300), (-200, 3000)))),
            "media": [draw(height_fogs("cornette_shanks"))], "lights": [draw(directional_lights())],
            "render": _render_section()}


@st.composite
def atmosphere_scenes(draw):
    # From under the ground to above the top of the atmosphere (100 km).
    camera = draw(cameras("fisheye", ((-1e4, 1e4), (-1e4, 1e4), (-50.0, 2e5))))
    return {"camera": camera, "media": [draw(earth_atmospheres("sphere"))],
            "lights": [draw(directional_lights())], "render": _render_section()}


FIXED_STRUCTURES = {"box": box_scenes, "height_fog": height_fog_scenes, "atmosphere": atmosphere_scenes}


# Random structures: camera kind, media, phases, lights, sub-pixels and jitter all vary.
@st.composite
def any_scenes(draw):
    media = []
    for kind in draw(st.lists(st.sampled_from(["box_fog", "height_fog", "earth_atmosphere"]), min_size=1,
                              max_size=2, unique=True)):
        phase = draw(st.sampled_from(["isotropic", "rayleigh", "hg", "cornette_shanks"]))
        if kind == "box_fog":
            media.append(draw(box_fogs(phase)))
        elif kind == "height_fog":
            media.append(draw(height_fogs(phase)))
        else:
            media.append(draw(earth_atmospheres(draw(st.sampled_from(["sphere", "plane_parallel"])))))
    lights = [draw(directional_lights(disk=draw(st.booleans()))) for _ in range(draw(st.integers(1, 2)))]
    camera = draw(cameras(draw(st.sampled_from(["pinhole", "fisheye", "equirectangular"]))))
    render = _render_section(jitter=draw(st.sampled_from(["none", "white", "bayer"])),
                             supersample=draw(st.integers(1, 2)))
    return {"camera": camera, "media": media, "lights": lights, "render": render}


def check_renders(document):
    layers = scatter_jax.render_layers(scatter_jax.load_scene(document))
    radiance = np.asarray(layers["radiance"])
    transmittance = np.asarray(layers["transmittance"])
    depth = np.asarray(layers["depth"])
    assert radiance.shape == (HEIGHT, WIDTH, 3)
    assert np.all(np.isfinite(radiance)) and np.all(radiance >= 0), radiance
    assert np.all(np.isfinite(transmittance)) and np.all((transmittance >= 0) & (transmittance <= 1 + 1e-6))
    assert not np.any(np.isnan(depth)) and np.all(depth >= 0)
    event("lit" if radiance.max() > 0 else "black")
    return radiance


@pytest.mark.parametrize("structure", list(FIXED_STRUCTURES))
def test_valid_scenes_render_finite_non_negative(structure):
    @FAST
    @given(FIXED_STRUCTURES[structure]())
    def check(document):
        check_renders(document)

    check()


@FEW
@given(any_scenes())
def test_random_structures_render_finite_non_negative(document):
    check_renders(document)


# --- Invalid documents -----------------------------------------------------------------------------------

def _leaves(node, path=()):
    """(path, value) of every number, string and list of numbers in a document, and of every section."""
    if isinstance(node, dict):
        if path:
            yield path, node
        for key, value in node.items():
            yield from _leaves(value, path + (key,))
    elif isinstance(node, list) and node and all(isinstance(x, (dict, list)) for x in node):
        yield path, node
        for i, value in enumerate(node):
            yield from _leaves(value, path + (i,))
    else:
        yield path, node
        if isinstance(node, list):
            for i, value in enumerate(node):
                yield path + (i,), value


def _get(document, path):
    for key in path:
        document = document[key]
    return document


def _set(document, path, value):
    _get(document, path[:-1])[path[-1]] = value


def _delete(document, path):
    del _get(document, path[:-1])[path[-1]]


# Values of a type no key accepts in that place: numbers, vectors and colours take no strings, booleans,
# objects or nested lists; names take no numbers; sections take no lists or strings. (None is left out:
# `far`, `ozone`, `sky` and `spectral` accept it.)
def _wrong_types(value):
    if isinstance(value, str):
        return [3, ["box_fog"], {"kind": value}]
    if isinstance(value, dict):
        return [[value], "section", 1.0]
    if isinstance(value, list) and value and isinstance(value[0], dict):
        return [value[0], "list"]
    if isinstance(value, list):
        return ["1, 2, 3", True, {"x": value}, value[:2], value + [0.0]]
    return [str(value), True, {"value": value}, [[value]]]


# (path relative to its section, bad values): outside the documented ranges.
OUT_OF_RANGE = {
    ("camera", "fov_y_deg"): [0.0, 180.0, -10.0, 1e9],
    ("camera", "fov_deg"): [0.0, 360.5, -1.0],
    ("camera", "width"): [0, -4, 16385, 2.5],
    ("camera", "height"): [0, 16385, 1.5],
    ("camera", "near"): [-1e-9, -5.0],
    ("render", "samples"): [0, 65537, 3.5],
    ("render", "supersample"): [0, 33],
    ("render", "seed"): [-1, 0.5],
    ("render", "jitter"): ["blue", "White"],
    ("render", "scattering"): ["multiple!", ""],
    ("camera", "kind"): ["orthographic"],
    ("media", "*", "kind"): ["box", "fog"],
    ("media", "*", "rho"): [-1e-12, -1.0],
    ("media", "*", "beta"): [-1e-9, [0.1, -0.1, 0.1]],
    ("media", "*", "absorption"): [-0.5],
    ("media", "*", "scale_height"): [0.0, -10.0],
    ("media", "*", "phase", "g"): [1.0, -1.0, 0.9995, 5.0],
    ("media", "*", "phase", "kind"): ["mie"],
    ("media", "*", "ground_albedo"): [1.01, -0.1],
    ("media", "*", "shape"): ["flat"],
    ("media", "*", "mie", "rho"): [-1.0],
    ("media", "*", "mie", "phase", "g"): [0.995, -0.76],
    ("lights", "*", "irradiance"): [-1.0],
    ("lights", "*", "angular_radius_deg"): [0.0, 90.5, -1.0],
    ("lights", "*", "to_light"): [[0.0, 0.0, 0.0]],
}


def _out_of_range_mutations(document):
    """(path, bad value) for the keys of OUT_OF_RANGE that the document has, `*` matching any index."""
    out = []
    for pattern, values in OUT_OF_RANGE.items():
        for path, _ in _leaves(document):
            if len(path) == len(pattern) and all(p == "*" and isinstance(k, int) or p == k
                                                 for p, k in zip(pattern, path)):
                out.extend((path, value) for value in values)
    return out


REQUIRED = [("camera",), ("camera", "position"), ("camera", "look_at"), ("media",), ("lights",)]
REQUIRED_IN_MEDIUM = {"box_fog": ["kind", "min", "max", "beta"], "height_fog": ["kind", "beta"],
                      "earth_atmosphere": ["kind"]}
REQUIRED_IN_LIGHT = ["kind", "to_light"]


@st.composite
def invalid_documents(draw):
    document = copy.deepcopy(draw(st.one_of(box_scenes(), height_fog_scenes(), atmosphere_scenes(),
                                            any_scenes())))
    mutation = draw(st.sampled_from(["wrong_type", "out_of_range", "non_finite", "unknown_key", "missing_key",
                                     "empty_box", "up_parallel", "no_media"]))
    leaves = [(p, v) for p, v in _leaves(document) if p]
    if mutation == "wrong_type":
        path, value = draw(st.sampled_from(leaves))
        _set(document, path, draw(st.sampled_from(_wrong_types(value))))
    elif mutation == "out_of_range":
        path, value = draw(st.sampled_from(_out_of_range_mutations(document)))
        _set(document, path, value)
    elif mutation == "non_finite":
        numbers = [(p, v) for p, v in leaves if isinstance(v, float)]
        path, _ = draw(st.sampled_from(numbers))
        _set(document, path, draw(st.sampled_from([math.nan, math.inf, -math.inf])))
    elif mutation == "unknown_key":
        sections = [p for p, v in leaves if isinstance(v, dict)] + [()]
        path = draw(st.sampled_from(sections))
        _get(document, path)[draw(st.sampled_from(["bogus", "Beta", "colour", "gg", "1"]))] = 1.0
    elif mutation == "missing_key":
        paths = list(REQUIRED)
        paths += [("media", i, key) for i, m in enumerate(document["media"]) for key in REQUIRED_IN_MEDIUM[m["kind"]]]
        paths += [("lights", i, key) for i in range(len(document["lights"])) for key in REQUIRED_IN_LIGHT]
        _delete(document, draw(st.sampled_from(paths)))
    elif mutation == "empty_box":
        box = {"kind": "box_fog", "min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 1.0], "beta": 0.1}
        axis = draw(st.integers(0, 2))
        box["max"][axis] = draw(st.sampled_from([0.0, -1e-9, -5.0]))
        document["media"].insert(draw(st.integers(0, len(document["media"]))), box)
    elif mutation == "up_parallel":
        camera = document["camera"]
        forward = [b - a for a, b in zip(camera["position"], camera["look_at"])]
        scale = draw(st.sampled_from([1.0, -2.0, 1e-3]))
        camera["up"] = [scale * f for f in forward]
    else:
        document["media"] = []
    return mutation, document


@MANY
@given(invalid_documents())
def test_invalid_documents_raise_scene_error(case):
    mutation, document = case
    event(mutation)
    with pytest.raises(SceneError) as info:
        scatter_jax.load_scene(document)
    assert isinstance(info.value, ValueError)
    assert "\n" not in str(info.value)


# A JSON integer too large for a float (a file may hold one).
@pytest.mark.parametrize("path", [("media", 0, "beta"), ("camera", "width"), ("camera", "position", 0)])
def test_integers_beyond_float_range_raise_scene_error(path):
    document = _fixed_box_document()
    _set(document, path, 10 ** 400)
    with pytest.raises(SceneError):
        scatter_jax.load_scene(document)


# Numbers the scene's arrays cannot hold: beyond float32's range (inf) or below it (0) in a float32 scene,
# and tiny vectors whose norm underflows even in float64: refused, or (if accepted) rendered finite.
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("path, value, dtype", [
    (("media", 0, "beta"), 1e39, jnp.float32),
    (("camera", "position"), [0.0, -1e39, 10.0], jnp.float32),
    (("camera", "near"), 1e300, jnp.float32),
    (("lights", 0, "to_light"), [1e-200, 0.0, 0.0], jnp.float64),
    (("camera", "up"), [0.0, 0.0, 1e-200], jnp.float64),
], ids=["beta_1e39", "position_1e39", "near_1e300", "to_light_1e-200", "up_1e-200"])
def test_numbers_the_arrays_cannot_hold_are_refused_or_render_finite(path, value, dtype):
    document = _fixed_box_document()
    _set(document, path, value)
    try:
        scene = scatter_jax.load_scene(document, dtype=dtype)
    except SceneError:
        return
    assert np.all(np.isfinite(np.asarray(scatter_jax.render(scene))))


def _fixed_box_document():
    return {"camera": {"position": [0.0, -120.0, 10.0], "look_at": [0.0, 0.0, 0.0], "width": WIDTH,
                       "height": HEIGHT},
            "media": [{"kind": "box_fog", "min": [-50.0] * 3, "max": [50.0] * 3, "beta": 0.02,
                       "phase": {"kind": "hg", "g": 0.5}}],
            "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8]}], "render": _render_section()}


# --- The seed fixes the image ----------------------------------------------------------------------------

@settings(FAST, max_examples=6)
@given(box_scenes())
def test_same_seed_same_image_bit_for_bit(document):
    first = np.asarray(scatter_jax.render(scatter_jax.load_scene(copy.deepcopy(document))))
    second = np.asarray(scatter_jax.render(scatter_jax.load_scene(copy.deepcopy(document))))
    assert first.tobytes() == second.tobytes()


def test_same_seed_same_image_after_recompiling():
    document = _fixed_box_document()
    document["render"]["closed_form"] = False  # marched: the seed places its jittered samples
    first = np.asarray(scatter_jax.render(scatter_jax.load_scene(document)))
    jax.clear_caches()
    again = np.asarray(scatter_jax.render(scatter_jax.load_scene(document)))
    assert first.tobytes() == again.tobytes()
    other = copy.deepcopy(document)
    other["render"]["seed"] = SEED + 1
    assert not np.array_equal(first, np.asarray(scatter_jax.render(scatter_jax.load_scene(other))))
