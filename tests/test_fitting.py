"""Fitting: recovery of known parameters from the project's own renders, degeneracies, solvers, joint fits."""

import copy
import importlib
import json
import os
import subprocess
import sys
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

import fitting
import scatter_jax as sj

BOX = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": 16, "height": 12},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": 0.015,
               "absorption": 0.002, "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 32},
}


# For the cheaper tests: 8×6 pixels, 8 samples.
TINY = copy.deepcopy(BOX)
TINY["camera"].update(width=8, height=6)
TINY["render"]["samples"] = 8


def scene_of(document=BOX, **changes):
    document = copy.deepcopy(document)
    for key, value in changes.items():
        document["media"][0][key] = value
    return sj.load_scene(document, dtype=jnp.float64)


@pytest.fixture(scope="module")
def target():
    return np.asarray(sj.render(scene_of()))


# From 3.3× β and g = −0.3 Levenberg–Marquardt runs off along the thick-fog valley (β → ∞, the image
# saturated) in the exact box (the closed form, integrate/_closed_form.py; the 32-sample march's coarser Jacobian
# happened to steer clear of it): the second start is 2× β, backward g.
@pytest.mark.parametrize("start", [{"beta": 0.0045, "g": 0.1}, {"beta": 0.03, "g": -0.3}])
def test_recovers_beta_and_g_noise_free(target, start):
    result = fitting.fit(scene_of(), target, ("beta", "g"), init=start)
    assert result.converged, result.message
    assert result.params["beta"] == pytest.approx(0.015, rel=1e-6)
    assert result.params["g"] == pytest.approx(0.55, abs=1e-6)
    assert result.identifiable and result.condition_number < 100


def test_recovers_with_one_percent_noise_and_honest_error_bars(target):
    rng = np.random.default_rng(0)
    noisy = target * (1 + 0.01 * rng.standard_normal(target.shape))
    result = fitting.fit(scene_of(), noisy, ("beta", "g"), init={"beta": 0.0045, "g": 0.1})
    assert result.converged
    for name, truth in (("beta", 0.015), ("g", 0.55)):
        assert abs(result.params[name] - truth) < 4 * result.std[name], (name, result.params, result.std)
    assert 0 < result.std["beta"] < 0.01 * 0.015


@pytest.mark.parametrize("kind, g", [("hg", 0.99), ("hg", -0.9), ("cornette_shanks", 0.98),
                                     ("cornette_shanks", -0.74)])
def test_edges_of_the_g_range(kind, g):
    scene = scene_of(phase={"kind": kind, "g": g})
    image = np.asarray(sj.render(scene))
    # This view sees scattering angles near cos θ ≈ −0.55: a strongly backward g has a narrow basin and a
    # second, forward minimum (near g ≈ 0.59 for g = −0.9), so start within 0.1 of the edge.
    start = g - 0.1 if g > 0 else g + 0.1
    result = fitting.fit(scene_of(phase={"kind": kind, "g": start}), image, ("g",))
    assert result.params["g"] == pytest.approx(g, abs=1e-4)


def test_beta_rho_degeneracy_is_reported():
    scene = scene_of(absorption=0.0)
    image = np.asarray(sj.render(scene))
    result = fitting.fit(scene, image, ("beta", "rho"), init={"beta": 0.01, "rho": 1.0})
    assert not result.identifiable
    assert "β·ρ" in result.degeneracy and "beta" in result.degeneracy
    assert result.std["beta"] is None and result.std["rho"] is None
    # The product is what the image constrains, and it is recovered.
    assert result.params["beta"] * result.params["rho"] == pytest.approx(0.015, rel=1e-6)


def test_free_exposure_in_a_thin_medium_is_flagged():
    thin = scene_of(beta=1e-5, absorption=0.0)
    image = np.asarray(sj.render(thin))
    result = fitting.fit(thin, image * 3.0, ("beta",), exposure="free", init={"beta": 2e-5})
    assert result.degeneracy is not None and "exposure" in result.degeneracy


