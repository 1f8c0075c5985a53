"""Point and spot lights in box fog, single scattering, against Mitsuba 3 (`volpath`, max_depth=2, scalar_rgb).

The issue's check: scatter_jax in float32 at samples=256, supersample=4 against an independent path tracer,
relative RMSE ≤ 3% (point) and ≤ 5% (spot) over all pixels but the 3×3 around the brightest reference pixel
(where the light itself is, when it is in view: a 1/distance singularity that neither renderer resolves
per pixel), and image means within 3% over the same pixels.

Mitsuba's lights (`emitter_dict` in mitsuba_scenes): `point` with the same intensity (W/sr); `spot` with
`cutoff_angle == beam_width` (no smooth falloff: the hard-edged cone of scatter_jax) and the same intensity
(Mitsuba's is the W/sr at the centre, constant inside `beam_width`). Neither has a range, so scatter_jax's
`range` is set beyond the box (`emitter_dict` raises otherwise).

Mitsuba's image is the mean of `SEEDS` renders; their spread gives its own noise over the compared pixels
(the relative RMSE of the mean about its expectation), which must stay under `NOISE_CEILING` × the
tolerance: the measured RMSE includes it, so the check is no looser for it.

Measured (32×24, 2-core machine; RMSE without the 3×3 / Mitsuba's noise / mean difference):

| case | RMSE | noise | means |
|---|---|---|---|
| point outside HG | 0.77% | 0.82% | +0.06% |
| point inside HG | 0.73% | 0.82% | −0.07% |
| point outside CS | 0.59% | 0.76% | −0.04% |
| point inside CS | 0.82% | 0.80% | −0.10% |
| spot outside HG | 2.00% | 1.73% | −0.52% |
| spot inside HG | 1.60% | 1.49% | −0.04% |
| spot outside CS | 1.96% | 1.85% | −0.27% |
| spot inside CS | 1.61% | 1.54% | −0.06% |

The RMSE is Mitsuba's noise within its own uncertainty: no bias shows at this level. Mitsuba takes 10–40 s
a case on the idle machine (55–190 s when it is shared with other jobs), scatter_jax 1–5 s after a
compilation of a few seconds. `point-outside-hg` and `spot-inside-hg` (the cheapest spot case) run in CI
(`ci`); the rest are `slow`.
"""

from __future__ import annotations

import time

import jax.numpy as jnp
import numpy as np
import pytest

from .mitsuba_scenes import require_mitsuba  # noqa: E402

mi = require_mitsuba()  # skips the module where mitsuba or its scalar_rgb variant is missing

import scatter_jax  # noqa: E402

from .mitsuba_scenes import box_fog_doc, mean_difference, mitsuba_renders, relative_rmse  # noqa: E402

pytestmark = [pytest.mark.reference]

RMSE_TOLERANCE = {"point": 0.03, "spot": 0.05}
MEAN_TOLERANCE = 0.03
NOISE_CEILING = 0.5  # Mitsuba's own noise, as a fraction of the RMSE tolerance
SEEDS = 8
# Samples per pixel (32×24): a camera inside the fog sees more of it, and more noise per sample.
SPP = {("point", "outside"): 32768, ("point", "inside"): 65536,
       ("spot", "outside"): 49152, ("spot", "inside"): 32768}

HG = {"kind": "hg", "g": 0.55}
CORNETTE_SHANKS = {"kind": "cornette_shanks", "g": 0.7}


def light(kind, camera):
    """The light of a case: in view of the camera (outside: near the box centre; inside: ~20 m ahead of the
    camera at the origin looking at (1, 2, 0.3)). Ranges reach beyond the box [−50, 50]³."""
    if kind == "point":
        position = [5.0, 0.0, 3.0] if camera == "outside" else [10.0, 18.0, 4.0]
        return {"kind": "point", "position": position, "intensity": [100.0, 90.0, 80.0], "range": 200.0}
    # A cone from near the top of the box, tilted: the camera inside is inside the cone, the apex is in view
    # from outside.
    return {"kind": "spot", "position": [0.0, 0.0, 40.0], "direction": [0.1, 0.0, -1.0], "half_angle_deg": 20.0,
            "range": 300.0, "intensity": [500.0, 400.0, 300.0]}


