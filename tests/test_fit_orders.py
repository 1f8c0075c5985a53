"""A fit or an MCMC run under multiple scattering chooses its orders for the range it may visit (issue #16).

Nothing is frozen from the scene file's starting values: the orders (static: a new number recompiles) are
resolved from the media at the most demanding point of the fit's box (`fitting.structure`), the fit compiles
the render once for it, and RESULT.json (and a render's EXR header) records the scattering, the method, the
orders and the table sizes.
"""

from __future__ import annotations

import json
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import scatter_jax
from fitting import structure
from fitting import uncertainty as U
from scatter_jax import multiple
from scatter_jax.schema._schema import SceneError


def _doc(beta, g=0.5, **multiple_options):
    return {"camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": 6, "height": 4},
            "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": beta,
                       "phase": {"kind": "hg", "g": g}}],
            "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1, 1, 1]}],
            "render": {"samples": 8, "supersample": 1, "scattering": "multiple", "multiple": {"grid": 4, **multiple_options}}}


def _resolved(beta, g=0.5):
    return scatter_jax.load_scene(_doc(beta, g), jnp.float64).options.multiple.resolved


def test_orders_are_chosen_for_the_range_not_the_start():
    thin = scatter_jax.load_scene(_doc(0.0003), jnp.float64)
    assert thin.options.multiple.resolved == (1,)  # the scene file's own value: single scattering
    parameters = fitting.params.resolve(thin, ("beta",))
    box, assumed = structure.fit_range(parameters, [0.0003])
    assert assumed == ["beta"] and box[0] == pytest.approx((3e-5, 3e-3))
    assert structure.for_range(thin, parameters, box).options.multiple.resolved == _resolved(3e-3)
    stated, _ = structure.fit_range(parameters, [0.0003], {"beta": (1e-4, 0.02)})
    assert structure.for_range(thin, parameters, stated).options.multiple.resolved == _resolved(0.02)
    assert _resolved(0.02)[0] > _resolved(3e-3)[0] > 1
    # g: the δ-M scaled thickness is largest where the forward fraction is smallest, g = 0 inside its range.
    forward = scatter_jax.load_scene(_doc(0.0003, g=0.9), jnp.float64)
    both = fitting.params.resolve(forward, ("beta", "g"))
    box, _ = structure.fit_range(both, [0.0003, 0.9], {"beta": (1e-4, 0.02)})
    assert structure.for_range(forward, both, box).options.multiple.resolved == _resolved(0.02, g=0.0)
    assert _resolved(0.02, g=0.0)[0] > _resolved(0.02, g=0.9)[0]
    # Orders the scene gives, or single scattering, do not depend on values: the scene is left as it is.
    given = scatter_jax.load_scene(_doc(0.0003, orders=3), jnp.float64)
    with pytest.warns(UserWarning, match="render.multiple.orders fixes 3"):  # fewer than β = 0.02 needs
        assert structure.for_range(given, parameters, box[:1]) is given
    with pytest.raises(SceneError, match="starts at 0.0003, outside its range"):
        structure.fit_range(parameters, [0.0003], {"beta": (1e-3, 0.02)})


