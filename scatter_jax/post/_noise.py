"""Jitter textures for the paper's jittered sampling (sec. III.D, Fig. 6): Bayer, white and blue noise.

Blue noise is a threshold matrix made by void-and-cluster (Ulichney 1993, "The void-and-cluster method for
dither array generation"): its values in [0, 1) are spread so that low spatial frequencies carry little
energy, which a blur removes better than white noise. It is generated deterministically, once, and cached
in `scatter_jax/_data/blue_noise_64.npy`. A frame index shifts it by the golden ratio (R1 sequence) so that the offsets
of consecutive frames of a time-lapse are decorrelated without flicker.
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

import numpy as np

# Package data (`scatter_jax/_data/`): read, never written, so an installed wheel works read-only.
BLUE_NOISE_PATH = Path(str(resources.files("scatter_jax") / "_data" / "blue_noise_64.npy"))
GOLDEN_RATIO_CONJUGATE = 0.6180339887498949

# Ordered dither (Bayer 1973), 4×4.
BAYER_4 = np.array([[0, 8, 2, 10], [12, 4, 14, 6], [3, 11, 1, 9], [15, 7, 13, 5]], float)


def _gaussian_kernel(size, sigma):
    offsets = np.minimum(np.arange(size), size - np.arange(size))  # toroidal distance
    g = np.exp(-(offsets ** 2) / (2 * sigma * sigma))
    return np.outer(g, g)


def void_and_cluster(size: int = 64, sigma: float = 1.5, seed: int = 0) -> np.ndarray:
    """A (size, size) blue-noise threshold matrix with values (rank + 0.5)/size² in (0, 1)."""
    rng = np.random.default_rng(seed)
    n = size * size
    kernel = _gaussian_kernel(size, sigma)
    kernel_f = np.fft.rfft2(kernel)

    def energy(pattern):
        return np.fft.irfft2(np.fft.rfft2(pattern) * kernel_f, s=pattern.shape)

    def shifted_kernel(index):
        i, j = divmod(index, size)
        return np.roll(np.roll(kernel, i, axis=0), j, axis=1).ravel()

    # Initial binary pattern: ~10% ones, relaxed until the tightest cluster is the largest void.
    ones = int(0.1 * n)
    pattern = np.zeros(n, bool)
    pattern[rng.choice(n, ones, replace=False)] = True
    field = energy(pattern.reshape(size, size).astype(float)).ravel()
    for _ in range(10 * n):
        cluster = int(np.argmax(np.where(pattern, field, -np.inf)))
        pattern[cluster] = False
        field -= shifted_kernel(cluster)
        void = int(np.argmin(np.where(pattern, np.inf, field)))
        pattern[void] = True
        field += shifted_kernel(void)
        if void == cluster:
            break
    ranks = np.zeros(n, int)
    # Phase 1: remove ones from the tightest clusters, ranks ones−1 … 0.
    work, work_field = pattern.copy(), field.copy()
    for rank in range(ones - 1, -1, -1):
        cluster = int(np.argmax(np.where(work, work_field, -np.inf)))
        work[cluster] = False
        work_field -= shifted_kernel(cluster)
        ranks[cluster] = rank
    # Phases 2 and 3: fill the largest voids, ranks ones … n−1.
    work, work_field = pattern.copy(), field.copy()
    for rank in range(ones, n):
        void = int(np.argmin(np.where(work, np.inf, work_field)))
        work[void] = True
        work_field += shifted_kernel(void)
        ranks[void] = rank
    return ((ranks + 0.5) / n).reshape(size, size)


@functools.lru_cache(maxsize=1)
def blue_noise() -> np.ndarray:
    """The project's 64×64 blue-noise matrix, shipped as package data (`void_and_cluster()`, seed 0); generated
    in memory (never written into the installed package) only if a stripped install lacks the file."""
    if BLUE_NOISE_PATH.exists():
        return np.load(BLUE_NOISE_PATH)
    return void_and_cluster()


def jitter_texture(kind: str, height: int, width: int, seed: int = 0, frame: int = 0) -> np.ndarray:
    """Per-pixel offsets in [0, 1) (the fraction of a step where a pixel samples), tiled over the image."""
    if kind == "none":
        return np.full((height, width), 0.5)
    if kind == "white":
        return np.random.default_rng([seed, frame]).random((height, width))
    if kind == "bayer":
        tile = (BAYER_4 + 0.5) / 16.0
    elif kind == "blue":
        tile = blue_noise()
    else:
        raise ValueError(f"render.jitter: unknown kind {kind!r}")
    reps = (height // tile.shape[0] + 1, width // tile.shape[1] + 1)
    texture = np.tile(tile, reps)[:height, :width]
    return np.mod(texture + frame * GOLDEN_RATIO_CONJUGATE, 1.0)
