r"""Phase functions: the angular distribution of scattered light.

Convention (as in Mitsuba 3, pbrt and Hillaire 2020): $\cos\theta$ is the cosine of the angle between the
light's propagation direction and the scattered direction. For a view ray with unit direction $\mathbf d$
(camera → scene) lit by a light in unit direction $\mathbf l$ (point → light),
$\cos\theta = \mathbf d\cdot\mathbf l$: looking toward the sun is $\cos\theta = 1$, forward scattering.
**g > 0 scatters forward.** The paper (Guo et al., after Eq. 6) says that negative g scatters forward; its θ is
measured from the opposite direction. A paper value g_paper therefore maps to g = −g_paper here.

Every phase function is normalised: $\int_{4\pi} p(\cos\theta)\,d\omega = 1$, units sr⁻¹.
"""

from __future__ import annotations

import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

_INV_4PI = 1.0 / (4.0 * math.pi)

# The paper's range for the "improved" (Cornette–Shanks) phase, and the standard one for HG.
HG_G_RANGE = (-0.999, 0.999)
CORNETTE_SHANKS_G_RANGE = (-0.75, 0.99)
# Gauss–Legendre nodes of `Phase.second_moment`'s default quadrature (Cornette–Shanks χ₂ within 1e-10 at
# g = 0.8, 3e-4 at g = 0.99, of 4096 nodes).
SECOND_MOMENT_NODES = 512


class Phase(eqx.Module):
    """A normalised phase function of the scattering angle; subclasses implement `of_angle`.

    Near a sharp peak the value depends on $1 - \\cos\\theta$ (or $1 + \\cos\\theta$ for g < 0), and forming it as
    `1 - d·l` from a float32 dot product leaves an absolute error of ~6e-8, which at |g| = 0.999 (denominator
    ≈ 1e-6) is a 10–30% error that depends on the CPU's rounding. `between` forms both from the vectors
    without cancellation: for unit vectors $1 - \\mathbf d\\cdot\\mathbf l = |\\mathbf d - \\mathbf l|^2/2$ and
    $1 + \\mathbf d\\cdot\\mathbf l = |\\mathbf d + \\mathbf l|^2/2$ (relative error ~1e-7 at any angle).

    What the integrators ask a phase instead of its type: `g_range` (the valid g of a phase with one, else
    None), `peaked` (a peak set by g that a coarse sphere of directions does not resolve), `exact_proposal`
    (`proposal()` samples it exactly: pdf = p), `proposal()` and `mean_cosine()`.
    """

    g_range: ClassVar[tuple[float, float] | None] = None
    peaked: ClassVar[bool] = False
    exact_proposal: ClassVar[bool] = False

    def __call__(self, cos_theta: Float[Array, "..."]) -> Float[Array, "..."]:
        """p(cos θ) in sr⁻¹, for a cosine already formed (a sampled one, a quadrature node)."""
        return self.of_angle(cos_theta, 1.0 - cos_theta, 1.0 + cos_theta)

    def between(self, direction: Float[Array, "3"], to_light: Float[Array, "3"]) -> Float[Array, ""]:
        """p in sr⁻¹ for light arriving along −`to_light` scattered into `direction` (unit vectors; cos θ = d·l),
        with 1 ∓ cos θ formed without cancellation."""
        difference = direction - to_light
        total = direction + to_light
        return self.of_angle(jnp.dot(direction, to_light), 0.5 * jnp.dot(difference, difference),
                             0.5 * jnp.dot(total, total))

    def of_angle(self, cos_theta, one_minus_cos, one_plus_cos):
        """p from cos θ, 1 − cos θ and 1 + cos θ (each formed as accurately as the caller can)."""
        raise NotImplementedError

    def proposal(self):
        """(kind, g) of the distribution the path tracer samples directions from: "hg" (Henyey–Greenstein of
        that g), "rayleigh" or "uniform" (this default: unbiased, if noisy, for any phase)."""
        return "uniform", None

    def mean_cosine(self):
        """The mean cosine g₁ = ∫ p cosθ dω (the first Legendre moment; dimensionless)."""
        raise TypeError(f"no mean cosine for the phase {type(self).__name__}")

    def second_moment(self):
        """χ₂ = ∫ p P₂(cosθ) dω (the second normalised Legendre moment; dimensionless): by default
        `SECOND_MOMENT_NODES` Gauss–Legendre nodes in cos θ (traced in the phase's parameters)."""
        x, w = np.polynomial.legendre.leggauss(SECOND_MOMENT_NODES)
        # The parameters' dtype (a float32 phase stays float32 where 64-bit types are on).
        leaves = jax.tree_util.tree_leaves(self)
        dtype = jnp.result_type(*leaves) if leaves else jnp.result_type(float)
        mu = jnp.asarray(x, dtype)
        return 2.0 * math.pi * jnp.sum(jnp.asarray(w, dtype) * self(mu) * 0.5 * (3.0 * mu * mu - 1.0))


