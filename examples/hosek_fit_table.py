"""Physical parameters for the Hošek–Wilkie sky: fit the earth atmosphere's Mie β and g to HW skies.

For each turbidity and sun elevation, a fisheye camera 2 m above the ground sees the Hošek–Wilkie sky (the
target, pixels above the horizon only) and the project's spherical earth atmosphere (ρ fixed, ground albedo =
the model's albedo, 64 samples), single scattering (exposure `free` and `rgb`) or multiple scattering (the
default method; exposure `rgb`), in RGB mode and, on a subset of rows, in spectral mode (`--wavelengths`
wavelengths over 380–780 nm converted to linear sRGB); `fitting.fit` adjusts Mie β and g. Besides the whole
image's residual, each row gives the residual of three sky regions: within 10° of the sun, the horizon band
(view elevation below 10°, away from the sun) and the rest. Writes data/hosek_fit_table.csv (one row per
turbidity × elevation × scattering × mode × exposure; `--keep` keeps the rows of the CSV it does not
recompute) and docs/hosek_fit.png.

    python examples/hosek_fit_table.py                       # every row (about an hour on 2 cores)
    python examples/hosek_fit_table.py --scattering multiple --keep   # the multiple-scattering rows only
    python examples/hosek_fit_table.py --quick               # two turbidities, two elevations, RGB
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import fitting  # noqa: E402
import scatter_jax as sj  # noqa: E402
from fitting.targets import hosek_wilkie_target  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ALBEDO = 0.1
TURBIDITIES = (2, 3, 4, 6, 8)
ELEVATIONS_DEG = (5, 15, 30, 60)
# The spectral rows (multiple scattering, exposure rgb): three turbidities at a low and a high sun.
SPECTRAL_ROWS = ((2, 15), (4, 15), (8, 15), (2, 45), (4, 45), (8, 45))
SUN_REGION_DEG = 10.0  # "near the sun": within this angle of the sun's direction
HORIZON_BAND_DEG = 10.0  # "the horizon band": view elevation below this (and not near the sun)
COLUMNS = ("turbidity", "elevation_deg", "scattering", "wavelengths", "exposure", "beta", "g", "beta_std",
           "g_std", "relative_rmse", "rmse_near_sun", "rmse_horizon", "rmse_rest", "orders", "converged",
           "steps", "time_s")


def document_for(elevation_deg, size, samples, scattering="single", wavelengths=0, beta=None, g=None):
    e = math.radians(elevation_deg)
    mie = {}
    if beta is not None:
        mie = {"beta": float(beta), "phase": {"kind": "cornette_shanks", "g": float(g)}}
    render = {"samples": samples, "scattering": scattering}
    if wavelengths:
        render["spectral"] = {"wavelengths": int(wavelengths)}
    return {
        "camera": {"kind": "fisheye", "position": [0, 0, 2], "look_at": [0, 0, 10], "up": [0, 1, 0],
                   "fov_deg": 180, "width": size, "height": size},
        "media": [{"kind": "earth_atmosphere", "ground_albedo": ALBEDO, **({"mie": mie} if mie else {})}],
        "lights": [{"kind": "directional", "to_light": [0.0, math.cos(e), math.sin(e)]}],
        "render": render,
    }


def scene_for(elevation_deg, size, samples, scattering="single", wavelengths=0):
    return sj.load_scene(document_for(elevation_deg, size, samples, scattering, wavelengths))


def region_masks(scene, elevation_deg):
    """Boolean (H, W) masks of the pixels near the sun, in the horizon band and the rest (pixel centres)."""
    directions, _, _, _ = scene.camera.rays(1)
    d = np.asarray(directions, float)[:, :, 0, :]
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    e = math.radians(elevation_deg)
    sun = np.array([0.0, math.cos(e), math.sin(e)])
    near_sun = np.degrees(np.arccos(np.clip(d @ sun, -1.0, 1.0))) < SUN_REGION_DEG
    horizon = (np.degrees(np.arcsin(np.clip(d[..., 2], -1.0, 1.0))) < HORIZON_BAND_DEG) & ~near_sun
    return {"near_sun": near_sun, "horizon": horizon, "rest": ~near_sun & ~horizon}


def region_rmse(image, target, masks):
    """Relative RMSE of each region over the target's valid (above-horizon) pixels."""
    valid = np.all(np.isfinite(target), axis=-1)
    out = {}
    for name, mask in masks.items():
        m = mask & valid
        if not m.any():
            out[name] = float("nan")
            continue
        out[name] = float(np.sqrt(np.mean((image[m] - target[m]) ** 2)) / np.sqrt(np.mean(target[m] ** 2)))
    return out


def fit_row(turbidity, elevation, scattering, wavelengths, exposure, size, samples):
    scene = scene_for(elevation, size, samples, scattering, wavelengths)
    target = hosek_wilkie_target(f"hosek:turbidity={turbidity},albedo={ALBEDO}", scene)
    start = time.perf_counter()
    result = fitting.fit(scene, target, ("beta", "g"), exposure=exposure,
                         init={"beta": 4e-6 * turbidity, "g": 0.75}, max_steps=60)
    seconds = time.perf_counter() - start
    fitted = sj.load_scene(document_for(elevation, size, samples, scattering, wavelengths,
                                        result.params["beta"], result.params["g"]))
    image = np.asarray(sj.render(fitted), float)
    if result.exposure:
        image = image * np.asarray(result.exposure, float)
    regions = region_rmse(image, np.asarray(target, float), region_masks(scene, elevation))
    return {"turbidity": turbidity, "elevation_deg": elevation, "scattering": scattering,
            "wavelengths": wavelengths, "exposure": exposure, "beta": result.params["beta"],
            "g": result.params["g"], "beta_std": result.std["beta"], "g_std": result.std["g"],
            "relative_rmse": result.relative_rmse[0], "rmse_near_sun": regions["near_sun"],
            "rmse_horizon": regions["horizon"], "rmse_rest": regions["rest"],
            "orders": "" if result.orders is None else " ".join(str(o) for o in np.ravel(result.orders)),
            "converged": result.converged, "steps": result.steps, "time_s": seconds}


