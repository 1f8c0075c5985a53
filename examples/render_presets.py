"""Render the paper's Fig. 8 (town), Fig. 10 (street lamps at ρ = 0, 0.1, 0.3, 0.5) and Fig. 12 (room lit
through a window) presets to docs/fig8.png, docs/fig10.png and docs/fig12.png.

    .venv/bin/python examples/render_presets.py [--out docs] [--only fig8,fig10,fig12]

The ρ sweep changes only a traced number (the fog's `rho`), so its four renders share one compilation. Each
panel is tone-mapped with the same exposure (the ρ = 0.3 render's automatic one), so the panels compare.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import scatter_jax
from scatter_jax import io

SCENES = Path(__file__).resolve().parent.parent / "data" / "scenes"
RHOS = (0.0, 0.1, 0.3, 0.5)


def _render(scene):
    start = time.perf_counter()
    image = np.asarray(jax.block_until_ready(scatter_jax.render(scene)))
    return image, time.perf_counter() - start


def _labelled_row(images, gap=4):
    height = images[0].shape[0]
    spacer = np.zeros((height, gap, 3), images[0].dtype)
    parts = []
    for k, image in enumerate(images):
        parts.append(image)
        if k < len(images) - 1:
            parts.append(spacer)
    return np.concatenate(parts, axis=1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "docs"))
    parser.add_argument("--only", default="fig8,fig10,fig12")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = set(args.only.split(","))

    for name, file in (("fig8", "fig8_town.json"), ("fig12", "fig12_room.json")):
        if name not in wanted:
            continue
        image, seconds = _render(scatter_jax.load_scene(SCENES / file))
        io.write_png(out / f"{name}.png", image, None)
        print(f"{name}: {file} {image.shape[1]}x{image.shape[0]} in {seconds:.1f} s (incl. compilation)")

    if "fig10" in wanted:
        scene = scatter_jax.load_scene(SCENES / "fig10_street.json")
        images = []
        for rho in RHOS:
            swept = eqx.tree_at(lambda s: s.media[0].rho, scene, jnp.asarray(rho, scene.media[0].rho.dtype))
            image, seconds = _render(swept)
            images.append(image)
            print(f"fig10: rho = {rho} in {seconds:.1f} s, mean radiance {image.mean():.4g}")
        # One exposure for all panels (the ρ = 0.3 render's automatic one), so brightness compares across ρ.
        exposure = io.auto_exposure(images[RHOS.index(0.3)])
        io.write_png(out / "fig10.png", _labelled_row(images), exposure)
        print(f"fig10: exposure {exposure:.3g} for all panels")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
