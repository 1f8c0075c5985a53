"""Physical parameters for the Hošek–Wilkie sky: fit the earth atmosphere's Mie β and g to HW skies.

For each turbidity and sun elevation, a fisheye camera 2 m above the ground sees the Hošek–Wilkie sky (the
target, pixels above the horizon only) and the project's spherical earth atmosphere (single scattering,
ρ fixed, ground albedo = the model's albedo, exposure `free` or `rgb`); `fitting.fit` adjusts Mie β and g.
Writes data/hosek_fit_table.csv and docs/hosek_fit.png (β against turbidity, and the residual).

    python examples/hosek_fit_table.py            # the full table (about 10–20 minutes on 2 cores)
    python examples/hosek_fit_table.py --quick    # two turbidities, two elevations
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

import fitting  # noqa: E402
import scatter_jax as sj  # noqa: E402
from fitting.targets import hosek_wilkie_target  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ALBEDO = 0.1


def scene_for(elevation_deg, size, samples):
    e = math.radians(elevation_deg)
    return sj.load_scene({
        "camera": {"kind": "fisheye", "position": [0, 0, 2], "look_at": [0, 0, 10], "up": [0, 1, 0],
                   "fov_deg": 180, "width": size, "height": size},
        "media": [{"kind": "earth_atmosphere", "ground_albedo": ALBEDO}],
        "lights": [{"kind": "directional", "to_light": [0.0, math.cos(e), math.sin(e)]}],
        "render": {"samples": samples, "scattering": "single"},
    })


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--size", type=int, default=32, help="fisheye image size (pixels)")
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--csv", default=str(ROOT / "data" / "hosek_fit_table.csv"))
    parser.add_argument("--plot", default=str(ROOT / "docs" / "hosek_fit.png"))
    args = parser.parse_args()
    turbidities = (2, 8) if args.quick else (2, 3, 4, 6, 8)
    elevations = (15, 45) if args.quick else (5, 15, 30, 60)
    rows = []
    for elevation in elevations:
        scene = scene_for(elevation, args.size, args.samples)
        for turbidity in turbidities:
            target = hosek_wilkie_target(f"hosek:turbidity={turbidity},albedo={ALBEDO}", scene)
            for exposure in ("free", "rgb"):
                start = time.perf_counter()
                result = fitting.fit(scene, target, ("beta", "g"), exposure=exposure,
                                     init={"beta": 4e-6 * turbidity, "g": 0.75}, max_steps=60)
                rows.append({"turbidity": turbidity, "elevation_deg": elevation, "scattering": "single",
                             "exposure": exposure, "beta": result.params["beta"], "g": result.params["g"],
                             "beta_std": result.std["beta"], "g_std": result.std["g"],
                             "relative_rmse": result.relative_rmse[0], "converged": result.converged,
                             "steps": result.steps, "time_s": time.perf_counter() - start})
                print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for exposure, marker in (("free", "o"), ("rgb", "s")):
        for elevation in elevations:
            sel = [r for r in rows if r["exposure"] == exposure and r["elevation_deg"] == elevation]
            label = f"sun {elevation}°, exposure {exposure}"
            axes[0].plot([r["turbidity"] for r in sel], [r["beta"] * 1e6 for r in sel], marker=marker, label=label)
            axes[1].plot([r["turbidity"] for r in sel], [r["g"] for r in sel], marker=marker)
            axes[2].plot([r["turbidity"] for r in sel], [100 * r["relative_rmse"] for r in sel], marker=marker)
    axes[0].set_ylabel("fitted Mie β at sea level (10⁻⁶ m⁻¹)")
    axes[1].set_ylabel("fitted Cornette–Shanks g")
    axes[2].set_ylabel("residual relative RMSE (%)")
    for ax in axes:
        ax.set_xlabel("Hošek–Wilkie turbidity")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6)
    fig.suptitle("Single-scattering earth atmosphere fitted to Hošek–Wilkie skies (fisheye, 2 m up)")
    fig.tight_layout()
    Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.plot, dpi=110)
    print(f"wrote {args.csv} and {args.plot}")


if __name__ == "__main__":
    main()