def test_a_range_that_needs_more_than_the_cap_warns():
    scene = scatter_jax.load_scene(_doc(0.01), jnp.float64)
    parameters = fitting.params.resolve(scene, ("beta",))
    with pytest.warns(UserWarning, match=r"fit: media\[0\] needs more than 32 orders of scattering at beta=10 "):
        capped = structure.for_range(scene, parameters, [(0.001, 10.0)])
    assert capped.options.multiple.resolved == (multiple.MAX_RESOLVED_ORDERS,)
    # Orders the scene fixes below what the range needs: said, not changed.
    fixed = scatter_jax.load_scene(_doc(0.01, orders=2), jnp.float64)
    with pytest.warns(UserWarning, match=r"fit: media\[0\] needs 5 orders of scattering somewhere in the fit's "
                      r"range .* render.multiple.orders fixes 2 and the geometric tail"):
        assert structure.for_range(fixed, parameters, [(0.001, 0.02)]) is fixed
    # The default prior of β (a factor 1000 either side) reaches the cap too: the log-posterior says so.
    target = np.zeros((4, 6, 3))
    with pytest.warns(UserWarning, match=r"prior: media\[0\] needs more than 32 orders of scattering at beta=10"):
        posterior = U.LogPosterior(scene, target, ("beta",), noise=U.Noise(0.01))
    assert posterior.scene.options.multiple.resolved == (multiple.MAX_RESOLVED_ORDERS,)
    assert posterior.render_metadata["orders"] == [multiple.MAX_RESOLVED_ORDERS]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        narrow = U.LogPosterior(scene, target, ("beta",), noise=U.Noise(0.01),
                                priors={"beta": U.LogUniform(0.005, 0.02)})
    assert narrow.scene.options.multiple.resolved == _resolved(0.02)


def test_render_batch_chooses_the_orders_for_its_values(monkeypatch):
    """A sweep's images share one compiled render: its orders are those its thickest value needs."""
    from scatter_jax.pipeline import _batch

    seen = []

    def fake_render(scene, **options):  # the structure the batch renders with, without compiling a render
        seen.append(scene.options.multiple.resolved)
        return jnp.zeros((4, 6, 3), scene.camera.position.dtype)

    monkeypatch.setattr(_batch, "render", fake_render)
    thin = scatter_jax.load_scene(_doc(0.0003), jnp.float64)
    scatter_jax.render_batch(thin, {"beta": np.array([0.0003, 0.003, 0.02])})
    assert seen == [_resolved(0.02)]


def test_thin_start_fit_compiles_once_and_result_json_records_the_orders(tmp_path):
    """scatter-render writes the target (its EXR header names the method and orders); scatter-fit starts at
    0.3× its β, where the scene alone would resolve single scattering (the lut method would build no voxel
    table), and fits with the orders of its range, tracing the render once however β moves."""
    from fitting.cli import run as fit_run
    from scatter_jax import io
    from scatter_jax.cli._render import run as render_run

    truth = _doc(0.001, method="lut", directions=8)
    (tmp_path / "truth.json").write_text(json.dumps(truth))
    assert render_run([str(tmp_path / "truth.json"), "-o", str(tmp_path / "target.exr")]) == 0
    header = io.read_exr(str(tmp_path / "target.exr"))["header"]
    assert header["scattering"] == "multiple" and header["multiple_method"] == "lut"
    assert json.loads(header["multiple_orders"]) == ["series"] and json.loads(header["multiple_grid"]) == [4]
    start = _doc(0.0003, method="lut", directions=8)
    (tmp_path / "start.json").write_text(json.dumps(start))
    assert scatter_jax.load_scene(start).options.multiple.resolved == (1,)
    before = scatter_jax.trace_count()
    with pytest.warns(UserWarning, match=r"orders are chosen for beta in \[3e-05, 0.003\] \(10× either side"):
        assert fit_run(["--scene", str(tmp_path / "start.json"), "--target", str(tmp_path / "target.exr"),
                        "--fit", "beta", "--max-steps", "6", "--quiet", "--out", str(tmp_path / "result.json")]) == 0
    # One trace of the render for the fit's range (the target's, of the same structure, is reused).
    assert scatter_jax.trace_count() - before <= 1
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["scattering"] == "multiple" and result["method"] == "lut"
    assert result["orders"] == ["series"] and result["region_orders"] == [[1]]
    assert result["tables"] == {"grid": [4], "neighbours": 0, "directions": 8}
    assert result["orders_range"]["beta"] == pytest.approx([3e-5, 3e-3])
    assert result["params"]["beta"] == pytest.approx(0.001, rel=0.02)
