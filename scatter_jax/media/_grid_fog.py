r"""Non-uniform fog on a voxel grid (the paper's Fig. 9: fog whose density varies in space).

`GridFog` is a fog in an axis-aligned box $[\mathbf b_{min}, \mathbf b_{max}]$ whose dimensionless density
profile $\rho(\mathbf x)$ is the trilinear interpolation of a grid of non-negative values, zero outside the box:
$\sigma_s = \beta\,\rho_{fog}\,\rho(\mathbf x)$, $\sigma_a = a\,\rho_{fog}\,\rho(\mathbf x)$ (the paper's
$\beta_{sc} = \beta\rho$ after Eq. 4, with ρ_fog the scene's `rho`). A constant grid of ones is `BoxFog`.

**Node-centred.** `density[i, j, k]` is the profile at the grid *node*
$\mathbf b_{min} + (i, j, k) \odot (\mathbf b_{max} - \mathbf b_{min}) / (\mathbf n - 1)$: the first and last
nodes of each axis lie on the box's faces, so the profile is continuous inside the box and the box's faces
are where it ends (a grid with one node along an axis is constant along it). Unlike a cell-centred grid this
needs no rule for the half cell between the outermost cell centres and the faces.

**Columns toward the lights, exact.** Along a line the trilinear profile inside one cell is a product of three
linear functions of the distance t: a cubic. The column $\int\rho\,dt$ over a segment (the optical depth
in the transmittance of the paper's Eq. 3, over the extinction coefficient) is therefore integrated *exactly*
by splitting the segment at every grid plane it crosses and applying two-point Gauss–Legendre quadrature
(exact for cubics) to each piece. The number of pieces is static — the segment's two ends plus the $\sum_a (n_a - 2)$ interior grid
planes, crossed or not (planes the segment does not cross make zero-length pieces) — so the computation has a
fixed shape, is differentiable in β, ρ and in the density grid itself (a traced array: a fit may change it
without recompiling; only a new grid shape recompiles), and needs no step-size parameter. Its cost grows
with $n_x + n_y + n_z$ per light per view sample.

**Precomputed columns** (`light_columns: "precomputed"`, directional lights only). The render and the path
tracer hand the grid fog their directional lights (`attach_lights`, inside their jit); `prepare` then
integrates the exact column toward each light from every node of a grid `COLUMN_TABLE_REFINEMENT` times as
fine as the density's, and `columns_toward` interpolates it trilinearly: one lookup per sample instead of
$O(n_x + n_y + n_z)$, exact at the nodes, with the error of interpolating a function that varies on the scale
of a cell between them (a few per cent RMS in the column, under 1% in the image, tests/test_grid_fog.py).
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from scatter_jax.geometry._intersect import ray_box, safe_reciprocal
from scatter_jax.media._media import FOG_FIT_FIELDS, Medium, max_extinction
from scatter_jax.media._phase import Phase

# Two-point Gauss–Legendre nodes on [−1, 1] (weights 1, 1): exact for polynomials of degree ≤ 3.
_GAUSS_NODE = 1.0 / math.sqrt(3.0)

# Light-column table nodes per density cell and axis (`light_columns: "precomputed"`): the columns vary on
# the scale of a cell, so tables at the density's own nodes err by ~6% (RMS) for fog banks two cells wide;
# twice as fine errs ~4× less (O(h²)) for 8× the nodes (tests/test_grid_fog.py).
COLUMN_TABLE_REFINEMENT = 2


def _padded(grid):
    """The grid with every axis of one node repeated to two (constant along it): each axis then has cells."""
    for axis, n in enumerate(grid.shape):
        if n == 1:
            grid = jnp.concatenate([grid, grid], axis=axis)
    return grid


def corner_table(grid):
    """The 8 corner values of every cell, ((nx − 1)(ny − 1)(nz − 1), 8) (axes of one node count as two):
    a lookup then gathers one contiguous row instead of 8 scattered values (CPU gathers dominate the cost)."""
    grid = _padded(grid)
    corners = [grid[dx:grid.shape[0] - 1 + dx, dy:grid.shape[1] - 1 + dy, dz:grid.shape[2] - 1 + dz]
               for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    return jnp.stack(corners, axis=-1).reshape(-1, 8)


def _cells(shape, box_min, box_max, positions):
    """(cell row in `corner_table`, the cell's lower node index (…, 3) as floats, the position in node units
    (…, 3)) of each position, clamped into the box; the fraction inside the cell is the difference."""
    nodes = [max(n, 2) for n in shape]
    cells = jnp.asarray([n - 1 for n in nodes], positions.dtype)
    scaled = jnp.clip((positions - box_min) / (box_max - box_min), 0.0, 1.0) * cells
    lower = jnp.clip(jnp.floor(scaled), 0.0, cells - 1.0)
    index = lower.astype(jnp.int32)
    row = (index[..., 0] * (nodes[1] - 1) + index[..., 1]) * (nodes[2] - 1) + index[..., 2]
    return row, lower, scaled


def _blend(corners, fraction):
    """Trilinear blend of a cell's 8 corners (…, 8) (order: x, y, z bits) at fractions (…, 3)."""
    fx, fy, fz = fraction[..., 0], fraction[..., 1], fraction[..., 2]
    c = corners
    x00 = c[..., 0] + fx * (c[..., 4] - c[..., 0])
    x01 = c[..., 1] + fx * (c[..., 5] - c[..., 1])
    x10 = c[..., 2] + fx * (c[..., 6] - c[..., 2])
    x11 = c[..., 3] + fx * (c[..., 7] - c[..., 3])
    y0 = x00 + fy * (x10 - x00)
    y1 = x01 + fy * (x11 - x01)
    return y0 + fz * (y1 - y0)