def _key(row):
    return (int(row["turbidity"]), int(float(row["elevation_deg"])), row["scattering"],
            int(row.get("wavelengths") or 0), row["exposure"])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scattering", choices=("single", "multiple", "all"), default="all")
    parser.add_argument("--wavelengths", type=int, default=8, help="wavelengths of the spectral rows (0: none)")
    parser.add_argument("--keep", action="store_true", help="keep the CSV's rows that are not recomputed")
    parser.add_argument("--size", type=int, default=32, help="fisheye image size (pixels)")
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--csv", default=str(ROOT / "data" / "hosek_fit_table.csv"))
    parser.add_argument("--plot", default=str(ROOT / "docs" / "hosek_fit.png"))
    args = parser.parse_args()
    turbidities = (2, 8) if args.quick else TURBIDITIES
    elevations = (15, 45) if args.quick else ELEVATIONS_DEG
    jobs = []
    for elevation in elevations:
        for turbidity in turbidities:
            if args.scattering in ("single", "all"):
                jobs += [(turbidity, elevation, "single", 0, exposure) for exposure in ("free", "rgb")]
            if args.scattering in ("multiple", "all"):
                jobs.append((turbidity, elevation, "multiple", 0, "rgb"))
    if args.scattering in ("multiple", "all") and args.wavelengths and not args.quick:
        jobs += [(t, e, "multiple", args.wavelengths, "rgb") for t, e in SPECTRAL_ROWS]
    kept = []
    if args.keep and Path(args.csv).exists():
        with open(args.csv, newline="") as f:
            recomputed = {_key(dict(zip(("turbidity", "elevation_deg", "scattering", "wavelengths", "exposure"),
                                        job))) for job in jobs}
            kept = [r for r in csv.DictReader(f) if _key(r) not in recomputed]
    rows = []
    for job in jobs:
        rows.append(fit_row(*job, args.size, args.samples))
        print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    table = sorted(kept + rows, key=lambda r: (r["scattering"], int(r.get("wavelengths") or 0), r["exposure"],
                                              int(float(r["elevation_deg"])), int(r["turbidity"])))
    Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(COLUMNS), restval="")
        writer.writeheader()
        writer.writerows(table)
    summarise(table)
    plot(table, args.plot)
    print(f"wrote {args.csv} and {args.plot}")


def summarise(rows):
    """Median and worst residual of each (scattering, mode, exposure) group, whole image and by region."""
    groups = {}
    for r in rows:
        groups.setdefault((r["scattering"], int(r.get("wavelengths") or 0), r["exposure"]), []).append(r)
    for (scattering, wavelengths, exposure), sel in sorted(groups.items()):
        mode = f"spectral {wavelengths}" if wavelengths else "rgb"
        parts = []
        for column in ("relative_rmse", "rmse_near_sun", "rmse_horizon", "rmse_rest"):
            values = [float(r[column]) for r in sel if r.get(column) not in ("", None)]
            values = [v for v in values if np.isfinite(v)]
            if values:
                parts.append(f"{column} median {100 * np.median(values):.1f}% worst {100 * max(values):.1f}%")
        print(f"{scattering}, {mode}, exposure {exposure}, {len(sel)} rows: " + "; ".join(parts))


def plot(rows, path):
    rows = [r for r in rows if not int(r.get("wavelengths") or 0)]
    elevations = sorted({int(float(r["elevation_deg"])) for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    styles = {("single", "free"): "o:", ("single", "rgb"): "s--", ("multiple", "rgb"): "D-"}
    for (scattering, exposure), style in styles.items():
        for elevation in elevations:
            sel = sorted((r for r in rows if r["exposure"] == exposure and r["scattering"] == scattering
                          and int(float(r["elevation_deg"])) == elevation), key=lambda r: int(r["turbidity"]))
            if not sel:
                continue
            label = f"sun {elevation}°, {scattering}, exposure {exposure}"
            turb = [int(r["turbidity"]) for r in sel]
            axes[0].plot(turb, [float(r["beta"]) * 1e6 for r in sel], style, label=label)
            axes[1].plot(turb, [float(r["g"]) for r in sel], style)
            axes[2].plot(turb, [100 * float(r["relative_rmse"]) for r in sel], style)
    axes[0].set_ylabel("fitted Mie β at sea level (10⁻⁶ m⁻¹)")
    axes[1].set_ylabel("fitted Cornette–Shanks g")
    axes[2].set_ylabel("residual relative RMSE (%)")
    for ax in axes:
        ax.set_xlabel("Hošek–Wilkie turbidity")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.suptitle("Earth atmosphere fitted to Hošek–Wilkie skies (fisheye, 2 m up; RGB rows)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main()
