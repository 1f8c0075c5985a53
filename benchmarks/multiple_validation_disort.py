"""DISORT references of the validation campaign's plane-parallel skies (benchmarks/multiple_validation.py).

Runs in a separate virtual environment with PythonicDISORT (pure NumPy; not a dependency of scatter_jax), by
hand; its results are cached beside the path tracer's, in benchmarks/results/multiple_validation_refs/:

    python3 -m venv /tmp/disort_venv && /tmp/disort_venv/bin/pip install PythonicDISORT==1.8
    python benchmarks/multiple_validation.py --export-skies /tmp/skies.json     # (the project's venv)
    /tmp/disort_venv/bin/python benchmarks/multiple_validation_disort.py /tmp/skies.json
    /tmp/disort_venv/bin/python benchmarks/multiple_validation_disort.py --check  # against the path tracer

The atmosphere of scatter_jax's `earth_atmosphere` with `shape: plane_parallel` (Rayleigh and Mie with
exponential profiles, no ozone, flat Lambertian ground of `ground_albedo`, top at top_radius − planet_radius),
cut into `LAYERS` homogeneous layers (thin near the ground, exact optical depths of each layer's slab), each
layer's phase the scattering-weighted mixture of Rayleigh (χ₂ = 1/10) and the Mie phase's Legendre moments
(HG: gˡ; Cornette–Shanks by Gauss–Legendre projection), `STREAMS` streams with δ-M scaling and
Nakajima–Tanaka's intensity correction evaluated at each direction (`NT_cor="eval"`, as Stamnes' DISORT),
one run per RGB channel. The radiance at the camera (2 m: the optical depth there) is evaluated in each of a
pixel's supersample×supersample sub-pixel directions of `camera.rays` (pinhole, the same formula) and averaged.
The stated noise is the discretisation's: the relative RMSE between `STREAMS` and `STREAMS_CHECK` streams
(the cached radiance the latter's), or with `--quick` between 24 and `STREAMS` (the radiance `STREAMS`').
`--check` compares this solver with the cached path-traced references of tests/data/plane_parallel_sky_reference.npz
(black ground), whose scenes it reruns.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from PythonicDISORT import pydisort, subroutines

ROOT = Path(__file__).resolve().parents[1]
REFS = ROOT / "benchmarks" / "results" / "multiple_validation_refs"
LAYERS = 80
STREAMS = 32
STREAMS_CHECK = 48
STREAMS_QUICK = 24  # --quick: the result has STREAMS streams, its stated error the difference from 24
LEGENDRE = 256
DEFAULTS = {"planet_radius": 6360e3, "top_radius": 6460e3,
            "rayleigh": {"beta": [5.802e-6, 13.558e-6, 33.1e-6], "scale_height": 8000.0},
            "mie": {"beta": 3.996e-6, "absorption": 0.444e-6, "rho": 1.0, "scale_height": 1200.0,
                    "phase": {"kind": "cornette_shanks", "g": 0.8}, "angstrom_exponent": 0.0}}
SUN_IRRADIANCE = [1.474, 1.8504, 1.91198]


def _colour(value):
    return [float(value)] * 3 if np.isscalar(value) else [float(v) for v in value]


def legendre_moments(phase, count=LEGENDRE):
    """Normalised Legendre moments χ_l (χ₀ = 1) of a phase function dict."""
    kind, g = phase["kind"], phase.get("g", 0.0)
    if kind == "hg":
        return g ** np.arange(count)
    if kind == "rayleigh":
        out = np.zeros(count)
        out[0], out[2] = 1.0, 0.1
        return out
    if kind == "isotropic":
        out = np.zeros(count)
        out[0] = 1.0
        return out
    mu, w = np.polynomial.legendre.leggauss(2048)
    p = (3.0 * (1.0 - g * g) / (8.0 * math.pi * (2.0 + g * g)) * (1.0 + mu * mu)
         / (1.0 + g * g - 2.0 * g * mu) ** 1.5)
    values = np.array([np.sum(w * p * np.polynomial.legendre.Legendre.basis(l)(mu)) for l in range(count)])
    return values / values[0]


def layer_edges(top):
    """LAYERS + 1 altitudes from top to 0, spaced evenly in the Mie+Rayleigh column (fine near the ground)."""
    s = np.linspace(0.0, 1.0, LAYERS + 1)
    return top * (np.expm1(6.0 * (1.0 - s)) / np.expm1(6.0))


def atmosphere_layers(medium, channel):
    rayleigh = dict(DEFAULTS["rayleigh"], **medium.get("rayleigh", {}))
    mie = dict(DEFAULTS["mie"], **medium.get("mie", {}))
    if mie.get("angstrom_exponent", 0.0):
        raise ValueError("Ångström exponent not supported here")
    top = medium.get("top_radius", DEFAULTS["top_radius"]) - medium.get("planet_radius", DEFAULTS["planet_radius"])
    z = layer_edges(top)

    def column(scale):
        return scale * (np.exp(-z[1:] / scale) - np.exp(-z[:-1] / scale))  # layer slab (top to bottom order)

    r_beta = _colour(rayleigh["beta"])[channel]
    m_beta = _colour(mie["beta"])[channel] * mie["rho"]
    m_abs = _colour(mie["absorption"])[channel] * mie["rho"]
    tau_r = r_beta * column(rayleigh["scale_height"])
    m_col = column(mie["scale_height"])
    tau_ms, tau_ma = m_beta * m_col, m_abs * m_col
    tau = tau_r + tau_ms + tau_ma
    omega = np.minimum((tau_r + tau_ms) / tau, 1.0 - 1e-9)  # DISORT wants albedo below 1
    chi_r = legendre_moments({"kind": "rayleigh"})
    chi_m = legendre_moments(mie["phase"])
    weight = (tau_ms / (tau_r + tau_ms))[:, None]
    chi = (1.0 - weight) * chi_r[None, :] + weight * chi_m[None, :]
    return z, tau, omega, chi


def pinhole_subpixel_directions(camera, k):
    position = np.asarray(camera["position"], float)
    forward = np.asarray(camera["look_at"], float) - position
    forward /= np.linalg.norm(forward)
    up = np.asarray(camera.get("up", [0.0, 0.0, 1.0]), float)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    width, height = camera["width"], camera["height"]
    sub = (np.arange(k) + 0.5) / k
    rows = np.arange(height)[:, None, None, None] + sub[None, None, :, None]
    cols = np.arange(width)[None, :, None, None] + sub[None, None, None, :]
    x = (2.0 * cols - width) / width
    y = (height - 2.0 * rows) / height
    x, y = np.broadcast_arrays(x, y)
    x = x.reshape(height, width, k * k)
    y = y.reshape(height, width, k * k)
    tan_half = math.tan(0.5 * math.radians(camera.get("fov_y_deg", 50.0)))
    d = forward + (x * (width / height) * tan_half)[..., None] * right + (y * tan_half)[..., None] * image_up
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def solve_channel(document, channel, streams):
    medium = document["media"][0]
    assert medium["kind"] == "earth_atmosphere" and medium["shape"] == "plane_parallel"
    assert medium.get("ozone", "default") is None, "ozone is not modelled here"
    light = document["lights"][0]
    to_light = np.asarray(light["to_light"], float)
    to_light /= np.linalg.norm(to_light)
    irradiance = _colour(light.get("irradiance", SUN_IRRADIANCE))[channel]
    z, tau, omega, chi = atmosphere_layers(medium, channel)
    tau_arr = np.cumsum(tau)
    mu0 = float(to_light[2])
    phi0 = math.atan2(-to_light[1], -to_light[0]) % (2 * math.pi)  # the beam's direction of propagation
    ground = _colour(medium.get("ground_albedo", 0.1))[channel]
    result = pydisort(tau_arr, omega, streams, chi, mu0, irradiance, phi0, NLeg=streams, NFourier=streams,
                      f_arr=chi[:, streams], NT_cor=True, BDRF_Fourier_modes=[ground] if ground > 0 else [])
    u = subroutines.interpolate(result[-1], NT_cor="eval")
    camera_z = float(document["camera"]["position"][2])
    # The optical depth at the camera: the total less the bottom layer's part below camera_z (its density is
    # about constant over 2 m).
    tau_camera = float(tau_arr[-1] - tau[-1] * camera_z / (z[-2] - z[-1]))
    k = document["render"].get("supersample", 1)
    d = pinhole_subpixel_directions(document["camera"], k).reshape(-1, 3)
    mu = -d[:, 2]  # the radiance seen along d propagates along −d
    phi = np.arctan2(-d[:, 1], -d[:, 0]) % (2 * math.pi)
    out = np.empty(len(d))
    chunk = 48  # u(μ, τ, φ) evaluates the outer product of its arguments: take its diagonal, a chunk at a time
    for i in range(0, len(d), chunk):
        block = np.asarray(u(mu[i:i + chunk], tau_camera, phi[i:i + chunk])).reshape(len(mu[i:i + chunk]), -1)
        out[i:i + chunk] = np.diagonal(block)
    camera = document["camera"]
    return out.reshape(camera["height"], camera["width"], k * k).mean(axis=-1)


def solve(document, streams=STREAMS):
    return np.stack([solve_channel(document, c, streams) for c in range(3)], axis=-1)


def relative_rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)) / np.sqrt(np.mean(b ** 2)))


def build(path, quick=False):
    REFS.mkdir(parents=True, exist_ok=True)
    for name, document in json.loads(Path(path).read_text()).items():
        canonical = json.dumps(document, sort_keys=True)
        target = REFS / f"{name}.npz"
        if target.exists() and str(np.load(target)["document"]) == canonical:
            print(name, "cached")
            continue
        start = time.perf_counter()
        streams = (STREAMS_QUICK, STREAMS) if quick else (STREAMS, STREAMS_CHECK)
        image = solve(document, streams[0])
        check = solve(document, streams[1])
        seconds = time.perf_counter() - start
        noise = relative_rmse(image, check)
        print(f"{name}: {streams[0]} vs {streams[1]} streams differ by {noise:.2e}, {seconds:.0f} s", flush=True)
        np.savez_compressed(target, document=np.array(canonical), radiance=check.astype(np.float32),
                            noise=np.array(noise), spp=np.array(0), seconds=np.array(seconds),
                            source=np.array("disort"))


def check():
    data = np.load(ROOT / "tests" / "data" / "plane_parallel_sky_reference.npz")
    for key in data.files:
        if not key.endswith("_document"):
            continue
        case = key[: -len("_document")]
        document = json.loads(str(data[key]))
        if document["camera"].get("kind", "pinhole") != "pinhole":
            continue
        reference = data[case + "_radiance"]
        noise = float(np.sqrt(data[case + "_variance"].mean()) / np.sqrt(np.mean(reference ** 2)))
        image = solve(document)
        print(f"{case}: DISORT vs path tracer {relative_rmse(image, reference):.4f} (path tracer noise "
              f"{noise:.4f}); means R, G, B "
              + ", ".join(f"{image[..., c].mean() / reference[..., c].mean() - 1:+.4f}" for c in range(3)))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenes", nargs="?", help="the JSON of {name: document} from --export-skies")
    parser.add_argument("--check", action="store_true")
    parser.add_argument("--quick", action="store_true", help="STREAMS streams checked against 24 (not 48)")
    args = parser.parse_args()
    if args.check:
        check()
    if args.scenes:
        build(args.scenes, args.quick)
    if not (args.check or args.scenes):
        sys.exit("nothing to do")
