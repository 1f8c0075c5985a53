"""Named parameters of a scene: naming them, reading and writing them in a `Scene`, and their smooth bounds.

Shared by `scatter_jax.render_batch` (parameter sweeps) and the `fitting` package.

Names: `beta`, `g`, `rho` mean the scene's aerosol — the first fog medium if there is one, else the earth
atmosphere's Mie component; scene paths address any medium: `media[1].beta`, `media[1].absorption`,
`media[1].phase.g`, `media[1].rho`, and for an atmosphere `media[0].mie.beta`, `media[0].mie.absorption`,
`media[0].mie.phase.g`, `media[0].mie.rho`.

A solver works on unbounded numbers u; each parameter maps u to its valid range smoothly:
β, absorption, ρ = exp(u) (> 0); g = lo + (hi − lo)·sigmoid(u) inside its phase's range. A coloured
[r, g, b] coefficient is fitted as one common scale: its value is the mean over channels, its colour kept.

`structure_for_range` chooses a multiple-scattering render's static orders for a whole box of values (a
fit's range, a prior's support, a sweep's values), so that one compilation serves all of it.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from scatter_jax import multiple
from scatter_jax.schema._schema import SceneError, split_key_path


@dataclass(frozen=True)
class Parameter:
    """One fitted number: where it lives in the scene and how it is bounded."""

    name: str          # as the user named it ("beta", "media[1].phase.g")
    path: str          # canonical scene path
    kind: str          # "positive" or "interval"
    lo: float = 0.0
    hi: float = 1.0
    # scene -> array (a scalar, or (c,) for coefficients). Not compared: `path` determines it, and a fit's
    # compiled functions are reused for every equal set of parameters (fitting.fit._Residuals).
    get: Callable = field(default=None, compare=False)
    shape_of: tuple = ()

    def to_unbounded(self, value):
        value = jnp.asarray(value)
        if self.kind == "positive":
            return jnp.log(value)
        x = (value - self.lo) / (self.hi - self.lo)
        return jnp.log(x) - jnp.log1p(-x)

    def from_unbounded(self, u):
        if self.kind == "positive":
            return jnp.exp(u)
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(u)


def _resolve_path(scene, name) -> tuple[str, int, str]:
    """A user name → (canonical path, medium index, field)."""
    media = scene.media
    if name in ("beta", "g", "rho", "absorption"):
        # A fog's own fields first, then an atmosphere's Mie ones (`Medium.fit_fields`).
        for prefix in ("", "mie."):
            for i, medium in enumerate(media):
                if f"{prefix}phase.g" in medium.fit_fields:
                    return _resolve_path(scene, f"media[{i}].{prefix}{'phase.g' if name == 'g' else name}")
        raise SceneError(f"{name}: the scene has no fog or atmosphere to fit")
    parts = split_key_path(name)
    if len(parts) < 3 or parts[0] != "media" or not isinstance(parts[1], int):
        raise SceneError(f"{name}: expected beta, g, rho, absorption or a path like media[0].phase.g")
    index = parts[1]
    if index >= len(media):
        raise SceneError(f"{name}: the scene has {len(media)} media")
    rest = ".".join(str(p) for p in parts[2:])
    fields = media[index].fit_fields
    if rest not in fields:
        raise SceneError(f"{name}: cannot fit {rest!r} of a {type(media[index]).__name__}; "
                         f"choose one of {', '.join(fields)}")
    return f"media[{index}].{rest}", index, fields[rest]


def _field_getter(index, field):
    def get(scene):
        node = scene.media[index]
        for attr in field.split("."):
            node = getattr(node, attr)
        return node
    return get


def resolve(scene, names) -> list[Parameter]:
    """Parameters for the names given (validated against the scene)."""
    out, seen = [], set()
    for name in names:
        path, index, field = _resolve_path(scene, name)
        if path in seen:
            raise SceneError(f"{name}: fitted twice (it is {path})")
        seen.add(path)
        get = _field_getter(index, field)
        if field.endswith("phase.g"):
            phase = _field_getter(index, field.rsplit(".", 1)[0])(scene)
            if phase.g_range is not None:
                lo, hi = phase.g_range
            else:
                raise SceneError(f"{name}: the phase of {path.rsplit('.', 2)[0]} has no g "
                                 "(use hg or cornette_shanks)")
            out.append(Parameter(name, path, "interval", lo, hi, get, ()))
        else:
            out.append(Parameter(name, path, "positive", get=get, shape_of=tuple(get(scene).shape)))
    return out


def scalar_value(parameter: Parameter, scene) -> float:
    """The fitted number's current value: g itself, a coefficient's mean over channels."""
    return float(np.mean(np.asarray(parameter.get(scene))))


def set_values(scene, parameters, values, colour_of=None):
    """The scene with each parameter set to its scalar value (coefficients keep their colour)."""
    for parameter, value in zip(parameters, values):
        current = parameter.get(scene)
        if parameter.shape_of:
            colour = colour_of[parameter.path] if colour_of else current / jnp.mean(current)
            new = (value * colour).astype(current.dtype)
        else:
            new = jnp.asarray(value, current.dtype)
        scene = eqx.tree_at(parameter.get, scene, new)
    return scene


def colours(scene, parameters) -> dict:
    """The colour (value / mean) of each coefficient parameter, held fixed during a fit."""
    out = {}
    for p in parameters:
        if p.shape_of:
            current = p.get(scene)
            mean = jnp.mean(current)
            out[p.path] = jnp.where(mean > 0, current / jnp.where(mean > 0, mean, 1.0), 1.0)
    return out


def check_start(parameters, values):
    for p, v in zip(parameters, values):
        if p.kind == "positive" and not v > 0:
            raise SceneError(f"{p.name}: starts at {v:g}; a positive parameter needs a positive start "
                             "(give --init)")
        if p.kind == "interval" and not p.lo < v < p.hi:
            raise SceneError(f"{p.name}: starts at {v:g}, outside the open range ({p.lo:g}, {p.hi:g})")
        if not math.isfinite(v):
            raise SceneError(f"{p.name}: start {v} is not finite")


# --- the render's structure over a range of values ----------------------------------------------------------

# Points of g's range at which the orders are evaluated, besides its bounds and 0.
G_POINTS = 7


def depends_on_values(scene) -> bool:
    """Whether the scene's compiled structure depends on its media's values: multiple scattering with the
    orders resolved from them (`render.multiple.orders: 0`, `multiple.resolve_orders`)."""
    return scene.options.scattering == "multiple" and scene.options.multiple.orders == 0


def range_candidates(parameter: Parameter, lo: float, hi: float) -> list[float]:
    """The values of one parameter at which the orders of a range [lo, hi] are evaluated, the most demanding
    ones: a coefficient's or ρ's upper bound, an absorption's lower (the order ratio q = β'ρℓ / (1 + (β' +
    a)ρℓ) grows with β and ρ and falls with the absorption a); for g its bounds, 0 and `G_POINTS` between (the
    δ-M scaled β' = (1 − f)β is largest where the forward fraction f is smallest, inside the range)."""
    if parameter.kind == "interval":
        values = {lo, hi, *np.linspace(lo, hi, G_POINTS + 2)[1:-1].tolist()}
        if lo < 0.0 < hi:
            values.add(0.0)
        inside = 1e-6 * (parameter.hi - parameter.lo)  # the open range's ends are never reached
        return sorted(min(max(v, parameter.lo + inside), parameter.hi - inside) for v in values)
    return [lo] if parameter.path.endswith("absorption") else [hi]


def structure_for_range(scene, parameters, box, colour_of=None):
    """The scene with its multiple-scattering orders chosen for every value of `box` ((lo, hi) per
    parameter): each medium (and region) gets the most orders any of the box's most demanding points
    (`range_candidates`) needs (`multiple.resolve_orders_over`). Returns (scene, capped): `capped` lists
    (what, {name: value}) where even `multiple.MAX_RESOLVED_ORDERS` orders are too few, for the caller to say
    so. The scene unchanged (and no `capped`) where its structure does not depend on values."""
    if not depends_on_values(scene):
        return scene, []
    options, capped = _resolve_over_box(scene, scene.options.multiple, parameters, box, colour_of)
    return dataclasses.replace(scene, options=dataclasses.replace(scene.options, multiple=options)), capped


def _resolve_over_box(scene, options, parameters, box, colour_of):
    grids = [range_candidates(p, float(lo), float(hi)) for p, (lo, hi) in zip(parameters, box)]
    corners = list(itertools.product(*grids))
    media = [set_values(scene, parameters, list(corner), colour_of).media for corner in corners]
    options, capped = multiple.resolve_orders_over(options, media, scene.lights, scene.geometry)
    return options, [(what, {p.name: v for p, v in zip(parameters, corners[c])}) for what, c in capped]


def orders_short_of_range(scene, parameters, box, colour_of=None) -> list[tuple[str, int, int]]:
    """Where the scene fixes `render.multiple.orders` (> 0), the bounded media for which the box needs more
    for `render.multiple.tolerance` than it fixes: (what, needed, given)."""
    if scene.options.scattering != "multiple" or scene.options.multiple.orders <= 0:
        return []
    given = scene.options.multiple.orders
    needed, _ = _resolve_over_box(scene, dataclasses.replace(scene.options.multiple, orders=0), parameters, box,
                                  colour_of)
    return [(f"media[{i}]", n, given) for i, (medium, n) in enumerate(zip(scene.media, needed.resolved))
            if medium.is_bounded and n > given]
