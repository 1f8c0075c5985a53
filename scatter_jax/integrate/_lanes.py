r"""A per-ray function evaluated over a batch of rays held as *lanes*: one (n,) array per scalar of the ray.

`jax.vmap` puts the batch axis first, so a ray's (3,) position or (c,) radiance becomes an (n, 3) array whose
short minor axis XLA's CPU code cannot vectorise; every reduction over it (a slab test's max over x, y, z) is
a separate kernel, and a batch-first operand beside a (3,) constant is transposed inside the loop. The
march's loop body ran as 5–7 kernels a segment that way (`docs/ray_march.md`, "What the march costs").
Here the per-ray function is traced once to a jaxpr at per-ray shapes and that jaxpr is evaluated with
every element of every batched value as its own (n,) array (a *lane*): elementwise primitives act lane by
lane, shape primitives (broadcast, reshape, slice, transpose, concatenate) only rearrange lanes, and small
reductions and dot products become sums of lanes. What XLA sees is straight-line code on (n,) arrays that
it fuses and vectorises like a hand-written structure-of-arrays loop. Any other primitive with a batched
operand (gathers of tables, custom derivatives, loops) runs as `jax.vmap` of itself on the lanes stacked —
correct, only not faster.

The primitives emitted are JAX's own, so the result differentiates in forward and reverse mode like the
per-ray function (this is a JAX interpreter in the manner of JAX's "Writing custom Jaxpr interpreters").

A batched value is `Lanes(cells)`: a NumPy object array with the per-ray shape whose entries are (n,) arrays.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core

# Primitives applied lane by lane (their operands share the output's shape, or are scalars).
_ELEMENTWISE = frozenset((
    "add sub mul div max min pow atan2 rem nextafter and or xor not neg exp exp2 log log1p expm1 sqrt rsqrt "
    "cbrt sin cos tan tanh logistic abs sign floor ceil round is_finite eq ne lt le gt ge select_n integer_pow "
    "convert_element_type erf erfc erf_inv asin acos atan sinh cosh asinh acosh atanh clamp square copy copy_p "
    "reduce_precision").split())
_FOLDS = {"reduce_sum": lax.add, "reduce_max": lax.max, "reduce_min": lax.min, "reduce_and": lax.bitwise_and,
          "reduce_or": lax.bitwise_or, "reduce_prod": lax.mul}
_CALLS = ("pjit", "jit", "closed_call")


class Lanes:
    """A batched value: an object array of the per-ray shape holding one (n,) array per element."""

    __slots__ = ("cells",)

    def __init__(self, cells):
        self.cells = cells


def _indexed(x, shape) -> np.ndarray:
    """Object array of `shape` (leading axes of x) holding x[index] at each index."""
    cells = np.empty(shape, object)
    for index in np.ndindex(shape):
        cells[index] = x[index]
    return cells


def split_lanes(x) -> np.ndarray:
    """(..., n) array → object array (...) of its (n,) lanes."""
    return _indexed(x, x.shape[:-1])


def stack_lanes(cells, n: int):
    """Object array of (n,) lanes (or per-ray scalars) → (..., n) array."""
    flat = [jnp.broadcast_to(c, (n,)) for c in cells.reshape(-1)]
    if not flat:
        raise ValueError("lanes: an empty value cannot be stacked")
    return jnp.stack(flat, 0).reshape(cells.shape + (n,))


def _scalars(x) -> np.ndarray:
    """An unbatched array as an object array of its (0-d) elements."""
    x = jnp.asarray(x)
    return _indexed(x, x.shape)


def _cells_of(value, shape=None):
    cells = value.cells if isinstance(value, Lanes) else _scalars(value)
    return cells if shape is None else np.broadcast_to(cells, shape)


def _lane(x, n):
    return x if jnp.shape(x) == (n,) else jnp.broadcast_to(x, (n,))


def _full_lanes(cells, n):
    """Every entry an (n,) lane (unbatched scalars broadcast)."""
    out = np.empty(cells.shape, object)
    for index in np.ndindex(cells.shape):
        out[index] = _lane(cells[index], n)
    return out


def _elementwise(eqn, values, n):
    shape = eqn.outvars[0].aval.shape
    operands = [_cells_of(v, shape) for v in values]
    out = np.empty(shape, object)
    for index in np.ndindex(shape):
        out[index] = eqn.primitive.bind(*[_lane(c[index], n) for c in operands], **eqn.params)
    return [Lanes(out)]


def _fold(combine, cells, axes, n):
    """Reduce the object array `cells` over `axes` by combining lanes."""
    moved = np.moveaxis(cells, axes, tuple(range(-len(axes), 0)))
    kept = moved.shape[:moved.ndim - len(axes)]
    moved = moved.reshape(kept + (-1,))
    out = np.empty(kept, object)
    for index in np.ndindex(kept):
        out[index] = functools.reduce(lambda a, b: combine(_lane(a, n), _lane(b, n)), list(moved[index]))
    return out


def _dot(eqn, values, n):
    (lhs_contract, rhs_contract), _ = eqn.params["dimension_numbers"]
    a, b = (_cells_of(v) for v in values)
    a = np.moveaxis(a, tuple(lhs_contract), tuple(range(a.ndim - len(lhs_contract), a.ndim)))
    b = np.moveaxis(b, tuple(rhs_contract), tuple(range(len(rhs_contract))))
    a_kept, b_kept = a.shape[:a.ndim - len(lhs_contract)], b.shape[len(rhs_contract):]
    a, b = a.reshape(a_kept + (-1,)), b.reshape((-1,) + b_kept)
    dtype = eqn.outvars[0].aval.dtype
    out = np.empty(a_kept + b_kept, object)
    for i in np.ndindex(a_kept):
        for j in np.ndindex(b_kept):
            terms = [lax.mul(_lane(a[i][k], n).astype(dtype), _lane(b[(k,) + j], n).astype(dtype))
                     for k in range(a.shape[-1])]
            out[i + j] = functools.reduce(lax.add, terms)
    return [Lanes(out)]


def _through_vmap(eqn, values, n):
    """Any other primitive: `jax.vmap` of itself over the lanes stacked into one array (batch first)."""
    batched = [isinstance(v, Lanes) for v in values]
    operands = [jnp.moveaxis(stack_lanes(v.cells, n), -1, 0) if b else v for v, b in zip(values, batched)]
    out = jax.vmap(lambda *a: _bind(eqn, *a), in_axes=[0 if b else None for b in batched])(*operands)
    outs = out if eqn.primitive.multiple_results else [out]
    return [Lanes(split_lanes(jnp.moveaxis(o, 0, -1))) for o in outs]


def _apply(eqn, values, n):
    """The equation on lanes: its lane rule where `_runs_natively` says it has one, else the vmap fallback
    (one decision, shared with `fallback_count`)."""
    name, params = eqn.primitive.name, eqn.params
    if name in _CALLS:
        closed = params["jaxpr"] if "jaxpr" in params else params["call_jaxpr"]
        if not isinstance(closed, core.ClosedJaxpr):
            closed = core.ClosedJaxpr(closed, ())
        return _evaluate(closed.jaxpr, closed.consts, values, n)
    if not _runs_natively(eqn):
        return _through_vmap(eqn, values, n)
    if name in _ELEMENTWISE:
        return _elementwise(eqn, values, n)
    if name in _FOLDS:
        return [Lanes(_fold(_FOLDS[name], values[0].cells, tuple(params["axes"]), n))]
    if name == "dot_general":
        return _dot(eqn, values, n)
    if name == "concatenate":
        return [Lanes(np.concatenate([_cells_of(v) for v in values], axis=params["dimension"]))]
    cells = values[0].cells  # the shape primitives: one operand, its lanes rearranged
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        expanded = cells.reshape([cells.shape[dims.index(i)] if i in dims else 1 for i in range(len(shape))])
        return [Lanes(np.broadcast_to(expanded, shape))]
    if name == "reshape":
        return [Lanes(cells.reshape(params["new_sizes"]))]
    if name == "squeeze":
        return [Lanes(cells.reshape(eqn.outvars[0].aval.shape))]
    if name == "transpose":
        return [Lanes(cells.transpose(params["permutation"]))]
    if name == "rev":
        return [Lanes(np.flip(cells, tuple(params["dimensions"])))]
    strides = params["strides"] or (1,) * len(params["start_indices"])  # slice
    return [Lanes(cells[tuple(slice(a, b, s) for a, b, s in
                              zip(params["start_indices"], params["limit_indices"], strides))])]


def _bind(eqn, *args):
    """The equation's primitive applied to `args` (higher-order primitives get their sub-functions back)."""
    with eqn.ctx.manager:
        return eqn.primitive.bind(*args, **eqn.primitive.get_bind_params(eqn.params))


