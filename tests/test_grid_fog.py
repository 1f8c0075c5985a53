"""Non-uniform fog on a voxel grid (`scatter_jax.grid_fog`): interpolation against scipy, columns and a rendered
ray against float64 quadratures written here, a constant grid against `BoxFog`, the path tracer at one bounce,
gradients against finite differences, the precomputed light columns, and bad scene input."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference, composite_gauss_legendre, relative_error

import scatter_jax
from scatter_jax.integrate._march import march_ray
from scatter_jax.integrate._pathtrace import pathtrace_layers
from scatter_jax.media._grid_fog import GridFog, attach_lights
from scatter_jax.scene import _parameters as parameters

BOX_MIN = np.array([-40.0, -30.0, -10.0])
BOX_MAX = np.array([50.0, 35.0, 30.0])
RNG = np.random.default_rng(4)
NOISY = RNG.uniform(0.0, 2.0, size=(5, 4, 3))  # a non-uniform grid (nx, ny, nz)


def ramp(points):
    """A linear density, which trilinear interpolation of its node values reproduces exactly."""
    u = (points - BOX_MIN) / (BOX_MAX - BOX_MIN)
    return 0.3 + 1.2 * u[..., 0] + 0.5 * u[..., 1] + 0.8 * u[..., 2]


def node_grid(function, shape):
    axes = [np.linspace(BOX_MIN[a], BOX_MAX[a], shape[a]) for a in range(3)]
    nodes = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return function(nodes)


def document(density, beta=0.02, absorption=0.004, rho=1.0, g=0.5, width=6, height=4, **fog):
    return {
        "camera": {"position": [5, -110, 15], "look_at": [5, 0, 8], "fov_y_deg": 45, "width": width,
                   "height": height},
        "media": [dict({"kind": "grid_fog", "min": BOX_MIN.tolist(), "max": BOX_MAX.tolist(),
                        "density": np.asarray(density).tolist(), "beta": beta, "absorption": absorption,
                        "rho": rho, "phase": {"kind": "hg", "g": g}}, **fog)],
        "lights": [{"kind": "directional", "to_light": [0.4, -0.5, 0.75], "irradiance": [1.0, 0.9, 0.8]}],
        "render": {"samples": 32},
    }


def fog(density, dtype=jnp.float64):
    return scatter_jax.load_scene(document(density), dtype=dtype).media[0]


@eqx.filter_jit
def profile(medium, points):
    return medium.profile(points), jax.vmap(medium.densities)(points)[0]


@eqx.filter_jit
def column(medium, origin, direction, distance):
    """(column toward a directional light, column over `distance`), compiled once per grid shape."""
    return medium.columns_toward(origin, direction)[0], medium.columns_between(origin, direction, distance)[0]


def box_exit(points, direction):
    """Distance from points inside the box to its boundary along `direction` (numpy slab test)."""
    with np.errstate(divide="ignore"):
        inverse = 1.0 / direction
    far = np.where(direction > 0, BOX_MAX, BOX_MIN)
    return np.min(np.where(direction != 0, (far - points) * inverse, np.inf), axis=-1)


def clip_to_box(origin, direction, t_lo, t_hi):
    """The part [a, b] of [t_lo, t_hi] inside the box (numpy), a > b when empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (BOX_MIN - origin) / direction
        t2 = (BOX_MAX - origin) / direction
    inside_slab = (origin >= BOX_MIN) & (origin <= BOX_MAX)
    lo = np.where(direction == 0, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    hi = np.where(direction == 0, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    return max(t_lo, lo.max()), min(t_hi, hi.min())


# ----------------------------------------------------------------------------- interpolation


def test_trilinear_matches_scipy_and_is_zero_outside():
    from scipy.interpolate import RegularGridInterpolator

    medium = fog(NOISY)
    axes = [np.linspace(BOX_MIN[a], BOX_MAX[a], NOISY.shape[a]) for a in range(3)]
    reference = RegularGridInterpolator(axes, NOISY, method="linear")
    points = BOX_MIN + (BOX_MAX - BOX_MIN) * RNG.random((500, 3))
    points[:8] = [BOX_MIN, BOX_MAX, [BOX_MIN[0], BOX_MAX[1], 0], axes[0][1:4].tolist(),  # nodes and faces
                  [axes[0][2], axes[1][1], axes[2][1]], [0.0, 0.0, 0.0], [BOX_MAX[0], 0, BOX_MIN[2]],
                  [axes[0][4], axes[1][3], axes[2][2]]]
    ours, densities = profile(medium, jnp.asarray(points))
    np.testing.assert_allclose(ours, reference(points), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(densities, reference(points), rtol=1e-13, atol=1e-13)  # ρ = 1
    outside = np.array([BOX_MIN - 1e-6, BOX_MAX + [0, 0, 1e-3], [0.0, 36.0, 0.0], [-41.0, 0.0, 0.0]])
    assert np.all(np.asarray(profile(medium, jnp.asarray(outside))[0]) == 0.0)


def test_one_node_axis_is_constant_along_it():
    grid = RNG.uniform(0.1, 1.0, size=(3, 1, 2))
    medium = fog(grid)
    points = BOX_MIN + (BOX_MAX - BOX_MIN) * RNG.random((50, 3))
    ours = np.asarray(profile(medium, jnp.asarray(points))[0])
    u = (points - BOX_MIN) / (BOX_MAX - BOX_MIN)
    x, z = u[:, 0] * 2, u[:, 2]
    i = np.minimum(np.floor(x).astype(int), 1)
    fx = x - i
    expected = ((1 - fx) * ((1 - z) * grid[i, 0, 0] + z * grid[i, 0, 1])
                + fx * ((1 - z) * grid[i + 1, 0, 0] + z * grid[i + 1, 0, 1]))
    np.testing.assert_allclose(ours, expected, rtol=1e-13)


# ----------------------------------------------------------------------------- columns


RAYS = [  # origin, direction (normalised below): inside, outside and hitting, missing, axis-parallel
    ([0.0, 0.0, 0.0], [0.4, -0.5, 0.75]),
    ([-70.0, -50.0, -20.0], [1.0, 0.7, 0.35]),
    ([10.0, 2.0, 5.0], [0.0, 0.0, 1.0]),
    ([10.0, 2.0, 5.0], [-1.0, 0.0, 0.0]),
    ([-70.0, 50.0, 50.0], [-1.0, 0.2, 0.1]),  # moves away: misses
    ([-70.0, 0.0, 40.0], [1.0, 0.0, 0.0]),  # parallel to the top face, above it: misses
    ([BOX_MIN[0], 1.0, 2.0], [1.0, 0.0, 0.0]),  # starts on a face, along an axis
]


@pytest.mark.parametrize("origin, direction", RAYS)
def test_columns_of_a_linear_ramp_are_closed_form(origin, direction):
    medium = fog(node_grid(ramp, (4, 3, 5)))
    origin = np.asarray(origin, float)
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    for distance in (None, 30.0, 500.0):
        a, b = clip_to_box(origin, direction, 0.0, np.inf if distance is None else distance)
        # A linear density integrates exactly as length × its value at the middle.
        expected = 0.0 if b <= a else (b - a) * ramp(origin + 0.5 * (a + b) * direction)
        toward, between = column(medium, jnp.asarray(origin), jnp.asarray(direction), 1.0 if distance is None
                                 else distance)
        ours = float(toward if distance is None else between)
        assert abs(ours - expected) <= 1e-11 * max(1.0, expected), (distance, ours, expected)


@pytest.mark.parametrize("origin, direction", RAYS[:4])
def test_columns_of_a_noisy_grid_match_a_fine_quadrature(origin, direction):
    from scipy.interpolate import RegularGridInterpolator

    medium = fog(NOISY)
    axes = [np.linspace(BOX_MIN[a], BOX_MAX[a], NOISY.shape[a]) for a in range(3)]
    reference = RegularGridInterpolator(axes, NOISY)
    origin = np.asarray(origin, float)
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    for distance in (None, 25.0):
        a, b = clip_to_box(origin, direction, 0.0, np.inf if distance is None else distance)
        nodes, weights = composite_gauss_legendre(np.linspace(a, max(a, b), 4001), order=4)
        points = np.clip(origin + nodes[:, None] * direction, BOX_MIN, BOX_MAX)
        expected = float(np.sum(weights * reference(points)))  # 0 where [a, b] is empty
        toward, between = column(medium, jnp.asarray(origin), jnp.asarray(direction), 1.0 if distance is None
                                 else distance)
        ours = float(toward if distance is None else between)
        # The fine rule does not know the cells' kinks: it is good to ~1e-7 relative, ours is exact.
        assert abs(ours - expected) <= 1e-6 * expected + 1e-12


def smooth_blobs(points):
    """Two Gaussian banks of fog: smooth at the scale of the grid's cells (the precomputed mode's use)."""
    first = np.exp(-np.sum(((points - [0.0, 0.0, 0.0]) / [25.0, 20.0, 12.0]) ** 2, axis=-1))
    second = 0.6 * np.exp(-np.sum(((points - [30.0, 15.0, 15.0]) / [15.0, 15.0, 10.0]) ** 2, axis=-1))
    return first + second


@pytest.mark.parametrize("grid", ["noisy", pytest.param("smooth", marks=pytest.mark.slow)])
def test_precomputed_columns_are_exact_at_nodes_and_close_between(grid):
    density = NOISY if grid == "noisy" else node_grid(smooth_blobs, (9, 7, 5))
    medium = fog(density)
    to_light = jnp.asarray(np.array([0.4, -0.5, 0.75]) / np.linalg.norm([0.4, -0.5, 0.75]))
    light = eqx.tree_at(lambda l: l.to_light, scatter_jax.load_scene(document(density)).lights[0], to_light)
    precomputed, = attach_lights((dataclasses.replace(medium, light_columns="precomputed"),), (light,))

    @jax.jit
    def both(tabulated, exact, points):
        tabulated, exact = tabulated.prepare(), exact.prepare()
        return jax.vmap(lambda p: (tabulated.columns_toward(p, to_light)[0],
                                   exact.columns_toward(p, to_light)[0]))(points)

    nodes = node_grid(lambda x: x, density.shape).reshape(-1, 3)
    ours, reference = both(precomputed, medium, jnp.asarray(nodes))
    np.testing.assert_allclose(ours, reference, rtol=1e-10, atol=1e-10)
    if grid == "noisy":  # white noise has no structure between nodes for the tables to interpolate
        return
    below = np.array([0.0, 0.0, 0.0]) - 60.0 * np.asarray(to_light)  # outside, its light ray crosses the fog
    points = np.concatenate([BOX_MIN + (BOX_MAX - BOX_MIN) * RNG.random((300, 3)), [below]])
    ours, reference = (np.asarray(a) for a in both(precomputed, medium, jnp.asarray(points)))
    assert np.sqrt(np.mean((ours - reference) ** 2)) < 0.03 * np.sqrt(np.mean(reference ** 2))
    assert reference[-1] > 1.0 and abs(ours[-1] - reference[-1]) < 0.03 * reference[-1]
    # A direction without a table is integrated exactly.
    other = jnp.asarray([0.0, 0.6, 0.8])
    tabulated = precomputed.prepare()
    assert float(column(tabulated, jnp.asarray(points[0]), other, 1.0)[0]) == pytest.approx(
        float(column(medium, jnp.asarray(points[0]), other, 1.0)[0]), rel=1e-12)


# ----------------------------------------------------------------------------- rendering


def _single_scattering_reference(origin, direction, to_light, beta, absorption, rho, g, irradiance):
    """Float64 single scattering along one ray through the linear ramp, all integrals in closed form but the
    outer one (composite Gauss–Legendre): view and light columns of a linear density are length × the
    density at the segment's middle."""
    a, b = clip_to_box(origin, direction, 0.0, np.inf)
    t, w = composite_gauss_legendre(np.linspace(a, b, 401), order=8)
    x = origin + t[:, None] * direction
    view_column = (t - a) * 0.5 * (ramp(origin + a * direction) + ramp(x))
    exit = box_exit(x, to_light)
    light_column = exit * 0.5 * (ramp(x) + ramp(x + exit[:, None] * to_light))
    extinction = np.asarray(beta) + np.asarray(absorption)
    mu = float(direction @ to_light)
    phase = (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)
    integrand = (np.exp(-rho * extinction[None, :] * (view_column + light_column)[:, None])
                 * rho * ramp(x)[:, None] * np.asarray(beta)[None, :] * phase * np.asarray(irradiance))
    return np.sum(w[:, None] * integrand, axis=0), np.exp(-rho * extinction * (b - a) * ramp(
        origin + 0.5 * (a + b) * direction))


def test_rendered_ray_through_a_ramp_matches_quadrature():
    beta, absorption, rho, g = [0.03, 0.02, 0.01], [0.004, 0.002, 0.0], 1.3, 0.6
    doc = document(node_grid(ramp, (4, 3, 5)), beta=beta, absorption=absorption, rho=rho, g=g)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    media = tuple(m.prepare() for m in scene.media)
    origin = np.array([-70.0, -50.0, -20.0])
    direction = np.array([1.0, 0.7, 0.45]) / np.linalg.norm([1.0, 0.7, 0.45])
    light = scene.lights[0]
    radiance, transmittance, _, _ = march_ray(media, scene.lights, jnp.asarray(origin), jnp.asarray(direction),
                                              jnp.asarray(0.0), jnp.asarray(jnp.inf), 0.5, 512)
    expected, expected_t = _single_scattering_reference(origin, direction, np.asarray(light.to_light), beta,
                                                        absorption, rho, g, np.asarray(light.irradiance))
    assert relative_error(radiance, expected) < 2e-5
    assert relative_error(transmittance, expected_t) < 1e-12


def _box_equivalent(value):
    doc = document(np.full((3, 4, 2), value), rho=0.7, width=4, height=3)
    doc["render"]["samples"] = 16
    box = copy.deepcopy(doc)
    box["media"][0] = dict(box["media"][0], kind="box_fog", rho=0.7 * value)
    del box["media"][0]["density"]
    return scatter_jax.load_scene(doc, dtype=jnp.float64), scatter_jax.load_scene(box, dtype=jnp.float64)


def test_constant_grid_equals_box_fog_in_render_and_gradients():
    grid_scene, box_scene = _box_equivalent(1.6)
    weights = jnp.asarray(np.random.default_rng(2).uniform(0.5, 1.5, (3, 4, 3)))

    def loss(traced, scene):
        scene = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g, s.media[0].rho), scene, traced)
        image = scatter_jax.render(scene, closed_form=False)  # both marched (the box would be closed form)
        return jnp.sum(weights * image), image

    def evaluate(scene):
        m = scene.media[0]
        return jax.value_and_grad(loss, has_aux=True)((m.beta, m.phase.g, m.rho), scene)

    (_, grid_image), grads_grid = evaluate(grid_scene)
    (_, box_image), grads_box = evaluate(box_scene)
    np.testing.assert_allclose(grid_image, box_image, rtol=1e-12, atol=1e-15)
    assert float(jnp.max(box_image)) > 0
    np.testing.assert_allclose(grads_grid[0], grads_box[0], rtol=1e-10)
    np.testing.assert_allclose(grads_grid[1], grads_box[1], rtol=1e-10)
    # The box's ρ is 1.6 × the grid's: d/dρ_grid = 1.6 · d/dρ_box.
    np.testing.assert_allclose(grads_grid[2], 1.6 * grads_box[2], rtol=1e-10)


def test_precomputed_light_columns_render_close_to_exact_and_follow_a_moved_light():
    doc = document(node_grid(smooth_blobs, (9, 7, 5)), beta=0.05, width=8, height=6)
    exact = scatter_jax.load_scene(doc, dtype=jnp.float64)
    doc["media"][0]["light_columns"] = "precomputed"
    precomputed = scatter_jax.load_scene(doc, dtype=jnp.float64)
    a, b = np.asarray(scatter_jax.render(exact)), np.asarray(scatter_jax.render(precomputed))
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.01 * np.sqrt(np.mean(a ** 2))
    moved = jnp.asarray([0.0, -0.6, 0.8])
    a = np.asarray(scatter_jax.render(eqx.tree_at(lambda s: s.lights[0].to_light, exact, moved)))
    b = np.asarray(scatter_jax.render(eqx.tree_at(lambda s: s.lights[0].to_light, precomputed, moved)))
    assert np.sqrt(np.mean((a - b) ** 2)) < 0.01 * np.sqrt(np.mean(a ** 2))


GRADIENT_FIELDS = {
    "beta": lambda s: s.media[0].beta,
    "phase.g": lambda s: s.media[0].phase.g,
    "rho": lambda s: s.media[0].rho,
    "density": lambda s: s.media[0].density,
}


@pytest.mark.parametrize("field, light_columns", [
    *[(field, "exact") for field in GRADIENT_FIELDS],
    # The tables depend on the density grid alone (β, g, ρ enter after the lookup).
    pytest.param("density", "precomputed", marks=pytest.mark.slow)])
def test_gradients_match_central_differences(field, light_columns):
    doc = document(NOISY, beta=[0.03, 0.02, 0.015], width=4, height=3, light_columns=light_columns)
    doc["render"]["samples"] = 16
    scene = scatter_jax.load_scene(doc, dtype=jnp.float64)
    where = GRADIENT_FIELDS[field]
    weights = jnp.asarray(np.random.default_rng(3).uniform(0.5, 1.5, (3, 4, 3)))

    def loss(value):
        return jnp.sum(weights * scatter_jax.render(eqx.tree_at(where, scene, jnp.asarray(value))))

    x0 = np.asarray(where(scene))
    # One compilation: the value and the gradient together (the central differences use the value).
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    grad = np.asarray(value_and_grad(jnp.asarray(x0))[1])
    value = lambda x: value_and_grad(jnp.asarray(x))[0]  # noqa: E731
    if field == "density":  # a few elements of the grid: the gradient through the trilinear weights
        for index in [(1, 2, 1), (4, 3, 2)]:
            def along(v, index=index):
                x = x0.copy()
                x[index] = v
                return value(x)
            fd = central_difference(along, x0[index], 1e-5)
            assert abs(grad[index] - fd) <= 1e-5 * abs(fd) + 1e-12, (index, grad[index], fd)
        return
    fd = central_difference(value, x0, 1e-5 * max(float(np.max(np.abs(x0))), 1e-3))
    assert relative_error(grad, fd, floor=1e-6 * np.max(np.abs(fd))) < 1e-5


def test_parameter_names_reach_the_grid_fog_and_a_new_density_does_not_recompile():
    scene = scatter_jax.load_scene(document(NOISY), dtype=jnp.float64)
    beta, g, rho = parameters.resolve(scene, ["beta", "g", "rho"])
    assert (beta.path, g.path, rho.path) == ("media[0].beta", "media[0].phase.g", "media[0].rho")
    changed = parameters.set_values(scene, [beta, g, rho], [0.05, 0.3, 2.0])
    assert isinstance(changed.media[0], GridFog)
    assert float(changed.media[0].phase.g) == 0.3 and float(changed.media[0].rho) == 2.0
    scatter_jax.render(changed)
    count = scatter_jax.trace_count()
    scatter_jax.render(eqx.tree_at(lambda s: s.media[0].density, changed, changed.media[0].density * 0.5))
    assert scatter_jax.trace_count() == count


def test_path_tracer_single_scattering_matches_the_marcher():
    """A small non-uniform grid at one bounce: image means within 4σ of the path tracer's noise, per-pixel
    z-scores of RMS below 1.6 (float32, as tests/test_pathtrace.py)."""
    doc = document(NOISY, beta=[0.03, 0.025, 0.02], width=6, height=4)
    doc["render"]["samples"] = 64
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    ours = np.asarray(scatter_jax.render(scene), float)
    layers = pathtrace_layers(scene, 1024, max_bounces=1, seed=5)
    reference, variance = np.asarray(layers["radiance"], float), np.asarray(layers["variance"], float)
    assert int(np.sum(layers["truncated"])) == 0
    sigma_mean = np.sqrt(variance.reshape(-1, 3).sum(axis=0)) / (ours.shape[0] * ours.shape[1])
    mean_z = (ours - reference).reshape(-1, 3).mean(axis=0) / sigma_mean
    lit = variance > 0  # a pixel no path lights must be what the marcher says: nothing
    assert np.all(np.abs(ours - reference)[~lit] <= 1e-6 * np.abs(reference).max())
    z_rms = float(np.sqrt(np.mean((ours - reference)[lit] ** 2 / variance[lit])))
    noise = float(np.sqrt(variance.mean()) / np.sqrt(np.mean(reference ** 2)))
    print(f"\nmean z {mean_z}, z RMS {z_rms:.2f}, relative noise {noise:.4f}")
    assert noise < 0.05
    assert np.all(np.abs(mean_z) < 4.0)
    assert z_rms < 1.6
    # The majorant is the densest node's σ_t: an upper bound everywhere in the box.
    medium = scene.media[0]
    assert float(medium.max_density()) == pytest.approx(float(np.max(NOISY)), rel=1e-6)


# ----------------------------------------------------------------------------- scene files


def test_density_file_is_read_relative_to_the_scene_file(tmp_path, monkeypatch):
    folder = tmp_path / "scenes"
    folder.mkdir()
    np.save(folder / "cloud.npy", NOISY.astype(np.float32))
    doc = document(NOISY)
    doc["media"][0]["density"] = "cloud.npy"
    (folder / "scene.json").write_text(json.dumps(doc))
    monkeypatch.chdir(tmp_path)  # the working directory holds no cloud.npy
    scene = scatter_jax.load_scene(str(folder / "scene.json"), dtype=jnp.float64)
    np.testing.assert_array_equal(np.asarray(scene.media[0].density), NOISY.astype(np.float32))
    assert scene.document["media"][0]["density"] == "cloud.npy"
    with pytest.raises(scatter_jax.SceneError, match=r"media\[0\]\.density: cannot read 'cloud.npy'"):
        scatter_jax.load_scene(doc)
    scene = scatter_jax.load_scene(doc, base_dir=str(folder))
    assert scene.media[0].density.shape == NOISY.shape


def test_the_fig9_preset_loads():
    from conftest import SCENES_DIR

    scene = scatter_jax.load_scene(str(SCENES_DIR / "fig9_grid_fog.json"))
    medium = scene.media[1]
    assert isinstance(medium, GridFog) and medium.density.ndim == 3 and medium.light_columns == "precomputed"
    assert float(jnp.min(medium.density)) >= 0.0 and (SCENES_DIR / "fig9_density.npy").stat().st_size < 1e6


def _bad(tmp_path, name, value):
    if isinstance(value, np.ndarray):
        np.save(tmp_path / f"{name}.npy", value)
        value = f"{name}.npy"
    elif value == "npz":
        np.savez(tmp_path / "arrays.npz", a=NOISY)
        value = "arrays.npz"
    elif value == "text":
        (tmp_path / "notes.npy").write_text("not numpy")
        value = "notes.npy"
    doc = document(NOISY)
    doc["media"][0]["density"] = value
    return doc


@pytest.mark.parametrize("name, value, message", [
    ("missing", "nowhere.npy", r"media\[0\]\.density: cannot read 'nowhere.npy'"),
    ("text", "text", r"media\[0\]\.density: 'notes.npy' is not a numeric .npy file"),
    ("npz", "npz", r"media\[0\]\.density: .* holds several arrays"),
    ("flat", np.ones((4, 4)), r"media\[0\]\.density: expected a 3-dimensional array, got shape \(4, 4\)"),
    ("negative", -NOISY, r"media\[0\]\.density: element \[0,0,0\] = -.* is below 0"),
    ("nan", np.where(NOISY > 1.9, np.nan, NOISY), r"media\[0\]\.density: element \[.*\] = nan is not finite"),
    ("inline_flat", [1.0, 2.0], r"media\[0\]\.density: expected a 3-dimensional array"),
    ("ragged", [[[1.0, 2.0]], [[1.0]]], r"media\[0\]\.density: is a ragged nested list"),
    ("strings", [[["a"]]], r"media\[0\]\.density: expected numbers"),
    ("booleans", [[[True]]], r"media\[0\]\.density: expected numbers"),
    ("number", 3.0, r"media\[0\]\.density: expected a nested list of numbers or a .npy path"),
    ("empty", [[[]]], r"media\[0\]\.density: is empty"),
])
def test_bad_density_is_a_scene_error_naming_the_key(tmp_path, name, value, message):
    doc = _bad(tmp_path, name, value)
    with pytest.raises(scatter_jax.SceneError, match=message):
        scatter_jax.load_scene(doc, base_dir=str(tmp_path))


def test_other_bad_grid_fog_keys():
    doc = document(NOISY)
    doc["media"][0]["max"] = [50.0, -30.0, 30.0]
    with pytest.raises(scatter_jax.SceneError, match=r"media\[0\]\.max: must exceed min .*axis y"):
        scatter_jax.load_scene(doc)
    doc = document(NOISY, light_columns="tabulated")
    with pytest.raises(scatter_jax.SceneError, match=r"media\[0\]\.light_columns: 'tabulated' is not one of"):
        scatter_jax.load_scene(doc)
    doc = document(np.full((2, 2, 2), 1e39))
    with pytest.raises(scatter_jax.SceneError, match=r"media\[0\]\.density: .*float32"):
        scatter_jax.load_scene(doc, dtype=jnp.float32)

