r"""The interface every multiple-scattering method implements, and the options of `render.multiple`.

A method is built once per frame from the scene's traced numbers (before the rays are marched: its tables are
constants of the march) and answers one question per march sample, `source(position, direction, densities)`
(all of a ray's samples at once: `ray_source`); a method may add a per-ray part after the march for the whole
frame (`frame_correction`, called by the render with every view ray). This module imports nothing else of
`scatter_jax.multiple`: the methods (`_lut`, `_segmented`, `_skylight`) depend on it, and `_methods` on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import equinox as eqx
import jax

MULTIPLE_METHODS = ("segmented", "lut")


@dataclass(frozen=True)
class MultipleOptions:
    """The `render.multiple` section; all static (changing one recompiles).

    `orders`: the highest order of scattering included (2 = single + one more); 0 picks it from the scene's
    optical thickness and albedo when the scene is loaded (stop when the next order adds less than
    `tolerance` of the radiance so far), and again by a fit or an MCMC run for the range it may visit
    (`resolve_orders_over`, `fitting.structure`). `grid`: voxels per axis of the segmented method's grid and of
    the lut method's voxel table; 0 chooses by the medium (`medium_grid`: 16 for a homogeneous box, whose
    orders are FFT convolutions, 8 for a grid fog and a lamp's region, whose gathers cost grid⁶). `neighbours`:
    the paper's M, how many voxels (the nearest first) a voxel gathers from; 0 = all of them.
    `directions`: directions of the LUT method's sphere integrals (Hillaire uses 64). `tail`: add the orders
    beyond the highest (segmented method: their isotropic part summed exactly, the rest as the geometric
    series of the last two orders' ratio; false: the orders up to `orders` exactly, as the error report's
    per-order columns).

    Defaults: the segmented method on a 16³ grid (a box; 8³ for a grid fog) gathering from all voxels, orders resolved to a tolerance
    of 3%, with the geometric tail. Measured on the validation campaign's 32 drawn scenes
    (docs/multiple_validation.md): median 1.6%, 90th percentile 4.6%, worst 27% relative RMSE against the path
    tracer, Mitsuba and DISORT; the forward-peaked boxes (a CS 0.83 slab: 27%; HG ≥ 0.8 seen toward the light:
    14–16%) are the failures, and loading warns beyond the range (`multiple_segmented.range_warnings`).
    """

    method: str = "segmented"
    orders: int = 0
    grid: int = 0
    neighbours: int = 0
    tolerance: float = 0.03
    directions: int = 64
    tail: bool = True
    # Per medium (the scene's order), the highest order `orders: 0` resolved to when the scene was loaded
    # (`resolve_orders`); empty before that. Not a scene key.
    resolved: tuple = ()
    # Per medium, per light: the same for the segmented method's regions of unbounded fog lit by a
    # positional light (`multiple_segmented.region_box`); 1 where none is built. Not a scene key.
    resolved_regions: tuple = ()


class MultipleSource(eqx.Module):
    """What the view march asks of a multiple-scattering method (see the module docstring)."""

    def source(self, position, direction, densities):
        r"""Radiance scattered into `-direction`... per metre of ray: the in-scattered radiance of orders ≥ 2
        toward the camera, $\sum_c \beta_c\rho_c\int p_c(\ldots)L_{ms}\,d\omega'$ (c,), in the lights' units per sr
        per m. `direction` is the view ray's (from the camera); `densities` the media's density tuples at
        `position`, as the march computed them."""
        raise NotImplementedError

    def ray_source(self, positions, direction, densities):
        """`source` at all of one view ray's samples at once: positions (n, 3), densities the media's density
        tuples with a leading axis n; (n, c). A method may do per-ray work once here."""
        return jax.vmap(lambda x, rho: self.source(x, direction, rho))(positions, densities)

    def view_intervals(self, origin, direction) -> tuple:
        """(t0, t1) stretches of a view ray that the march must sample (as finely as a medium) because the
        source lives there and no medium's or light's interval covers it finely: () by default (a bounded
        medium's interval is its own); a region of an unbounded fog returns its box's."""
        return ()

    def ground_irradiance(self, position, normal):
        """Irradiance (c,) that the light of orders ≥ 1 (the sky's, not the lights' own) gives the ground at
        `position`, of unit `normal`, in the lights' irradiance units; 0.0 where a method lights no ground
        (the default)."""
        return 0.0

    def frame_correction(self, media, origin, directions, t_start, t_end, chunk):
        """Radiance (rays, c) a method adds to a frame's view rays (directions (rays, 3), all from `origin`,
        marched over [t_start, t_end]) after their march, or 0.0 where it adds none (the default): a per-ray
        part of the source that the march's samples do not resolve. Outside the vmapped march, so that a
        method can skip it for the whole frame (a `lax.cond`) where it is zero."""
        return 0.0


class SumOfSources(MultipleSource):
    """Several methods' sources added (one a medium, or one a light)."""

    parts: tuple

    def source(self, position, direction, densities):
        total = 0.0
        for part in self.parts:
            total = total + part.source(position, direction, densities)
        return total

    def ray_source(self, positions, direction, densities):
        total = 0.0
        for part in self.parts:
            total = total + part.ray_source(positions, direction, densities)
        return total

    def view_intervals(self, origin, direction):
        return tuple(interval for part in self.parts for interval in part.view_intervals(origin, direction))

    def ground_irradiance(self, position, normal):
        total = 0.0
        for part in self.parts:
            total = total + part.ground_irradiance(position, normal)
        return total

    def frame_correction(self, media, origin, directions, t_start, t_end, chunk):
        total = 0.0
        for part in self.parts:
            total = total + part.frame_correction(media, origin, directions, t_start, t_end, chunk)
        return total


