r"""Atmospheric colour synthesis (the paper's sec. III.G, Eq. 25–27): an optional stage after the physical render.

The paper adds to its fog an artistic ambient colour that grows with height and peaks at noon (Eq. 25), a
sun colour interpolated through the day (Eq. 26), and blends them with the scene beyond a distance threshold
(Eq. 27). None of it is physics: here it is a separate stage, `"composite": {...}` in a scene file, applied
to the rendered radiance inside the same compiled render. Per pixel, with the render's layers:

- $C_{fog}$: the physical radiance of the pixel (the fog as rendered, in front of the scene);
- $C_r$: the scene's colour, the attenuated background (ground, sky model, the sun's disk) alone;
- $d$: the pixel's depth (inf where its ray leaves the scene); the *vertex* $\mathbf v$ is the point it sees,
  $\mathbf o + d\,\mathbf w$;
- $H_{cur}$: the vertex's height above `base_m`, clipped to $[0, H_{total}]$ ($H_{total}$ for rays that
  leave the scene).

With $\tau = \mathrm{clip}((T_{cur} - T_{start})/(T_{end} - T_{start}), 0, 1)$,

$$C_{amb} = \frac{H_{cur}}{2H_{total}}\,(1 - \cos 2\pi\tau)\,C_{inc} + C_{stan} \quad (25)$$

$$C_{sun} = [\tau C_0 + (1 - \tau) C_{s\text{-}end}]\;\max(0, \hat V_{s\to f}\cdot\hat V_{v\to f}) \quad (26)$$

$$C_{final} = C_{fog}\ (d < l), \qquad (1-\alpha)(C_r + C_{sun} + C_{amb}) + \alpha C_{fog}\ (d \ge l). \quad (27)$$

$\hat V_{s\to f}$ is the unit vector from the sun to the fog centre ($-$`to_light`), $\hat V_{v\to f}$ the one
from the vertex to the fog centre (for a vertex at infinity, $-\mathbf w$); the paper leaves the product's sign
free, we clamp it at 0 so that a colour is never negative. Eq. 26 as printed weighs $C_0$ by τ, so $C_0$ is
the colour at $T_{end}$ and $C_{s-end}$ the one at $T_{start}$; we keep the printed form. Outside
$[T_{start}, T_{end}]$ the sun is down and $C_{sun} = 0$. The artistic colours are in units of `scale`
(default: the first directional light's irradiance, averaged over the render's channels, over π — the
radiance of a white Lambertian surface facing that light), so that 1 is "as bright as a white wall in sun".

`"mode": "physical"` keeps Eq. 27 and the alignment factor of Eq. 26 but takes the colours from the scene's
own media instead of the curves, at `levels` heights above the fog centre (interpolated at $H_{cur}$):

- $C_{sun}(h) = E_{sun}\,T(\mathbf x_h \to \text{sun})/\pi$, the transmittance toward the sun through every
  medium (`march.light_transmittance`; 0 in the planet's shadow, so night is dark);
- $C_{amb}(h) = E_{sky}(h)/\pi$, $E_{sky} = \int_{\Omega^+} L(\boldsymbol\omega)\cos\theta\,d\omega$ the
  irradiance of a horizontal surface from the upper hemisphere, $L$ marched by the renderer itself (media,
  lights, the sky model; the sun's disk left out, it is $C_{sun}$), by Gauss–Legendre in $\cos\theta$ times
  the midpoint rule in azimuth.

`"mode": "none"` is the identity. Every number (colours, times, α, l, heights, the fog centre) is traced:
changing one, or the time of a sequence's frame, does not recompile. `mode`, `levels`, `samples`,
`zenith_steps` and `azimuth_steps` are structure: changing one recompiles.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from scatter_jax.integrate._march import light_transmittance, march_ray
from scatter_jax.lights._lights import first_directional_index

COMPOSITE_MODES = ("paper", "physical", "none")

# Defaults of the paper-curve mode: colours in units of `scale` (a white wall facing the sun is 1).
DEFAULT_START_H = 6.0
DEFAULT_END_H = 18.0
DEFAULT_AMBIENT_STANDARD = (0.010, 0.012, 0.018)
DEFAULT_AMBIENT_INCREMENT = (0.040, 0.050, 0.070)
DEFAULT_SUN_COLOUR_0 = (0.30, 0.15, 0.07)       # Eq. 26's C_0: weight τ, the colour at T_end (evening)
DEFAULT_SUN_COLOUR_S_END = (0.30, 0.22, 0.13)   # Eq. 26's C_s-end: weight 1 − τ, the colour at T_start
DEFAULT_ALPHA = 0.5
DEFAULT_THRESHOLD_M = 50.0
DEFAULT_HEIGHT_TOTAL_M = 100.0


def day_fraction(time_h, start_h, end_h):
    """τ = (T_cur − T_start)/(T_end − T_start), unclipped (Eq. 25–26)."""
    return (time_h - start_h) / (end_h - start_h)


def ambient_colour(height_m, height_total_m, tau, increment, standard):
    """Eq. 25: C_amb = H_cur/(2 H_total) · (1 − cos 2πτ) · C_inc + C_stan; `height_m` (...,), colours (3,),
    returns (..., 3). `height_m` is taken as given (the caller clips it to [0, H_total])."""
    ratio = height_m / (2.0 * height_total_m)
    return (ratio * (1.0 - jnp.cos(2.0 * math.pi * tau)))[..., None] * increment + standard


def sun_colour(tau, colour_0, colour_s_end):
    """Eq. 26's colour: τ·C_0 + (1 − τ)·C_s-end (3,)."""
    return tau * colour_0 + (1.0 - tau) * colour_s_end


