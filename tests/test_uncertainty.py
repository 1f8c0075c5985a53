"""fitting.uncertainty: the log-posterior against a direct computation, the prior box, one compilation for
emcee's half-ensemble batches, sharding over several (forced CPU) devices, and the MCMC example's outputs and
resumption."""

import copy
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import emcee
import h5py
import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj
from fitting import uncertainty as U
from scatter_jax.io._images import write_exr

ROOT = Path(__file__).resolve().parents[1]
SMALL = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "up": [0, 0, 1], "fov_y_deg": 50,
               "width": 12, "height": 9},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": 0.015,
               "absorption": 0.002, "rho": 1.0, "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 16},
}


def small_scene(**medium):
    document = copy.deepcopy(SMALL)
    document["media"][0].update(medium)
    return sj.load_scene(document, dtype=jnp.float64)


@pytest.fixture(scope="module")
def noisy():
    clean = np.asarray(sj.render(small_scene()), float)
    rng = np.random.default_rng(3)
    return clean * (1 + 0.02 * rng.standard_normal(clean.shape))


def gaussian_log_pdf(x, mean, sigma):
    return -0.5 * ((x - mean) / sigma) ** 2 - np.log(sigma) - 0.5 * np.log(2 * np.pi)


@pytest.mark.parametrize("noise", ["relative-model", "relative-target", "absolute-map"])
def test_log_posterior_matches_a_direct_gaussian(noisy, noise):
    rng = np.random.default_rng(0)
    if noise == "relative-model":
        model_noise = U.Noise(0.02, "relative", "model", floor=1e-4)
    elif noise == "relative-target":
        model_noise = U.Noise(0.03, "relative", "target")
    else:
        model_noise = U.Noise(1e-3 * (1 + rng.random(noisy.shape[:2])))
    target = noisy.copy()
    target[0, 0, 1] = np.nan  # left out
    mask = np.ones(noisy.shape[:2])
    mask[3, 4] = 0
    lp = U.LogPosterior(small_scene(), target, ("beta", "g"), noise=model_noise, mask=mask)
    theta = np.array([0.0162, 0.47])
    image = np.asarray(sj.render(small_scene(beta=theta[0], phase={"kind": "hg", "g": theta[1]})), float)
    use = np.isfinite(target) & (mask[..., None] > 0)
    if noise == "relative-model":
        sigma = np.sqrt((0.02 * image) ** 2 + 1e-4 ** 2)
    elif noise == "relative-target":
        sigma = 0.03 * np.abs(target)
        use &= target != 0
    else:
        sigma = np.broadcast_to(np.asarray(model_noise.sigma)[..., None], image.shape)
    log_likelihood = np.sum(gaussian_log_pdf(image[use], target[use], sigma[use]))
    # β log-uniform on 0.015·10^±3, g uniform on (−0.999, 0.999).
    log_prior = -math.log(theta[0]) - math.log(math.log(1e6)) - math.log(1.998)
    expected = log_likelihood + log_prior
    batch = lp(np.array([theta, [0.015, 0.55], theta]))
    assert batch[0] == pytest.approx(expected, rel=1e-10, abs=1e-8)
    assert batch[2] == batch[0]
    assert lp.log_prob_one(theta) == pytest.approx(expected, rel=1e-10, abs=1e-8)
    assert lp.n_pixels == int(use.sum())


def test_minus_inf_outside_the_prior_box(noisy):
    lp = U.LogPosterior(small_scene(), noisy, ("beta", "g", "rho"), noise=U.Noise(0.02, "relative"),
                        priors={"rho": U.Normal(1.0, 0.1)})
    inside = [0.015, 0.55, 1.0]
    outside = [[-0.01, 0.55, 1.0], [0.0, 0.55, 1.0], [0.015 * 1.001e3, 0.55, 1.0], [0.015 * 0.999e-3, 0.55, 1.0],
               [0.015, 0.9995, 1.0], [0.015, -1.5, 1.0], [0.015, 0.55, -0.2]]
    values = lp(np.array([inside] + outside))
    assert np.isfinite(values[0])
    assert np.all(values[1:] == -np.inf)
    # The truncated Gaussian prior on ρ: its log-density, normalised on ρ > 0.
    a, b = lp(np.array([[0.015, 0.55, 1.0], [0.015, 0.55, 1.0]]))
    shifted = lp(np.array([[0.015 / 1.1, 0.55, 1.1]]))[0]
    assert np.isfinite(shifted) and shifted < a
    with pytest.raises(ValueError):
        U.LogPosterior(small_scene(), noisy, ("beta",), noise=U.Noise(0.02, "relative"),
                       priors={"beta": U.Uniform(-1.0, 1.0)})