def _evaluate(jaxpr, consts, args, n):
    env = {}

    def read(var):
        if isinstance(var, core.Literal):
            return np.asarray(var.val, var.aval.dtype)
        return env[var]

    env.update(zip(jaxpr.constvars, consts))
    env.update(zip(jaxpr.invars, args))
    for eqn in jaxpr.eqns:
        values = [read(v) for v in eqn.invars]
        if any(isinstance(v, Lanes) for v in values):
            outs = _apply(eqn, values, n)
        else:
            out = _bind(eqn, *values)
            outs = out if eqn.primitive.multiple_results else [out]
        env.update(zip(eqn.outvars, outs))
    return [read(v) for v in jaxpr.outvars]


def _runs_natively(eqn) -> bool:
    """Whether `_apply` has a lane rule for the equation (not the vmap fallback)."""
    name, params = eqn.primitive.name, eqn.params
    if name in _ELEMENTWISE or name in _FOLDS or name == "concatenate":
        return True
    if name == "dot_general":
        return not params["dimension_numbers"][1][0]
    if name in ("broadcast_in_dim", "squeeze", "transpose", "rev", "slice"):
        return len(eqn.invars) == 1
    if name == "reshape":
        return len(eqn.invars) == 1 and params.get("dimensions") is None
    return False


