"""Solvers behind one interface: optimistix Levenberg–Marquardt (default), Gauss–Newton and BFGS, and jaxopt
L-BFGS-B. Each runs step by step from Python so that a terminal shows progress and an interrupt keeps the
best point so far; every step is one jitted call (compiled once per fit)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

SOLVERS = ("lm", "gauss-newton", "bfgs", "lbfgsb")


@dataclass
class SolverOutcome:
    y: jax.Array
    steps: int
    converged: bool
    message: str


class _Objective(eqx.Module):
    """What optimistix minimises, with its (empty) auxiliary output: the residual vector itself (least
    squares) or ½‖r‖². A module compared by value, so that the jitted steps below serve every fit of the same
    structure."""

    fn: object
    least_squares: bool

    def __call__(self, y, args):
        r = self.fn(y, args)
        return (r if self.least_squares else 0.5 * jnp.sum(r ** 2)), None


# optimistix's interactive interface (init / step / terminate), each compiled once per solver, objective and
# problem structure, not once per fit.
@eqx.filter_jit
def _init(solver, objective, y, args):
    f_struct, aux_struct = jax.eval_shape(objective, y, args)
    return solver.init(objective, y, args, {}, f_struct, aux_struct, frozenset())


@eqx.filter_jit
def _step(solver, objective, y, state, args):
    return solver.step(objective, y, args, {}, state, frozenset())


@eqx.filter_jit
def _terminate(solver, objective, y, state, args):
    return solver.terminate(objective, y, args, {}, state, frozenset())


def _optimistix(solver, fn, y0, args, max_steps, on_step, least_squares):
    """Drive an optimistix solver with init/step/terminate (its documented interactive use)."""
    objective = _Objective(fn, least_squares)
    state = _init(solver, objective, y0, args)
    y = y0
    steps = 0
    result = optx.RESULTS.successful
    done = False
    while steps < max_steps:
        done, result = _terminate(solver, objective, y, state, args)
        if bool(done):
            break
        y, state, _ = _step(solver, objective, y, state, args)
        steps += 1
        on_step(steps, y)
    done = bool(done)
    if done and result == optx.RESULTS.successful:
        return SolverOutcome(y, steps, True, "converged")
    if done:
        return SolverOutcome(y, steps, False, optx.RESULTS[result] or str(result))
    return SolverOutcome(y, steps, False, f"stopped after max_steps={max_steps} without converging")


def _lbfgsb(fn, y0, args, max_steps, on_step, rtol):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*JAXopt is no longer maintained.*")
        import jaxopt
    loss = lambda y, a: 0.5 * jnp.sum(fn(y, a) ** 2)  # noqa: E731
    # Bounds in the solver's unbounded coordinates keep exp/sigmoid away from over- and underflow.
    bounds = (jnp.full_like(y0, -30.0), jnp.full_like(y0, 30.0))
    solver = jaxopt.LBFGSB(fun=loss, maxiter=max_steps, tol=rtol)
    init = eqx.filter_jit(lambda y, a: solver.init_state(y, bounds, a))
    update = eqx.filter_jit(lambda y, s, a: solver.update(y, s, bounds, a))
    state = init(y0, args)
    y = y0
    steps = 0
    while steps < max_steps:
        y, state = update(y, state, args)
        steps += 1
        on_step(steps, y)
        if float(state.error) <= rtol:
            return SolverOutcome(y, steps, True, "converged (projected gradient below tol)")
    return SolverOutcome(y, steps, False, f"stopped after max_steps={max_steps} without converging")


def solve(name, residual_fn, y0, args, max_steps=100, on_step=None, rtol=1e-6, atol=1e-6) -> SolverOutcome:
    """Minimise ½‖residual_fn(y, args)‖² from y0 with the named solver.

    Termination is optimistix's Cauchy test on each coordinate of the step and of the residual vector, with
    `atol` absolute: the residuals here are relative to the target's RMS, so 1e-6 is well below any
    target's noise. (An `atol` of 1e-10 could never pass in float32: pixels whose residual is near 0 kept the
    test failing and the fit cycled between neighbouring float32 values until max_steps.)
    """
    on_step = on_step or (lambda steps, y: None)
    if name == "lm":
        return _optimistix(optx.LevenbergMarquardt(rtol=rtol, atol=atol), residual_fn, y0, args, max_steps,
                           on_step, True)
    if name == "gauss-newton":
        return _optimistix(optx.GaussNewton(rtol=rtol, atol=atol), residual_fn, y0, args, max_steps, on_step,
                           True)
    if name == "bfgs":
        return _optimistix(optx.BFGS(rtol=rtol, atol=atol), residual_fn, y0, args, max_steps, on_step, False)
    if name == "lbfgsb":
        return _lbfgsb(residual_fn, y0, args, max_steps, on_step, rtol)
    raise ValueError(f"solver: {name!r} is not one of {', '.join(SOLVERS)}")