def sun_alignment(to_light, vertex_to_centre):
    """Eq. 26's factor max(0, V̂_s→f · V̂_v→f): V_s→f = −to_light, `vertex_to_centre` (..., 3) unit."""
    return jnp.maximum(-(vertex_to_centre @ to_light), 0.0)


def blend(fog, scene_colour, sun, ambient, depth_m, alpha, threshold_m):
    """Eq. 27: C_fog where d < l, else (1 − α)(C_r + C_sun + C_amb) + α C_fog; colours (..., 3), depth (...,).

    l = inf counts every pixel as near, those whose rays leave the scene (d = inf) included: no blend."""
    far = (1.0 - alpha) * (scene_colour + sun + ambient) + alpha * fog
    near = (depth_m < threshold_m) | jnp.isinf(threshold_m)
    return jnp.where(near[..., None], fog, far)


def hemisphere_quadrature(zenith_steps: int, azimuth_steps: int, dtype=np.float64):
    """Directions (n, 3) about +z and weights (n,) with Σ w f(ω) ≈ ∫_{Ω+} f(ω) cos θ dω (exact for f = 1: π).

    Gauss–Legendre in μ = cos θ on (0, 1) times the midpoint rule in azimuth.
    """
    nodes, weights = np.polynomial.legendre.leggauss(zenith_steps)
    mu = 0.5 * (nodes + 1.0)
    w_mu = 0.5 * weights
    phi = (np.arange(azimuth_steps) + 0.5) * (2.0 * math.pi / azimuth_steps)
    mu_g, phi_g = np.meshgrid(mu, phi, indexing="ij")
    sin_theta = np.sqrt(1.0 - mu_g ** 2)
    directions = np.stack([sin_theta * np.cos(phi_g), sin_theta * np.sin(phi_g), mu_g], axis=-1)
    w = w_mu[:, None] * mu_g * (2.0 * math.pi / azimuth_steps)  # cos θ · dμ dφ
    return directions.reshape(-1, 3).astype(dtype), w.reshape(-1).astype(dtype)