def _fallbacks(jaxpr, batched) -> int:
    """How many equations with a batched operand the vmap fallback would run (nested jits counted inside)."""
    batched_vars, count = {v for v, b in zip(jaxpr.invars, batched) if b}, 0
    for eqn in jaxpr.eqns:
        flags = [not isinstance(v, core.Literal) and v in batched_vars for v in eqn.invars]
        if not any(flags):
            continue
        if eqn.primitive.name in _CALLS:
            closed = eqn.params["jaxpr"] if "jaxpr" in eqn.params else eqn.params["call_jaxpr"]
            count += _fallbacks(closed.jaxpr if isinstance(closed, core.ClosedJaxpr) else closed, flags)
        elif not _runs_natively(eqn):
            count += 1
        batched_vars.update(eqn.outvars)
    return count


def fallback_count(fn, *examples) -> int:
    """How many primitives of `fn` (per-ray, all arguments batched; `examples`: per-ray arrays or shape
    structs) would run through the vmap fallback on lanes: 0 means XLA gets straight-line (n,) code."""
    closed = jax.make_jaxpr(fn)(*examples)
    return _fallbacks(closed.jaxpr, [True] * len(closed.jaxpr.invars))


def over_lanes(fn, n: int):
    """`fn` (a per-ray function of pytrees of arrays) applied to n rays given as lanes.

    The returned function takes the same pytrees with every array replaced by an object array of (n,)
    lanes (`split_lanes`), unbatched arguments closed over by `fn`, and returns its outputs the same way
    (every output element a lane of shape (n,)).
    """
    def batched(*args):
        leaves, tree = jax.tree_util.tree_flatten(args, is_leaf=lambda x: isinstance(x, np.ndarray))
        examples = [jax.ShapeDtypeStruct(x.shape, jnp.result_type(x.flat[0])) for x in leaves]
        closed, out_shapes = jax.make_jaxpr(lambda *flat: fn(*jax.tree_util.tree_unflatten(tree, flat)),
                                            return_shape=True)(*examples)
        outs = _evaluate(closed.jaxpr, closed.consts, [Lanes(x) for x in leaves], n)
        outs = [_full_lanes(_cells_of(o), n) for o in outs]
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shapes), outs)
    return batched
