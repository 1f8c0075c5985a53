"""scatter_jax's multiple scattering (`render.scattering: "multiple"`, the default method and options, 128
samples, supersample 2) against Mitsuba 3 (`volpath`, max_depth=-1, scalar_rgb) in box fog lit by a
directional light, camera outside and inside the box: the issue's 5% relative RMSE, with Mitsuba's own noise
(estimated from the spread of its renders) taken out in quadrature.

16×12 pixels (the box of mitsuba_scenes.box_fog_doc). The CI case (marked `ci`): HG g = 0.5, τ = 3 over the
box, albedo 1, camera outside — about 20 s on 2 busy cores.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from .mitsuba_scenes import require_mitsuba  # noqa: E402

mi = require_mitsuba()  # skips the module where mitsuba or its scalar_rgb variant is missing

import scatter_jax  # noqa: E402

from .mitsuba_scenes import box_fog_doc, relative_rmse, render_mitsuba  # noqa: E402

pytestmark = [pytest.mark.reference]

SPP = 16384
SPP_CORNETTE_SHANKS = 32768  # its sharper lobe doubles Mitsuba's noise at the same spp
SPP_FORWARD = 131072  # HG g = 0.8: Mitsuba's noise is 4× that of g = 0.5 at the same spp
SEEDS = (0, 1, 2, 3)
ACCURACY = 0.05
NOISE_CEILING = 0.02

CASES = [
    pytest.param("outside", {"kind": "hg", "g": 0.5}, 0.03, 0.0, marks=[pytest.mark.slow, pytest.mark.ci],
                 id="outside-hg0.5-tau3-albedo1"),
    pytest.param("inside", {"kind": "hg", "g": 0.5}, 0.03, 0.0, marks=pytest.mark.slow,
                 id="inside-hg0.5-tau3-albedo1"),
    pytest.param("outside", {"kind": "cornette_shanks", "g": 0.6}, 0.018, 0.002, marks=pytest.mark.slow,
                 id="outside-cs0.6-tau2-albedo0.9"),
    pytest.param("inside", {"kind": "rayleigh"}, 0.019, 0.001, marks=pytest.mark.slow,
                 id="inside-rayleigh-tau2-albedo0.95"),
    pytest.param("outside", {"kind": "hg", "g": 0.8}, 0.04, 0.0, marks=pytest.mark.slow,
                 id="outside-hg0.8-tau4-albedo1"),
    pytest.param("inside", {"kind": "hg", "g": 0.8}, 0.04, 0.0, marks=pytest.mark.slow,
                 id="inside-hg0.8-tau4-albedo1"),
]


@pytest.mark.parametrize("camera, phase, beta, absorption", CASES)
def test_multiple_scattering_methods_match_mitsuba(camera, phase, beta, absorption, record_property):
    doc = box_fog_doc(camera, phase=phase, beta=beta, absorption=absorption, width=16, height=12)
    doc["lights"][0]["irradiance"] = [1.0, 1.0, 1.0]
    doc["render"].update(scattering="multiple", samples=128, supersample=2)
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    ours = np.asarray(scatter_jax.render(scene), float)
    single = np.asarray(scatter_jax.render(scene, scattering="single"), float)
    spp = SPP_CORNETTE_SHANKS if phase["kind"] == "cornette_shanks" else SPP
    if phase.get("g", 0.0) >= 0.8:
        spp = SPP_FORWARD
    reference, noise = render_mitsuba(doc, spp, seeds=SEEDS, max_depth=-1)
    rmse = relative_rmse(ours, reference)
    error = math.sqrt(max(rmse * rmse - noise * noise, 0.0))
    single_rmse = relative_rmse(single, reference)
    for name, value in dict(relative_rmse=rmse, mitsuba_noise=noise, without_noise=error,
                            single_rmse=single_rmse, orders=scene.options.multiple.resolved[0]).items():
        record_property(name, value)
    print(f"\n{camera} {phase} β={beta}: relative RMSE {rmse:.4f} (Mitsuba noise {noise:.4f}, without it "
          f"{error:.4f}), single scattering {single_rmse:.4f}, orders {scene.options.multiple.resolved}")
    assert noise < NOISE_CEILING, "raise SPP"
    assert single_rmse > 3 * ACCURACY  # multiple scattering matters here
    assert error <= ACCURACY