class Composite(eqx.Module):
    """The `composite` stage of a scene (see the module docstring for the keys' meaning)."""

    mode: str = eqx.field(static=True)
    time_h: Float[Array, ""]
    start_h: Float[Array, ""]
    end_h: Float[Array, ""]
    base_m: Float[Array, ""]
    height_total_m: Float[Array, ""]
    ambient_standard: Float[Array, "3"]
    ambient_increment: Float[Array, "3"]
    sun_colour_0: Float[Array, "3"]
    sun_colour_s_end: Float[Array, "3"]
    alpha: Float[Array, ""]
    threshold_m: Float[Array, ""]
    fog_centre: Float[Array, "3"]
    scale: Float[Array, ""] | None
    sun_index: int = eqx.field(static=True)
    levels: int = eqx.field(static=True, default=3)
    samples: int = eqx.field(static=True, default=32)
    zenith_steps: int = eqx.field(static=True, default=6)
    azimuth_steps: int = eqx.field(static=True, default=12)
    # True when `time_h` was taken from the scene's `time` section: a sequence then moves it with the sun.
    time_from_clock: bool = eqx.field(static=True, default=False)

    def level_heights(self):
        """The heights (m above `base_m`) where the physical mode evaluates its colours: (levels,)."""
        if self.levels == 1:
            return jnp.zeros((1,), self.height_total_m.dtype)
        return jnp.linspace(0.0, 1.0, self.levels, dtype=self.height_total_m.dtype) * self.height_total_m

    def physical_colours(self, media, lights, sky):
        """(C_sun, C_amb) at each level: (levels, c) each, in the render's channels (before `to_rgb`)."""
        sun = lights[self.sun_index]
        dtype = self.height_total_m.dtype
        points = jnp.stack([jnp.broadcast_to(self.fog_centre[0], self.level_heights().shape),
                            jnp.broadcast_to(self.fog_centre[1], self.level_heights().shape),
                            self.base_m + self.level_heights()], axis=-1)
        sun_radiance = jax.vmap(lambda x: sun.irradiance * light_transmittance(media, x, sun.to_light))(points)
        sun_radiance = sun_radiance / math.pi
        # The sky's irradiance without the sun's disk: the direct sun is C_sun.
        diffuse_lights = tuple(light.without_disk() for light in lights)
        directions, weights = hemisphere_quadrature(self.zenith_steps, self.azimuth_steps)
        directions = jnp.asarray(directions, dtype)
        weights = jnp.asarray(weights, dtype)
        jitter = jnp.asarray(0.5, dtype)
        zero = jnp.asarray(0.0, dtype)
        far = jnp.asarray(jnp.inf, dtype)

        def radiance(point, direction):
            scattered, _, _, background = march_ray(media, diffuse_lights, point, direction, zero, far, jitter,
                                                    self.samples, sky)
            return scattered + background

        def irradiance(point):
            values = jax.vmap(lambda d: radiance(point, d))(directions)
            return weights @ values

        ambient = jax.lax.map(irradiance, points) / math.pi
        return sun_radiance, ambient

    def __call__(self, scene, media, sky, radiance, background, depth):
        """Eq. 27 on a rendered image.

        **Arguments:** `scene`: the `Scene`; `media`, `sky`: as prepared for the render; `radiance`
        (H, W, 3): the physical render (linear sRGB); `background` (H, W, c): the attenuated background
        in the render's channels (C_r); `depth` (H, W) m.

        **Returns:** the composited radiance (H, W, 3).
        """
        if self.mode == "none":
            return radiance
        to_rgb = (lambda x: x) if scene.channels_to_rgb is None else (lambda x: x @ scene.channels_to_rgb)
        scene_colour = to_rgb(background)
        camera = scene.camera
        directions, _, _, valid = camera.rays(1)
        directions, valid = directions[:, :, 0, :], valid[:, :, 0]
        finite = jnp.isfinite(depth)
        vertex = camera.position + jnp.where(finite, depth, 0.0)[..., None] * directions
        height = jnp.where(finite, jnp.clip(vertex[..., 2] - self.base_m, 0.0, self.height_total_m),
                           self.height_total_m)
        offset = self.fog_centre - vertex
        length = jnp.sqrt(jnp.sum(offset * offset, axis=-1, keepdims=True))
        toward_centre = jnp.where(finite[..., None] & (length > 0), offset / jnp.where(length > 0, length, 1.0),
                                  -directions)
        to_sun = scene.lights[self.sun_index].to_light
        alignment = sun_alignment(to_sun, toward_centre)[..., None]

        if self.mode == "paper":
            tau_raw = day_fraction(self.time_h, self.start_h, self.end_h)
            tau = jnp.clip(tau_raw, 0.0, 1.0)
            scale = self.scale if self.scale is not None else \
                jnp.mean(scene.lights[self.sun_index].irradiance) / math.pi
            daytime = (tau_raw >= 0.0) & (tau_raw <= 1.0)
            ambient = scale * ambient_colour(height, self.height_total_m, tau, self.ambient_increment,
                                             self.ambient_standard)
            sun = jnp.where(daytime, scale * sun_colour(tau, self.sun_colour_0, self.sun_colour_s_end), 0.0)
            sun = sun * alignment
        else:  # physical
            sun_levels, ambient_levels = self.physical_colours(media, scene.lights, sky)
            sun_levels, ambient_levels = to_rgb(sun_levels), to_rgb(ambient_levels)
            heights = self.level_heights()

            def at_height(values):
                if self.levels == 1:
                    return jnp.broadcast_to(values[0], height.shape + (3,))
                return jnp.stack([jnp.interp(height, heights, values[:, k]) for k in range(3)], axis=-1)

            ambient = at_height(ambient_levels)
            sun = at_height(sun_levels) * alignment
        blended = blend(radiance, scene_colour, sun, ambient, depth, self.alpha, self.threshold_m)
        return jnp.where(valid[..., None], blended, radiance)  # outside a fisheye's image circle: untouched


