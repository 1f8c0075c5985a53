"""Fitting β and g to box-fog images made by an independent path tracer (Mitsuba 3 `volpath`, max_depth=2).

The acceptance check of the fitter: the box_fog.json scene (β = 0.015, absorption 0.002) at 64×48, camera
outside the box and inside it (at the origin, looking at (1, 2, 0.3)), HG g = 0.55 and Cornette–Shanks g = 0.7
(a Mitsuba `tabphase`, see `mitsuba_scenes.py`). Mitsuba renders the target (single scattering: depth 2 in its
counting); scatter_jax fits β and g to it with the scene's render settings (`scattering: single`, 128 samples,
supersample 4, float32), starting from β = 0.3 × its true value and g = 0.1. It passes when

- β is within 3% (relative) and g within 0.03 (absolute) of the values Mitsuba rendered,
- the fitter's 1σ are finite and positive,
- the fitted image's relative RMSE to the target is within 2.5% plus 1.5× Mitsuba's own noise (the noise of
  the target about its expectation, from the spread of two half renders; that of `test_mitsuba_box_fog.py`), and
- the fit reports convergence within `MAX_STEPS` LM steps (13–21 when it converges; the cap only bounds the
  time of a fit that does not: in float32 the LM can end in a 1-ulp limit cycle of g that its termination test,
  atol = 1e-10 per residual, never accepts, and then it runs to the cap with the right answer).

Mitsuba's samples per pixel (`SPP`) give ~1.7% (outside) and ~2.5% (inside) relative noise per pixel, ~3.5% for
the CI case; noise of a few % moves the fitted β by ~0.1–0.5% and g by < 0.001 (the fitter's 1σ), far inside the
tolerances. Measured on 2 CPU cores shared with other jobs: Mitsuba 2–25 s a target, the fit 13–21 LM steps
(~2–8 s each), 30 s to 3.5 min.

The fit runs with 64-bit JAX types off (`jax.enable_x64(False)`), as in a default session and in `scatter-fit`:
tests/conftest.py turns them on for the whole test run, and there a float32 fit with the LM solver fails
(lineax: "Vector and operator structures do not match": the damping rows of LM's operator come out float64).

`test_cli_recovers_beta_and_g` runs `python -m fitting.cli` once on a Mitsuba target written as EXR. Every test
is `slow`; the outside-HG case through the Python API is also `ci`. Nothing is cached on disk; targets are
cached in memory for the module.
"""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from .mitsuba_scenes import require_mitsuba  # noqa: E402

mi = require_mitsuba()  # skips the module where mitsuba or its scalar_rgb variant is missing

import fitting  # noqa: E402
import scatter_jax  # noqa: E402
from scatter_jax import io  # noqa: E402

from .mitsuba_scenes import box_fog_doc, render_mitsuba  # noqa: E402

pytestmark = [pytest.mark.reference]

REPO = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 64, 48
TRUE_BETA = 0.015
START = {"beta": 0.3 * TRUE_BETA, "g": 0.1}
BETA_TOLERANCE = 0.03  # relative
G_TOLERANCE = 0.03  # absolute
RMSE_TOLERANCE = 0.025
NOISE_CEILING = 0.05  # a target noisier than this is not the one the tolerances were measured on
MAX_STEPS = 50
RENDER = {"samples": 128, "scattering": "single", "supersample": 4, "jitter": "none", "seed": 0}
# Mitsuba samples per pixel: ~4 s and ~3.5% noise for the first case, ~1.7–2.5% for the others (slow only;
# the CI case below reads a cached target).
CI_SPP = 1024
SPP = 4096

HG = ("hg", 0.55)
CORNETTE_SHANKS = ("cornette_shanks", 0.7)

CASES = [
    pytest.param("outside", HG, CI_SPP, marks=pytest.mark.slow, id="outside-hg"),  # its CI twin: cached, below
    pytest.param("outside", CORNETTE_SHANKS, SPP, marks=pytest.mark.slow, id="outside-cs"),
    pytest.param("inside", HG, SPP, marks=pytest.mark.slow, id="inside-hg"),
    pytest.param("inside", CORNETTE_SHANKS, SPP, marks=pytest.mark.slow, id="inside-cs"),
]


def scene_doc(camera, phase):
    kind, g = phase
    doc = box_fog_doc(camera, phase={"kind": kind, "g": g}, beta=TRUE_BETA, width=WIDTH, height=HEIGHT)
    doc["render"] = dict(RENDER)
    return doc


@functools.lru_cache(maxsize=None)
def mitsuba_target(camera, phase, spp):
    """(image (H, W, 3), relative noise, seconds) of Mitsuba's render of the case."""
    start = time.perf_counter()
    image, noise = render_mitsuba(scene_doc(camera, phase), spp)
    return image, noise, time.perf_counter() - start


def fit_api(doc, target):
    # 64-bit types off, as in a default session (see the module docstring); the scene is float32.
    with jax.enable_x64(False):
        scene = scatter_jax.load_scene(doc)
        return fitting.fit(scene, target, ("beta", "g"), init=dict(START), max_steps=MAX_STEPS)


def check_recovered(params, std, g_true):
    beta, g = params["beta"], params["g"]
    assert abs(beta / TRUE_BETA - 1) <= BETA_TOLERANCE, f"β = {beta:.6g}, true {TRUE_BETA}"
    assert abs(g - g_true) <= G_TOLERANCE, f"g = {g:.5f}, true {g_true}"
    for name in ("beta", "g"):
        assert std[name] is not None and np.isfinite(std[name]) and std[name] > 0, (name, std)