@pytest.mark.parametrize("solver, space", [("lm", "log"), ("gauss-newton", "linear"), ("bfgs", "linear")])
def test_solvers_and_log_space_recover_beta(solver, space):
    """β alone on the 8×6 box fog, from a start 2× off: within 1e-4 relative of the truth (noise-free)."""
    image = np.asarray(sj.render(scene_of(TINY)))
    result = fitting.fit(scene_of(TINY), image, ("beta",), init={"beta": 0.03}, solver=solver, space=space,
                         max_steps=60)
    assert result.converged, result.message
    assert result.params["beta"] == pytest.approx(0.015, rel=1e-4)


def test_cli_hosek_target_end_to_end(tmp_path):
    """scatter-fit on a hosek: target (in process): a tiny fisheye sky scene, exit 0, RESULT.json written."""
    from fitting import cli

    scene = {"camera": {"kind": "fisheye", "position": [0, 0, 2], "look_at": [0, 0, 10], "up": [0, 1, 0],
                        "fov_deg": 180, "width": 8, "height": 8},
             "media": [{"kind": "earth_atmosphere", "ground_albedo": 0.1, "shape": "plane_parallel"}],
             "lights": [{"kind": "directional", "to_light": [0.0, 0.8, 0.6]}],
             "render": {"samples": 4, "scattering": "single"}}
    scene_file = tmp_path / "sky.json"
    scene_file.write_text(json.dumps(scene))
    out = tmp_path / "RESULT.json"
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--scene", str(scene_file), "--target", "hosek:turbidity=3,albedo=0.1", "--fit", "beta",
                  "--max-steps", "2", "--out", str(out), "--quiet"])
    assert exit_info.value.code == 0
    document = json.loads(out.read_text())
    for key in ("params", "std", "correlation", "names", "loss", "steps", "converged", "message", "time_s",
                "relative_rmse", "version", "scene_sha256", "scenes", "targets", "solver", "exposure_mode"):
        assert key in document, key
    assert document["targets"] == ["hosek:turbidity=3,albedo=0.1"] and document["names"] == ["beta"]
    assert 1 <= document["steps"] <= 2 and np.isfinite(document["loss"])
    assert document["params"]["beta"] > 0 and document["relative_rmse"][0] > 0


def test_lm_and_lbfgsb_agree(target):
    rng = np.random.default_rng(1)
    noisy = target * (1 + 0.01 * rng.standard_normal(target.shape))
    lm = fitting.fit(scene_of(), noisy, ("beta", "g"), init={"beta": 0.01, "g": 0.3}, solver="lm")
    lb = fitting.fit(scene_of(), noisy, ("beta", "g"), init={"beta": 0.01, "g": 0.3}, solver="lbfgsb",
                     max_steps=300)
    assert lb.converged, lb.message
    assert lb.params["beta"] == pytest.approx(lm.params["beta"], rel=1e-4)
    assert lb.params["g"] == pytest.approx(lm.params["g"], abs=1e-4)


def test_rgb_exposure_recovers_white_balance(target):
    balance = np.array([2.0, 1.5, 0.5])
    result = fitting.fit(scene_of(), target * balance, ("beta", "g"), exposure="rgb",
                         init={"beta": 0.01, "g": 0.3})
    np.testing.assert_allclose(result.exposure, balance, rtol=1e-5)
    assert result.params["beta"] == pytest.approx(0.015, rel=1e-5)


def test_joint_fit_of_two_views_beats_either_alone(target):
    rng = np.random.default_rng(2)
    inside = copy.deepcopy(BOX)
    inside["camera"].update(position=[0, 0, 0], look_at=[1, 2, 0.3])
    scene_b = sj.load_scene(inside, dtype=jnp.float64)
    image_b = np.asarray(sj.render(scene_b))
    noisy_a = target * (1 + 0.02 * rng.standard_normal(target.shape))
    noisy_b = image_b * (1 + 0.02 * rng.standard_normal(image_b.shape))
    start = {"beta": 0.01, "g": 0.3}
    alone_a = fitting.fit(scene_of(), noisy_a, ("beta", "g"), init=start)
    alone_b = fitting.fit(scene_b, noisy_b, ("beta", "g"), init=start)
    joint = fitting.fit_views([fitting.View(scene_of(), noisy_a), fitting.View(scene_b, noisy_b)],
                              ("beta", "g"), init=start)
    for name in ("beta", "g"):
        assert joint.std[name] < min(alone_a.std[name], alone_b.std[name])