# Orders for a bounded medium whose values cannot be looked at (a scene loaded under a trace).
DEFAULT_TRACED_ORDERS = 4

# Voxels per axis with `grid: 0`: a homogeneous box's segmented grid (its orders are convolutions applied by FFTs
# of (2·grid)³, its isotropic tail too), and every other grid (a grid fog's and a lamp region's pair gathers,
# whose cost grows as grid⁶; the lut method's voxel table; the skylight's box transmittance). Against the
# validation campaign's references (docs/multiple_validation.md) 16³ took the flat and thick boxes from 8.9–63%
# to 3–28% (the forward-peaked ones toward the light unchanged; 12³ and 10³ kept much less of it), at a cost:
# a directional box's 320×180 frame 3.4–4.7× the single-scattering march's time, against 1.4–1.6× on 8³.
BOX_GRID = 16
DEFAULT_GRID = 8


def medium_grid(options: MultipleOptions, medium) -> int:
    """Voxels per axis of the segmented method's grid over `medium` (a bounded medium or a lamp's region):
    `grid` where given, else `BOX_GRID` for a homogeneous box and `DEFAULT_GRID` for the others. Static: it
    depends on the medium's kind alone, never on its values, so a fit keeps it wherever β, g, ρ go."""
    if options.grid > 0:
        return options.grid
    return DEFAULT_GRID if (medium.is_heterogeneous or medium.confined) else BOX_GRID


def table_grid(options: MultipleOptions) -> int:
    """Voxels per axis of the lut method's voxel table and of the skylight's box transmittance."""
    return options.grid if options.grid > 0 else DEFAULT_GRID



def region_orders(options: MultipleOptions, index: int, light_index: int) -> int:
    """The highest order to build for the region of medium `index` lit by light `light_index`: the resolved
    one, else as `medium_orders`."""
    if index < len(options.resolved_regions) and light_index < len(options.resolved_regions[index]):
        return options.resolved_regions[index][light_index]
    return unresolved_orders(options)


def unresolved_orders(options: MultipleOptions) -> int:
    """The orders where none were resolved from values: `orders` if given, else `DEFAULT_TRACED_ORDERS`."""
    return options.orders if options.orders > 0 else DEFAULT_TRACED_ORDERS


def medium_orders(options: MultipleOptions, index: int) -> int:
    """The highest order to build for medium `index`: the resolved one, else `orders` (or, for a scene never
    resolved, `DEFAULT_TRACED_ORDERS` when `orders` is 0)."""
    if index < len(options.resolved):
        return options.resolved[index]
    return unresolved_orders(options)
