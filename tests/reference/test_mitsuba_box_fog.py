"""scatter_jax's single scattering in box fog against Mitsuba 3 (`volpath`, max_depth=2, scalar_rgb).

Each case renders the same scene with both: scatter_jax in float32 (samples=256, supersample=4) and Mitsuba as
the mean of two renders of half the samples per pixel each, whose spread gives Mitsuba's own noise (the relative
RMSE of its image about its expectation; ~1% per pixel at the sample counts below). The renderer passes when

- the relative RMSE over all pixels and channels is within 2.5% plus 1.5× that noise, and
- each channel's image mean is within 1% (Mitsuba's noise on a mean is ~0.02%).

Mitsuba's depth counting: depth 1 is emitters seen directly (none here: the image is black), depth 2 is one
scattering event then the light, i.e. single scattering; `test_max_depth_two_is_single_scattering` checks it.
`test_tabphase_orientation` checks the `tabphase` table's direction, used for Cornette–Shanks.

Run times on 2 CPU cores: ~5–15 s a case (Mitsuba), ~2 min for the module; the two HG grey cases are
marked `ci`. Nothing is cached on disk.
"""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np
import pytest

from .mitsuba_scenes import require_mitsuba  # noqa: E402

mi = require_mitsuba()  # skips the module where mitsuba or its scalar_rgb variant is missing

import scatter_jax  # noqa: E402

from .mitsuba_scenes import box_fog_doc, mean_difference, relative_rmse, render_mitsuba  # noqa: E402

pytestmark = [pytest.mark.reference]

RMSE_TOLERANCE = 0.025
MEAN_TOLERANCE = 0.01
NOISE_CEILING = 0.0125  # Mitsuba's own noise must stay well under the RMSE tolerance
# Samples per pixel giving ~1% relative noise at 32×24: the camera inside the box needs about twice as many.
SPP = {"outside": 12288, "inside": 24576}

HG = {"kind": "hg", "g": 0.55}
CORNETTE_SHANKS = {"kind": "cornette_shanks", "g": 0.7}
RAYLEIGH = {"kind": "rayleigh"}
GREY = 0.015
COLOURED = [0.02, 0.015, 0.01]

_ci = (pytest.mark.slow, pytest.mark.ci)
CASES = [
    pytest.param("outside", HG, GREY, marks=_ci, id="outside-hg-grey"),
    pytest.param("inside", HG, GREY, marks=_ci, id="inside-hg-grey"),
    pytest.param("outside", CORNETTE_SHANKS, GREY, marks=pytest.mark.slow, id="outside-cs-grey"),
    pytest.param("inside", CORNETTE_SHANKS, GREY, marks=pytest.mark.slow, id="inside-cs-grey"),
    pytest.param("outside", RAYLEIGH, GREY, marks=pytest.mark.slow, id="outside-rayleigh-grey"),
    pytest.param("inside", RAYLEIGH, GREY, marks=pytest.mark.slow, id="inside-rayleigh-grey"),
    pytest.param("outside", HG, COLOURED, marks=pytest.mark.slow, id="outside-hg-coloured"),
    pytest.param("inside", HG, COLOURED, marks=pytest.mark.slow, id="inside-hg-coloured"),
]


def render_scatter_jax(doc):
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    return np.asarray(scatter_jax.render(scene, samples=256, supersample=4), float)


@pytest.mark.parametrize("camera, phase, beta", CASES)
def test_matches_mitsuba(camera, phase, beta, record_property):
    doc = box_fog_doc(camera, phase=phase, beta=beta)
    start = time.perf_counter()
    ours = render_scatter_jax(doc)
    ours_s = time.perf_counter() - start
    start = time.perf_counter()
    reference, noise = render_mitsuba(doc, SPP[camera])
    mitsuba_s = time.perf_counter() - start

    rmse = relative_rmse(ours, reference)
    means = mean_difference(ours, reference)
    for key, value in dict(relative_rmse=rmse, mean_difference=means.tolist(), mitsuba_noise=noise,
                           scatter_jax_s=ours_s, mitsuba_s=mitsuba_s).items():
        record_property(key, value)
    print(f"\n{camera} {phase} beta={beta}: relative RMSE {rmse:.4f}, mean difference "
          f"{np.array2string(means, precision=5)}, Mitsuba noise {noise:.4f} ({SPP[camera]} spp), "
          f"scatter_jax {ours_s:.1f} s, Mitsuba {mitsuba_s:.1f} s")

    assert np.all(np.isfinite(ours)) and ours.min() >= 0.0
    assert reference.max() > 0.0
    assert noise < NOISE_CEILING, f"Mitsuba's noise {noise:.4f}: raise SPP"
    assert rmse <= RMSE_TOLERANCE + 1.5 * noise, (
        f"relative RMSE {rmse:.4f} > {RMSE_TOLERANCE} + 1.5 × noise {noise:.4f}")
    assert np.all(np.abs(means) <= MEAN_TOLERANCE), f"image means differ by {means}"


@pytest.mark.slow
def test_max_depth_two_is_single_scattering():
    """In thick fog (optical depth 5 across the box) max_depth=1 is black, max_depth=2 matches scatter_jax
    and each further depth adds light (multiple scattering) that scatter_jax does not compute."""
    doc = box_fog_doc("outside", beta=0.05)
    ours = render_scatter_jax(doc)
    direct, _ = render_mitsuba(doc, 16, max_depth=1)
    single, noise = render_mitsuba(doc, 4096, max_depth=2)
    double, _ = render_mitsuba(doc, 4096, max_depth=3)
    assert direct.max() == 0.0
    assert relative_rmse(ours, single) <= RMSE_TOLERANCE + 1.5 * noise
    assert np.all(np.abs(mean_difference(ours, single)) <= MEAN_TOLERANCE)
    # Measured: +115% (depth 3), +216% (depth 4), +510% (unlimited) in the mean.
    assert np.all(mean_difference(double, single) > 0.5)
    assert relative_rmse(ours, double) > 0.3


@pytest.mark.slow
def test_tabphase_orientation():
    """Mitsuba's `tabphase` takes values on cos θ from −1 to 1 with cos θ = 1 forward (as scatter_jax's
    phases): HG tabulated that way matches Mitsuba's `hg` plugin; the reversed table does not."""
    doc = box_fog_doc("outside", phase=HG)
    plugin, noise = render_mitsuba(doc, 4096)
    table, table_noise = render_mitsuba(doc, 4096, tabulate=True)
    reversed_table, _ = render_mitsuba(doc, 4096, tabulate=True, reverse_table=True)
    combined_noise = float(np.hypot(noise, table_noise))
    assert relative_rmse(table, plugin) <= 3.0 * combined_noise + 0.005
    assert np.all(np.abs(mean_difference(table, plugin)) <= 0.005)
    assert np.all(np.abs(mean_difference(reversed_table, plugin)) > 0.5)  # measured: +353%
