r"""Posterior uncertainty of fitted parameters: a log-posterior for MCMC (emcee), batched over walkers.

For a target image $T$ and a render $I(\theta)$ of the scene with the named parameters $\theta$ set, the
log-likelihood is Gaussian per pixel,

$$\log L(\theta) = \sum_i m_i\left[-\tfrac12\left(\frac{I_i(\theta) - T_i}{\sigma_i}\right)^2 - \log\sigma_i
  - \tfrac12\log 2\pi\right],$$

with $m_i$ the pixel mask (0 where the target is not finite, or masked) and $\sigma_i$ from a `Noise`:
absolute ($\sigma_i = s$, a number or an (H, W[, 3]) map), or relative ($\sigma_i^2 = (s\,I_i(\theta))^2 +
f^2$ relative to the model, or $(s\,T_i)^2 + f^2$ relative to the target; $f$ is an absolute floor). A
relative model with no floor gives no weight to pixels whose target is exactly 0 (rays that miss the medium:
the render is 0 there whatever θ is). The log-prior is a sum of independent priors per parameter: by default
log-uniform for a coefficient (β, absorption) over a factor of 1000 either side of the scene's value,
uniform for ρ on (0, 10·ρ₀] and for g on its phase's range; `Uniform`, `LogUniform` or a (truncated)
`Normal` may replace any. Outside the prior box the log-posterior is −inf and no render is used for it.
Under multiple scattering the orders are chosen for the whole prior box (`structure.for_range`, a warning
where it needs more than the cap); `render_metadata` says what the render computes.

`LogPosterior` evaluates a batch of walkers (n, P) → (n,) in one jitted, vmapped call, for emcee's
`vectorize=True`. It compiles for one batch size (`batch`, by default the size of its first call;
`make_sampler` sets half the ensemble: emcee's stretch move proposes half the walkers at a time), and splits
a larger call (emcee's first full ensemble) into batches, padding the last; `traces` counts compilations.
The batch is sharded over `devices` (default: all of `jax.devices()`) by a `NamedSharding` over a 1-D mesh,
after padding to a multiple of the device count; the same seed gives the same chain on one device or many.

`run_chain` drives emcee with an HDF5 backend (`hdf_backend`: resumable, and a resumed chain is the one an
uninterrupted run would give; it stops between steps when asked to) until the integrated autocorrelation
time τ says the chain has converged (longer than 50 τ, τ changed by < 1%) or a step budget is spent;
`summarise` gives medians, 16th/84th percentiles, τ and the acceptance.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

import scatter_jax as sj
from scatter_jax.schema._schema import SceneError

from . import params as P
from . import structure

NOISE_KINDS = ("absolute", "relative")
RELATIVE_TO = ("model", "target")


# --- noise ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Noise:
    """Per-pixel Gaussian noise: `sigma` absolute (radiance units; a number or a map broadcastable to
    (H, W, 3)) or relative (a fraction of the model's radiance, or of the target's), plus an absolute
    `floor` added in quadrature."""

    sigma: float | np.ndarray
    kind: str = "absolute"
    relative_to: str = "model"
    floor: float = 0.0

    def __post_init__(self):
        if self.kind not in NOISE_KINDS:
            raise SceneError(f"noise: kind {self.kind!r} is not one of {', '.join(NOISE_KINDS)}")
        if self.relative_to not in RELATIVE_TO:
            raise SceneError(f"noise: relative_to {self.relative_to!r} is not 'model' or 'target'")
        if not np.all(np.asarray(self.sigma) > 0) and not (self.kind == "relative" and self.floor > 0):
            raise SceneError("noise: sigma must be > 0")
        if not self.floor >= 0:
            raise SceneError("noise: floor must be >= 0")

    @property
    def depends_on_model(self) -> bool:
        return self.kind == "relative" and self.relative_to == "model"

    def sigma_of(self, model, target, xp=np):
        """σ per pixel from the model's and the target's radiance (`xp`: numpy or jax.numpy)."""
        sigma = xp.asarray(self.sigma, dtype=target.dtype)
        if self.kind == "absolute":
            base = xp.broadcast_to(sigma if sigma.ndim != 2 else sigma[..., None], target.shape)
        else:
            base = sigma * (model if self.relative_to == "model" else target)
        return xp.sqrt(base ** 2 + self.floor ** 2)


def _broadcast_map(value, shape, what):
    a = np.asarray(value, float)
    if a.ndim == 2:
        a = a[..., None]
    try:
        return np.broadcast_to(a, shape).copy()
    except ValueError:
        raise SceneError(f"{what}: shape {np.shape(value)} does not fit the image {shape}") from None


# --- priors -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Uniform:
    """Uniform on [lo, hi]."""

    lo: float
    hi: float

    def logpdf(self, x):
        inside = (x >= self.lo) & (x <= self.hi)
        return jnp.where(inside, -math.log(self.hi - self.lo), -jnp.inf)

    def support(self, width=None) -> tuple[float, float]:
        """[lo, hi]: where a sampler may go (the orders of multiple scattering are chosen for it)."""
        return float(self.lo), float(self.hi)


@dataclass(frozen=True)
class LogUniform:
    """Density ∝ 1/x on [lo, hi] (0 < lo < hi): uniform in log x."""

    lo: float
    hi: float

    def logpdf(self, x):
        inside = (x >= self.lo) & (x <= self.hi)
        safe = jnp.where(inside, x, self.lo)
        return jnp.where(inside, -jnp.log(safe) - math.log(math.log(self.hi / self.lo)), -jnp.inf)

    def support(self, width=None) -> tuple[float, float]:
        """[lo, hi] (see `Uniform.support`)."""
        return float(self.lo), float(self.hi)


@dataclass(frozen=True)
class Normal:
    """Gaussian N(mean, std²), truncated to [lo, hi] (normalised on it)."""

    mean: float
    std: float
    lo: float = -math.inf
    hi: float = math.inf

    def support(self, width) -> tuple[float, float]:
        """[lo, hi] cut at mean ± `width` σ where it is unbounded (see `Uniform.support`)."""
        return max(float(self.lo), self.mean - width * self.std), min(float(self.hi), self.mean + width * self.std)

    def _log_mass(self):
        def cdf(x):
            return 0.5 * math.erfc(-(x - self.mean) / (self.std * math.sqrt(2.0)))
        return math.log(max(cdf(self.hi) - cdf(self.lo), 1e-300))

    def logpdf(self, x):
        inside = (x >= self.lo) & (x <= self.hi)
        z = (x - self.mean) / self.std
        value = -0.5 * z ** 2 - math.log(self.std * math.sqrt(2 * math.pi)) - self._log_mass()
        return jnp.where(inside, value, -jnp.inf)


def _valid_range(parameter: P.Parameter):
    return (parameter.lo, parameter.hi) if parameter.kind == "interval" else (0.0, math.inf)


def default_prior(parameter: P.Parameter, value: float):
    """Log-uniform for a coefficient (β, absorption) over value·10^±3, uniform on (0, 10·value] for ρ and on
    the phase's range for g."""
    if parameter.kind == "interval":
        return Uniform(parameter.lo, parameter.hi)
    if not value > 0:
        raise SceneError(f"{parameter.name}: the scene's value {value:g} gives no default prior; give one")
    if parameter.shape_of:  # a coefficient: β or absorption
        return LogUniform(value * 1e-3, value * 1e3)
    return Uniform(0.0, 10.0 * value)


