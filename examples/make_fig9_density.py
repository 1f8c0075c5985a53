"""The density grid of the Fig. 9 preset: banks of valley fog that hug the ground, made deterministically.

The paper's Fig. 9 shows fog that varies in space ("dynamic mountain fog") lit by a low sun. This script
writes `data/scenes/fig9_density.npy`, a node-centred grid (nx, ny, nz) = (32, 32, 10) of float32 for the
`grid_fog` medium of `data/scenes/fig9_grid_fog.json`: fractal value noise (four octaves of smoothly
interpolated random lattices from a fixed seed) shaped by a vertical falloff, so that the fog lies in
patches near the ground and thins out upward, with clear gaps between the banks. The result depends only
on the seed and the shape (numpy's PCG64 stream is stable across versions); the file is about 41 kB.

    python examples/make_fig9_density.py            # writes data/scenes/fig9_density.npy
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "data" / "scenes" / "fig9_density.npy"
SHAPE = (32, 32, 10)
SEED = 9


def _smooth_lattice(rng, shape, cells):
    """Random values on a coarse lattice of `cells` + 1 points per axis, upsampled to `shape` with
    smoothstep-weighted trilinear interpolation (value noise, period-free)."""
    lattice = rng.random(tuple(c + 1 for c in cells))
    axes = []
    for n, c in zip(shape, cells):
        x = np.linspace(0.0, c, n)
        i = np.minimum(np.floor(x).astype(int), c - 1)
        f = x - i
        axes.append((i, f * f * (3.0 - 2.0 * f)))
    (ix, fx), (iy, fy), (iz, fz) = axes
    out = np.zeros(shape)
    for dx in (0, 1):
        wx = (fx if dx else 1.0 - fx)[:, None, None]
        for dy in (0, 1):
            wy = (fy if dy else 1.0 - fy)[None, :, None]
            for dz in (0, 1):
                wz = (fz if dz else 1.0 - fz)[None, None, :]
                out += wx * wy * wz * lattice[np.ix_(ix + dx, iy + dy, iz + dz)]
    return out


def fog_density(shape=SHAPE, seed=SEED) -> np.ndarray:
    """The dimensionless density grid (float32, ≥ 0, peak about 1)."""
    rng = np.random.default_rng(seed)
    noise = np.zeros(shape)
    amplitude, total = 1.0, 0.0
    for octave in range(4):
        cells = (3 * 2 ** octave, 3 * 2 ** octave, max(1, 2 ** octave))
        noise += amplitude * _smooth_lattice(rng, shape, cells)
        total += amplitude
        amplitude *= 0.5
    noise /= total
    z = np.linspace(0.0, 1.0, shape[2])
    falloff = np.exp(-z / 0.3)[None, None, :]  # scale height: 30% of the box
    # Threshold the noise so that banks separate, then shape them vertically.
    banks = np.clip((noise - 0.42) / 0.3, 0.0, None) ** 1.5
    density = banks * falloff
    return (density / density.max()).astype(np.float32)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default=str(OUTPUT))
    args = parser.parse_args()
    density = fog_density()
    np.save(args.output, density)
    print(f"wrote {args.output}: shape {density.shape}, mean {density.mean():.3f}, "
          f"fraction > 0: {(density > 0).mean():.2f}")


if __name__ == "__main__":
    main()