def trilinear(grid, box_min, box_max, positions, table=None):
    """The node-centred trilinear interpolation of `grid` (nx, ny, nz) at `positions` (..., 3), clamped to the
    box (a position outside takes the value at the nearest point of the box; `GridFog.densities` masks it).
    `table`: the grid's `corner_table`, if already built."""
    table = corner_table(grid) if table is None else table
    row, lower, scaled = _cells(grid.shape, box_min, box_max, positions)
    return _blend(table[row], scaled - lower)


class GridFog(Medium):
    """Fog in an axis-aligned box with a trilinear density grid (see the module docstring).

    σ_s = β·ρ·grid(x), σ_a = absorption·ρ·grid(x) inside the box (m⁻¹), nothing outside. `density` is the
    dimensionless node-centred grid (nx, ny, nz), non-negative; `box_min`, `box_max` (m) the box. `corners`
    is the grid's `corner_table`, built from `density` by `prepare()` (None before: built at each call).
    """

    box_min: Float[Array, "3"]
    box_max: Float[Array, "3"]
    density: Float[Array, "nx ny nz"]
    beta: Float[Array, " c"]
    absorption: Float[Array, " c"]
    rho: Float[Array, ""]
    phase: Phase
    corners: Float[Array, "cells 8"] | None = None
    # "exact": every column toward a directional light is integrated through the grid; "precomputed": the
    # columns from the grid's nodes toward each light in `light_directions` are integrated once per render
    # (`prepare`) and interpolated trilinearly (see `columns_toward`).
    light_columns: str = eqx.field(static=True, default="exact")
    light_directions: tuple = ()
    column_tables: tuple | None = None
    is_bounded: ClassVar[bool] = True
    is_heterogeneous: ClassVar[bool] = True
    fit_fields: ClassVar[Mapping[str, str]] = FOG_FIT_FIELDS

    def components(self):
        return ((self.beta, self.absorption, self.phase),)

    def prepare(self):
        prepared = eqx.tree_at(lambda m: m.corners, self, corner_table(self.density),
                               is_leaf=lambda x: x is None)
        if self.light_columns != "precomputed" or not self.light_directions:
            return prepared
        nodes = jnp.stack(jnp.meshgrid(*[
            self.box_min[axis] + (self.box_max[axis] - self.box_min[axis])
            * jnp.linspace(0.0, 1.0, m, dtype=self.box_min.dtype)
            for axis, m in enumerate(self._table_shape())], indexing="ij"), axis=-1)
        shape = nodes.shape[:-1]
        tables = []
        for to_light in self.light_directions:
            columns = jax.vmap(lambda p: prepared.column(p, to_light, 0.0, jnp.inf))(nodes.reshape(-1, 3))
            tables.append(corner_table(columns.reshape(shape)))
        return eqx.tree_at(lambda m: m.column_tables, prepared, tuple(tables), is_leaf=lambda x: x is None)

    def _table(self):
        return corner_table(self.density) if self.corners is None else self.corners

    def profile(self, positions):
        """The dimensionless grid density at `positions` (..., 3): trilinear inside the box, 0 outside."""
        inside = jnp.all((positions >= self.box_min) & (positions <= self.box_max), axis=-1)
        values = trilinear(self.density, self.box_min, self.box_max, positions, self._table())
        return jnp.where(inside, values, 0.0)

    def densities(self, position):
        return (self.rho * self.profile(position),)

    def max_density(self):
        """An upper bound of ρ·grid over the box (a trilinear value never exceeds its cell's nodes)."""
        return self.rho * jnp.max(self.density)

    def _grid_planes(self, origin, direction):
        """Distances along the ray to every interior grid plane ((Σ_a max(n_a − 2, 0),); huge, not inf, where
        the ray is parallel to a plane)."""
        inverse = safe_reciprocal(direction)
        span = self.box_max - self.box_min
        crossings = []
        for axis, n in enumerate(self.density.shape):
            if n <= 2:
                continue
            fractions = jnp.arange(1, n - 1, dtype=origin.dtype) / (n - 1)
            planes = self.box_min[axis] + span[axis] * fractions
            crossings.append((planes - origin[axis]) * inverse[axis])
        if not crossings:
            return jnp.zeros((0,), origin.dtype)
        return jnp.concatenate(crossings)

    def column(self, origin, direction, t_lo, t_hi):
        """∫ grid(x(t)) dt (m) over [t_lo, t_hi] along the ray x(t) = origin + t·direction (unit direction),
        exact for the trilinear profile (grid-plane pieces, two-point Gauss–Legendre each); without ρ."""
        t_enter, t_exit = ray_box(origin, direction, self.box_min, self.box_max)
        a = jnp.maximum(t_enter, t_lo)
        b = jnp.maximum(jnp.minimum(t_exit, t_hi), a)  # an empty intersection collapses to a point
        breaks = jnp.sort(jnp.concatenate([a[None], b[None],
                                           jnp.clip(self._grid_planes(origin, direction), a, b)]))
        half = 0.5 * (breaks[1:] - breaks[:-1])
        middle = 0.5 * (breaks[1:] + breaks[:-1])
        # A piece lies in one cell: the cell of its middle serves both Gauss points (one gather per piece).
        # The lookup clamps into the box (no mask): a Gauss point a rounding error outside it sees the face.
        row, lower, _ = _cells(self.density.shape, self.box_min, self.box_max,
                               origin + middle[:, None] * direction)
        corners = self._table()[row]
        total = 0.0
        for sign in (-1.0, 1.0):
            points = origin + (middle + sign * _GAUSS_NODE * half)[:, None] * direction
            _, _, scaled = _cells(self.density.shape, self.box_min, self.box_max, points)
            total = total + jnp.sum(half * _blend(corners, jnp.clip(scaled - lower, 0.0, 1.0)))
        return total

    def _table_shape(self):
        """Nodes per axis of the light-column tables: `COLUMN_TABLE_REFINEMENT` per density cell."""
        return tuple((max(n, 2) - 1) * COLUMN_TABLE_REFINEMENT + 1 for n in self.density.shape)

    def _tabulated_column(self, table, position, to_light):
        """The column toward a light from its table: interpolated at the position, or, from outside the box,
        at the point where the ray toward the light enters it (the path before holds no fog)."""
        t_enter, t_exit = ray_box(position, to_light, self.box_min, self.box_max)
        start = jnp.maximum(t_enter, 0.0)
        row, lower, scaled = _cells(self._table_shape(), self.box_min, self.box_max, position + start * to_light)
        return jnp.where(t_exit > start, _blend(table[row], scaled - lower), 0.0)

    def _column_toward(self, position, to_light, k):
        if self.column_tables is None or k == len(self.column_tables):
            return self.column(position, to_light, 0.0, jnp.inf)
        # The light is identified by its direction's value; the predicate is the same for every ray (the
        # lights are not batched), so under `vmap` the cond stays a branch and only one side runs. A light
        # moved after parsing (no table matches) is integrated exactly.
        return jax.lax.cond(jnp.all(to_light == self.light_directions[k]),
                            lambda p, l: self._tabulated_column(self.column_tables[k], p, l),
                            lambda p, l: self._column_toward(p, l, k + 1), position, to_light)

    def columns_toward(self, position, to_light):
        """Column density (m) toward a directional light: exact (`light_columns` "exact", or a direction
        without a table), or interpolated from the light's precomputed node columns. These are exact at the
        nodes; between them the error is that of trilinear interpolation of a piecewise-smooth function,
        O(h²) in the node spacing where the column is smooth (measured in tests/test_grid_fog.py)."""
        return (self.rho * self._column_toward(position, to_light, 0),)

    def columns_between(self, position, to_light, distance):
        return (self.rho * self.column(position, to_light, 0.0, distance),)

    def view_interval(self, origin, direction):
        return ray_box(origin, direction, self.box_min, self.box_max)

    def majorant(self, origin, direction, t0, t1):
        # One constant over the box: the grid's largest node value bounds its trilinear profile.
        (beta, absorption, _), = self.components()
        value = max_extinction(beta, absorption) * self.max_density()
        return t0[None], t1[None], value[None]


def attach_lights(media, lights):
    """The media with each grid fog that precomputes its light columns (`light_columns: "precomputed"`)
    given the directions of the directional lights: what its `prepare` tabulates. The render and the path
    tracer call it with the lights they render, inside their jit, so a light moved by `eqx.tree_at` (a
    time-of-day sequence) gets its own table."""
    directions = tuple(light.to_light for light in lights if not light.positional)
    return tuple(dataclasses.replace(medium, light_directions=directions)
                 if isinstance(medium, GridFog) and medium.light_columns == "precomputed" else medium
                 for medium in media)
