r"""Fitting β, g, ρ (and an exposure) so that renders match target images.

The residual of view k is $r_k = w_k\,(e\cdot I_k(\theta) - T_k)/\mathrm{rms}(T_k)$ (or the difference of logs;
`residuals.residuals`),
with $w_k$ per-pixel weights (0 where masked or where the target is not finite) and $e$ the exposure
nuisance: `fixed` (1), `free` (one scale) or `rgb` (one per channel). The solver minimises ½Σ‖r_k‖² over
unbounded coordinates (see `params.py`); Jacobians are forward mode (few parameters, many pixels).

At the optimum, the Gauss–Newton covariance $s^2 (J^T J)^{-1}$, $s^2 = \sum r^2/(N - P)$, gives 1σ and the
correlations. Before trusting them, the Jacobian's conditioning is checked: with its columns scaled to unit
norm, a condition number above `DEGENERATE_CONDITION` means that some combination of the parameters leaves
the image unchanged (β and ρ enter as β·ρ when absorption is 0; β and a free exposure in a thin medium) and
the result says which, instead of quoting noise as error bars.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
import warnings
from dataclasses import dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import scatter_jax as sj
from scatter_jax.schema._schema import SceneError

from . import params as P
from . import structure
from .residuals import SPACES, residuals
from .solvers import SOLVERS, solve

EXPOSURE_MODES = ("fixed", "free", "rgb")
DEGENERATE_CONDITION = 1e6
WEAK_CONDITION = 1e3


@dataclass
class View:
    """One image to match: a scene and a target (H, W, 3); optional per-pixel weights (H, W) or (H, W, 3)."""

    scene: sj.Scene
    target: np.ndarray
    weights: np.ndarray | None = None


@dataclass
class FitResult:
    params: dict
    std: dict
    correlation: list
    names: list
    loss: float
    steps: int
    converged: bool
    message: str
    time_s: float
    exposure: list | None = None
    # Of time_s: XLA's lowering and compilation (`compile_seconds`; tracing not counted), and the rest.
    compile_s: float = float("nan")
    solve_s: float = float("nan")
    condition_number: float = float("nan")
    identifiable: bool = True
    degeneracy: str | None = None
    relative_rmse: list = field(default_factory=list)
    # What the render computed (`scatter_jax.render_metadata` of the first view): "single" or "multiple"
    # scattering, the method, the orders built per medium (and per light's region), the table sizes.
    scattering: str = "single"
    method: str | None = None
    orders: list | None = None
    region_orders: list | None = None
    tables: dict | None = None
    # The box ({name: [lo, hi]}) the render's structure was chosen for (`structure`; None: it does not
    # depend on values), and every view's metadata where there are several.
    orders_range: dict | None = None
    views_render: list | None = None

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def _prepare_view(view: View, space: str):
    scene = view.scene
    target = np.asarray(view.target, dtype=float)
    expected = (scene.camera.height, scene.camera.width, 3)
    if target.shape != expected:
        raise SceneError(f"target: size {target.shape[1]}x{target.shape[0]} differs from the camera's "
                         f"{expected[1]}x{expected[0]} (resize it, or use --resize)")
    weights = np.ones(expected) if view.weights is None else np.broadcast_to(
        np.asarray(view.weights, float).reshape(expected[:2] + (-1,)), expected).copy()
    usable = np.isfinite(target) & (target >= 0) if space == "log" else np.isfinite(target)
    weights = np.where(usable, weights, 0.0)
    target = np.where(usable, target, 0.0)
    if not np.any(weights > 0):
        raise SceneError("target: no finite pixel to fit")
    scale = np.sqrt(np.sum(weights * target ** 2) / np.sum(weights))
    if not scale > 0:
        raise SceneError("target: every fitted pixel is 0")
    dtype = scene.camera.position.dtype
    return (dataclasses.replace(scene, document=None), jnp.asarray(target, dtype), jnp.asarray(weights, dtype),
            jnp.asarray(scale, dtype))


def _unit_jacobian_diagonal(parameters, values):
    """dθ/du for each parameter at its value."""
    out = []
    for p, v in zip(parameters, values):
        if p.kind == "positive":
            out.append(v)
        else:
            s = (v - p.lo) / (p.hi - p.lo)
            out.append((p.hi - p.lo) * s * (1 - s))
    return np.asarray(out)


def fit_views(views: list[View], free=("beta", "g"), *, init: dict | None = None, solver: str = "lm",
              exposure: str = "fixed", space: str = "linear", max_steps: int = 100, rtol: float = 1e-6,
              ranges: dict | None = None, progress=None) -> FitResult:
    """Fit the parameters named in `free` (shared by all views) so each view's render matches its target.

    **Arguments:** `views`; `free`: names (see `params.py`); `init`: starting values by name (default: the
    first scene's); `solver`: lm | gauss-newton | bfgs | lbfgsb; `exposure`: fixed | free | rgb; `space`:
    linear | log radiance; `ranges`: {name: (lo, hi)}, the values the fit may visit, for which a multiple-
    scattering render's orders are chosen (`structure`; default: g's phase range, and 10× either side of the
    start for β, ρ, absorption, with a warning); `progress(step, loss, values)` is called after each step.
    **Returns:** a `FitResult`.
    """
    if solver not in SOLVERS:
        raise SceneError(f"solver: {solver!r} is not one of {', '.join(SOLVERS)}")
    if exposure not in EXPOSURE_MODES:
        raise SceneError(f"exposure: {exposure!r} is not one of {', '.join(EXPOSURE_MODES)}")
    if space not in SPACES:
        raise SceneError(f"space: {space!r} is not 'linear' or 'log'")
    if not free:
        raise SceneError("fit: name at least one parameter")
    per_view = [P.resolve(v.scene, free) for v in views]
    parameters = per_view[0]
    init = dict(init or {})
    unknown = set(init) - set(free)
    if unknown:
        raise SceneError(f"init: {', '.join(sorted(unknown))} not among the fitted parameters")
    start = [float(init[p.name]) if p.name in init else P.scalar_value(p, views[0].scene) for p in parameters]
    P.check_start(parameters, start)
    colours = [P.colours(v.scene, ps) for v, ps in zip(views, per_view)]
    _warn_differing_views(views, per_view, colours, init)
    # The orders of multiple scattering are static: chosen here for the whole box the fit may visit (not
    # the scene file's values), so that the fit compiles once and a thin start does not freeze them at 1.
    box, assumed = structure.fit_range(parameters, start, ranges)
    views = [dataclasses.replace(v, scene=structure.for_range(v.scene, ps, box, colour))
             for v, ps, colour in zip(views, per_view, colours)]
    if any(structure.needs_range(v.scene) for v in views):
        structure.warn_assumed(assumed, box, parameters)
    prepared = [_prepare_view(v, space) for v in views]
    n_exposure = {"fixed": 0, "free": 1, "rgb": 3}[exposure]
    dtype = prepared[0][1].dtype
    u0 = jnp.concatenate([jnp.asarray([p.to_unbounded(v) for p, v in zip(parameters, start)], dtype),
                          jnp.zeros((n_exposure,), dtype)])
    n_params = len(parameters)

    residual_fn = _Residuals(tuple(tuple(ps) for ps in per_view), n_params, n_exposure, space)
    args = (prepared, colours)

    def on_step(step, u):
        if progress is not None:
            values = [float(p.from_unbounded(u[i])) for i, p in enumerate(parameters)]
            progress(step, float(_loss(residual_fn, u, args)), dict(zip(free, values)))

    began = time.perf_counter()
    compiled_before = compile_seconds()
    # optimistix builds Levenberg–Marquardt's damping rows from Python floats: with 64-bit JAX on, they come out
    # float64 beside a float32 problem and lineax refuses the mismatch. A float32 fit runs with x64 off.
    precision = jax.enable_x64(False) if dtype == jnp.float32 else contextlib.nullcontext()
    with precision:
        outcome = solve(solver, residual_fn, u0, args, max_steps=max_steps, on_step=on_step, rtol=rtol)
    u = outcome.y
    residual, jac_u, final_images = _residuals_jacobian_images(residual_fn, u, args)
    loss = float(0.5 * jnp.sum(residual ** 2))
    if not np.isfinite(loss):
        outcome.converged = False
        outcome.message = "the loss is not finite at the solution"
    jac_u = np.asarray(jac_u, float)
    values = np.asarray([float(p.from_unbounded(u[i])) for i, p in enumerate(parameters)])
    exposure_values = np.exp(np.asarray(u[n_params:], float))
    d_theta = np.concatenate([_unit_jacobian_diagonal(parameters, values), exposure_values])
    jac = jac_u / d_theta[None, :]
    n_used = int(sum(int(np.sum(np.asarray(w) > 0)) for _, _, w, _ in prepared))
    names = list(free) + [f"exposure[{i}]" for i in range(n_exposure)]
    std, correlation, condition, degeneracy = _uncertainty(jac, residual, n_used, names, views, free)
    elapsed = time.perf_counter() - began
    compile_s = compile_seconds() - compiled_before

    # A coloured coefficient is fitted as one scale times its colour: its value and its 1σ are reported per
    # channel (σ of the scale times each channel's colour), so both have the value's shape and units.
    reported, reported_std = {}, dict(zip(names, std))
    for p, v, sigma in zip(parameters, values, std):
        if p.shape_of:
            colour = np.asarray(colours[0][p.path])
            if np.allclose(colour, 1.0):
                reported[p.name] = float(v)
            else:
                reported[p.name] = [float(x) for x in v * colour]
                reported_std[p.name] = None if sigma is None else [float(x) for x in sigma * colour]
        else:
            reported[p.name] = float(v)
    rmses = []
    for (_, target, weights, _), image in zip(prepared, final_images):
        mask = np.asarray(weights) > 0
        rmses.append(float(np.sqrt(np.mean((np.asarray(image)[mask] - np.asarray(target)[mask]) ** 2))
                           / np.sqrt(np.mean(np.asarray(target)[mask] ** 2))))
    structure.check_result(parameters, values, box, views[0].scene)
    rendered = [structure.metadata(v.scene) for v in views]
    first = rendered[0]
    tables = {k: first[k] for k in ("grid", "neighbours", "directions", "altitude_table") if k in first}
    return FitResult(params=reported, std=reported_std, correlation=correlation, names=names,
                     loss=loss, steps=outcome.steps, converged=outcome.converged, message=outcome.message,
                     time_s=elapsed, compile_s=compile_s, solve_s=elapsed - compile_s, exposure=[float(x) for x in exposure_values] or None,
                     condition_number=condition, identifiable=degeneracy is None or condition <
                     DEGENERATE_CONDITION, degeneracy=degeneracy, relative_rmse=rmses,
                     scattering=first["scattering"], method=first.get("method"), orders=first.get("orders"),
                     region_orders=first.get("region_orders"), tables=tables or None,
                     orders_range=({p.name: [lo, hi] for p, (lo, hi) in zip(parameters, box)}
                                   if any(structure.needs_range(v.scene) for v in views) else None),
                     views_render=rendered if len(rendered) > 1 else None)


# XLA's lowering and compiling, from jax.monitoring's events, summed over the process (a fit's `compile_s` is
# the difference across it). Tracing is left out: a nested jit's trace is also inside its caller's.
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_to_mlir_module_duration", "/jax/core/compile/backend_compile_duration")
_compile_total = [0.0]
_backend_compiles = [0]


def _on_duration(event, duration, **_):
    if event in _COMPILE_EVENTS:
        _compile_total[0] += duration
    if event == "/jax/core/compile/backend_compile_duration":  # also sent where the persistent cache hits
        _backend_compiles[0] += 1


def _on_event(event, **_):
    if event == "/jax/compilation_cache/cache_hits":  # a program read from the cache, not compiled
        _backend_compiles[0] -= 1


jax.monitoring.register_event_duration_secs_listener(_on_duration)
jax.monitoring.register_event_listener(_on_event)


def compile_seconds() -> float:
    """Seconds this process has spent lowering and compiling XLA programs so far."""
    return _compile_total[0]


def backend_compiles() -> int:
    """How many XLA programs this process has compiled so far (persistent-cache hits not counted)."""
    return _backend_compiles[0]


class _Residuals(eqx.Module):
    """The residual vector of every view at the solver's unbounded coordinates u (parameters, then the
    exposure's logs): `residuals.residuals` of each view's render, concatenated. A module, compared by its
    static fields (the parameters, the exposure's size, the space), so that every fit of the same structure
    reuses the compiled steps, Jacobian and loss (`solvers`, `_loss`, `_residuals_jacobian_images`)."""

    per_view: tuple
    n_params: int
    n_exposure: int
    space: str

    def images(self, u, args):
        """Each view's render at u, exposure applied."""
        out = []
        for (scene, _, _, _), ps, colour in zip(args[0], self.per_view, args[1]):
            values = [p.from_unbounded(u[i]) for i, p in enumerate(ps)]
            image = sj.render(P.set_values(scene, ps, values, colour))
            out.append(image * jnp.exp(u[self.n_params:]) if self.n_exposure else image)
        return out

    def residuals_and_images(self, u, args):
        images = self.images(u, args)
        pieces = [residuals(image, target, weights, scale, self.space)
                  for image, (_, target, weights, scale) in zip(images, args[0])]
        return jnp.concatenate(pieces), images

    def __call__(self, u, args):
        return self.residuals_and_images(u, args)[0]


@eqx.filter_jit
def _loss(residual_fn, u, args):
    """½‖r(u)‖², for the progress report."""
    return 0.5 * jnp.sum(residual_fn(u, args) ** 2)


@eqx.filter_jit
def _residuals_jacobian_images(residual_fn, u, args):
    """r(u), its forward-mode Jacobian dr/du and each view's image at the solution, in one compiled call (the
    images for the reported RMSE: a separate render would compile the scene once more)."""
    def residuals_with_aux(v):
        r, images = residual_fn.residuals_and_images(v, args)
        return r, (r, images)

    jacobian, (r, images) = jax.jacfwd(residuals_with_aux, has_aux=True)(u)
    return r, jacobian, images


def _warn_differing_views(views, per_view, colours, init):
    """A joint fit starts from the first view's values and reports in its colours: say so where others differ."""
    for k in range(1, len(views)):
        for first, other in zip(per_view[0], per_view[k]):
            if first.name not in init:
                v0, vk = P.scalar_value(first, views[0].scene), P.scalar_value(other, views[k].scene)
                if not np.isclose(v0, vk, rtol=1e-9, atol=0.0):
                    warnings.warn(f"views[{k}].{other.path}: starts at {vk:g} but views[0].{first.path} at {v0:g}; "
                                  f"the joint fit starts from views[0]'s (give init to choose)", stacklevel=3)
            if first.shape_of:
                c0, ck = np.asarray(colours[0][first.path]), np.asarray(colours[k][other.path])
                if c0.shape != ck.shape or not np.allclose(c0, ck, rtol=1e-9, atol=0.0):
                    warnings.warn(f"views[{k}].{other.path}: colour ratios {np.round(ck, 6).tolist()} differ from "
                                  f"views[0].{first.path}'s {np.round(c0, 6).tolist()}; each view keeps its own "
                                  "colour in the fit, and the per-channel values reported are views[0]'s",
                                  stacklevel=3)


def _uncertainty(jac, residual, n_used, names, views, free):
    """1σ, correlation and conditioning from the Jacobian at the optimum (physical coordinates)."""
    n_params = jac.shape[1]
    norms = np.linalg.norm(jac, axis=0)
    if np.any(norms == 0):
        dead = [n for n, x in zip(names, norms) if x == 0]
        message = f"{', '.join(dead)} does not change the image: it cannot be fitted from it"
        return [None] * n_params, np.full((n_params, n_params), np.nan).tolist(), float("inf"), message
    unit = jac / norms
    _, singular, vt = np.linalg.svd(unit, full_matrices=False)
    condition = float(singular[0] / max(singular[-1], 1e-300))
    dof = max(n_used - n_params, 1)
    s2 = float(np.sum(np.asarray(residual, float) ** 2)) / dof
    covariance = s2 * np.linalg.pinv(jac.T @ jac)
    std = np.sqrt(np.maximum(np.diag(covariance), 0.0))
    correlation = covariance / np.outer(std, std).clip(1e-300)
    degeneracy = None
    if condition > WEAK_CONDITION:
        direction = vt[-1] / norms  # physical-coordinate direction that changes nothing
        direction = direction / np.max(np.abs(direction))
        involved = [n for n, d in zip(names, vt[-1]) if abs(d) > 0.1]
        combination = " ".join(f"{d:+.3g}·Δ{n}" for n, d in zip(names, direction) if abs(d) > 1e-3)
        strength = "not identifiable" if condition > DEGENERATE_CONDITION else "poorly constrained"
        degeneracy = (f"{', '.join(involved)} {strength} from these images: moving along {combination} barely "
                      f"changes them (condition number {condition:.2g})")
        if "beta" in free and "rho" in free:
            degeneracy += "; β and ρ enter as β·ρ in scattering and absorption·ρ in absorption: fix one"
        if condition > DEGENERATE_CONDITION:
            for i, n in enumerate(names):
                if n in involved:
                    std[i] = np.nan
    std_list = [None if not np.isfinite(x) else float(x) for x in std]
    return std_list, np.where(np.isfinite(correlation), correlation, np.nan).tolist(), condition, degeneracy


def fit(scene, target, free=("beta", "g"), *, weights=None, **options) -> FitResult:
    """Fit one image (see `fit_views` for the options)."""
    return fit_views([View(scene, target, weights)], free, **options)
