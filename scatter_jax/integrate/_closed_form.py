r"""Single scattering integrated in closed form where the scene allows: one homogeneous box fog lit by
directional lights (no shadow maps, no multiple-scattering source).

On a view ray $\mathbf x(t) = \mathbf o + t\mathbf d$ inside the box, light $l$ (unit `to_light`
$\boldsymbol\ell$, irradiance $E_l$) reaches $\mathbf x(t)$ through the fog along $s(t) = \min_i s_i(t)$, the
distance to the box's exit along $\boldsymbol\ell$: each face's $s_i(t) = (b_i - o_i - t d_i)/\ell_i$ is linear in
t, so $s$ is piecewise linear, its pieces split at the t where two faces' distances cross (at most three
points). The phase $p(\mathbf d\cdot\boldsymbol\ell)$ is constant along the ray, so with $\sigma = (\beta +
\kappa)\rho$ and $a$ where the fog begins on the marched range,

$$L = \sum_l E_l\,\beta\rho\,p_l \int_a^b e^{-\sigma(t - a)}\,e^{-\sigma s(t)}\,dt,$$

and on a piece $[u, v]$ where $s$ is linear the integrand is $e^{-kt}$ times a constant, $k = \sigma(1 -
m)$, $m = (s(u) - s(v))/(v - u)$: $\int_u^v = \Delta\,e^{-\sigma((e - a) + s(e))}\,\frac{1 - e^{-|k|\Delta}}
{|k|\Delta}$ with e the piece's end at which the exponent is largest (u for k ≥ 0, v for k < 0), which neither
overflows nor cancels. The march (`_march.march_ray`) with `render.closed_form: true` takes this instead of its
segments for such a scene: exact at any number of samples, and differentiable in β, g, ρ like the march.
"""

from __future__ import annotations

import jax.numpy as jnp


def closed_form_applies(media, lights, multiple, shadow_maps, clip_to_media) -> bool:
    """Whether `box_single_scattering` gives a ray's in-scattering exactly: one medium, a homogeneous bounded
    box (`Medium.is_bounded`, not `is_heterogeneous`), of one scattering component, lit only by directional
    lights, with no shadow maps and no multiple-scattering source. Static (the scene's structure)."""
    if len(media) != 1 or multiple is not None or shadow_maps is not None or not clip_to_media:
        return False
    medium = media[0]
    if not medium.is_bounded or medium.is_heterogeneous or medium.confined or len(medium.components()) != 1:
        return False
    return all(not light.positional for light in lights)


def _mean_exponential(y):
    """(1 − e^{−y})/y for y ≥ 0, stable at 0 (series) with finite gradients on both branches."""
    small = y < 1e-4
    y_safe = jnp.where(small, 1.0, y)
    return jnp.where(small, 1.0 - 0.5 * y + y * y / 6.0, -jnp.expm1(-y_safe) / y_safe)


def _exit_distance(box_min, box_max, to_light, position):
    """Distance (m) from `position` (…, 3) inside the box to its exit along `to_light`: min over the axes the
    light is not parallel to."""
    positive = to_light > 0
    face = jnp.where(positive, box_max, box_min)
    parallel = to_light == 0
    safe = jnp.where(parallel, 1.0, to_light)
    per_axis = jnp.where(parallel, jnp.inf, (face - position) / safe)
    return jnp.maximum(jnp.min(per_axis, axis=-1), 0.0)


def box_single_scattering(medium, lights, origin, direction, t_near, t_end):
    """Single-scattered radiance (c,) of the box fog along the ray over [t_near, t_end], and the view
    transmittance (c,) to t_end, both exact (module docstring)."""
    ((beta, absorption, phase),) = medium.components()
    sigma = (beta + absorption) * medium.rho
    t0, t1 = medium.view_interval(origin, direction)
    a = jnp.minimum(jnp.maximum(t0, t_near), t_end)
    b = jnp.minimum(jnp.maximum(t1, a), t_end)
    radiance = jnp.zeros_like(beta)
    for light in lights:
        to_light = light.to_light
        # The t at which two faces' exit distances cross: s_i(t) = c_i − t·m_i, c_i = (b_i − o_i)/ℓ_i, m_i = d_i/ℓ_i.
        face = jnp.where(to_light > 0, medium.box_max, medium.box_min)
        parallel = to_light == 0
        safe = jnp.where(parallel, 1.0, to_light)
        c = (face - origin) / safe
        m = direction / safe
        crossings = []
        for i, j in ((0, 1), (0, 2), (1, 2)):
            slope = m[i] - m[j]
            usable = ~parallel[i] & ~parallel[j] & (slope != 0)
            t = (c[i] - c[j]) / jnp.where(usable, slope, 1.0)
            crossings.append(jnp.where(usable, jnp.clip(t, a, b), a))
        points = jnp.sort(jnp.stack([a, *crossings, b]))
        u, v = points[:-1], points[1:]
        length = v - u
        s_u = _exit_distance(medium.box_min, medium.box_max, to_light, origin + u[:, None] * direction)
        s_v = _exit_distance(medium.box_min, medium.box_max, to_light, origin + v[:, None] * direction)
        slope = (s_u - s_v) / jnp.where(length > 0, length, 1.0)
        k = sigma[None, :] * (1.0 - slope[:, None])  # (pieces, c)
        start = k >= 0
        end_t = jnp.where(start, u[:, None], v[:, None])
        end_s = jnp.where(start, s_u[:, None], s_v[:, None])
        exponent = -sigma[None, :] * ((end_t - a) + end_s)
        integral = length[:, None] * jnp.exp(exponent) * _mean_exponential(jnp.abs(k) * length[:, None])
        scattering = beta * medium.rho * phase.between(direction, to_light)
        radiance = radiance + light.irradiance * scattering * jnp.sum(integral, axis=0)
    transmittance = jnp.exp(-sigma * (b - a))
    return radiance, transmittance