class IsotropicPhase(Phase):
    """$p = 1/(4\\pi)$."""

    exact_proposal: ClassVar[bool] = True

    def of_angle(self, cos_theta, one_minus_cos, one_plus_cos):
        return jnp.full_like(cos_theta, _INV_4PI)

    def mean_cosine(self):
        return 0.0

    def second_moment(self):
        return 0.0


class RayleighPhase(Phase):
    """The paper's Eq. (2): $p = \\frac{3}{16\\pi}(1 + \\cos^2\\theta)$ (no parameter)."""

    exact_proposal: ClassVar[bool] = True

    def of_angle(self, cos_theta, one_minus_cos, one_plus_cos):
        return (3.0 / (16.0 * math.pi)) * (1.0 + cos_theta * cos_theta)

    def proposal(self):
        return "rayleigh", None

    def mean_cosine(self):
        return 0.0

    def second_moment(self):
        """1/10: (1 + cos²θ) = 4/3 + (2/3)P₂."""
        return 0.1


def _hg_denominator(g, one_minus_cos, one_plus_cos):
    """1 + g² − 2g cosθ without cancellation near the peak: (1 − g)² + 2g(1 − cosθ) for g ≥ 0 and
    (1 + g)² − 2g(1 + cosθ) for g < 0 (in float32 the naive sum loses 10% of the peak at |g| = 0.999)."""
    forward = (1.0 - g) ** 2 + 2.0 * g * one_minus_cos
    backward = (1.0 + g) ** 2 - 2.0 * g * one_plus_cos
    return jnp.where(g >= 0, forward, backward)


class HenyeyGreensteinPhase(Phase):
    """Standard, normalised Henyey–Greenstein (1941):
    $p = \\frac{1 - g^2}{4\\pi\\,(1 + g^2 - 2g\\cos\\theta)^{3/2}}$, g in [−0.999, 0.999].

    (The paper's Eq. 5 is neither normalised nor this function; we keep the standard one.)
    """

    g: Float[Array, ""]
    g_range: ClassVar[tuple[float, float]] = HG_G_RANGE
    peaked: ClassVar[bool] = True
    exact_proposal: ClassVar[bool] = True

    def of_angle(self, cos_theta, one_minus_cos, one_plus_cos):
        g = self.g
        denom = _hg_denominator(g, one_minus_cos, one_plus_cos)
        return _INV_4PI * (1.0 - g) * (1.0 + g) / (denom * jnp.sqrt(denom))

    def proposal(self):
        return "hg", self.g

    def mean_cosine(self):
        return self.g

    def second_moment(self):
        return self.g * self.g


class CornetteShanksPhase(Phase):
    """The paper's "improved Henyey–Greenstein" phase, Eq. (6), after Cornette & Shanks (1992):
    $p = \\frac{3(1 - g^2)}{8\\pi(2 + g^2)}\\,\\frac{1 + \\cos^2\\theta}{(1 + g^2 - 2g\\cos\\theta)^{3/2}}$,
    g in [−0.75, 0.99] (the paper's range). At g = 0 it is the Rayleigh phase.
    """

    g: Float[Array, ""]
    g_range: ClassVar[tuple[float, float]] = CORNETTE_SHANKS_G_RANGE
    peaked: ClassVar[bool] = True

    def of_angle(self, cos_theta, one_minus_cos, one_plus_cos):
        g = self.g
        denom = _hg_denominator(g, one_minus_cos, one_plus_cos)
        norm = 3.0 * (1.0 - g) * (1.0 + g) / (8.0 * math.pi * (2.0 + g * g))
        return norm * (1.0 + cos_theta * cos_theta) / (denom * jnp.sqrt(denom))

    def proposal(self):
        """Henyey–Greenstein of the same g (the weight p_CS/p_HG is at most 1.5)."""
        return "hg", self.g

    def mean_cosine(self):
        """3g(4 + g²)/(5(2 + g²))."""
        g = self.g
        return 3.0 * g * (4.0 + g * g) / (5.0 * (2.0 + g * g))