def _check_prior(parameter, prior):
    lo, hi = _valid_range(parameter)
    if isinstance(prior, Normal):
        prior = dataclasses.replace(prior, lo=max(prior.lo, lo), hi=min(prior.hi, hi))
    if not (prior.lo >= lo and prior.hi <= hi and prior.hi > prior.lo):
        raise SceneError(f"{parameter.name}: prior [{prior.lo:g}, {prior.hi:g}] is not inside its valid "
                         f"range [{lo:g}, {hi:g}]")
    if isinstance(prior, LogUniform) and not prior.lo > 0:
        raise SceneError(f"{parameter.name}: a log-uniform prior needs lo > 0")
    return prior


# --- the log-posterior ------------------------------------------------------------------------------------


class LogPosterior:
    """log p(θ | target) for the parameters named in `free`; `self(thetas)` maps (n, P) → (n,) numpy.

    **Arguments:** `scene`; `target` (H, W, 3) matching the camera; `free`: parameter names (`params.py`);
    `noise`: a `Noise`; `priors`: {name: Uniform | LogUniform | Normal} replacing the defaults;
    `mask` (H, W[, 3]): pixels to use (nonzero); `batch`: the batch size to compile for (default: the first
    call's); `devices`: the devices to shard the batch over (default `jax.devices()`).
    """

    def __init__(self, scene, target, free=("beta", "g"), *, noise: Noise, priors: dict | None = None,
                 mask=None, batch: int | None = None, devices=None):
        if not free:
            raise SceneError("uncertainty: name at least one parameter")
        self.scene = dataclasses.replace(scene, document=None)
        self.names = list(free)
        self.parameters = P.resolve(scene, self.names)
        self.noise = noise
        self.dtype = scene.camera.position.dtype
        shape = (scene.camera.height, scene.camera.width, 3)
        target = np.asarray(target, float)
        if target.shape != shape:
            raise SceneError(f"target: size {target.shape[1]}x{target.shape[0]} differs from the camera's "
                             f"{shape[1]}x{shape[0]}")
        use = np.isfinite(target)
        if mask is not None:
            use &= _broadcast_map(mask, shape, "mask") != 0
        if noise.kind == "relative" and noise.floor == 0:
            use &= target != 0
        if not use.any():
            raise SceneError("target: no pixel to use")
        self.target_np = np.where(use, target, 0.0)
        self.mask_np = use.astype(float)
        self.n_pixels = int(use.sum())
        self.start = np.asarray([P.scalar_value(p, scene) for p in self.parameters])
        priors = dict(priors or {})
        unknown = set(priors) - set(self.names)
        if unknown:
            raise SceneError(f"priors: {', '.join(sorted(unknown))} not among the parameters")
        self.priors = [_check_prior(p, priors[p.name]) if p.name in priors else default_prior(p, v)
                       for p, v in zip(self.parameters, self.start)]
        self.lower = np.asarray([pr.lo for pr in self.priors], float)
        self.upper = np.asarray([pr.hi for pr in self.priors], float)
        # A point inside every prior's support, rendered in place of walkers outside it (and as padding).
        self.reference = np.clip(self.start, self.lower, self.upper)
        self._colours = P.colours(self.scene, self.parameters)
        # Multiple scattering's orders (static) chosen for the whole prior box, not the scene's values: the
        # chain compiles once and has the orders it needs wherever it walks (`structure`).
        self.orders_range = [structure.prior_range(pr) for pr in self.priors]
        self.scene = structure.for_range(self.scene, self.parameters, self.orders_range, self._colours,
                                         what="prior")
        self.render_metadata = structure.metadata(self.scene)
        self._target = jnp.asarray(self.target_np, self.dtype)
        self._mask = jnp.asarray(self.mask_np, self.dtype)
        if noise.kind == "absolute" or not noise.depends_on_model:
            sigma = noise.sigma_of(self.target_np, self.target_np)
            sigma = np.where(use, sigma, 1.0)
            self._sigma = jnp.asarray(sigma, self.dtype)
        else:
            self._sigma = None

        self.devices = list(jax.devices() if devices is None else devices)
        self.mesh = Mesh(np.asarray(self.devices), ("walkers",))
        self.sharding = NamedSharding(self.mesh, PartitionSpec("walkers"))
        self.batch = None
        self.traces = 0          # traces (compilations) of the batched function
        self.evaluations = 0     # walkers evaluated (excluding padding)
        self.calls = 0
        self.eval_time_s = 0.0
        self._batched = jax.jit(self._batched_fn, in_shardings=self.sharding, out_shardings=self.sharding)
        if batch is not None:
            self.set_batch(batch)

    # -- pieces, one θ (jax) --

    @property
    def ndim(self) -> int:
        return len(self.names)

    def image(self, theta):
        """The render (H, W, 3) at θ."""
        values = [jnp.asarray(theta[i], self.dtype) for i in range(self.ndim)]
        return sj.render(P.set_values(self.scene, self.parameters, values, self._colours))

    def log_prior(self, theta):
        theta = jnp.asarray(theta, self.dtype)
        return sum(pr.logpdf(theta[i]) for i, pr in enumerate(self.priors))

    def log_likelihood(self, theta):
        model = self.image(theta)
        sigma = self._sigma if self._sigma is not None else jnp.where(
            self._mask > 0, self.noise.sigma_of(model, self._target, jnp), 1.0)
        r = (model - self._target) / sigma
        return jnp.sum(self._mask * (-0.5 * r ** 2 - jnp.log(sigma) - 0.5 * math.log(2 * math.pi)))

    def _log_prob_one(self, theta):
        lp = self.log_prior(theta)
        ok = jnp.isfinite(lp)
        safe = jnp.where(ok, theta, jnp.asarray(self.reference, self.dtype))
        ll = self.log_likelihood(safe)
        out = jnp.where(ok, lp + ll, -jnp.inf)
        return jnp.where(jnp.isnan(out), -jnp.inf, out)

    def _batched_fn(self, thetas):
        self.traces += 1  # runs only while tracing
        return jax.vmap(self._log_prob_one)(thetas)

    # -- batches (numpy in, numpy out) --

    def set_batch(self, batch: int):
        """Evaluate in batches of `batch` walkers (rounded up to a multiple of the device count); each new
        batch size compiles once more."""
        n_dev = len(self.devices)
        self.batch = -(-int(batch) // n_dev) * n_dev

    def __call__(self, thetas) -> np.ndarray:
        thetas = np.asarray(thetas, float)
        if thetas.ndim != 2 or thetas.shape[1] != self.ndim:
            raise ValueError(f"expected (n, {self.ndim}) parameters, got {thetas.shape}")
        if self.batch is None:
            self.set_batch(len(thetas))
        began = time.perf_counter()
        out = []
        for start in range(0, len(thetas), self.batch):
            chunk = thetas[start:start + self.batch]
            padded = np.empty((self.batch, self.ndim))
            padded[:len(chunk)] = chunk
            padded[len(chunk):] = self.reference
            x = jax.device_put(jnp.asarray(padded, self.dtype), self.sharding)
            out.append(np.asarray(self._batched(x), float)[:len(chunk)])
        self.eval_time_s += time.perf_counter() - began
        self.calls += 1
        self.evaluations += len(thetas)
        return np.concatenate(out)

    def log_prob_one(self, theta) -> float:
        """One θ, unbatched (its own compilation; for checks)."""
        return float(jax.jit(self._log_prob_one)(jnp.asarray(theta, self.dtype)))

    def in_prior(self, thetas) -> np.ndarray:
        thetas = np.atleast_2d(np.asarray(thetas, float))
        return np.all((thetas >= self.lower) & (thetas <= self.upper), axis=1)

    def sigma_map(self, theta=None) -> np.ndarray:
        """σ per pixel (at θ if the noise depends on the model; else θ is ignored); 1 where masked out."""
        if self._sigma is not None:
            return np.asarray(self._sigma, float)
        model = np.asarray(self.image(np.asarray(theta if theta is not None else self.reference)), float)
        return np.where(self.mask_np > 0, self.noise.sigma_of(model, self.target_np), 1.0)

    def fit_weights(self) -> np.ndarray:
        """Per-pixel weights 1/σ (σ at the target for a model-relative noise), 0 where masked: for
        `fitting.fit`, whose Gauss–Newton covariance is then the Laplace approximation of this posterior."""
        if self._sigma is not None:
            sigma = np.asarray(self._sigma, float)
        else:
            sigma = self.noise.sigma_of(self.target_np, self.target_np)
        return np.where(self.mask_np > 0, 1.0 / np.where(self.mask_np > 0, sigma, 1.0), 0.0)


# --- running and summarising a chain ----------------------------------------------------------------------


def hdf_backend(filename, name="mcmc", **options):
    """An `emcee.backends.HDFBackend` that rewrites its per-step attributes (the random state, the
    iteration) in place: emcee's own re-creates them each step, and HDF5 does not reclaim the space, so its
    file grows by ~5 KB a step whatever the chain's size. Same file layout; emcee reads it unchanged."""
    import emcee

    class _InPlaceHDFBackend(emcee.backends.HDFBackend):
        def save_step(self, state, accepted):
            self._check(state, accepted)
            with self.open("a") as f:
                g = f[self.name]
                iteration = int(g.attrs["iteration"])
                g["chain"][iteration, :, :] = state.coords
                g["log_prob"][iteration, :] = state.log_prob
                if state.blobs is not None:
                    g["blobs"][iteration, :] = state.blobs
                g["accepted"][:] += accepted
                for i, value in enumerate(state.random_state):
                    key = f"random_state_{i}"
                    new = np.asarray(value)
                    old = np.asarray(g.attrs[key]) if key in g.attrs else None
                    if old is not None and old.shape == new.shape and old.dtype == new.dtype:
                        if not np.array_equal(old, new):
                            g.attrs.modify(key, value)
                    elif old is None or not np.array_equal(old, new):  # e.g. the generator's name
                        g.attrs[key] = value
                g.attrs.modify("iteration", iteration + 1)

    return _InPlaceHDFBackend(str(filename), name=name, **options)


def make_sampler(log_posterior: LogPosterior, nwalkers: int, backend=None, moves=None):
    """An `emcee.EnsembleSampler` (vectorize=True) whose batches are half the ensemble."""
    import emcee

    if nwalkers % 2 or nwalkers < 2 * log_posterior.ndim:
        raise ValueError(f"nwalkers must be even and at least {2 * log_posterior.ndim}, got {nwalkers}")
    log_posterior.set_batch(nwalkers // 2)
    return emcee.EnsembleSampler(nwalkers, log_posterior.ndim, log_posterior, vectorize=True,
                                 backend=backend, moves=moves)


def initial_walkers(log_posterior: LogPosterior, centre, scale, nwalkers: int, seed: int = 0) -> np.ndarray:
    """`nwalkers` points around `centre` (Gaussian, per-parameter `scale`), all inside the prior box."""
    rng = np.random.default_rng(seed)
    centre = np.asarray(centre, float)
    scale = np.asarray(scale, float)
    out = np.empty((nwalkers, len(centre)))
    for k in range(nwalkers):
        for _ in range(1000):
            x = centre + scale * rng.standard_normal(len(centre))
            if log_posterior.in_prior(x)[0]:
                break
            scale = scale * 0.9
        else:
            raise ValueError("cannot place walkers inside the prior around the centre")
        out[k] = x
    return out


def autocorr_time(chain: np.ndarray) -> np.ndarray:
    """τ per parameter of a chain (steps, walkers, P), without emcee's length check."""
    import emcee

    return np.asarray(emcee.autocorr.integrated_time(chain, tol=0), float)


def converged(tau, old_tau, steps: int, factor: float = 50.0, rtol: float = 0.01) -> bool:
    """The chain is longer than `factor`·τ and τ changed by less than `rtol` since the last check."""
    tau = np.asarray(tau, float)
    if old_tau is None or not np.all(np.isfinite(tau)):
        return False
    old_tau = np.asarray(old_tau, float)
    return bool(np.all(factor * tau < steps) and np.all(np.abs(old_tau - tau) / tau < rtol))


@dataclass
class ChainOutcome:
    steps: int            # total steps in the backend
    new_steps: int        # taken by this call
    converged: bool
    interrupted: bool
    tau: np.ndarray
    acceptance: float
    time_s: float
    evaluations: int


def run_chain(sampler, log_posterior: LogPosterior, initial=None, *, seed: int = 0, steps: int | None = None,
              max_steps: int = 20000, check_every: int = 100, factor: float = 50.0, rtol: float = 0.01,
              progress=True, should_stop: Callable[[], bool] = lambda: False) -> ChainOutcome:
    """Advance `sampler` (its backend resumes a stored chain) until converged (`steps` None) or for `steps`
    more steps. `initial` (walkers, P) starts an empty backend; `should_stop()` is polled after each step
    (a signal handler sets it), so a stop leaves the backend at a whole step."""
    from emcee import State

    backend = sampler.backend
    began = time.perf_counter()
    evaluations = log_posterior.evaluations
    done = backend.iteration
    if done > 0:
        state = backend.get_last_sample()
    else:
        if initial is None:
            raise ValueError("an empty chain needs initial walkers")
        state = State(np.asarray(initial, float), random_state=np.random.RandomState(seed).get_state())
    budget = steps if steps is not None else max(max_steps - done, 0)
    old_tau, tau = None, np.full(log_posterior.ndim, np.nan)
    is_converged, interrupted, taken = False, False, 0
    if budget > 0:
        for state in sampler.sample(state, iterations=budget, progress=progress):
            taken += 1
            total = backend.iteration
            if steps is None and total % check_every == 0:
                tau = autocorr_time(backend.get_chain())
                is_converged = converged(tau, old_tau, total, factor, rtol)
                old_tau = tau
                if is_converged:
                    break
            if should_stop():
                interrupted = True
                break
    total = backend.iteration
    if total >= 2:
        chain = backend.get_chain()
        tau = autocorr_time(chain)
        if steps is not None or not is_converged:
            # Judge as the full run would: τ now against τ check_every steps ago.
            past = total - check_every
            old = autocorr_time(chain[:past]) if past >= max(check_every, 2) else None
            is_converged = converged(tau, old, total, factor, rtol)
    acceptance = float(np.mean(backend.accepted / max(total, 1)))
    return ChainOutcome(steps=total, new_steps=taken, converged=is_converged, interrupted=interrupted, tau=tau,
                        acceptance=acceptance, time_s=time.perf_counter() - began,
                        evaluations=log_posterior.evaluations - evaluations)


def burn_in(tau, steps: int) -> int:
    """Steps to discard: 2·max τ, at most half the chain."""
    tau = np.asarray(tau, float)
    worst = np.nanmax(tau) if np.any(np.isfinite(tau)) else 0.0
    return int(min(2 * worst, steps // 2))


def summarise(backend, names, tau, laplace_std: dict | None = None) -> dict:
    """`{"params": {name: {median, p16, p84, laplace_std}}, "tau": {name: τ}, "acceptance", "steps"}`."""
    steps = int(backend.iteration)
    discard = burn_in(tau, steps)
    flat = backend.get_chain(discard=discard, flat=True)
    out = {"params": {}, "tau": {}, "acceptance": float(np.mean(backend.accepted / max(steps, 1))),
           "steps": steps, "discarded": discard, "samples": int(len(flat))}
    for i, name in enumerate(names):
        p16, median, p84 = np.percentile(flat[:, i], [16, 50, 84])
        std = None if laplace_std is None else laplace_std.get(name)
        out["params"][name] = {"median": float(median), "p16": float(p16), "p84": float(p84),
                               "laplace_std": None if std is None else float(std)}
        out["tau"][name] = float(tau[i]) if np.isfinite(tau[i]) else None
    return out