def test_joint_fit_warns_where_views_start_or_colour_differently():
    """The start comes from views[0] (unless init gives it) and the reported colour is views[0]'s: a view whose
    value or colour ratios differ gets a one-line warning naming its key path."""
    grey = scene_of(TINY)
    image = np.asarray(sj.render(grey))
    views = [fitting.View(grey, image), fitting.View(scene_of(TINY, beta=0.03), image),
             fitting.View(scene_of(TINY, beta=[0.02, 0.015, 0.01]), image)]
    with pytest.warns(UserWarning) as record:
        fitting.fit_views(views, ("beta",), max_steps=1)
    messages = [str(w.message) for w in record]
    assert len(messages) == 2 and not any("\n" in m for m in messages), messages
    assert messages[0].startswith("views[1].media[0].beta: starts at 0.03 but views[0].media[0].beta at 0.015")
    assert "starts from views[0]'s" in messages[0]
    assert messages[1].startswith("views[2].media[0].beta: colour ratios [1.333333, 1.0, 0.666667] differ from "
                                  "views[0].media[0].beta's [1.0, 1.0, 1.0]")
    fit_module = importlib.import_module("fitting.fit")
    per_view = [fitting.params.resolve(v.scene, ("beta",)) for v in views]
    colours = [fitting.params.colours(v.scene, ps) for v, ps in zip(views, per_view)]
    with pytest.warns(UserWarning) as record:  # a given start: only the colour is left to say
        fit_module._warn_differing_views(views, per_view, colours, {"beta": 0.02})
    assert [str(w.message).split(":")[0] for w in record] == ["views[2].media[0].beta"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fit_module._warn_differing_views(views[:1] * 2, per_view[:1] * 2, colours[:1] * 2, {})


def test_coloured_beta_fits_one_scale():
    scene = scene_of(beta=[0.02, 0.015, 0.01])
    image = np.asarray(sj.render(scene))
    result = fitting.fit(scene_of(beta=[0.008, 0.006, 0.004]), image, ("beta",))
    np.testing.assert_allclose(result.params["beta"], [0.02, 0.015, 0.01], rtol=1e-6)


def test_coloured_beta_reports_one_sigma_per_channel():
    """The value of a coloured β is per channel; so is its 1σ (the scale's σ times each channel's colour)."""
    truth = np.array([0.02, 0.015, 0.01])
    image = np.asarray(sj.render(scene_of(TINY, beta=truth.tolist())))
    noisy = image * (1 + 0.01 * np.random.default_rng(3).standard_normal(image.shape))
    result = fitting.fit(scene_of(TINY, beta=(truth / 2).tolist()), noisy, ("beta",))
    value, sigma = np.asarray(result.params["beta"]), np.asarray(result.std["beta"])
    assert value.shape == sigma.shape == (3,)
    np.testing.assert_allclose(value / value.mean(), truth / truth.mean(), rtol=1e-9)  # the colour is kept
    np.testing.assert_allclose(sigma / value, sigma[0] / value[0], rtol=1e-9)  # same relative σ
    assert 0 < sigma[0] / value[0] < 0.05 and np.all(np.abs(value - truth) < 5 * sigma)


def test_bad_inputs():
    scene = scene_of()
    with pytest.raises(sj.SceneError, match="target: size 4x3 differs from the camera's 16x12"):
        fitting.fit(scene, np.ones((3, 4, 3)), ("beta",))
    with pytest.raises(sj.SceneError, match="no finite pixel"):
        fitting.fit(scene, np.full((12, 16, 3), np.nan), ("beta",))
    with pytest.raises(sj.SceneError, match="cannot fit 'phase.x'"):
        fitting.fit(scene, np.ones((12, 16, 3)), ("media[0].phase.x",))
    with pytest.raises(sj.SceneError, match="rho: starts at 0"):
        fitting.fit(scene, np.ones((12, 16, 3)), ("rho",), init={"rho": 0.0})
    isotropic = scene_of(phase={"kind": "isotropic"})
    with pytest.raises(sj.SceneError, match="has no g"):
        fitting.fit(isotropic, np.ones((12, 16, 3)), ("g",))


def test_cli_end_to_end_and_bad_targets(tmp_path, target, capsys):
    from scatter_jax import io

    scene_file = tmp_path / "scene.json"
    scene_file.write_text(json.dumps(BOX))
    target_file = tmp_path / "target.exr"
    io.write_exr(target_file, target, None, None)
    out = tmp_path / "result.json"

    def run(*args):
        return subprocess.run([sys.executable, "-m", "fitting.cli", "--scene", str(scene_file), *map(str, args)],
                              capture_output=True, text=True, timeout=300)

    result = run("--target", target_file, "--fit", "beta,g", "--init", "beta=0.005,g=0.1", "--out", out,
                 "--float64", "--residual-png", tmp_path / "res.png")
    assert result.returncode == 0, result.stderr
    document = json.loads(out.read_text())
    for key in ("params", "std", "correlation", "loss", "steps", "converged", "message", "time_s", "version",
                "scene_sha256"):
        assert key in document
    assert document["params"]["beta"] == pytest.approx(0.015, rel=1e-4)
    assert (tmp_path / "res.png").exists()
    assert "step" in result.stderr  # progress
    assert document["compile_s"] > 0 and document["solve_s"] > 0

    # The bad targets and the resized one in this process (`fitting.cli.main`, the entry point's own code:
    # exit status, stderr and files as a process would leave them), sparing a JAX start-up for each.
    from fitting import cli

    def run_here(capsys, *args):
        with pytest.raises(SystemExit) as exit_:
            cli.main(["--scene", str(scene_file), *map(str, args)])
        return exit_.value.code, capsys.readouterr().err

    corrupt = tmp_path / "corrupt.exr"
    corrupt.write_bytes(b"\x76\x2f\x31\x01garbage")
    small = tmp_path / "small.exr"
    io.write_exr(small, target[:6, :8], None, None)
    for target_arg, message in ((tmp_path / "missing.exr", "missing.exr"), (corrupt, "corrupt.exr"),
                                (small, "differs from the camera's 16x12 (pass --resize")):
        bad_out = tmp_path / "bad.json"
        code, stderr = run_here(capsys, "--target", target_arg, "--fit", "beta", "--out", bad_out)
        assert code == 2, stderr
        assert len(stderr.strip().splitlines()) == 1 and message in stderr
        assert not bad_out.exists()
    code, stderr = run_here(capsys, "--target", small, "--fit", "beta", "--out", tmp_path / "resized.json",
                            "--resize", "--max-steps", "2", "--quiet")
    assert code == 0, stderr
    assert (tmp_path / "resized.json").exists()


def test_second_cli_fit_compiles_nothing(tmp_path):
    """scatter-fit keeps JAX's persistent compilation cache (under $XDG_CACHE_HOME here): a second fit of the
    same scene shape, in a new process, compiles no XLA program (RESULT.json's `backend_compiles`)."""
    from scatter_jax import io

    scene_file = tmp_path / "scene.json"
    scene_file.write_text(json.dumps(TINY))
    target_file = tmp_path / "target.exr"
    io.write_exr(target_file, np.asarray(sj.render(sj.load_scene(TINY)), np.float32), None, None)
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    counts = []
    for run in range(2):
        out = tmp_path / f"result{run}.json"
        result = subprocess.run([sys.executable, "-m", "fitting.cli", "--scene", str(scene_file), "--target",
                                 str(target_file), "--fit", "beta", "--init", "beta=0.01", "--max-steps", "3",
                                 "--quiet", "--out", str(out)], capture_output=True, text=True, timeout=300,
                                env=env)
        assert result.returncode == 0, result.stderr
        counts.append(json.loads(out.read_text())["backend_compiles"])
    assert counts[0] > 0 and counts[1] == 0, counts
    assert any((tmp_path / "cache" / "scatter_jax" / "xla").iterdir())


def test_float32_fit_converges_with_x64_on():
    """A float32 scene and a float32 target (as read from an EXR), with 64-bit JAX on (as in this suite)."""
    scene = sj.load_scene(BOX)  # float32
    target = np.asarray(sj.render(scene), np.float32)
    result = fitting.fit(scene, target, ("beta", "g"), init={"beta": 0.0045, "g": 0.1}, max_steps=60)
    assert result.converged, result.message
    assert result.steps < 40
    assert result.params["beta"] == pytest.approx(0.015, rel=1e-3)
    assert result.params["g"] == pytest.approx(0.55, abs=1e-3)
