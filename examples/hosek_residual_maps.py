"""Residual maps of the multiple-scattering Hošek–Wilkie fits: where on the sky the fitted atmosphere and HW differ.

For six rows of `data/hosek_fit_table.csv` (turbidity 2, 4, 8; sun at 15° and 60°; multiple scattering, RGB,
exposure `rgb`) the fitted atmosphere is rendered again through the table's fisheye camera, each channel
scaled by its least-squares exposure against the HW target (the fit's `rgb` nuisance, recomputed here in
closed form), and the map of (render − HW) / HW in luminance is drawn with the 10° circle around the sun and
the 10° horizon band of the table's regions. Writes docs/hosek_residual_maps.png.

    python examples/hosek_residual_maps.py
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import hosek_fit_table as T  # noqa: E402  (examples/ is on sys.path when this runs as a script)
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax as sj  # noqa: E402
from fitting.targets import hosek_wilkie_target  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
ROWS = ((2, 15), (4, 15), (8, 15), (2, 60), (4, 60), (8, 60))
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # linear sRGB (Rec. 709) luminance weights


def main():
    rows = {(int(r["turbidity"]), int(float(r["elevation_deg"]))): r
            for r in csv.DictReader((ROOT / "data" / "hosek_fit_table.csv").open())
            if r["scattering"] == "multiple" and int(r["wavelengths"] or 0) == 0 and r["exposure"] == "rgb"}
    fig, axes = plt.subplots(2, 3, figsize=(10.5, 7.2), squeeze=False)
    for ax, (turbidity, elevation) in zip(axes.ravel(), ROWS):
        row = rows[(turbidity, elevation)]
        scene = sj.load_scene(T.document_for(elevation, 32, 64, "multiple", 0, float(row["beta"]),
                                             float(row["g"])))
        target = np.asarray(hosek_wilkie_target(f"hosek:turbidity={turbidity},albedo={T.ALBEDO}", scene), float)
        image = np.asarray(sj.render(scene), float)
        valid = np.all(np.isfinite(target), axis=-1)
        exposure = (np.sum(image[valid] * target[valid], axis=0) / np.sum(image[valid] ** 2, axis=0))
        image = image * exposure
        relative = np.full(valid.shape, np.nan)
        relative[valid] = (image[valid] @ LUMINANCE) / (target[valid] @ LUMINANCE) - 1.0
        shown = ax.imshow(relative, cmap="RdBu_r", vmin=-0.3, vmax=0.3, origin="upper")
        masks = T.region_masks(scene, elevation)
        for name, colour in (("near_sun", "k"), ("horizon", "0.4")):
            ax.contour(masks[name].astype(float), levels=[0.5], colors=colour, linewidths=0.8)
        ax.set_title(f"T = {turbidity}, sun {elevation}°: residual {float(row['relative_rmse']):.1%}\n"
                     f"horizon band {float(row['rmse_horizon']):.1%}, near the sun "
                     f"{float(row['rmse_near_sun']):.1%}", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(shown, ax=axes, shrink=0.6, label="(fitted render − Hošek–Wilkie) / Hošek–Wilkie, luminance")
    fig.suptitle("Multiple-scattering earth atmosphere fitted to Hošek–Wilkie skies (fisheye, zenith at the "
                 "centre; black: 10° around the sun, grey: the horizon band)", fontsize=9)
    out = ROOT / "docs" / "hosek_residual_maps.png"
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