def test_one_compilation_across_many_emcee_steps(noisy):
    lp = U.LogPosterior(small_scene(), noisy, ("beta", "g"), noise=U.Noise(0.02, "relative"))
    sampler = U.make_sampler(lp, 8)
    assert lp.batch == 4
    start = U.initial_walkers(lp, [0.015, 0.55], [1e-4, 1e-3], 8, seed=1)
    sampler.run_mcmc(start, 1)
    traces, renders = lp.traces, sj.trace_count()
    assert traces == 1  # the first full ensemble ran as two halves of the compiled shape
    sampler.run_mcmc(None, 40)
    assert lp.traces == traces and sj.trace_count() == renders
    assert lp.evaluations == 8 + 41 * 8
    assert 0.2 < np.mean(sampler.acceptance_fraction) < 0.95


SHARDING_SCRIPT = textwrap.dedent("""
    import json, sys
    import emcee
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    import scatter_jax as sj
    from fitting import uncertainty as U
    document = json.loads(sys.argv[1])
    scene = sj.load_scene(document, dtype=jnp.float64)
    clean = np.asarray(sj.render(scene))
    target = clean * (1 + 0.02 * np.random.default_rng(5).standard_normal(clean.shape))
    devices = jax.devices()
    def posterior(devs):
        return U.LogPosterior(scene, target, ("beta", "g"), noise=U.Noise(0.02, "relative"), devices=devs)
    many, one = posterior(devices), posterior(devices[:1])
    thetas = np.random.default_rng(2).normal([0.015, 0.55], [2e-4, 2e-3], size=(6, 2))
    many.set_batch(6); one.set_batch(6)
    a, b = many(thetas), one(thetas)
    padded_batch = many.batch
    x = jax.device_put(jnp.asarray(np.zeros((many.batch, 2))), many.sharding)
    out_devices = len(many._batched(x + jnp.asarray([0.015, 0.55])).sharding.device_set)
    chains = []
    for lp in (many, one):
        sampler = U.make_sampler(lp, 8)
        start = U.initial_walkers(lp, [0.015, 0.55], [1e-4, 1e-3], 8, seed=4)
        state = emcee.State(start, random_state=np.random.RandomState(7).get_state())
        sampler.run_mcmc(state, 25)
        chains.append((sampler.get_chain(), sampler.get_log_prob()))
    print(json.dumps({"devices": len(devices), "batch": padded_batch, "out_devices": out_devices,
                      "rel": float(np.max(np.abs(a - b) / np.abs(b))),
                      "chain_diff": float(np.max(np.abs(chains[0][0] - chains[1][0]))),
                      "log_prob_rel": float(np.max(np.abs(chains[0][1] - chains[1][1]) / np.abs(chains[1][1]))),
                      "traces": [many.traces, one.traces]}))
""")


def test_sharded_over_four_cpu_devices_matches_one():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, "-c", SHARDING_SCRIPT, json.dumps(SMALL)], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["devices"] == 4 and result["out_devices"] == 4
    assert result["batch"] == 8  # 6 padded to a multiple of 4
    assert result["rel"] < 1e-6
    assert result["chain_diff"] == 0.0 or result["chain_diff"] < 1e-12
    assert result["log_prob_rel"] < 1e-6
    assert result["traces"] == [2, 2]  # batch 8 for the check, batch 4 for the sampler: no more


def _study(out, target, *extra):
    command = [sys.executable, str(ROOT / "examples" / "uncertainty_study.py"), "--quick", "--out", str(out),
               "--target", str(target), "--samples", "16", "--walkers", "8", "--no-progress", *extra]
    return command