@pytest.mark.parametrize("camera, phase, spp", CASES)
def test_fit_recovers_beta_and_g(camera, phase, spp, record_property):
    target, noise, mitsuba_s = mitsuba_target(camera, phase, spp)
    assert target.max() > 0.0
    assert noise < NOISE_CEILING, f"Mitsuba's noise {noise:.4f}: raise its spp"

    start = time.perf_counter()
    result = fit_api(scene_doc(camera, phase), target)
    fit_s = time.perf_counter() - start

    g_true = phase[1]
    beta, g = result.params["beta"], result.params["g"]
    summary = dict(mitsuba_spp=spp, mitsuba_noise=noise, mitsuba_s=mitsuba_s, beta=beta,
                   beta_relative_error=beta / TRUE_BETA - 1, g=g, g_error=g - g_true,
                   beta_std=result.std["beta"], g_std=result.std["g"], steps=result.steps,
                   relative_rmse=result.relative_rmse[0], condition_number=result.condition_number,
                   fit_s=fit_s)
    for key, value in summary.items():
        record_property(key, value)
    print(f"\n{camera} {phase[0]} g={g_true}: Mitsuba {spp} spp, noise {noise:.4f} ({mitsuba_s:.1f} s); "
          f"β {beta:.6g} ({beta / TRUE_BETA - 1:+.3%}, 1σ {result.std['beta'] / TRUE_BETA:.3%}), "
          f"g {g:.5f} ({g - g_true:+.5f}, 1σ {result.std['g']:.5f}); {result.steps} steps, "
          f"relative RMSE {result.relative_rmse[0]:.4f}, condition {result.condition_number:.3g}, "
          f"fit {fit_s:.1f} s")

    check_recovered(result.params, result.std, g_true)
    assert result.relative_rmse[0] <= RMSE_TOLERANCE + 1.5 * noise, (
        f"relative RMSE {result.relative_rmse[0]:.4f} > {RMSE_TOLERANCE} + 1.5 × noise {noise:.4f}")
    assert result.converged, f"{result.message} (β and g recovered: {result.params})"


@pytest.mark.slow
def test_cli_recovers_beta_and_g(tmp_path, record_property):
    """`scatter-fit` (as `python -m fitting.cli`) on the outside-HG target written as EXR."""
    camera, phase, spp = "outside", HG, CI_SPP
    target, noise, _ = mitsuba_target(camera, phase, spp)
    scene_path, target_path, out_path = tmp_path / "scene.json", tmp_path / "target.exr", tmp_path / "fit.json"
    scene_path.write_text(json.dumps(scene_doc(camera, phase)))
    io.write_exr(target_path, np.asarray(target, np.float32), None, None)

    start = time.perf_counter()
    process = subprocess.run(
        [sys.executable, "-m", "fitting.cli", "--scene", str(scene_path), "--target", str(target_path),
         "--fit", "beta,g", "--init", f"beta={START['beta']!r},g={START['g']!r}", "--out", str(out_path),
         "--max-steps", str(MAX_STEPS), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=1200)
    cli_s = time.perf_counter() - start
    assert process.returncode == 0, process.stderr[-3000:]
    result = json.loads(out_path.read_text())
    record_property("cli_s", cli_s)
    record_property("result", {k: result[k] for k in ("params", "std", "steps", "converged", "relative_rmse")})
    print(f"\nscatter-fit: {result['params']} 1σ {result['std']}, {result['steps']} steps, "
          f"relative RMSE {result['relative_rmse']}, {cli_s:.1f} s; stdout: {process.stdout.strip()}")

    assert result["names"] == ["beta", "g"]
    assert result["scenes"] == [str(scene_path)] and result["targets"] == [str(target_path)]
    check_recovered(result["params"], result["std"], phase[1])
    assert result["relative_rmse"][0] <= RMSE_TOLERANCE + 1.5 * noise
    assert result["converged"] is True, f"{result['message']} (β and g recovered: {result['params']})"


# The CI case: the fit from a cached Mitsuba target (single scattering, 16384 spp, 16×12; written by
# benchmarks/make_mitsuba_ci_references.py), so that CI runs the fit against another renderer's image without
# rendering it live. The same start, tolerances and checks as the cases above.
CI_REFERENCES = REPO / "tests" / "data" / "mitsuba_ci_references.npz"


@pytest.mark.slow
@pytest.mark.ci
def test_fit_recovers_beta_and_g_from_cached_mitsuba():
    with np.load(CI_REFERENCES) as cached:
        target, noise = np.asarray(cached["single_outside_hg"], np.float32), float(cached["single_outside_hg_noise"])
    doc = scene_doc("outside", HG)
    doc["camera"]["width"], doc["camera"]["height"] = target.shape[1], target.shape[0]
    result = fit_api(doc, target)
    print(f"\ncached Mitsuba target 16×12: β {result.params['beta']:.6g}, g {result.params['g']:.5f}, "
          f"{result.steps} steps, relative RMSE {result.relative_rmse[0]:.4f}")
    check_recovered(result.params, result.std, HG[1])
    assert result.relative_rmse[0] <= RMSE_TOLERANCE + 1.5 * noise
    assert result.converged, result.message
