"""The colour-synthesis stage (the paper's Eq. 25–27), paper curves against the physical alternative:
docs/composite.png.

data/scenes/default.json (earth atmosphere, ground fog) through a day (21 June, 45° N, UTC+1), each time
rendered three ways: the physical render alone, `"composite": {"mode": "paper"}` (the paper's artistic
ambient and sun curves) and `"composite": {"mode": "physical"}` (the sun's colour from the transmittance
toward it, the ambient from the sky's irradiance), with the same blend (α = 0.5, threshold l = 150 m). One
exposure for the whole figure (the physical noon frame's), so that brightness compares across it. Each row
is one compiled render: the times only change traced numbers (`sequence.scene_at`).

    python examples/composite_figure.py            # about a minute on 2 CPU cores
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TIMES = ("05:30", "08:00", "12:30", "19:30")
BLEND = {"alpha": 0.5, "threshold_m": 150.0, "height_total_m": 300.0, "fog_centre": [0.0, 600.0, 30.0]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=90)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--output", type=Path, default=ROOT / "docs" / "composite.png")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax import io
    from scatter_jax.lights import _solar as solar
    from scatter_jax.pipeline._sequence import scene_at
    from scatter_jax.schema._schema import Section

    base = json.loads((ROOT / "data" / "scenes" / "default.json").read_text())
    base["camera"].update(width=args.width, height=args.height)
    base["render"].update(samples=args.samples, jitter="blue")
    base["time"] = {"local": TIMES[0], "date": "2026-06-21", "latitude_deg": 45.0, "longitude_deg": 7.5,
                    "utc_offset_h": 1.0}
    rows = [("physical render (no composite)", None), ("paper curves (Eq. 25–27)", {"mode": "paper", **BLEND}),
            ("physical colours", {"mode": "physical", **BLEND})]
    images, seconds = [], []
    start = time.perf_counter()
    for _, composite in rows:
        document = copy.deepcopy(base)
        if composite is not None:
            document["composite"] = composite
        scene = sj.load_scene(document, dtype=jnp.float32)
        row = []
        for local in TIMES:
            t0 = time.perf_counter()
            layers = sj.render_layers(scene_at(scene, solar.parse_clock(local)))
            row.append(np.asarray(jax.block_until_ready(layers["radiance"]), np.float64))
            seconds.append(time.perf_counter() - t0)
        images.append(row)
    total = time.perf_counter() - start
    exposure = io.auto_exposure(images[0][TIMES.index("12:30")])
    clock = solar.parse_time_section(Section(copy.deepcopy(base["time"]), "time"))

    fig, axes = plt.subplots(len(rows), len(TIMES), figsize=(2.6 * len(TIMES) + 0.6, 1.75 * len(rows) + 0.5),
                             squeeze=False, gridspec_kw={"wspace": 0.04, "hspace": 0.12, "left": 0.08,
                                                         "right": 0.995, "top": 0.86, "bottom": 0.02})
    for r, (label, _) in enumerate(rows):
        for c, local in enumerate(TIMES):
            ax = axes[r, c]
            ax.imshow(io.to_srgb8(images[r][c], exposure), interpolation="nearest", aspect="auto")
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                elevation = float(clock.elevation_deg(solar.parse_clock(local)))
                ax.set_title(f"{local} (sun {elevation:+.1f}°)", fontsize=8)
            if c == 0:
                ax.set_ylabel(label, fontsize=7.5, wrap=True)
    fig.suptitle(f"Colour synthesis on default.json, {args.width}×{args.height}, {args.samples} samples, one "
                 f"exposure; {total:.0f} s for 12 renders (3 compilations)", fontsize=8.5)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.output, dpi=120)
    print(f"wrote {args.output} in {total:.1f} s (median frame {np.median(seconds):.2f} s)")


if __name__ == "__main__":
    main()