@pytest.fixture(scope="module")
def small_target(tmp_path_factory, noisy):
    path = tmp_path_factory.mktemp("uq") / "small.exr"
    write_exr(path, noisy, None, None)
    return path


def test_study_writes_a_summary_and_resumes(tmp_path, small_target):
    out = tmp_path / "tmp"
    first = subprocess.run(_study(out, small_target, "--steps", "40"), cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert {"params", "tau", "acceptance", "steps"} <= set(summary)
    assert set(summary["params"]) == {"beta", "g"}
    for name in ("beta", "g"):
        q = summary["params"][name]
        assert set(q) == {"median", "p16", "p84", "laplace_std"}
        assert q["p16"] <= q["median"] <= q["p84"] and q["laplace_std"] > 0
        assert isinstance(summary["tau"][name], float)
    assert summary["params"]["beta"]["median"] == pytest.approx(0.015, rel=0.05)
    assert summary["steps"] == 40 and isinstance(summary["acceptance"], float)
    assert summary["converged"] is False and summary["quick"] is True
    assert summary["compilations"] == 1
    assert (out / "corner.png").stat().st_size > 1000
    with h5py.File(out / "chain.h5", "r") as f:
        assert f["mcmc"].attrs["iteration"] == 40

    second = subprocess.run(_study(out, small_target, "--steps", "30"), cwd=ROOT, capture_output=True,
                            text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resuming" in second.stdout
    again = json.loads((out / "summary.json").read_text())
    assert again["steps"] == 70 and again["new_steps"] == 30 and again["resumed"] is True
    chain = emcee.backends.HDFBackend(str(out / "chain.h5"), name="mcmc", read_only=True).get_chain()
    assert chain.shape == (70, 8, 2)


@pytest.mark.slow
def test_sigterm_leaves_outputs_and_a_resumable_chain(tmp_path, small_target):
    out = tmp_path / "tmp"
    first = subprocess.run(_study(out, small_target, "--steps", "20"), cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    before = {name: (out / name).read_bytes() for name in ("summary.json", "corner.png")}
    process = subprocess.Popen(_study(out, small_target, "--steps", "100000"), cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def iteration():  # without HDF5's file lock, which would make the writer's next open fail
        try:
            with h5py.File(out / "chain.h5", "r", locking=False) as f:
                return int(f["mcmc"].attrs["iteration"])
        except (OSError, KeyError):
            return -1

    deadline = time.time() + 240
    while time.time() < deadline and iteration() <= 60:
        time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143, stderr[-3000:]
    assert {name: (out / name).read_bytes() for name in before} == before
    stopped = emcee.backends.HDFBackend(str(out / "chain.h5"), name="mcmc", read_only=True).iteration
    assert stopped > 60
    third = subprocess.run(_study(out, small_target, "--steps", "10"), cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert third.returncode == 0, third.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["steps"] == stopped + 10


def test_a_resumed_chain_equals_an_uninterrupted_one(tmp_path, noisy):
    lp = U.LogPosterior(small_scene(), noisy, ("beta", "g"), noise=U.Noise(0.02, "relative"))
    start = U.initial_walkers(lp, [0.015, 0.55], [1e-4, 1e-3], 8, seed=2)
    chains = []
    for name, pieces in (("whole", [24]), ("pieces", [10, 14])):
        for steps in pieces:  # a fresh sampler and backend object each time, as after a restart
            backend = U.hdf_backend(tmp_path / f"{name}.h5")
            sampler = U.make_sampler(lp, 8, backend=backend)
            U.run_chain(sampler, lp, start, seed=9, steps=steps, progress=False)
        chains.append(U.hdf_backend(tmp_path / f"{name}.h5", read_only=True).get_chain())
    assert chains[0].shape == (24, 8, 2)
    np.testing.assert_array_equal(chains[0], chains[1])
    # In-place attributes: the file does not grow with each step beyond the chain's own data.
    size = (tmp_path / "whole.h5").stat().st_size
    assert size < 200_000, size
