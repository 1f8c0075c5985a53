"""scatter_jax's path tracer (all orders of scattering) in box fog against Mitsuba 3 (`volpath`, max_depth=-1,
scalar_rgb).

Both are Monte Carlo estimates of the same image (box fog of data/scenes/box_fog.json at 32×24, a directional
light, black background): Mitsuba's as the mean of four renders with a quarter of the samples each (their
spread gives its noise), ours with the same number of paths per pixel over 4×4 stratified sub-pixel rays (its
noise from the paths' sample variance). Each noise is the expected relative RMSE of an image about its
expectation (~1.5% each at 16384 spp, ~2.2% for Cornette–Shanks at 32768). A case passes when

- the relative RMSE between the images is within 1.25× their combined noise plus 1%, and
- each channel's image mean is within 1% (the combined noise on a mean is ~0.1%).

Cases: HG g = 0.55 with the camera outside and inside the box, Cornette–Shanks g = 0.7 (Mitsuba's `tabphase`,
see mitsuba_scenes.py) and coloured fog (β = [0.02, 0.015, 0.01]: chromatic extinction, which our spectral
tracking and Mitsuba's per-channel sampling treat differently). 30–40 s a case on 2 busy CPU cores (about
half of it Mitsuba's), 70 s for Cornette–Shanks.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from .mitsuba_scenes import require_mitsuba  # noqa: E402

mi = require_mitsuba()  # skips the module where mitsuba or its scalar_rgb variant is missing

import scatter_jax  # noqa: E402
from scatter_jax.integrate._pathtrace import pathtrace_layers  # noqa: E402

from .mitsuba_scenes import box_fog_doc, mean_difference, relative_rmse, render_mitsuba  # noqa: E402

pytestmark = [pytest.mark.reference]

SPP = 16384
SPP_CORNETTE_SHANKS = 32768  # its sharper lobe (g = 0.7) doubles both tracers' noise at the same spp
SEEDS = (0, 1, 2, 3)
RMSE_NOISE_FACTOR = 1.25
RMSE_TOLERANCE = 0.01
MEAN_TOLERANCE = 0.01
NOISE_CEILING = 0.03  # each image's own noise, so that the RMSE test means something

HG = {"kind": "hg", "g": 0.55}
CORNETTE_SHANKS = {"kind": "cornette_shanks", "g": 0.7}
GREY = 0.015
COLOURED = [0.02, 0.015, 0.01]

CASES = [
    pytest.param("outside", HG, GREY, marks=pytest.mark.slow, id="outside-hg-grey"),
    pytest.param("inside", HG, GREY, marks=pytest.mark.slow, id="inside-hg-grey"),
    pytest.param("outside", CORNETTE_SHANKS, GREY, marks=pytest.mark.slow, id="outside-cs-grey"),
    pytest.param("outside", HG, COLOURED, marks=pytest.mark.slow, id="outside-hg-coloured"),
]


@pytest.mark.parametrize("camera, phase, beta", CASES)
def test_multiple_scattering_matches_mitsuba(camera, phase, beta, record_property):
    doc = box_fog_doc(camera, phase=phase, beta=beta)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    start = time.perf_counter()
    spp = SPP_CORNETTE_SHANKS if phase["kind"] == "cornette_shanks" else SPP
    layers = pathtrace_layers(scene, spp, seed=0, supersample=4)
    ours = np.asarray(layers["radiance"], float)
    ours_s = time.perf_counter() - start
    ours_noise = float(np.sqrt(np.asarray(layers["variance"], float).mean()) / np.sqrt(np.mean(ours ** 2)))
    start = time.perf_counter()
    reference, noise = render_mitsuba(doc, spp, seeds=SEEDS, max_depth=-1)
    mitsuba_s = time.perf_counter() - start
    single = np.asarray(scatter_jax.render(scene, samples=256, supersample=4), float)

    combined = float(np.hypot(ours_noise, noise))
    rmse = relative_rmse(ours, reference)
    means = mean_difference(ours, reference)
    ratio = float(reference.mean() / single.mean())
    for key, value in dict(relative_rmse=rmse, mean_difference=means.tolist(), mitsuba_noise=noise,
                           scatter_jax_noise=ours_noise, multiple_over_single=ratio, scatter_jax_s=ours_s,
                           mitsuba_s=mitsuba_s).items():
        record_property(key, value)
    print(f"\n{camera} {phase} beta={beta}: relative RMSE {rmse:.4f} (noise: ours {ours_noise:.4f}, Mitsuba "
          f"{noise:.4f}, combined {combined:.4f}), mean difference {np.array2string(means, precision=5)}, "
          f"multiple/single {ratio:.3f}, {spp} spp: path tracer {ours_s:.1f} s, Mitsuba {mitsuba_s:.1f} s")

    assert np.all(np.isfinite(ours)) and ours.min() >= 0.0
    assert int(np.asarray(layers["truncated"]).sum()) == 0
    assert noise < NOISE_CEILING and ours_noise < NOISE_CEILING, "raise SPP"
    assert rmse <= RMSE_NOISE_FACTOR * combined + RMSE_TOLERANCE, (
        f"relative RMSE {rmse:.4f} > {RMSE_NOISE_FACTOR} × noise {combined:.4f} + {RMSE_TOLERANCE}")
    assert np.all(np.abs(means) <= MEAN_TOLERANCE), f"image means differ by {means}"
    assert ratio > 1.5  # multiple scattering matters here: the test is not one of single scattering


# The CI case: the path tracer against a cached Mitsuba `volpath` render of the HG box seen from outside at
# 16×12, all orders, 65536 spp (benchmarks/make_mitsuba_ci_references.py writes it; 68 s to render live).
# The path tracer's own noise at 8192 spp is ~2%; the same tolerances as the slow cases.
CI_REFERENCES = Path(__file__).resolve().parents[1] / "data" / "mitsuba_ci_references.npz"


@pytest.mark.slow
@pytest.mark.ci
def test_path_tracer_matches_cached_mitsuba():
    with np.load(CI_REFERENCES) as cached:
        reference, noise = np.asarray(cached["volpath_outside_hg"], float), float(cached["volpath_outside_hg_noise"])
    doc = box_fog_doc("outside", phase=HG, beta=GREY, width=reference.shape[1], height=reference.shape[0])
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    layers = pathtrace_layers(scene, 8192, seed=0, supersample=4)
    ours = np.asarray(layers["radiance"], float)
    ours_noise = float(np.sqrt(np.asarray(layers["variance"], float).mean()) / np.sqrt(np.mean(ours ** 2)))
    combined = float(np.hypot(ours_noise, noise))
    rmse = relative_rmse(ours, reference)
    means = mean_difference(ours, reference)
    print(f"\ncached Mitsuba, HG outside 16×12: relative RMSE {rmse:.4f} (noise {combined:.4f}), "
          f"mean difference {np.array2string(means, precision=5)}")
    assert noise < NOISE_CEILING and ours_noise < NOISE_CEILING
    assert rmse <= RMSE_NOISE_FACTOR * combined + RMSE_TOLERANCE, (rmse, combined)
    assert np.all(np.abs(means) <= MEAN_TOLERANCE), f"image means differ by {means}"
