r"""Skylight: bounded fog under an earth atmosphere (or in a height fog) is lit by the sky as well as the sun.

The sky's light is the radiance the layered media (atmosphere, height fog) scatter toward a point. Here it is
taken *isotropic*: its mean over directions at the point's altitude,
$\bar L_{sky}(\mathbf x) = \sum_l E_l\,\Psi_{ms}(h, \mu_l)$, which is exactly what Hillaire's multiple-scattering
table holds (`multiple_lut.AltitudeLUT`: the mean over 4π of the radiance of orders ≥ 1 arriving at
altitude h, per unit irradiance, with the isotropic-phase assumption of Hillaire 2020 sec. 5.5). Its error
against the path tracer is measured in `tests/test_multiple_lut.py` and docs/multiple_scattering.md.

How it reaches each fog:

- a height fog is part of the altitude table's march, so the table's Ψ_ms at the fog's altitude already holds
  the sky's light on the fog (and the fog's on the air): nothing more is needed;
- a bounded fog with `render.multiple.method: "lut"` adds the sky's mean radiance at each direction's exit
  from the box inside its voxel table (`multiple_lut.build_voxel_lut`): attenuated by the box, scattered on by
  the table's series;
- a bounded fog under the segmented method gets `SkylightSource` (this module): the single scattering of the
  isotropic sky, $\sigma_s(\mathbf x)\,\bar L_{sky}(\mathbf x)\,\bar T(\mathbf x)$ with $\bar T$ the box's own
  transmittance from $\mathbf x$ to its boundary averaged over the sphere (a `grid`³ table at the voxel
  centres), so the inside of a thick box is not lit as if it were its surface. Orders ≥ 2 of the skylight
  inside the box are left out there.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from scatter_jax.multiple._lut import (
    SkyAverage,
    VoxelLUT,
    component_betas,
    component_cosines,
    component_seconds,
    fibonacci_sphere,
    in_scattered,
    voxel_centres,
)
from scatter_jax.multiple._source import MultipleSource, table_grid


def mean_box_transmittance(fog, grid: int, directions: int) -> VoxelLUT:
    r"""$\bar T$ (c,) at the `grid`³ voxel centres: the fog's own transmittance from the centre to the box's
    boundary, averaged over `directions` directions of a Fibonacci sphere (closed-form columns)."""
    dtype = fog.box_min.dtype
    sphere = jnp.asarray(fibonacci_sphere(directions), dtype)
    extinction = [beta + absorption for beta, absorption, _ in fog.components()]

    def entry(position):
        def one(direction):
            columns = fog.columns_toward(position, direction)
            return jnp.exp(-sum(k * column for k, column in zip(extinction, columns)))

        return jnp.mean(jax.vmap(one)(sphere), axis=0)

    centres = voxel_centres(fog.box_min, fog.box_max, grid).reshape(-1, 3)
    table = jax.lax.map(entry, centres, batch_size=256)
    return VoxelLUT(box_min=fog.box_min, box_max=fog.box_max, table=table.reshape(grid, grid, grid, -1))


class SkylightSource(MultipleSource):
    """Σ β ρ(x) (Ψ + 3 g₁ d·J)(x) T̄(x) for one bounded fog (`medium_index` in the scene's order)."""

    sky: SkyAverage
    shadow: VoxelLUT
    betas: tuple
    cosines: tuple
    seconds: tuple
    medium_index: int = eqx.field(static=True)

    def source(self, position, direction, densities):
        psi, first, second = self.sky.moments(position)
        scattered = in_scattered((self.betas,), (self.cosines,), (densities[self.medium_index],), psi, first,
                                 direction, second, (self.seconds,))
        return scattered * self.shadow.lookup(position)


def build(scene, media, options, sky: SkyAverage | None) -> list:
    """Skylight sources for the bounded fogs that the segmented method serves (none without a sky)."""
    if sky is None:
        return []
    return [SkylightSource(sky=sky, shadow=mean_box_transmittance(medium, table_grid(options), options.directions),
                           betas=component_betas(medium), cosines=component_cosines(medium),
                           seconds=component_seconds(medium), medium_index=index)
            for index, medium in enumerate(media) if medium.is_bounded]