_ci = (pytest.mark.slow, pytest.mark.ci)
CASES = [
    pytest.param("point", "outside", HG, marks=_ci, id="point-outside-hg"),
    pytest.param("point", "inside", HG, marks=pytest.mark.slow, id="point-inside-hg"),
    pytest.param("point", "outside", CORNETTE_SHANKS, marks=pytest.mark.slow, id="point-outside-cs"),
    pytest.param("point", "inside", CORNETTE_SHANKS, marks=pytest.mark.slow, id="point-inside-cs"),
    pytest.param("spot", "outside", HG, marks=pytest.mark.slow, id="spot-outside-hg"),
    pytest.param("spot", "inside", HG, marks=_ci, id="spot-inside-hg"),
    pytest.param("spot", "outside", CORNETTE_SHANKS, marks=pytest.mark.slow, id="spot-outside-cs"),
    pytest.param("spot", "inside", CORNETTE_SHANKS, marks=pytest.mark.slow, id="spot-inside-cs"),
]


def render_mitsuba_renders(doc, spp, seeds=SEEDS):
    """`seeds` independent Mitsuba renders of `doc` with spp // seeds samples per pixel each: (n, H, W, 3)
    (cached for the CI cases: `mitsuba_scenes.mitsuba_renders`)."""
    return mitsuba_renders(doc, spp, tuple(range(seeds)))


def without_brightest(reference):
    """Mask (H, W) of all pixels but the 3×3 around the reference's brightest pixel, and that pixel."""
    luminance = reference.sum(axis=-1)
    i, j = np.unravel_index(np.argmax(luminance), luminance.shape)
    mask = np.ones(luminance.shape, bool)
    mask[max(i - 1, 0): i + 2, max(j - 1, 0): j + 2] = False
    return mask, (int(i), int(j))


@pytest.mark.parametrize("kind, camera, phase", CASES)
def test_matches_mitsuba(kind, camera, phase, record_property):
    doc = box_fog_doc(camera, phase=phase)
    doc["lights"] = [light(kind, camera)]
    start = time.perf_counter()
    ours = np.asarray(scatter_jax.render(scatter_jax.load_scene(doc, dtype=jnp.float32), samples=256,
                                         supersample=4), float)
    ours_s = time.perf_counter() - start
    start = time.perf_counter()
    renders = render_mitsuba_renders(doc, SPP[kind, camera])
    mitsuba_s = time.perf_counter() - start
    reference = renders.mean(axis=0)

    mask, brightest = without_brightest(reference)
    rmse = relative_rmse(ours[mask], reference[mask])
    means = mean_difference(ours[mask], reference[mask])
    # Var(mean of n renders) = Var(one)/n; the spread of the n renders estimates Var(one).
    noise = float(np.sqrt(renders[:, mask].var(axis=0, ddof=1).mean() / len(renders))
                  / np.sqrt(np.mean(reference[mask] ** 2)))
    for key, value in dict(relative_rmse=rmse, mean_difference=means.tolist(), mitsuba_noise=noise,
                           brightest=brightest, scatter_jax_s=ours_s, mitsuba_s=mitsuba_s).items():
        record_property(key, value)
    print(f"\n{kind} {camera} {phase['kind']}: relative RMSE {rmse:.4f} (all pixels "
          f"{relative_rmse(ours, reference):.4f}), mean difference {np.array2string(means, precision=5)}, "
          f"Mitsuba noise {noise:.4f} ({SPP[kind, camera]} spp), brightest pixel {brightest}, "
          f"scatter_jax {ours_s:.1f} s, Mitsuba {mitsuba_s:.1f} s")

    assert np.all(np.isfinite(ours)) and ours.min() >= 0.0
    assert reference[mask].max() > 0.0
    assert noise < NOISE_CEILING * RMSE_TOLERANCE[kind], f"Mitsuba's noise {noise:.4f}: raise SPP"
    assert rmse <= RMSE_TOLERANCE[kind], f"relative RMSE {rmse:.4f} > {RMSE_TOLERANCE[kind]}"
    assert np.all(np.abs(means) <= MEAN_TOLERANCE), f"image means differ by {means}"

