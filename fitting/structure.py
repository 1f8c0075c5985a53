r"""The render's structure for a fit or an MCMC run: chosen once for the whole range of values it may visit.

Under `render.scattering: "multiple"` with `render.multiple.orders: 0`, how many orders of scattering are
built (per medium, and per positional light's region of a height fog) is a static choice
(`multiple.resolve_orders`): a new number recompiles the render. The scene file's values choose it when the
scene is loaded; a fit that starts in a thin fog (orders 1: single scattering) would stay single-scattering
wherever β goes. So a fit (`fit.fit_views`) and a log-posterior (`uncertainty.LogPosterior`) choose it again
from the media at the most demanding point of their box: each medium gets the most orders that any corner
of the box needs (`scatter_jax.parameters.structure_for_range`, `multiple.resolve_orders_over`): the upper β
and ρ and the lower absorption (the order ratio q = β'ρℓ / (1 + (β' + a)ρℓ) is monotone in each), with g
(whose δ-M forward fraction lowers the scaled β') at its bounds, 0 and seven points between. The render then
compiles once for the range, and a value inside it never has fewer orders than it needs.

The box: a log-posterior's prior support (a `Normal` prior without bounds: mean ± `NORMAL_PRIOR_WIDTH` σ).
A fit's `ranges` ({name: (lo, hi)}) where given; g's phase range; else, for a positive parameter (β, ρ,
absorption), `DEFAULT_RANGE_FACTOR` either side of its start, with a warning that the range was assumed.
Where the orders the box needs exceed `multiple.MAX_RESOLVED_ORDERS`, a warning names the medium and the
corner (and where the scene fixes `render.multiple.orders` below what the box needs, one says so); after a fit, a result outside the box it was built for is said too (`check_result`).
"""

from __future__ import annotations

import math
import warnings

from scatter_jax import multiple
from scatter_jax.pipeline._render import render_metadata
from scatter_jax.schema._schema import SceneError

from . import params as P

# A fit without a stated range chooses its orders for a positive parameter within this factor of its start.
DEFAULT_RANGE_FACTOR = 10.0
# A Normal prior's box when it has no bounds: its mean ± this many standard deviations.
NORMAL_PRIOR_WIDTH = 5.0


def needs_range(scene) -> bool:
    """Whether the scene's compiled structure depends on the values of its media: multiple scattering with
    the orders resolved from them (`render.multiple.orders: 0`)."""
    return P.depends_on_values(scene)


def fit_range(parameters, start, ranges=None) -> tuple[list[tuple[float, float]], list[str]]:
    """The box a fit's structure is chosen for: (lo, hi) per parameter, and the names whose range was
    assumed (a positive parameter without `ranges`: `DEFAULT_RANGE_FACTOR` either side of its start)."""
    ranges = dict(ranges or {})
    unknown = set(ranges) - {p.name for p in parameters}
    if unknown:
        raise SceneError(f"ranges: {', '.join(sorted(unknown))} not among the fitted parameters")
    box, assumed = [], []
    for p, value in zip(parameters, start):
        if p.name in ranges:
            lo, hi = (float(x) for x in ranges[p.name])
            valid = (p.lo, p.hi) if p.kind == "interval" else (0.0, math.inf)
            if not (valid[0] <= lo < hi <= valid[1]) or not math.isfinite(hi):
                raise SceneError(f"ranges: {p.name} [{lo:g}, {hi:g}] is not a finite range inside "
                                 f"[{valid[0]:g}, {valid[1]:g}]")
            if not lo <= value <= hi:
                raise SceneError(f"ranges: {p.name} starts at {value:g}, outside its range [{lo:g}, {hi:g}]")
            box.append((lo, hi))
        elif p.kind == "interval":
            box.append((p.lo, p.hi))
        else:
            box.append((value / DEFAULT_RANGE_FACTOR, value * DEFAULT_RANGE_FACTOR))
            assumed.append(p.name)
    return box, assumed


def prior_range(prior) -> tuple[float, float]:
    """The box of a prior (`uncertainty.Uniform`, `LogUniform`, `Normal`): its support, a Normal's cut at
    mean ± `NORMAL_PRIOR_WIDTH` σ where it is unbounded."""
    return prior.support(NORMAL_PRIOR_WIDTH)


def for_range(scene, parameters, box, colour=None, what="fit"):
    """The scene with its multiple-scattering orders chosen for every value in `box` ((lo, hi) per
    parameter; `scatter_jax.parameters.structure_for_range`); a warning where `multiple.MAX_RESOLVED_ORDERS`
    is too few somewhere in it, naming the medium and the point. The scene unchanged where its structure
    does not depend on values (`needs_range`)."""
    for where, needed, given in P.orders_short_of_range(scene, parameters, box, colour):
        tail = scene.options.multiple.tail and scene.options.multiple.method == "segmented"
        warnings.warn(f"{what}: {where} needs {needed} orders of scattering somewhere in the {what}'s range for "
                      f"render.multiple.tolerance {scene.options.multiple.tolerance:g}; render.multiple.orders "
                      f"fixes {given}{' and the geometric tail' if tail else ''} (0: chosen for the range)",
                      stacklevel=3)
    scene, capped = P.structure_for_range(scene, parameters, box, colour)
    for where, point in capped:
        at = ", ".join(f"{name}={v:g}" for name, v in point.items())
        options = scene.options.multiple
        warnings.warn(f"{what}: {where} needs more than {multiple.MAX_RESOLVED_ORDERS} orders of scattering at "
                      f"{at} (inside the {what}'s range) for render.multiple.tolerance "
                      f"{options.tolerance:g}; it gets {multiple.MAX_RESOLVED_ORDERS}"
                      f"{' and the geometric tail' if options.tail else ''} (narrow the range to stay under)",
                      stacklevel=3)
    return scene


def warn_assumed(assumed, box, parameters, stacklevel=3):
    """Say which positive parameters' range the orders were chosen for by default."""
    if not assumed:
        return
    shown = ", ".join(f"{p.name} in [{lo:g}, {hi:g}]" for p, (lo, hi) in zip(parameters, box) if p.name in assumed)
    warnings.warn(f"fit: the multiple-scattering orders are chosen for {shown} ({DEFAULT_RANGE_FACTOR:g}× either "
                  "side of the start; give ranges={name: (lo, hi)}, or --range NAME=LO:HI, to choose)",
                  stacklevel=stacklevel)


def check_result(parameters, values, box, scene, stacklevel=3):
    """A warning for each fitted value outside the box the render's structure was chosen for."""
    if not needs_range(scene):
        return
    for p, v, (lo, hi) in zip(parameters, values, box):
        if not lo <= v <= hi:
            warnings.warn(f"fit: {p.name} = {v:g} ended outside [{lo:g}, {hi:g}], the range the multiple-"
                          "scattering orders were chosen for: they may be too few there (refit with a range "
                          "that holds it)", stacklevel=stacklevel)


def metadata(scene) -> dict:
    """`scatter_jax.render_metadata` of a scene (for RESULT.json)."""
    return render_metadata(scene)
