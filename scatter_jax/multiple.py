r"""Multiple scattering: the options of `render.multiple` and the field every method builds.

With `render.scattering: "multiple"` the view march's source gains the light scattered more than once,
$S_{ms}(\mathbf x, \boldsymbol\omega) = \sum_c \beta_c\rho_c(\mathbf x)\int p_c\,L_{ms}\,d\omega'$ — the sum of the orders
v ≥ 2 of the paper's Eq. 7–9 — which the ray then integrates exactly as the single-scattering source.

A method is built once per frame from the scene's traced numbers (before the rays are marched: its tables are
constants of the march) and answers one question per march sample, `source(position, direction, densities)`.
Which method serves which medium, its grid and its number of orders are static: they are decided when the scene
is loaded, so a fit or an MCMC run that varies β, g, ρ compiles once.

- `"segmented"`: the paper's sec. III.B, voxels of averaged density gathering order v − 1 from their neighbours
  (`multiple_segmented`).
- `"lut"`: Hillaire 2020's isotropic multiple-scattering table with the geometric series 1/(1 − f_ms)
  (`multiple_lut`).
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax.numpy as jnp

MULTIPLE_METHODS = ("segmented", "lut")


@dataclass(frozen=True)
class MultipleOptions:
    """The `render.multiple` section; all static (changing one recompiles).

    `orders`: the highest order of scattering included (2 = single + one more); 0 picks it from the scene's
    optical thickness and albedo when the scene is loaded (stop when the next order adds less than
    `tolerance` of the radiance so far). `grid`: voxels per axis of the segmented method's grid. `neighbours`:
    the paper's M, how many voxels (the nearest first) a voxel gathers from; 0 = all of them.
    `directions`: directions of the LUT method's sphere integrals (Hillaire uses 64).
    """

    method: str = "segmented"
    orders: int = 0
    grid: int = 16
    neighbours: int = 0
    tolerance: float = 0.01
    directions: int = 64


class MultipleSource(eqx.Module):
    """What the view march asks of a multiple-scattering method (see the module docstring)."""

    def source(self, position, direction, densities):
        r"""Radiance scattered into `-direction`... per metre of ray: the in-scattered radiance of orders ≥ 2
        toward the camera, $\sum_c \beta_c\rho_c\int p_c(\ldots)L_{ms}\,d\omega'$ (c,), in the lights' units per sr
        per m. `direction` is the view ray's (from the camera); `densities` the media's density tuples at
        `position`, as the march computed them."""
        raise NotImplementedError


class SumOfSources(MultipleSource):
    """Several methods' sources added (one a medium, or one a light)."""

    parts: tuple

    def source(self, position, direction, densities):
        total = 0.0
        for part in self.parts:
            total = total + part.source(position, direction, densities)
        return total


def prepare_multiple(scene, media) -> MultipleSource | None:
    """The multiple-scattering source of a scene (None under single scattering or where no medium needs one).

    `media` are the prepared media (`Medium.prepare()`), in the scene's order. Called inside the jitted render.
    """
    if scene.options.scattering != "multiple":
        return None
    from . import multiple_lut, multiple_segmented

    options = scene.options.multiple
    parts = []
    parts.extend(multiple_segmented.build(scene, media, options))
    parts.extend(multiple_lut.build(scene, media, options))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else SumOfSources(tuple(parts))
