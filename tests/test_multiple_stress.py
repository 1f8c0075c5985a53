"""The segmented multiple scattering beyond its validated range (issue #15, item 2): optically thick albedo-1
fog, where a discrete operator that scatters more light than the medium made the sum over orders run away.

The coloured Rayleigh haze: a 300 × 100 × 100 m box of albedo 1, blue σ_s = 0.03 m⁻¹ (τ 3 across the short
sides, 9 along the long one), camera inside. Before the gather conserved energy
(`multiple_segmented._energy_conserving`) its blue channel was 4.9× the path tracer's, its green 1.33×, at
32×24 pixels (the orders' ratio tended to 0.94 where the medium's is 0.75); single scattering is 0.65, 0.40,
0.15 of it.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax
from scatter_jax.multiple import _segmented as ms

# The path tracer's image means (R, G, B) of `haze_doc()` (8×6, supersample 2): scatter_jax.integrate.
# _pathtrace.pathtrace_layers(scene, 16384, supersample=2), all orders; their noise (of the mean) 0.14–0.25%.
HAZE_REFERENCE_MEANS = (0.04137, 0.06883, 0.08757)
# Each channel's image mean within this factor of the path tracer's (the bound for the stress set).
FACTOR = 1.5


def haze_doc(width=8, height=6, beta=(0.0058, 0.0135, 0.03)):
    return {"camera": {"position": [-100, 0, 0], "look_at": [100, 20, 5], "fov_y_deg": 60, "width": width,
                       "height": height},
            "media": [{"kind": "box_fog", "min": [-150, -50, -50], "max": [150, 50, 50], "beta": list(beta),
                       "absorption": 0.0, "phase": {"kind": "rayleigh"}}],
            "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1, 1, 1]}],
            "render": {"samples": 128, "supersample": 2, "scattering": "multiple"}}


def _load(doc):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    return scene, [str(w.message) for w in caught if str(w.message).startswith("render.multiple: media[")]


def test_albedo_one_coloured_haze_does_not_run_away():
    """Finite, and every channel's mean within 1.5× of the path tracer's (main: blue 4.9×)."""
    scene, _ = _load(haze_doc())
    image = np.asarray(scatter_jax.render(scene), float)
    assert np.all(np.isfinite(image))
    ratio = image.reshape(-1, 3).mean(axis=0) / np.asarray(HAZE_REFERENCE_MEANS)
    print(f"\nimage mean / path tracer (R, G, B): {np.round(ratio, 3)}")
    assert np.all(ratio < FACTOR) and np.all(ratio > 1.0 / FACTOR), ratio


def test_operator_scatters_no_more_than_the_medium():
    """The gather's isotropic column sums are the medium's ϖ(1 − P_esc) < 1 and the orders' ratio stays
    below that bound (with the ball kernels, unscaled: 1.076 at the central voxels in blue, ratio → 0.94; the
    medium's → 0.75)."""
    scene, _ = _load(haze_doc())
    medium = scene.media[0].prepare()
    ((beta, absorption, phase),) = medium.components()
    voxels = ms._Voxels(medium, 8)
    p_k, chi_k, forward = ms.delta_m_phase(phase, jnp.float32)
    sigma_s = voxels.density[:, None] * beta[None, :]
    extinction = beta + absorption
    gather = ms._convolution_operator(voxels, sigma_s, voxels.density[:, None] * extinction[None, :], extinction,
                                      p_k, chi_k, None)
    escape = np.asarray(ms.escape_probability(voxels, medium, extinction))
    assert np.all((escape > 0.1) & (escape < 1.0))
    conserving, rescattered = ms._energy_conserving(gather, jnp.asarray(1.0 - escape))
    isotropic = jnp.zeros((voxels.centres.shape[0], (ms.SH_DEGREE + 1) ** 2, 3)).at[:, 0, :].set(1.0)
    # Unscaled, the operator with the exact near kernels (`near_field_kernels`) already scatters what the medium
    # does, 300 × 100 × 100 m voxels of 37.5 × 12.5 × 12.5 m and all (with the ball kernels: 1.15–1.40×, a
    # gain of 1.076 at the central voxels): the scale is a few per cent.
    unscaled = np.asarray(gather(isotropic)[:, 0, :])
    assert np.max(unscaled) < 1.0
    np.testing.assert_allclose(unscaled, 1.0 - escape, rtol=0.05)
    # The light one voxel emits, gathered by all (a column sum): a corner, a face and a central voxel.
    for j in (0, 3 * 64 + 3 * 8, 3 * 64 + 3 * 8 + 3):
        gathered = conserving(jnp.zeros_like(isotropic).at[j, 0, :].set(1.0))[:, 0, :]
        np.testing.assert_allclose(np.asarray(jnp.sum(gathered, axis=0)), 1.0 - escape[j], rtol=1e-4)

    @jax.jit
    def energies():
        s = ms._light_order_one(voxels, (medium,), scene.lights[0], p_k, medium, forward * beta)
        energy = [jnp.sum(sigma_s * s[:, 0, :], axis=0)]
        for _ in range(20):
            s = conserving(s)
            energy.append(jnp.sum(sigma_s * s[:, 0, :], axis=0))
        return jnp.stack(energy)

    energy = np.asarray(energies())
    ratio = energy[-1] / energy[-2]
    bound = np.max(np.asarray(rescattered), axis=0)
    assert np.all(ratio < bound) and ratio[2] < 0.8, (ratio, bound)


def test_escape_probability_converges():
    """The voxels' escape probabilities (2³ points × 96 mirrored directions) within 2.5% of 4³ × 512 (the
    same construction, finer); and the octant mirrored into the box equals every voxel's own evaluation."""
    scene, _ = _load(haze_doc())
    medium = scene.media[0].prepare()
    ((beta, absorption, _),) = medium.components()
    voxels = ms._Voxels(medium, 8)
    coarse = np.asarray(ms.escape_probability(voxels, medium, beta + absorption))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ms, "ESCAPE_NODES", 4)
        patch.setattr(ms, "ESCAPE_POLAR_NODES", 8)
        patch.setattr(ms, "ESCAPE_AZIMUTHS", 8)
        fine = np.asarray(ms.escape_probability(voxels, medium, beta + absorption))
    np.testing.assert_allclose(coarse, fine, rtol=0.025)
    for grid in (7, 8):  # an odd grid's middle layer maps to itself
        voxels = ms._Voxels(medium, grid)
        octant = np.asarray(ms.escape_probability(voxels, medium, beta + absorption))
        voxels.heterogeneous = True  # every voxel evaluated (its densities all equal: the same columns)
        every = np.asarray(ms.escape_probability(voxels, medium, beta + absorption))
        np.testing.assert_allclose(octant, every, rtol=2e-6)


