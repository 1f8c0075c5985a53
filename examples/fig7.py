"""docs/fig7.png: the paper's Fig. 7 scenes (directional, point and spot light in a box fog), as the presets
render them (64 samples, blue-noise jitter, the blur demodulated by the light guide), above the same with the
paper's blur (depth term only, `light_sigma` removed), which smears the point light's peak and the edges.

    python examples/fig7.py [--out docs/fig7.png]

Each panel has its own automatic exposure (scatter_jax.io._images.auto_exposure) taken from the top row's render,
so the two rows of a column are exposed alike.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

import scatter_jax as sj
from scatter_jax.io._images import auto_exposure, to_srgb8

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("fig7a_directional", "fig7b_point", "fig7c_spot")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "fig7.png"))
    args = parser.parse_args()
    columns = []
    for name in NAMES:
        document = json.loads((ROOT / "data" / "scenes" / f"{name}.json").read_text())
        scene = sj.load_scene(document)
        guided = np.asarray(sj.render(scene), float)
        paper_blur = {k: v for k, v in document["render"]["blur"].items() if k != "light_sigma"}
        paper = np.asarray(sj.render(scene, blur=paper_blur), float)
        exposure = auto_exposure(guided)
        columns.append(np.concatenate([to_srgb8(guided, exposure), to_srgb8(paper, exposure)], axis=0))
    import imageio.v3 as iio

    iio.imwrite(args.out, np.concatenate(columns, axis=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
