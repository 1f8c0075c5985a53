"""Recovery of β and g through multiple scattering from images another renderer made (issue 16, item 3).

One fog and one sky case of `benchmarks/recovery.py`, from their cached targets in
`tests/data/recovery_targets.npz` (the multiple-scattering validation campaign's references, float32, 32×24,
with the scene documents they were rendered from; `python benchmarks/recovery.py --build-cache`):

- `fog_hg`: campaign scene box14 — a 100 × 100 × 53 m box fog, HG g 0.71, τ 0.43, albedo 0.77, camera
  outside — rendered by Mitsuba 3 `volpath` (all orders, 131072 paths per pixel, noise 0.4%);
- `sky_sun30_ground03`: campaign scene fixed_sky_ground03 — a plane-parallel earth atmosphere (Rayleigh and
  Mie, haze ρ 10.4: Mie τ 0.05, HG g 0.7, no ozone), the sun at 30°, a ground of albedo 0.3, a 40° view 10°
  above the horizon — rendered by DISORT (80 layers, 32 streams, its lit ground; 0.1% from 48 streams).
  β here is the Mie β per unit density (`media[0].mie.beta`, ρ fixed).

Each is fitted exactly as the study fits it (`"scattering": "multiple"`, the document's render settings: 128
samples, supersample 2, the default `segmented` method; float32 with 64-bit types off; β and g free from 0.3×β
and g = 0.1, the orders chosen for β ∈ [0.03, 3]×β), so the render is deterministic and each assertion's
bound sits just above what the study measured on the same image (docs/recovery.md).

Time: 926 s for the pair (`pytest -m "not slow or ci" tests/test_recovery.py` under `nice -n 10`, one
process; fog_hg 562 s, sky_sun30_ground03 348 s) on this project's 2-core AMD EPYC shared with other work
(load average 14–17 while measured, another fit of ours among it): nearly all of it XLA compiling each fit's
render, its JVP and the solver's steps (the study measured 272 s and 171 s of compilation for these two).
That is ten times the issue's 90 s for the pair; no cheaper configuration was found in this session (fog_hg
at 16×12 with supersample 1 and 32 samples compiled for 207 s; at 16×12 with grid 4 and no tail, 237 s).
On 2026-12-23 with nothing else running (the suite's XLA flags, one process): 204 s (fog_hg 53 s,
sky_sun30_ground03 150 s). So the pair is marked `slow` only (`make test-all` runs it), not `ci`. See docs/recovery.md.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import fitting
import scatter_jax

CACHE = Path(__file__).resolve().parent / "data" / "recovery_targets.npz"
START_FACTOR, START_G, RANGE_FACTOR, MAX_STEPS = 0.3, 0.1, 10.0, 50  # as benchmarks/recovery.py

# case: (β bound (relative), g bound (absolute), what the study measured)
CASES = {
    # Mitsuba box fog: measured β +0.6%, g −0.005 (21 LM steps, 2026-12-24): inside the bounds,
    # asserted at them.
    "fog_hg": (0.03, 0.02),
    # DISORT sky, the sun at 30° over a ground of albedo 0.3: measured β −2.8%, g +0.013 (7 steps, 2026-12-24)
    # since the altitude table keeps the sky's second moment (+4.6%, −0.006 before; +16.3%, −0.042 before the
    # ground terms): inside the bounds, asserted at them.
    "sky_sun30_ground03": (0.03, 0.02),
}


def _fit(case):
    with np.load(CACHE) as data:
        document = json.loads(str(data[f"{case}/document"]))
        target = np.asarray(data[f"{case}/target"], np.float32)
    assert document["render"]["scattering"] == "multiple"
    with jax.enable_x64(False):  # float32 fits run with 64-bit types off (as scatter-fit; see fitting.fit)
        scene = scatter_jax.load_scene(document)
        beta_p, g_p = fitting.params.resolve(scene, ("beta", "g"))
        beta_true = fitting.params.scalar_value(beta_p, scene)
        g_true = fitting.params.scalar_value(g_p, scene)
        start = START_FACTOR * beta_true
        result = fitting.fit(scene, target, ("beta", "g"), init={"beta": start, "g": START_G},
                             ranges={"beta": (start / RANGE_FACTOR, start * RANGE_FACTOR)}, max_steps=MAX_STEPS)
    return result, beta_true, g_true


@pytest.mark.slow  # not `ci`: 926 s for the pair would take the suite past its 10 minutes
@pytest.mark.parametrize("case", list(CASES))
def test_multiple_fit_recovers_beta_and_g_from_another_renderer(case):
    began = time.perf_counter()
    result, beta_true, g_true = _fit(case)
    beta, g = float(np.mean(result.params["beta"])), float(result.params["g"])
    print(f"\n{case}: β {beta:.6g} (true {beta_true:.6g}, {beta / beta_true - 1:+.2%}), g {g:.4f} "
          f"(true {g_true:.4f}, {g - g_true:+.4f}), {result.steps} steps, {time.perf_counter() - began:.0f} s")
    assert result.scattering == "multiple" and result.method == "segmented"
    assert result.converged, result.message
    beta_bound, g_bound = CASES[case]
    assert abs(beta / beta_true - 1) <= beta_bound, (beta, beta_true)
    assert abs(g - g_true) <= g_bound, (g, g_true)
