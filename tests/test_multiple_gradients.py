"""Forward-mode Jacobians of multiple-scattering renders (what the fitter uses) against central differences.

Issue #16: the Jacobian of the rendered image with respect to β, g and ρ through both methods ("segmented"
and "lut") matches central differences in float64 to 1e-5 relative. The parameters enter as the fitter puts
them in (`fitting.params.set_values`, a coloured β as one scale times its colour); the Jacobian is
`jax.jacfwd` of the whole image (every pixel and channel, single and multiple scattering together). Each
column (one parameter) is compared by its norm: ‖J_fwd − J_cd‖ / ‖J_cd‖ < 1e-5, with the central difference
of step h = 1e-5·|x| (float64: its truncation error, ~h²·f''' ≈ 1e-10 relative, and its rounding, ~ε/h ≈
1e-11, are far below the tolerance). A column that is zero or whose scale is below 1e-3 of the image's
would not test anything: each is asserted to be well above that.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import fitting.params as P
import scatter_jax

TOLERANCE = 1e-5
STEP = 1e-5  # relative


def _box_fog(method):
    return {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": 6, "height": 4},
            "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": [0.015, 0.0125, 0.01],
                       "absorption": 0.002, "rho": 1.0, "phase": {"kind": "hg", "g": 0.4}}],
            "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1, 1, 1]}],
            "render": {"samples": 32, "supersample": 1, "scattering": "multiple",
                       "multiple": {"method": method, "grid": 4, "directions": 16}}}


def _height_fog():
    """A layered medium (the altitude table of the lut method: the one it serves under either method)."""
    return {"camera": {"position": [0, 0, 20], "look_at": [0, 1000, 40], "fov_y_deg": 20, "width": 6, "height": 4},
            "media": [{"kind": "height_fog", "beta": 0.0006, "rho": 1.0, "scale_height": 60, "top": 600,
                       "phase": {"kind": "hg", "g": 0.6}}],
            "lights": [{"kind": "directional", "to_light": [0.3, 1.0, 0.2]}],
            "render": {"samples": 32, "supersample": 1, "scattering": "multiple",
                       "multiple": {"method": "lut", "directions": 8}}}


CASES = {"segmented box fog": lambda: _box_fog("segmented"), "lut box fog": lambda: _box_fog("lut"),
         "lut height fog": _height_fog}


@pytest.mark.parametrize("case", list(CASES))
def test_forward_jacobian_matches_central_differences(case):
    scene = scatter_jax.load_scene(CASES[case](), dtype=jnp.float64)
    meta = scatter_jax.render_metadata(scene)
    assert meta["scattering"] == "multiple"
    assert meta["orders"][0] == "series" if "lut" in case else meta["orders"][0] >= 3
    parameters = P.resolve(scene, ("beta", "g", "rho"))
    colours = P.colours(scene, parameters)
    x0 = np.asarray([P.scalar_value(p, scene) for p in parameters])

    def image(x):
        y = scatter_jax.render(P.set_values(scene, parameters, [x[i] for i in range(len(parameters))], colours))
        return y, y

    # One compilation: the Jacobian and the image together (the central differences use the image).
    jacobian_and_image = jax.jit(jax.jacfwd(image, has_aux=True))

    def render(x):
        return np.asarray(jacobian_and_image(jnp.asarray(x))[1], float)

    jacobian, pixels = (np.asarray(a, float) for a in jacobian_and_image(jnp.asarray(x0)))
    jacobian = jacobian.reshape(-1, len(x0))
    numeric = np.empty_like(jacobian)
    for k in range(len(x0)):
        h = STEP * abs(x0[k])
        up, down = x0.copy(), x0.copy()
        up[k] += h
        down[k] -= h
        numeric[:, k] = (render(up) - render(down)).ravel() / (2 * h)
    pixels = np.linalg.norm(pixels)
    scale = np.linalg.norm(numeric, axis=0) * np.abs(x0)  # each column's effect on the image
    assert np.all(scale > 1e-3 * pixels), (case, scale / pixels)
    errors = np.linalg.norm(jacobian - numeric, axis=0) / np.linalg.norm(numeric, axis=0)
    assert np.all(errors < TOLERANCE), (case, dict(zip(("beta", "g", "rho"), errors)))