def parse_composite(s, lights, camera, clock, dtype) -> Composite:
    """The scene's `composite` section (a `_schema.Section`) as a `Composite`.

    `lights`: the parsed lights (the sun is the first directional one); `camera`: for the default fog centre
    (its `look_at`); `clock`: the scene's `solar.SunClock` or None (the default `time_h`).
    """
    mode = s.choice("mode", COMPOSITE_MODES, "paper")
    sun_index = first_directional_index(lights)
    if sun_index is None and mode != "none":
        raise s.error("mode", f"{mode!r} needs a directional light (the sun) in lights")
    if "time_h" in s.data or clock is None:
        time_h = s.number("time_h", 12.0, lo=0.0, hi=48.0)
        from_clock = False
    else:
        time_h = clock.local_hours
        s.normalised["time_h"] = time_h
        from_clock = True
    start = s.number("start_h", DEFAULT_START_H, lo=0.0, hi=48.0)
    end = s.number("end_h", DEFAULT_END_H, lo=0.0, hi=48.0)
    if not end > start:
        raise s.error("end_h", f"{end:g} must be after start_h ({start:g})")
    base = s.number("base_m", 0.0)
    total = s.number("height_total_m", DEFAULT_HEIGHT_TOTAL_M, lo=0.0, lo_open=True)
    standard = s.colour("ambient_standard", list(DEFAULT_AMBIENT_STANDARD))
    increment = s.colour("ambient_increment", list(DEFAULT_AMBIENT_INCREMENT))
    colour_0 = s.colour("sun_colour_0", list(DEFAULT_SUN_COLOUR_0))
    colour_s_end = s.colour("sun_colour_s_end", list(DEFAULT_SUN_COLOUR_S_END))
    alpha = s.number("alpha", DEFAULT_ALPHA, lo=0.0, hi=1.0)
    threshold = s.number("threshold_m", DEFAULT_THRESHOLD_M, lo=0.0, allow_inf=True)
    centre = s.vector3("fog_centre", [float(x) for x in np.asarray(camera.look_at)])
    scale = s.number("scale", None, lo=0.0, allow_inf=False) if s.data.get("scale") is not None else None
    if scale is None:
        s.raw("scale", None)
        s.normalised["scale"] = None
    levels = s.number("levels", 3, lo=1, hi=64, integer=True)
    samples = s.number("samples", 32, lo=1, hi=4096, integer=True)
    zenith = s.number("zenith_steps", 6, lo=1, hi=64, integer=True)
    azimuth = s.number("azimuth_steps", 12, lo=1, hi=256, integer=True)
    s.finish()

    def a(x):
        return jnp.asarray(x, dtype)

    return Composite(mode=mode, time_h=a(time_h), start_h=a(start), end_h=a(end), base_m=a(base),
                     height_total_m=a(total), ambient_standard=a(standard), ambient_increment=a(increment),
                     sun_colour_0=a(colour_0), sun_colour_s_end=a(colour_s_end), alpha=a(alpha),
                     threshold_m=a(threshold), fog_centre=a(centre), scale=None if scale is None else a(scale),
                     sun_index=-1 if sun_index is None else sun_index, levels=levels, samples=samples,
                     zenith_steps=zenith, azimuth_steps=azimuth, time_from_clock=from_clock)
