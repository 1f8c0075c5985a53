"""Campaign cases of benchmarks/multiple_validation.py against their cached references (issue 15).

Each case renders a scene of the validation campaign with the default multiple-scattering method (the
document stored beside its reference in benchmarks/results/multiple_validation_refs/, 32×24 pixels, 128
samples, supersample 2, float32) and compares it with the cached reference: the project's path tracer
(all orders) or, for the plane-parallel sky over a lit ground, DISORT. The bound on each case is 1.3× the
relative RMSE the current method was measured to have there (raw, the reference's noise not taken out: the
render is deterministic, so the measured figure is what this test computes), so a change that makes a case
worse by a third fails; the reference's own noise is stated for each case.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from helpers import relative_rmse

import scatter_jax

REFS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "multiple_validation_refs"
MARGIN = 1.3

# case: measured relative RMSE of the default method against the cached reference (reference noise).
MEASURED = {
    # camera outside, the sun behind the box (9° from the view), HG g 0.8, τ 3, albedo 1: measured 0.1560
    # (reference noise 0.0090; single scattering 0.539; 0.7232 before the forward-peak lobe): the user's
    # failing case (1), still above the 6%
    "fixed_toward_sun_hg08": 0.1560,
    # a spot light inside a 20 m box, Cornette–Shanks 0.5, τ 1: measured 0.0768 (noise 0.0446; 0.1539 before
    # the forward-peak lobe)
    "fixed_spot_small_box_cs05": 0.0768,
    # a point light inside a 20 m box, HG 0.3, τ 1: measured 0.0180 (noise 0.0108)
    "fixed_point_small_box_hg03": 0.0180,
    # plane-parallel sky, HG 0.7 Mie τ 0.05, ground albedo 0.3, DISORT: measured 0.0264 (DISORT 32 vs 48
    # streams 0.0009; 0.0996 before f_ms counted the ground, 0.0694 before the sky lit the ground)
    "fixed_sky_ground03": 0.0264,
}


@pytest.mark.parametrize("case", sorted(MEASURED))
def test_campaign_case_against_cached_reference(case):
    reference = np.load(REFS / f"{case}.npz")
    document = json.loads(str(reference["document"]))
    image = np.asarray(scatter_jax.render(scatter_jax.load_scene(document, dtype=jnp.float32)), np.float64)
    assert np.all(np.isfinite(image))
    error = relative_rmse(image, np.asarray(reference["radiance"], np.float64))
    assert error <= MARGIN * MEASURED[case], (case, error, float(reference["noise"]))