def test_warns_outside_the_validated_range():
    """Loading warns once per medium beyond voxels of τ 1 or g 0.78, naming τ, albedo and g and the grid; the
    validated test box does not, nor the haze on the box's default 16³ grid (its voxels of τ 0.56)."""
    coarse = haze_doc()
    coarse["render"]["multiple"] = {"grid": 8}
    _, messages = _load(coarse)
    assert len(messages) == 1 and "box τ 3–9" in messages[0] and "albedo 1" in messages[0], messages
    assert "g 0.00" in messages[0] and "8³ grid" in messages[0]
    assert _load(haze_doc())[1] == []
    forward = haze_doc(beta=(0.01, 0.01, 0.01))
    forward["media"][0]["phase"] = {"kind": "hg", "g": 0.95}
    _, messages = _load(forward)
    assert len(messages) == 1 and "g 0.95" in messages[0], messages
    forward["media"][0]["phase"] = {"kind": "hg", "g": 0.8}
    _, messages = _load(forward)
    assert len(messages) == 1 and "g 0.80" in messages[0], messages
    validated = haze_doc(beta=(0.01, 0.01, 0.01))
    validated["media"][0]["phase"] = {"kind": "hg", "g": 0.77}
    assert _load(validated)[1] == []
    single = haze_doc()
    single["render"]["scattering"] = "single"
    assert _load(single)[1] == []


def test_isotropic_tail_by_ffts_equals_the_dense_operator():
    """A homogeneous box applies the isotropic tail's operator by FFTs (any grid); it equals the dense
    (N × N) pair sum a grid fog uses (with its own kernels on the diagonal), with all voxels and with a
    stencil, in float64."""
    medium = scatter_jax.load_scene(haze_doc(), dtype=jnp.float64).media[0].prepare()
    ((beta, absorption, phase),) = medium.components()
    _, chi_k, forward = ms.delta_m_phase(phase, beta.dtype)
    extinction = (1.0 - chi_k[1]) * (1.0 - forward) * beta + absorption
    x = jnp.asarray(np.random.default_rng(4).random((3, 6 ** 3)))
    voxels = ms._Voxels(medium, 6)
    for neighbours in (0, 40):
        stencil = ms._stencil(6, neighbours)
        c = 2  # the dense operator's near kernels take one extinction: one channel, the blue (the thickest)

        @jax.jit
        def both(x):
            sigma_t = voxels.density[:, None] * extinction[None, c:c + 1]
            near = ms.near_field_kernels(voxels.spacing, sigma_t[0, :1])[..., 0]
            own = ms._own_kernel(voxels, sigma_t, sigma_t[0, 0], near[0])[:, 0, 0, :].T / (4.0 * np.pi)
            dense = ms._dense_symmetric(voxels, extinction[c:c + 1], stencil, sigma_t[0, 0], near)(x) + own * x
            return dense, ms._convolved_symmetric(voxels, extinction[c:c + 1], stencil)(x)

        dense, convolved = (np.asarray(y) for y in both(x[c:c + 1]))
        assert dense.dtype == np.float64
        np.testing.assert_allclose(convolved, dense, rtol=1e-12, atol=1e-14 * np.max(np.abs(dense)))


def test_default_grid_is_chosen_by_the_medium_and_named():
    """`grid: 0` (the default): 16³ for a homogeneous box, 8³ for a grid fog; the metadata names each."""
    scene, _ = _load(haze_doc())
    assert scatter_jax.render_metadata(scene)["grid"] == [16]
    fog = haze_doc()
    fog["media"][0].update(kind="grid_fog", density=np.ones((3, 3, 3)).tolist())
    scene, _ = _load(fog)
    assert scatter_jax.render_metadata(scene)["grid"] == [8]
    fog["render"]["multiple"] = {"grid": 5}
    scene, _ = _load(fog)
    assert scatter_jax.render_metadata(scene)["grid"] == [5]
