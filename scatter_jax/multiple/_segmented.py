r"""Multiple scattering, the "segmented" method: the paper's sec. III.B (Eq. 7–9) on a voxel grid of a bounded
medium (`BoxFog`, `GridFog`), with δ-M scaling (Wiscombe 1977) and Nakajima & Tanaka's (1988) single-scattering
correction for forward-peaked phases, less what it counts twice in the glow around the light.

**The transport it discretises.** Write $J_v(\mathbf x, \boldsymbol\omega)$ for the radiance emitted per metre by
order v (light scattered v times, propagating along ω), $S_v = J_v/\sigma_s$ for the in-scattered radiance per
unit scattering coefficient. Order v + 1 is order v's emission carried through the medium and scattered once
more; the radiance arriving at x is a volume integral over the emitters y:

$$S_{v+1}(\mathbf x, \boldsymbol\omega) = \int dV_y\; p(\boldsymbol\omega\cdot\boldsymbol\omega_{yx})\,
  \frac{T(\mathbf x, \mathbf y)\,J_v(\mathbf y, \boldsymbol\omega_{yx})}{|\mathbf x - \mathbf y|^2},
  \qquad \boldsymbol\omega_{yx} = \frac{\mathbf x - \mathbf y}{|\mathbf x - \mathbf y|}.$$

**Voxels.** The paper's segments of averaged density become `grid`³ voxels (cell-centred over the medium's box;
`multiple.medium_grid`: 16³ for a homogeneous box, 8³ for a grid fog and a lamp's region by default), each of volume V and averaged density. Voxel j acts on voxel i as a source of volume V (the paper's Eq. 7–8:
order v gathers order v − 1 from its neighbours through the phase function and the transmittance between them,
$T_{ij} = \exp(-\sigma_t\Delta x)$ with the minus sign that Eq. 8 drops). Within `NEAR_FIELD_CELLS` cells along
every axis, the voxel itself included, the kernel is the exact average over both voxels of
$e^{-\sigma_t r}B_kB_{k'}/r^2$ (`near_field_kernels`: the r² of the volume element cancels the 1/r², so it is a
smooth integral; in a grid fog at the medium's mean extinction, times the pair's own transmittance over the
mean's). Farther away the kernel's size is the integral of $1/|\mathbf x_i - \mathbf y|^2$ over a ball of the
voxel's volume (radius $a = (3V/4\pi)^{1/3}$), $K(d) = 2\pi a + \frac{\pi}{d}(a^2 - d^2)\ln\left|\frac{d + a}{d -
a}\right|$ ($\to V/d^2$), times $T_{ij}$, and the directions in which voxel i sees voxel j are averaged over the
source cube (`direction_products`, 2³ Gauss points weighted by the solid angle). The balls were once used on
every offset: 38% too large for a cube's own kernel and 3× for a flat voxel's neighbour across its thin side,
they made the operator scatter 1.2× the light in a 3:3:1 box, and the energy-conserving scale below then
darkened the boxes (7% seen from inside one). `neighbours` (the paper's M) limits the gather to the M nearest
voxels (0 = all; the default, since in thin fog the far voxels matter as much as the near ones).

**Directions: spherical harmonics of degree 3 in a fixed frame.** Each voxel's $S_v(\boldsymbol\omega)$ is
$\sum_k s_k B_k(\boldsymbol\omega)$, $B_k$ the 16 real spherical harmonics l ≤ L = 3 scaled so that
$\sum_m B_{lm}(\boldsymbol\omega)B_{lm}(\boldsymbol\omega') = P_l(\boldsymbol\omega\cdot\boldsymbol\omega')$
(`angular_basis`). The phase, expanded in Legendre polynomials with coefficients $p_l$, is then
$p(\boldsymbol\omega\cdot\boldsymbol\omega') = \sum_k p_{l(k)}B_k(\boldsymbol\omega)B_k(\boldsymbol\omega')$
exactly (the addition theorem), so the gather is $s^{v+1}_k(i) = p_{l(k)}\sum_j \sigma_s(j)T_{ij}K_{ij}
\sum_{k'}\langle B_kB_{k'}\rangle_{ij}\,s^v_{k'}(j)$ with no approximation in angle beyond the basis itself.
The frame is the same for every voxel and light: directional, point and spot lights, and the flux of light
scattered many times that leaves a box through its side faces, are all held alike (an earlier expansion about
the light's axis, l ≤ 8, could not: it was 12% off at HG g = 0.8 and 29% seen from inside the box).

**Forward peaks: δ-M.** 16 numbers cannot hold an HG g = 0.8 lobe. δ-M writes the phase as
$f\,\delta(\boldsymbol\omega\cdot\boldsymbol\omega' - 1)/2\pi + (1 - f)\,p'$ with $f = \chi_{L+1}$ (the
normalised moment of degree 4: g⁴ for HG, 0 for isotropic and Rayleigh scattering) and $p'$'s moments
$\chi'_l = (\chi_l - f)/(1 - f)$, l ≤ L: the forward fraction f is light that goes on as if unscattered, and
what remains is exactly representable (`delta_m_phase`). The orders are computed in the scaled medium,
$\sigma_s' = (1 - f)\sigma_s$, $\sigma_t' = \sigma_t - f\sigma_s$, lit by the light attenuated with σ_t'.
The view ray sees them through σ_s' T' = (1 − f) σ_s T e^{fβℓ} (ℓ the column from the point to the camera;
the march applies σ_s T). Order 1 stays the marcher's exact single scattering; what δ-M's scaled beam adds
to it — Nakajima & Tanaka's single scattering with the full phase and the scaled transmittances, less the
exact one: the light scattered into the forward peak and then once toward the camera — is added to the
source (`_forward_peak_factor`). Without that term the g = 0.8 boxes are 12–15% dark; with it they are within
3% of the path tracer, seen from outside and from inside (docs/multiple_scattering.md). Seen toward the light
it counts the paths that scatter only in the peak once per scattering; that excess, in the peak's own narrow
lobe around the light's direction (`peak_lobe`), is taken off (`_forward_peak_factor`).

**The view ray** adds $\beta\rho(\mathbf x)\,[\sum_k B_k(-\mathbf d)\,c_k(\mathbf x) + \sum_{lights}
(p(\mathbf a\cdot(-\mathbf d))\,F(\mathbf x) - K(\mathbf a\cdot(-\mathbf d))\,G(\mathbf x))]$: the
coefficients c (orders ≥ 2, with the view's δ-M factor) are
interpolated trilinearly to a `VIEW_UPSAMPLING`× finer grid (extrapolated linearly over the half voxel at the
faces) and evaluated there toward the camera; the forward-peak factors F, G are computed on that grid; the march
reads both at the nearest fine cell, for all of a ray's samples before its scan (see `march.march_ray`), and
takes the phase at the ray's own scattering angle. Within a few fine cells of the camera, where the direction
to the camera turns across a cell, the harmonics are evaluated with the ray's own direction instead
(`SegmentedSource.ray_correction`: after the march, for the whole frame, and only where the camera is that
close).

**Energy conservation and the orders beyond the last.** With the ball kernels on every offset the discrete
operator scattered more light than the medium (1.15–1.40× in an albedo-1 300 × 100 × 100 m haze on 8³ voxels,
a gain of 1.076 at its central voxels) and the sum over orders ran away; with the exact near kernels its
column sums are the medium's to a few per cent (a test). Each source voxel's column is still scaled to scatter the medium's $\varpi'(1 - P_{esc})$ of its emission again, $P_{esc}$ the
voxel-averaged escape probability from the box (`escape_probability`, `_energy_conserving`): the operator's
column sums are then below 1 and bound its spectral radius. Orders beyond the last computed one are added
(`render.multiple.tail`) as the geometric series of the last two orders' ratio, capped by that bound
(`_geometric_tail`), for the directional parts, and summed exactly for the isotropic part: one more order,
then $(I - A)^{-1}A$ of it with A the operator's isotropic block in the similarity-scaled medium (conjugate
gradients per channel, A applied by FFTs in a homogeneous box and as a dense matrix in a grid fog of up to
`DENSE_TAIL_VOXELS` voxels, `_isotropic_tail`); in a box tens of mean free paths thick the
last order's shape is still far from the slowest mode, and the geometric series alone left its middle dark.
Order 1 is averaged over `ORDER_ONE_SUBVOXEL`³ points of each voxel (e^{−τ} is convex across a thick voxel).
Loading a scene warns where a bounded medium is beyond the range where the method is accurate
(`range_warnings`: voxels thicker than `MAX_VOXEL_OPTICAL_THICKNESS`, mean cosine above `MAX_MEAN_COSINE`).

**Cost and memory.** For a homogeneous box an order is a convolution (any light), applied by FFTs
(`_convolution_operator`; the kernels' mirror symmetries make their spectra real and cheap to tabulate); grid fog uses a gather over N = grid³ receivers × N (or M) sources, chunked with
`lax.map` (`GATHER_PAIRS` pairs at once) and its geometry cached for all orders up to `CACHED_PAIR_TERMS`. The
orders run in a Python loop (their number is static, `multiple.resolve_orders`). Everything is traced in β, g,
ρ and the geometry: a fit compiles once. Grid fog: voxel densities are the averages of the trilinear profile
(2³ Gauss points per voxel), and the transmittance between voxels takes the mean density of `COLUMN_POINTS`
points on the segment (nearest voxel); box fog's is exact. Light exchanged between different media (a fog box
inside the atmosphere) is not modelled: each bounded medium scatters its own light (the other media still
attenuate the light reaching it).

**Point and spot lights in a height fog** (which the altitude table of `multiple_lut` cannot hold): each gets a
region, a box around its reach in which this method runs on the fog's own densities (`FogRegion`,
`region_box`); the view march samples the box as finely as a medium (`SegmentedSource.view_intervals`) and
reads the region's table at `REGION_READS_PER_RAY` points across it.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from scatter_jax.geometry._intersect import ray_box
from scatter_jax.integrate._march import light_transmittance, segment_mean_transmittance
from scatter_jax.multiple._source import MultipleSource, medium_grid, medium_orders, region_orders

# The degree L of the voxels' spherical-harmonic radiance: (L + 1)² = 16 numbers per voxel and channel. δ-M keeps
# the phase's moments up to L and treats the rest of its forward peak as unscattered (`delta_m_phase`). L = 2 is
# as good for directional light but 8% off the path tracer for HG g = 0.8 lit by a point or spot light (L = 3:
# 3.6%); measured in docs/multiple_scattering.md.
SH_DEGREE = 3
# Gauss–Legendre nodes for the phase's Legendre coefficients (a g = 0.99 CS lobe needs ~100).
PHASE_QUADRATURE_NODES = 256
# The largest δ-M forward fraction f (1 − f divides the scaled moments).
MAX_FORWARD_FRACTION = 0.95
# Gauss–Legendre points per axis over a source voxel that give the directions in which it is seen.
CUBE_NODES = 2
# Receiver–source pairs evaluated at once in a gather (memory: pairs × (L + 1)⁴ numbers).
GATHER_PAIRS = 1 << 16
# Pair terms up to which the gather's geometry is computed once for all orders; above it, it is recomputed by
# each order to bound memory.
CACHED_PAIR_TERMS = 1 << 22
# Fine cells per voxel and axis of the table the view march reads (nearest cell; see `SegmentedSource`). 3 and 4
# are as close to the path tracer (the test boxes within ±0.6 points); 3 builds 2.4× fewer cells.
VIEW_UPSAMPLING = 3
# The radius (fine cells) around the camera within which the view ray's own direction is used
# (`SegmentedSource.ray_correction`), and the Gauss–Legendre nodes over it. The integrand steps from cell to
# cell: at fewer than 2 nodes a cell the boxes seen from inside moved by up to 1.4 points.
NEAR_CAMERA_RADIUS_CELLS = 2.0
NEAR_CAMERA_NODES = 4
# Reads of the table per view ray at least (`SegmentedSource.ray_source`): consecutive march samples beyond that
# share one (a fine cell spans several samples at 128 and more). 32 (a read per fine cell across the box) moved
# the path-tracer test boxes by ≤ 0.04 points from 64 and saved 7 ms of 64 at 64×48; 16 moved them by 0.7.
TABLE_READS_PER_RAY = 32
# The largest ratio of successive orders the geometric tail extrapolates with (albedo-1 fog converges slowly); the
# ratio is also capped by the operator's own bound (`_geometric_tail`), which is below this in any finite box.
MAX_TAIL_RATIO = 0.98
# The escape probability of each voxel (`escape_probability`), which makes the gather conserve energy
# (`_energy_conserving`): Gauss–Legendre points per axis over the voxel; directions per octant, Gauss–Legendre
# nodes in z × azimuths (mirrored into all 8 octants: 96); points on each exit segment that average a grid fog's
# voxel densities. Against 3³ points × 2048 Fibonacci directions, on the 300 × 100 × 100 m haze of
# tests/test_multiple_stress.py: 1.7% at most, 0.07% in the mean (a 96-point Fibonacci sphere, not closed under
# the mirrors: 1.5%, 0.18%; 12 Fibonacci points per octant, mirrored: 8.9%, 2.2%).
ESCAPE_NODES = 2
ESCAPE_POLAR_NODES = 3
ESCAPE_AZIMUTHS = 4
ESCAPE_COLUMN_POINTS = 8
# The most voxels of a grid fog for which the orders beyond the last are summed exactly in their isotropic part
# (a dense (N × N) operator per channel, `_isotropic_tail`); above it (grids finer than 10³) the geometric tail
# alone. A homogeneous box applies that operator by FFTs, at any grid.
DENSE_TAIL_VOXELS = 1000
# Conjugate-gradient iterations of that sum (`_conjugate_gradients`): the system's condition number is below
# (1 + r)/(1 − r), r the largest fraction a voxel scatters again (≤ 0.97 in the albedo-1 boxes of τ 20), but
# the right side is smooth: on the campaign's albedo-1 stress boxes (τ 12–20) the images at 12 iterations are
# within 4e-7 of those at 64 (1.2e-5 at 8); 32 cost 0.07 s more of a 16³ build.
TAIL_CG_ITERATIONS = 12
# Points per axis (midpoints of equal sub-cells) over which a bounded medium's order 1 is averaged in each voxel
# (`_light_order_one`). The centre alone (1) left voxels a mean free path wide or more dark, since e^{−τ} is
# convex: an albedo-1 box of τ 20 on 8³ voxels was 0.63 of the path tracer seen from outside, 0.55 from its
# middle; with 2, 0.975 and 0.85 (with the energy-conserving gather and the isotropic tail).
ORDER_ONE_SUBVOXEL = 2
# Points on a voxel-to-voxel segment that average a grid fog's density for its transmittance.
COLUMN_POINTS = 4


# --------------------------------------------------------------------------- positional lights in height fog
# A point or spot light lights an unbounded fog (a height fog) only within its range; the altitude table of
# `multiple_lut`, which holds the directional lights' multiple scattering there, cannot hold a light that is
# not the same at every x, y. So the light's multiple scattering is computed by this method on a box around
# its reach (a `FogRegion`): its range grown by `REGION_MARGIN` of the range on every side (light scattered
# more than once spreads beyond the range), cut at the fog's top and at a ground plane under the light. The
# fog's density varies in the box, so the voxels' densities are its averages and an order is a gather
# (`_gather_operator`), as for grid fog; order 1 is averaged over `REGION_SUBVOXEL`³ points of each voxel, the
# voxels being as wide as the lamp's cone. Light scattered more than once beyond the box is left out, and
# the voxels are coarse near the lamp: against the path tracer (benchmarks/positional_height_fog.py,
# benchmarks/results/positional_height_fog.md) the Fig. 10 street's fog around one lamp is 6% dark in the image
# mean and 4.6% off in relative RMSE (single scattering: 29%, 18.7%), a fog of 0.06 m⁻¹ around a point light of
# range 10 m 13% dark and 9.8% off (single: 69%, 53.5%). Its sweep: margins of 0.25–5 ranges (wider boxes have
# coarser voxels; 1 range is the best compromise of the two scenes), a 12³ grid (within 0.03 of the mean at
# 9–12× the cost), order 1 at the voxel centres only (the street 17% dark). A light whose `range` is far
# beyond where its light matters gets a wide region of coarse voxels.
REGION_MARGIN = 1.0
REGION_SUBVOXEL = 4
REGION_READS_PER_RAY = 64


# Where the method is known to lose accuracy: voxels optically thicker than this (the δ-M scaled extinction of
# the densest voxel's largest side, the largest channel; τ = 10 on 8³, voxels of 1.25 mean free paths, was
# 4–15% off), and phases of mean cosine above this. Beyond either, loading the scene warns. The validation
# campaign (docs/multiple_validation.md, 16³ box grid): every box of mean cosine ≤ 0.77 within 4.9%, and above
# it toward the light HG 0.8 15.5%, HG 0.9 15.5%, Cornette–Shanks 0.83 (mean cosine 0.87) 10–28%.
MAX_VOXEL_OPTICAL_THICKNESS = 1.0
MAX_MEAN_COSINE = 0.78


def range_warnings(media, options) -> list:
    """Messages, one per bounded medium this method serves (`options.method` "segmented", at least 2 orders
    resolved) that lies outside the range where it is accurate (`MAX_VOXEL_OPTICAL_THICKNESS`,
    `MAX_MEAN_COSINE`), naming its τ, albedo and g; [] under a trace (the values cannot be looked at)."""
    if options.method != "segmented" or options.orders == 1:
        return []
    messages = []
    for index, medium in enumerate(media):
        if not medium.is_bounded or medium_orders(options, index) < 2:
            continue
        try:
            message = _range_message(medium, medium_grid(options, medium))
        except (jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
            return []
        if message:
            messages.append(f"media[{index}] ({type(medium).__name__}): {message}")
    return messages


def _range_message(medium, grid) -> str:
    ((beta, absorption, phase),) = medium.components()
    beta = np.asarray(beta, float)
    absorption = np.asarray(absorption, float)
    moments = np.asarray(phase_legendre_coefficients(phase, jnp.float32, degree=SH_DEGREE + 1), float)
    g = float(4.0 * math.pi * moments[1] / 3.0)
    forward = float(np.clip(4.0 * math.pi * moments[SH_DEGREE + 1] / (2 * SH_DEGREE + 3), 0.0,
                            MAX_FORWARD_FRACTION))
    rho = float(np.asarray(medium.rho))
    peak = rho
    if medium.is_heterogeneous:  # the densest node (a voxel's average is at most that)
        peak = rho * float(np.max(np.asarray(medium.density, float)))
        rho = rho * float(np.mean(np.asarray(medium.density, float)))
    size = np.asarray(medium.box_max, float) - np.asarray(medium.box_min, float)
    extinction = beta + absorption
    voxel = float(np.max((beta * (1.0 - forward) + absorption) * peak) * np.max(size) / grid)
    albedo = float(np.max(np.where(extinction > 0, beta / np.where(extinction > 0, extinction, 1.0), 0.0)))
    if voxel <= MAX_VOXEL_OPTICAL_THICKNESS and g <= MAX_MEAN_COSINE:
        return ""
    tau = float(np.max(extinction) * rho)
    across = f"{tau * np.min(size):.3g}" if np.min(size) == np.max(size) else \
        f"{tau * np.min(size):.3g}–{tau * np.max(size):.3g}"
    return (f"the segmented multiple scattering is outside the range where it is accurate (box τ {across} "
            f"across its sides, the largest channel, albedo {albedo:.3g}, g {round(g, 2) + 0.0:.2f}; voxels of δ-M "
            f"scaled τ {voxel:.3g} on the {grid}³ grid): "
            f"validated for voxels of τ ≤ {MAX_VOXEL_OPTICAL_THICKNESS:g} and g ≤ {MAX_MEAN_COSINE:g}, beyond "
            f"them expect errors well above 5% (docs/multiple_scattering.md)"
            + ("; a finer render.multiple.grid thins the voxels" if voxel > MAX_VOXEL_OPTICAL_THICKNESS else
               "; a finer grid does not help a forward peak"))


def serves_region(medium, light) -> bool:
    """Whether this method adds `light`'s multiple scattering in the unbounded `medium` on a region."""
    return medium.positional_regions and light.positional


def region_box(medium, light, geometry=()):
    """(box_min, box_max) (m) of the region of height fog `medium` lit by positional `light` (see above):
    empty (box_min ≥ box_max on z) where the reach lies wholly above the fog's top or under the ground."""
    reach = light.range_m * (1.0 + REGION_MARGIN)
    box_min = light.position - reach
    box_max = light.position + reach
    top = jnp.minimum(box_max[2], medium.top_m)
    bottom = box_min[2]
    for surface in geometry:
        if surface.is_ground_plane:
            # Light below the ground never reaches the fog the camera sees above it (and vice versa).
            below = surface.height_m <= light.position[2]
            bottom = jnp.where(below, jnp.maximum(bottom, surface.height_m), bottom)
            top = jnp.where(below, top, jnp.minimum(top, surface.height_m))
    return box_min.at[2].set(bottom), box_max.at[2].set(top)


class FogRegion:
    """An unbounded fog seen over a box (`region_box`), with the interface of the bounded media that
    `build_medium` uses: `box_min`, `box_max`, `rho` (1: the density is the fog's own, ρ included),
    `profile(points)` (density at points (..., 3)), `components()`, and the fog's own columns."""

    # The `Medium` capabilities the voxel method asks: a box of varying density, cut from an unbounded fog.
    is_bounded = True
    is_heterogeneous = True
    is_layered = False
    has_ground = False
    positional_regions = False
    confined = True

    def __init__(self, medium, box_min, box_max):
        self.medium = medium
        self.box_min = box_min
        self.box_max = box_max
        self.rho = jnp.ones((), box_min.dtype)

    def components(self):
        return self.medium.components()

    def profile(self, points):
        flat = points.reshape(-1, 3)
        (density,) = jax.vmap(self.medium.densities)(flat)
        return density.reshape(points.shape[:-1])

    def columns_between(self, position, direction, distance):
        return self.medium.columns_between(position, direction, distance)

    def columns_toward(self, position, direction):
        return self.medium.columns_toward(position, direction)


def legendre(mu, degree):
    r"""$P_0..P_L(\\mu)$ stacked on a new last axis (Bonnet's recurrence)."""
    values = [jnp.ones_like(mu), mu]
    for l in range(1, degree):
        values.append(((2 * l + 1) * mu * values[l] - l * values[l - 1]) / (l + 1))
    return jnp.stack(values[: degree + 1], axis=-1)


def angular_basis(omega, degree=None):
    r"""The directional basis of a voxel's radiance at unit directions `omega` (..., 3): the real spherical
    harmonics of degree l ≤ L scaled by $\sqrt{4\pi/(2l+1)}$, so that $\sum_m B_{lm}(\boldsymbol\omega)
    B_{lm}(\boldsymbol\omega') = P_l(\boldsymbol\omega\cdot\boldsymbol\omega')$ (the addition theorem):
    (..., (L + 1)²), ordered by degree."""
    degree = SH_DEGREE if degree is None else degree
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    functions = [jnp.ones_like(x)]
    if degree >= 1:
        functions += [x, y, z]
    if degree >= 2:
        r3 = math.sqrt(3.0)
        functions += [r3 * x * y, r3 * y * z, 0.5 * (3.0 * z * z - 1.0), r3 * x * z, 0.5 * r3 * (x * x - y * y)]
    if degree >= 3:
        a, b, c = math.sqrt(5.0 / 8.0), math.sqrt(15.0), math.sqrt(3.0 / 8.0)
        functions += [a * y * (3.0 * x * x - y * y), b * x * y * z, c * y * (5.0 * z * z - 1.0),
                      0.5 * z * (5.0 * z * z - 3.0), c * x * (5.0 * z * z - 1.0), 0.5 * b * z * (x * x - y * y),
                      a * x * (x * x - 3.0 * y * y)]
    if degree > 3:
        raise ValueError("angular_basis: degree ≤ 3")
    return jnp.stack(functions, axis=-1)


def basis_weights(values):
    """Per-degree values (L + 1,) spread over `angular_basis`'s (L + 1)² functions (degree l 2l + 1 times)."""
    return jnp.concatenate([jnp.repeat(values[l:l + 1], 2 * l + 1) for l in range(values.shape[0])])


def phase_legendre_coefficients(phase, dtype, degree=SH_DEGREE + 1, nodes=PHASE_QUADRATURE_NODES):
    r"""$p_l = \frac{2l+1}{2}\int_{-1}^{1} p(\mu)P_l(\mu)\,d\mu$ (sr⁻¹), l = 0..L, so that
    $p(\mu) = \sum_l p_l P_l(\mu)$; for HG, $(2l+1)g^l/4\pi$. Gauss–Legendre quadrature, traced in g."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    mu = jnp.asarray(x, dtype)
    values = phase(mu)[:, None] * legendre(mu, degree) * jnp.asarray(w, dtype)[:, None]
    l = jnp.arange(degree + 1, dtype=dtype)
    return 0.5 * (2.0 * l + 1.0) * jnp.sum(values, axis=0)


def ball_kernel(distance, radius):
    r"""$\int_{|\mathbf y - \mathbf c| \le a} |\mathbf x - \mathbf y|^{-2}\,dV_y$ (m) for a ball of radius a whose
    centre is `distance` d from x: $2\pi a + \frac{\pi}{d}(a^2 - d^2)\ln|\frac{d+a}{d-a}|$, inside or outside
    the ball ($4\pi a$ at d = 0, $\frac{4}{3}\pi a^3/d^2$ far away). For d > 2a the closed form cancels, so its
    series $\pi d\sum_k 4x^{2k+1}/(4k^2 - 1)$, x = a/d, is used there (8 terms: 1e-8 relative at x = 1/2)."""
    d = distance
    a = radius
    far = d > 2.0 * a
    d_near = jnp.where(far, a, jnp.clip(d, 1e-6 * a, None))
    gap = jnp.abs(d_near - a)
    near_gap = gap < 1e-6 * a  # d = a: (a² − d²)·ln → 0
    log_term = jnp.log((d_near + a) / jnp.where(near_gap, a, gap))
    closed = 2.0 * math.pi * a + math.pi / d_near * jnp.where(near_gap, 0.0, (a * a - d_near * d_near) * log_term)
    d_far = jnp.where(far, d, 4.0 * a)
    x = a / d_far
    x2 = x * x
    series = 0.0
    power = x * x2
    for k in range(1, 9):
        series = series + 4.0 * power / (4.0 * k * k - 1.0)
        power = power * x2
    return jnp.where(far, math.pi * d_far * series, closed)


# The exact voxel-to-voxel kernels (`near_field_kernels`) replace the ball kernel's on the offsets of up to this
# many cells along every axis (the octant's (n + 1)³, mirrored); directions per offset (a spherical cap around
# it) and Gauss–Legendre nodes per piece of the radial integral. Measured in the module's tests against a
# six-dimensional quadrature: within 1e-3 of the kernel at 512 directions (3e-3 at 256) in 3:3:1 voxels.
NEAR_FIELD_CELLS = 3
NEAR_FIELD_DIRECTIONS = 512
NEAR_FIELD_NODES = 4


def _near_field_offsets():
    """The octant of offsets (cells, ≥ 0) whose kernels `near_field_kernels` computes exactly: (O, 3), static."""
    r = np.arange(NEAR_FIELD_CELLS + 1)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)


def _cap_directions(offset, count):
    """`count` Fibonacci directions (count, 3) on the spherical cap around `offset` (cells) that holds the
    support of its pair's kernel (the cube of side 2 around it; the whole sphere where that holds the origin),
    and the solid angle each stands for."""
    o = np.asarray(offset, np.float64)
    norm = float(np.linalg.norm(o))
    cos_cap = -1.0 if norm <= math.sqrt(3.0) else math.sqrt(1.0 - 3.0 / norm ** 2)
    i = np.arange(count) + 0.5
    z = 1.0 - (1.0 - cos_cap) * i / count
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    s = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    local = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=-1)
    if norm > 0:
        e3 = o / norm
        a = np.array([1.0, 0.0, 0.0]) if abs(e3[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(a, e3)
        e1 /= np.linalg.norm(e1)
        local = local @ np.stack([e1, np.cross(e3, e1), e3])
    return local, 2.0 * math.pi * (1.0 - cos_cap) / count


@functools.lru_cache(maxsize=None)
def _near_field_nodes():
    r"""Static quadrature of `near_field_kernels` in cell units s (the point u = H s, H = diag(spacing)):
    directions ν (O, Q, 3) and, along each, radial nodes ρ (O, Q, R) with weights (O, Q, R) that hold the
    solid angle, the Gauss weight and the overlap $G_o(\rho\boldsymbol\nu) = \prod_a(1 - |\rho\nu_a - o_a|)_+$
    (the tent product: the density of receiver − source over two unit cubes at offset o). The radial integral
    is split where a tent bends (ρν_a = o_a), so each piece is a polynomial times the exponential."""
    x, w = np.polynomial.legendre.leggauss(NEAR_FIELD_NODES)
    directions, radii, weights = [], [], []
    for offset in _near_field_offsets():
        nu, solid_angle = _cap_directions(offset, NEAR_FIELD_DIRECTIONS)
        o = offset.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (o - 1.0) / nu, (o + 1.0) / nu
            inside = np.abs(o) < 1.0
            lo = np.where(nu == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
            hi = np.where(nu == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
            bends = np.where(nu != 0, o / nu, np.nan)
        start = np.maximum(0.0, lo.max(axis=1))
        end = np.maximum(hi.min(axis=1), start)
        bends = np.where((bends > start[:, None]) & (bends < end[:, None]), bends, end[:, None])
        edges = np.sort(np.concatenate([start[:, None], bends, end[:, None]], axis=1), axis=1)
        a, b = edges[:, :-1, None], edges[:, 1:, None]
        rho = (a + 0.5 * (x + 1.0) * (b - a)).reshape(nu.shape[0], -1)
        weight = (0.5 * w * (b - a)).reshape(nu.shape[0], -1)
        overlap = np.prod(np.clip(1.0 - np.abs(rho[..., None] * nu[:, None, :] - o), 0.0, None), axis=-1)
        directions.append(nu)
        radii.append(rho)
        weights.append(solid_angle * weight * overlap)
    return np.stack(directions), np.stack(radii), np.stack(weights)


def near_field_kernels(spacing, extinction):
    r"""The exact kernels of voxel pairs at the offsets o of `_near_field_offsets` (receiver − source, cells):
    $M_o = \frac{1}{V}\int_{V_i}\!\int_{V_j} \frac{e^{-\sigma_t|\mathbf x - \mathbf y|}}{|\mathbf x - \mathbf y|^2}
    B_k(\hat{\mathbf u})B_{k'}(\hat{\mathbf u})\,dV_y\,dV_x$, $\mathbf u = \mathbf x - \mathbf y$ (m; (O, K, K, c)),
    the receiver averaged over its voxel like the source (the voxels hold averages). In cell units s, the
    point u = Hs, it is $V\int d\boldsymbol\nu\,|H\boldsymbol\nu|^{-2}B_kB_{k'}(H\boldsymbol\nu/|H\boldsymbol\nu|)
    \int d\rho\,G_o(\rho\boldsymbol\nu)\,e^{-\sigma_t\rho|H\boldsymbol\nu|}$ (`_near_field_nodes`): the r² of the
    volume element cancels the 1/r², so the voxel's own kernel and its neighbours' are smooth integrals.

    Why: the ball kernel (`ball_kernel`, the receiver at its centre and the source a ball of the voxel's volume)
    is 38% too large for a cube's own kernel and 9% too small for its face neighbours', and in a flat voxel
    (the 16³ grid of a 3:3:1 box) the balls of the neighbours across the thin side overlap the receiver:
    3× too large. Energy conservation (`_energy_conserving`) then scaled every column down, the far transfer
    with the near, and the boxes came out dark (7% in a 3:3:1 box seen from inside, all of it in order 2)."""
    directions, radii, weights = _near_field_nodes()
    dtype = spacing.dtype
    scaled = jnp.asarray(directions, dtype) * spacing  # Hν (O, Q, 3)
    length = jnp.sqrt(jnp.sum(scaled * scaled, axis=-1))  # |Hν| (O, Q)
    basis = angular_basis(scaled / length[..., None])  # (O, Q, K)
    decay = jnp.exp(-(jnp.asarray(radii, dtype) * length[..., None])[..., None] * extinction)  # (O, Q, R, c)
    radial = jnp.sum(jnp.asarray(weights, dtype)[..., None] * decay, axis=2) / (length * length)[..., None]
    volume = jnp.prod(spacing)
    kernels = volume * jnp.einsum("oqc,oqk,oqm->okmc", radial, basis, basis)
    # A product odd in an axis along which the offset is 0 integrates to 0 over the mirror-symmetric pair; the
    # caps' directions are not mirror-symmetric, so the zeros are set, not left to the quadrature.
    parity = _axis_parities()  # (K, 3)
    odd = (parity[:, None, :] * parity[None, :, :]) < 0  # (K, K, 3)
    vanishes = np.any(odd[None] & (_near_field_offsets() == 0)[:, None, None, :], axis=-1)  # (O, K, K)
    return jnp.where(jnp.asarray(vanishes)[..., None], 0.0, kernels)


def direction_products(offset_cells, spacing):
    r"""$\langle B_k B_{k'}\rangle$ (..., K, K) over the directions in which a receiver voxel's centre sees a
    source voxel at integer `offset_cells` (..., 3) = receiver − source (cells): the average over the source
    cube weighted by 1/r² (the solid angle), by `CUBE_NODES`³ Gauss–Legendre points. Why not the centre's
    direction alone: a near voxel spans up to ±45°, as wide as a g = 0.8 lobe, and the cubes, unlike the
    balls of `ball_kernel`, cover every direction exactly once. (The kernel's size stays the ball's.)"""
    dtype = spacing.dtype
    x, w = np.polynomial.legendre.leggauss(CUBE_NODES)
    sub = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5
    sub_w = np.prod(np.stack(np.meshgrid(w, w, w, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5, axis=-1)
    # Receiver minus the source's points (the cube's points are symmetric about its centre): the way light goes.
    points = (offset_cells[..., None, :] + jnp.asarray(sub, dtype)) * spacing  # (..., Q, 3)
    r2 = jnp.sum(points * points, axis=-1)
    r2 = jnp.where(r2 > 0, r2, 1.0)
    directions = points / jnp.sqrt(r2)[..., None]
    weights = jnp.asarray(sub_w, dtype) / r2
    weights = weights / jnp.sum(weights, axis=-1, keepdims=True)
    basis = angular_basis(directions)
    # A broadcast sum, not an einsum (XLA's CPU batched small products are slow).
    return jnp.sum((weights[..., None] * basis)[..., :, :, None] * basis[..., :, None, :], axis=-3)


class _Voxels:
    """The grid over a medium's box: centres (N, 3), spacing (3,), averaged densities (N,) (with ρ)."""

    def __init__(self, medium, grid):
        dtype = medium.box_min.dtype
        self.grid = grid
        self.spacing = (medium.box_max - medium.box_min) / grid
        index = np.stack(np.meshgrid(*[np.arange(grid)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
        self.index = index
        self.centres = medium.box_min + (jnp.asarray(index, dtype) + 0.5) * self.spacing
        self.volume = jnp.prod(self.spacing)
        self.radius = (3.0 * self.volume / (4.0 * math.pi)) ** (1.0 / 3.0)
        self.heterogeneous = medium.is_heterogeneous
        if self.heterogeneous:
            # The voxel average of the trilinear profile by 2³ Gauss points (exact where a voxel lies in one
            # cell of the node grid).
            g = 0.5 / math.sqrt(3.0)
            offsets = jnp.asarray([[sx, sy, sz] for sx in (-g, g) for sy in (-g, g) for sz in (-g, g)], dtype)
            points = self.centres[:, None, :] + offsets[None, :, :] * self.spacing
            points = jnp.clip(points, medium.box_min, medium.box_max)
            self.density = medium.rho * jnp.mean(medium.profile(points), axis=1)
        else:
            self.density = jnp.broadcast_to(medium.rho, (index.shape[0],)).astype(dtype)

    def flat(self, cell):
        """Flat voxel index of integer cells (..., 3)."""
        return (cell[..., 0] * self.grid + cell[..., 1]) * self.grid + cell[..., 2]

    def columns(self, receiver, sources, distance):
        """Column density (m, with ρ) from each source voxel's centre to the receiver's (…,)."""
        if not self.heterogeneous:
            return self.density[0] * distance
        fractions = (jnp.arange(COLUMN_POINTS, dtype=distance.dtype) + 0.5) / COLUMN_POINTS
        start = self.centres[sources]  # (S, 3)
        end = self.centres[receiver]
        points = start[:, None, :] + fractions[None, :, None] * (end - start)[:, None, :]
        cells = jnp.clip(jnp.floor((points - self.centres[0] + 0.5 * self.spacing) / self.spacing), 0,
                         self.grid - 1).astype(jnp.int32)
        return jnp.mean(self.density[self.flat(cells)], axis=-1) * distance


def _stencil(grid, neighbours):
    """Integer offsets (M', 3) of the M nearest voxels (by centre distance in cells, the voxel itself
    excluded), rounded up to whole shells of equal distance, so that the stencil keeps the grid's mirror
    symmetries (`_convolution_operator` relies on them; 26 = the 6 + 12 + 8 voxels around a voxel); None for
    all of them. Static (numpy): the grid and M are part of the compiled structure."""
    if neighbours <= 0 or neighbours >= grid ** 3 - 1:
        return None
    r = np.arange(-(grid - 1), grid)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    offsets = offsets[np.any(offsets != 0, axis=1)]
    squared = np.sum(offsets ** 2, axis=1)
    order = np.lexsort((offsets[:, 2], offsets[:, 1], offsets[:, 0], squared))
    last_shell = squared[order[neighbours - 1]]
    return offsets[order[squared[order] <= last_shell]]


class SegmentedSource(MultipleSource):
    r"""Orders ≥ 2 of one bounded medium as the view rays see them, on a fine grid of m = `VIEW_UPSAMPLING` ×
    grid cells per axis over the box (filled by trilinear interpolation between the voxel centres), read by
    the march at the nearest fine cell, one row per sample:

    - `table` (m³, 1 + 2 lights, c): row 0 the δ-M diffuse orders' harmonics evaluated toward the camera from
      the cell's centre (with the view ray's δ-M factor); rows 1 + 2i and 2 + 2i light i's forward-peak
      single-scattering factors $F = E(T'e^{f\beta\ell} - T)$ and $G = EfT'(e^{f\beta\ell} - 1)$
      (`_forward_peak_factor`), which the march multiplies by the phase p and by the peak's lobe K (`lobe`:
      its squared width, `peak_lobe`) at the ray's own scattering angle;
    - `near_harmonics` (K, c) and `near_gradient` (3, K, c): the harmonics (with 1 − f) at `near_point` (the
      camera clamped into the box) and their gradient (m⁻¹), for `ray_correction`: within `near_radius` of
      the camera the direction to the camera turns across a cell, so there the ray's own direction is used.

    Why so: with the cell centre's direction everywhere, HG g = 0.8 seen from inside the box was 5.6% off the
    path tracer, with each sample's own direction 2.4%; but gathering the K·c harmonics at every sample costs
    15× the single-scattering march (XLA's CPU gather), one row per sample and a few nodes per ray a fraction.
    `medium_index`: which of the march's density tuples is this medium's.
    """

    table: jax.Array
    near_point: jax.Array
    near_harmonics: jax.Array
    near_gradient: jax.Array
    near_radius: jax.Array
    camera_near: jax.Array
    forward_beta: jax.Array
    lobe: jax.Array
    lights: tuple
    phase: object
    box_min: jax.Array
    box_max: jax.Array
    beta: jax.Array
    cells: int
    medium_index: int
    # True for a `FogRegion`: the fog goes on beyond the box, where this source is 0 (a bounded medium's
    # density is 0 there anyway, and the table is read clamped to its edge cells).
    confined: bool = False

    def _inside(self, position):
        return jnp.all((position >= self.box_min) & (position <= self.box_max), axis=-1)

    def _cell(self, position):
        m = self.cells
        scale = m / (self.box_max - self.box_min)
        return jnp.clip(((position - self.box_min) * scale).astype(jnp.int32), 0, m - 1)

    def _phases(self, position, toward_camera):
        """(p, K) at each light's scattering angle toward the camera (lights, 2): the phase and the forward
        peak's lobe (`peak_lobe`)."""
        # The light propagates along −to_light (`Light.arriving`, as for order 1 and the forward-peak factors).
        out = []
        for light in self.lights:
            to_light = light.arriving(position)[0]
            direction = -toward_camera
            difference = direction - to_light
            one_minus = 0.5 * jnp.dot(difference, difference)  # 1 − cos θ, without cancellation
            w = self.lobe
            lobe = jnp.exp(-2.0 * one_minus / w) / (math.pi * w * (1.0 - jnp.exp(-4.0 / w)))
            out.append(jnp.stack([self.phase.between(direction, to_light), lobe]))
        return jnp.stack(out)

    def _index(self, position):
        m = self.cells
        cell = self._cell(position)
        return (cell[0] * m + cell[1]) * m + cell[2]

    def _from_row(self, row, phases):
        """The source per unit β ρ (c,) from a table row (1 + 2 lights, c) and each light's (p, K) at its
        scattering angle (`_phases`, (lights, 2))."""
        # A truncated series (or the extrapolation to the faces) may dip below 0: radiance does not.
        value = jnp.maximum(row[0], 0.0)
        for i in range(len(self.lights)):
            value = value + phases[i, 0] * row[1 + 2 * i] - phases[i, 1] * row[2 + 2 * i]
        return value

    def _value(self, position, toward_camera):
        """The table's source per unit β ρ at one position (c,)."""
        row = self.table[self._index(position)]  # (1 + 2 lights, c): one gather
        return self._from_row(row, self._phases(position, toward_camera))

    def view_intervals(self, origin, direction):
        """A region's box (`confined`): the fog's own interval on the ray may be kilometres long, its samples
        too sparse for the box's source."""
        if not self.confined:
            return ()
        return (ray_box(origin, direction, self.box_min, self.box_max),)

    def source(self, position, direction, densities):
        value = self._value(position, -direction)
        if self.confined:
            value = jnp.where(self._inside(position), value, 0.0)
        return self.beta * densities[self.medium_index][0] * value

    def ray_source(self, positions, direction, densities):
        """The table read at every stride-th sample (the middle one of each group; stride = samples //
        `TABLE_READS_PER_RAY`, at least 1) and held over its group, times each sample's own density: samples
        closer than a fine cell read the same row anyway, and the reads, not the march, are what cost (XLA's
        CPU gather; measured at 128 samples: 320×180 2.70× single with every sample read, 2.44× with every
        second; 64×48, 32 reads instead of 64 saved 7 ms of a 64 ms frame).

        A region (`confined`) reads the table at `REGION_READS_PER_RAY` points evenly across its box on the
        ray instead, and each sample takes the read at its own place (and the phase at its own scattering
        angle): the ray's samples are mostly the fog's and the lights' (kilometres of fog, a lamp's cone), so
        a group of consecutive samples may span much of the box, and near a lamp the table changes from one
        fine cell to the next."""
        if self.confined:
            return self._region_ray_source(positions, direction, densities)
        n = positions.shape[0]
        stride = max(1, n // TABLE_READS_PER_RAY)
        groups = -(-n // stride)
        middle = np.minimum(np.arange(groups) * stride + stride // 2, n - 1)
        values = jax.vmap(lambda x: self._value(x, -direction))(positions[middle])
        values = jnp.repeat(values, stride, axis=0)[:n]
        return self.beta * densities[self.medium_index][0][:, None] * values

    def _region_ray_source(self, positions, direction, densities):
        reads = REGION_READS_PER_RAY
        start = positions[0]
        t_enter, t_exit = ray_box(start, direction, self.box_min, self.box_max)
        length = jnp.maximum(t_exit - t_enter, 0.0)
        at = t_enter + (jnp.arange(reads, dtype=positions.dtype) + 0.5) / reads * length
        rows = self.table[jax.vmap(self._index)(start + at[:, None] * direction)]  # (reads, 1 + 2 lights, c)
        t = (positions - start) @ direction
        index = jnp.clip(jnp.floor((t - t_enter) / jnp.where(length > 0, length, 1.0) * reads), 0, reads - 1)
        held = rows[index.astype(jnp.int32)]  # (n, 1 + 2 lights, c)
        # The phase at each sample's own scattering angle: near a lamp it turns faster than the reads go.
        phases = jax.vmap(lambda x: self._phases(x, -direction))(positions)  # (n, lights, 2)
        values = jax.vmap(self._from_row)(held, phases)
        values = jnp.where(self._inside(positions)[:, None], values, 0.0)
        return self.beta * densities[self.medium_index][0][:, None] * values

    def frame_correction(self, media, origin, directions, t_start, t_end, chunk):
        """`ray_correction` of every view ray, computed only when the camera is within `near_radius` of the
        box (a frame-level `lax.cond`; else it is zero for every ray, and computing it cost a camera outside
        the box 10% of its frame at 64×48)."""
        shape = directions.shape[:1] + self.beta.shape

        def compute():
            return jax.lax.map(lambda ray: self.ray_correction(media, origin, *ray), (directions, t_start, t_end),
                               batch_size=chunk)

        return jax.lax.cond(self.camera_near, compute, lambda: jnp.zeros(shape, directions.dtype))

    def ray_correction(self, media, origin, direction, t_start, t_end):
        r"""Near the camera (within `near_radius` of it, in the fog) the direction to the camera turns across a
        fine cell, so there the diffuse orders are evaluated with the ray's own direction: $\int T\,\beta\rho\,
        (S_{near} - S_{table})\,dt$ over that stretch of the ray by `NEAR_CAMERA_NODES` Gauss–Legendre nodes,
        added to the marched radiance. $S_{near}$ takes the harmonics from their linear expansion about the
        camera (`near_harmonics`, `near_gradient`; the stretch is shorter than a voxel), contracted with the
        ray's direction once per ray; $S_{table}$ is what the march read (the table's row 0). Reading the fine
        cell's 16 harmonics at each node instead cost 2× this (XLA's CPU gathers) for the same result (the
        test boxes seen from inside within 0.05 points); doing it per march sample cost as much as the march."""
        t_enter, t_exit = ray_box(origin, direction, self.box_min, self.box_max)
        a = jnp.maximum(jnp.maximum(t_enter, t_start), 0.0)
        b = jnp.minimum(jnp.minimum(t_exit, t_end), self.near_radius)
        length = jnp.maximum(b - a, 0.0)
        x, w = np.polynomial.legendre.leggauss(NEAR_CAMERA_NODES)
        medium = media[self.medium_index]
        basis = angular_basis(-direction)
        # The expansion evaluated toward the camera once per ray: S(x) = u₀ + Σ_a (x − x₀)_a u_a.
        along = jnp.sum(basis[:, None] * self.near_harmonics, axis=0)  # (c,)
        slopes = jnp.sum(basis[None, :, None] * self.near_gradient, axis=1)  # (3, c)
        total = 0.0
        for node, weight in zip(x.tolist(), w.tolist()):  # Python floats: weak types, the scene's dtype stays
            t = a + 0.5 * (node + 1.0) * length
            position = origin + t * direction
            offset = position - self.near_point
            (column,) = medium.columns_between(origin, direction, t)
            gain = jnp.exp(self.forward_beta * column)  # the view's δ-M factor (see `build_medium`)
            near = jnp.maximum((along + offset[0] * slopes[0] + offset[1] * slopes[1] + offset[2] * slopes[2]) *
                               gain, 0.0)
            table = jnp.maximum(self.table[self._index(position), 0], 0.0)
            transmittance = light_transmittance(media, origin, direction, t)
            rho = medium.densities(position)[0]
            total = total + 0.5 * weight * length * transmittance * self.beta * rho * (near - table)
        return total


def _upsample(values, grid, cells, dtype):
    """Trilinear interpolation of cell-centred `values` (grid³, q) at the centres of cells³ finer cells,
    extrapolated linearly beyond the outermost centres: (cells³, q). Separable: one (cells × grid) weight
    matrix (static) applied along each axis in turn."""
    f = (np.arange(cells) + 0.5) / cells * grid - 0.5  # fine centres in voxel-index units
    lower = np.clip(np.floor(f), 0, grid - 2).astype(np.int64)
    # Beyond the outermost centres (the half voxel at each face) the field is extrapolated linearly, not held
    # constant: light scattered more than once falls off toward the faces, which no such light enters.
    w = f - lower
    weights = np.zeros((cells, grid))
    weights[np.arange(cells), lower] = 1.0 - w
    weights[np.arange(cells), lower + 1] += w
    weights = jnp.asarray(weights, dtype)
    values = values.reshape((grid,) * 3 + values.shape[-1:])
    out = jnp.einsum("ai,ijkq->ajkq", weights, values)
    out = jnp.einsum("bj,ajkq->abkq", weights, out)
    out = jnp.einsum("ck,abkq->abcq", weights, out)
    return out.reshape(-1, values.shape[-1])


def _interpolate(values, grid, medium, points):
    """`_upsample`'s interpolant (trilinear between the voxel centres, extrapolated linearly over the half voxel
    at the faces) of cell-centred `values` (grid³, q) at `points` (P, 3) in the box: (P, q)."""
    f = (points - medium.box_min) / ((medium.box_max - medium.box_min) / grid) - 0.5  # voxel-index units
    lower = jnp.clip(jnp.floor(f), 0, grid - 2)
    w = f - lower
    lower = lower.astype(jnp.int32)
    values = values.reshape((grid,) * 3 + values.shape[-1:])
    out = 0.0
    for corner in np.ndindex(2, 2, 2):
        weight = jnp.prod(jnp.where(np.array(corner, bool), w, 1.0 - w), axis=-1)
        index = lower + jnp.asarray(corner, jnp.int32)
        out = out + weight[:, None] * values[index[:, 0], index[:, 1], index[:, 2]]
    return out


def _light_order_one(voxels, media, light, p_k, medium, forward_beta):
    r"""Order 1 at the voxel centres for one light: coefficients (N, K, c) of
    $E\,T'\,p'(\boldsymbol\omega\cdot\mathbf a)$, a the light's propagation direction at the voxel, T' its
    transmittance with this medium's extinction δ-M scaled (`_scaled_light`), their mean over
    `ORDER_ONE_SUBVOXEL`³ points of the voxel (a `FogRegion`: `REGION_SUBVOXEL`³, its edge cuts the voxels)."""
    n_sub = REGION_SUBVOXEL if medium.confined else ORDER_ONE_SUBVOXEL
    f = (np.arange(n_sub) + 0.5) / n_sub - 0.5
    sub = np.stack(np.meshgrid(f, f, f, indexing="ij"), axis=-1).reshape(-1, 3)
    points = voxels.centres[:, None, :] + jnp.asarray(sub, voxels.spacing.dtype) * voxels.spacing  # (N, S, 3)
    irradiance, _, scaled, propagation = jax.vmap(jax.vmap(
        lambda x: _scaled_light(x, media, light, medium, forward_beta)))(points)
    # p'(ω·a) = Σ_k p'_k B_k(ω) B_k(a) (the addition theorem).
    coefficients = (irradiance * scaled)[:, :, None, :] * (p_k * angular_basis(propagation))[:, :, :, None]
    return jnp.mean(coefficients, axis=1)


def _near_field_rows(offsets, n, allowed=None):
    """For signed offsets (..., 3) (cells) on a grid of n per axis: the mask of those whose kernel is a near one
    (every |o_a| ≤ `NEAR_FIELD_CELLS`, within the grid; and `allowed` where given) and their rows in
    `_near_field_offsets` (the octant's, by |o|), static."""
    magnitude = np.abs(offsets)
    close = np.all(magnitude <= min(NEAR_FIELD_CELLS, n - 1), axis=-1)
    if allowed is not None:
        close &= allowed
    side = NEAR_FIELD_CELLS + 1
    return close, ((magnitude[..., 0] * side + magnitude[..., 1]) * side + magnitude[..., 2])[close]


def _grid_offsets(n):
    """Every offset (2n − 1)³ of an n³ grid (receiver − source, cells): (2n − 1, 2n − 1, 2n − 1, 3)."""
    r = np.arange(-(n - 1), n)
    return np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1)


def _offset_products(voxels, near):
    """The normalised direction products (…, K, K) on every offset of the grid (`_grid_offsets`): the source
    cube's (`direction_products`), and on the near offsets the exact kernels' `near` ((O, K, K), one
    extinction) normalised, mirrored from the octant (B_kB_k' takes the parities' signs)."""
    offsets = _grid_offsets(voxels.grid)
    products = direction_products(jnp.asarray(offsets, voxels.spacing.dtype), voxels.spacing)
    close, rows = _near_field_rows(offsets, voxels.grid)
    exact = near[rows]
    flip = np.prod(np.where(np.sign(offsets[close])[:, None, :] < 0, _axis_parities()[None, :, :], 1), axis=-1)
    return products.at[close].set(exact / exact[:, :1, :1] * (flip[:, :, None] * flip[:, None, :]))


def _offset_sizes(voxels, sigma_bar, near):
    """The kernel's size (…,) (m) on every offset of the grid that `_pair_terms` multiplies by the pair's own
    transmittance: the ball kernel's, and on the near offsets the exact kernel's `near` (at the medium's mean
    extinction `sigma_bar`, m⁻¹, a scalar) over its transmittance at the centres' distance, so that a
    homogeneous medium gets the exact kernel."""
    offsets = _grid_offsets(voxels.grid)
    displacement = jnp.asarray(offsets, voxels.spacing.dtype) * voxels.spacing
    distance = jnp.sqrt(jnp.sum(displacement * displacement, axis=-1))
    size = ball_kernel(jnp.where(distance > 0, distance, 1.0), voxels.radius)
    close, rows = _near_field_rows(offsets, voxels.grid)
    return size.at[close].set(near[rows, 0, 0] * jnp.exp(sigma_bar * distance[close]))


def _pair_terms(voxels, extinction, sigma_s, tables, stencil, receivers):
    """For a block of receivers (B,), the gather's geometry toward its sources (all voxels, or the stencil's):
    `(sources (B, S) or None, direction products (B, S, K, K), weights σ_s(j) T_ij K_ij (B, S, c))`
    (`tables`: `_offset_products`, `_offset_sizes`); the receiver itself gets weight 0."""
    products, sizes = tables
    centres = voxels.centres
    n = centres.shape[0]
    cells = jnp.asarray(voxels.index, jnp.int32)
    if stencil is None:
        sources = None
        source_index = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (receivers.shape[0], n))
        valid = source_index != receivers[:, None]
    else:
        source_cells = cells[receivers][:, None, :] - jnp.asarray(stencil, jnp.int32)
        valid = jnp.all((source_cells >= 0) & (source_cells < voxels.grid), axis=-1)
        source_index = voxels.flat(jnp.clip(source_cells, 0, voxels.grid - 1))
        sources = source_index
    offset_cells = cells[receivers][:, None, :] - cells[source_index] + (voxels.grid - 1)
    side = 2 * voxels.grid - 1
    flat_offset = (offset_cells[..., 0] * side + offset_cells[..., 1]) * side + offset_cells[..., 2]
    pair_products = products.reshape((-1,) + products.shape[-2:])[flat_offset]
    offset = centres[receivers][:, None, :] - centres[source_index]  # from source j to receiver i
    distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    distance_safe = jnp.where(valid, distance, 1.0)
    column = jax.vmap(voxels.columns)(receivers, source_index, distance_safe)
    transmittance = jnp.exp(-column[..., None] * extinction)
    kernel = jnp.where(valid, sizes.reshape(-1)[flat_offset], 0.0)
    return sources, pair_products, sigma_s[source_index] * transmittance * kernel[..., None]


def _own_kernel(voxels, sigma_t, sigma_bar, exact):
    r"""A voxel's own kernel (N, K, K, c) (m) in a grid fog: `exact`, the cube's (K, K) (`near_field_kernels`)
    at the mean extinction `sigma_bar`, times the ball's own kernel at the voxel's extinction over the ball's at
    the mean, $(1 - e^{-\sigma_t a})/\sigma_t$ (the extinction's effect within the voxel)."""
    ball = voxels.radius * segment_mean_transmittance(sigma_t * voxels.radius)  # (N, c)
    ratio = ball / (voxels.radius * segment_mean_transmittance(sigma_bar * voxels.radius))
    return exact[None, :, :, None] * ratio[:, None, None, :]


def _apply_pairs(terms, s):
    r"""$\sum_j w_{ij}\sum_{k'}\langle B_kB_{k'}\rangle_{ij}\,s_{k'}(j)$: (B, K, c) from s^v (N, K, c), for one
    block's `terms` (`_pair_terms`)."""
    sources, products, weights = terms
    at_sources = s[None] if sources is None else s[sources]
    return jnp.einsum("bjkm,bjmc,bjc->bkc", products, at_sources, weights)


def _gather_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil):
    """The map s^v → s^{v+1} (N, K, c) (see the module docstring) as a sum over voxel pairs: for
    heterogeneous (grid) fog. The pairs' geometry is computed once and reused by every order where it fits
    `CACHED_PAIR_TERMS`, else per order, in blocks of receivers of `GATHER_PAIRS` pairs (`lax.map`): memory
    stays bounded at any grid."""
    n = voxels.centres.shape[0]
    per_receiver = n if stencil is None else stencil.shape[0]
    block = max(1, min(n, GATHER_PAIRS // per_receiver))
    while n % block:  # blocks of equal size (n = grid³ has many divisors)
        block -= 1
    blocks = jnp.arange(n, dtype=jnp.int32).reshape(n // block, block)
    sigma_bar = jnp.mean(sigma_t)
    near = near_field_kernels(voxels.spacing, jnp.reshape(sigma_bar, (1,)))[..., 0]  # (O, K, K)
    own = _own_kernel(voxels, sigma_t, sigma_bar, near[0]) * sigma_s[:, None, None, :]  # (N, K, K, c)
    tables = (_offset_products(voxels, near), _offset_sizes(voxels, sigma_bar, near))

    def own_term(s):
        return jnp.einsum("nkmc,nmc->nkc", own, s)

    def terms(receivers):
        return _pair_terms(voxels, extinction, sigma_s, tables, stencil, receivers)

    if n * per_receiver * (SH_DEGREE + 1) ** 4 <= CACHED_PAIR_TERMS:
        stored = jax.lax.map(terms, blocks)

        def apply(s):
            gathered = jax.lax.map(lambda t: _apply_pairs(t, s), stored)
            return p_k[:, None] * (gathered.reshape(s.shape) + own_term(s))
    else:
        def apply(s):
            gathered = jax.lax.map(lambda receivers: _apply_pairs(terms(receivers), s), blocks)
            return p_k[:, None] * (gathered.reshape(s.shape) + own_term(s))
    return apply


def _axis_parities():
    """(K, 3) of ±1: the sign `angular_basis`'s functions take when one axis is mirrored (each real spherical
    harmonic is even or odd in x, y and z separately). Static."""
    omega = np.array([0.36, 0.48, 0.8])  # a direction at which no basis function vanishes
    directions = np.stack([omega] + [omega * np.where(np.arange(3) == axis, -1.0, 1.0) for axis in range(3)])
    with jax.ensure_compile_time_eval():  # constants, also when called under jit
        basis = np.asarray(angular_basis(jnp.asarray(directions)), np.float64)
    return np.sign(basis[1:] / basis[0]).T.astype(np.int64)


def _mirror_transform(offsets, frequencies, size, odd):
    r"""The periodic DFT (size) along one axis of a kernel known on offsets 0..n−1 that is even or odd in
    that axis: $\sum_{o=-(n-1)}^{n-1}K(o)e^{-2\pi i o\xi/size}$ = C·K (even) or −i·S·K (odd), with
    C = w cos, S = w sin, w = 1 at o = 0 and 2 elsewhere; (frequencies, n), the −i left out."""
    xi = np.arange(frequencies)[:, None]
    o = np.arange(offsets)[None, :]
    w = np.where(o == 0, 1.0, 2.0)
    angle = 2.0 * np.pi * o * xi / size
    return w * (np.sin(angle) if odd else np.cos(angle))


def _convolution_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil):
    r"""The same map as `_gather_operator` where it is a convolution: a homogeneous box (any light), whose pair
    terms $\langle B_kB_{k'}\rangle\,\sigma_s T K$ depend on the offset $\mathbf x_i - \mathbf x_j$ alone, applied
    by FFTs of size (2·grid)³ (zero-padded: a linear convolution); an order then costs 2K·c FFTs instead of
    grid⁶ pair evaluations.

    The kernels' mirror symmetries make their transforms cheap: $T$ and $K$ depend on the distance alone and
    each $B_kB_{k'}$ is even or odd in each axis (`_axis_parities`), so each kernel is tabulated on one octant
    of offsets (grid³ of the (2·grid − 1)³) and transformed by separable cosine and sine sums
    (`_mirror_transform`); its spectrum is real times $(-i)^{n}$, n the number of odd axes, whose parity is
    that of l + l'. Ordering the basis by the parity of l, the spectral product is one real K×K matrix per
    frequency and channel applied to the field's real and imaginary parts (the −i moved onto the odd-l rows
    and columns), half the work of a complex product."""
    n = voxels.grid
    size = 2 * n
    dtype = sigma_s.dtype
    r = np.arange(n)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)  # the octant, n³ × 3 cells
    keep = np.any(offsets != 0, axis=-1)
    if stencil is not None:
        allowed = {tuple(o) for o in np.asarray(stencil)}
        keep &= np.array([tuple(o) in allowed for o in offsets])
    displacement = jnp.asarray(offsets, dtype) * voxels.spacing
    distance = jnp.sqrt(jnp.sum(displacement * displacement, axis=-1))
    keep = jnp.asarray(keep)
    distance_safe = jnp.where(keep, distance, 1.0)
    weight = jnp.where(keep, ball_kernel(distance_safe, voxels.radius), 0.0)[..., None] * \
        jnp.exp(-(voxels.density[0] * distance_safe)[..., None] * extinction) * sigma_s[0]
    products = direction_products(jnp.asarray(offsets, dtype), voxels.spacing)  # (n³, K, K)

    # The basis ordered by the parity of l (even l first); the kernels are symmetric in (k, k'): the upper
    # triangle is tabulated and transformed.
    size_k = products.shape[-1]
    degree = np.concatenate([np.full(2 * l + 1, l) for l in range(SH_DEGREE + 1)])
    order = np.concatenate([np.flatnonzero(degree % 2 == 0), np.flatnonzero(degree % 2 == 1)])
    even = int(np.sum(degree % 2 == 0))
    upper_k, upper_k2 = np.triu_indices(size_k)
    parity = _axis_parities()[order]
    odd_axes = (parity[upper_k] * parity[upper_k2]) < 0  # (pairs, 3)
    # The pairs sorted by which axes they are odd in (8 classes): each class takes one transform per axis.
    classes = odd_axes @ np.array([4, 2, 1])
    sorted_pairs = np.argsort(classes, kind="stable")
    upper_k, upper_k2, odd_axes, classes = (x[sorted_pairs] for x in (upper_k, upper_k2, odd_axes, classes))
    kernel = products[:, order[upper_k], order[upper_k2], None] * weight[:, None, :]  # (n³, pairs, c)
    # The near offsets' exact kernels (`near_field_kernels`), the voxel's own among them.
    near = _near_field_offsets()
    near_rows = np.flatnonzero(np.all(near < n, axis=-1))
    near_flat = (near[near_rows, 0] * n + near[near_rows, 1]) * n + near[near_rows, 2]
    if stencil is not None:
        allowed = {tuple(o) for o in np.asarray(stencil)} | {(0, 0, 0)}
        keep_near = np.array([tuple(o) in allowed for o in near[near_rows]])
        near_rows, near_flat = near_rows[keep_near], near_flat[keep_near]
    exact = near_field_kernels(voxels.spacing, voxels.density[0] * extinction)[near_rows]
    kernel = kernel.at[near_flat].set(exact[:, order[upper_k], order[upper_k2], :] * sigma_s[0])
    kernel = jnp.transpose(kernel, (1, 2, 0)).reshape(kernel.shape[1:] + (n,) * 3)
    parts = []
    for kind in np.unique(classes):
        members = np.flatnonzero(classes == kind)
        part = kernel[members[0]:members[-1] + 1]
        # Frequencies 0..n along every axis: along x and y the rest mirror them (below); the last axis as
        # rfftn has it.
        for axis, frequencies in enumerate((n + 1, n + 1, n + 1)):
            transform = jnp.asarray(_mirror_transform(n, frequencies, size, odd=bool(odd_axes[members[0], axis])),
                                    dtype)
            part = jnp.moveaxis(jnp.moveaxis(part, 2 + axis, -1) @ transform.T, -1, 2 + axis)
        parts.append(part)
    spectrum = jnp.concatenate(parts)
    pair_index = np.zeros((size_k, size_k), np.int64)
    pair_index[upper_k, upper_k2] = np.arange(upper_k.size)
    pair_index[upper_k2, upper_k] = np.arange(upper_k.size)
    # The spectrum is (−i)^m times this real one, m the number of odd axes: ±1 (m even) or ±(−i) (m odd). With
    # H = [F_e; −i F_o] (F the field's spectrum, e/o its even-/odd-l rows) the product is R H on the even rows
    # and −i R̃ H on the odd ones, R̃ = R with its odd–odd block negated: one real matrix (K, K) per frequency
    # and channel, frequency-major (the layout in which XLA's CPU matrix products are fast). The signs of
    # (−i)^m and of R̃ are folded into it.
    odd_rows = np.arange(size_k) >= even
    sign = np.where(np.sum(odd_axes, axis=-1) >= 2, -1.0, 1.0)[pair_index] * \
        np.where(odd_rows[:, None] & odd_rows[None, :], -1.0, 1.0)
    matrix = jnp.moveaxis(spectrum, 0, -1)[..., pair_index] * jnp.asarray(sign, dtype)  # (c, n+1, n+1, n+1, K, K)
    # The frequencies n + 1..2n − 1 along x and y mirror n − 1..1: a kernel even in an axis has the same
    # transform there, an odd one its negative, so the matrix is the mirrored one with the pairs odd in that
    # axis negated, P M P with P = diag(the basis's parities along the axis). Tabulating half of each axis
    # and mirroring is 3.5× less work than transforming to every frequency.
    for axis in (0, 1):
        flip = jnp.asarray(np.outer(parity[:, axis], parity[:, axis]), dtype)
        mirrored = jnp.flip(jax.lax.slice_in_dim(matrix, 1, n, axis=1 + axis), axis=1 + axis) * flip
        matrix = jnp.concatenate([matrix, mirrored], axis=1 + axis)  # → (c, 2n, 2n, n+1, K, K)
    inverse = np.argsort(order)

    def apply(s):
        field = jnp.moveaxis(s[:, order].reshape((n, n, n) + s.shape[1:]), (0, 1, 2), (-3, -2, -1))
        field = jnp.pad(field, [(0, 0)] * 2 + [(0, n)] * 3)  # (k', c, 2n, 2n, 2n)
        field_hat = jnp.moveaxis(jnp.fft.rfftn(field, axes=(-3, -2, -1)), 0, -1)  # (c, …, K)
        a, b = field_hat.real.astype(dtype), field_hat.imag.astype(dtype)
        h_real = jnp.concatenate([a[..., :even], b[..., even:]], axis=-1)
        h_imag = jnp.concatenate([b[..., :even], -a[..., even:]], axis=-1)
        x = (matrix @ h_real[..., None])[..., 0]
        y = (matrix @ h_imag[..., None])[..., 0]
        # Odd rows times −i: −i(x + iy) = y − ix.
        real = jnp.concatenate([x[..., :even], y[..., even:]], axis=-1)
        imag = jnp.concatenate([y[..., :even], -x[..., even:]], axis=-1)
        gathered_hat = jnp.moveaxis(jax.lax.complex(real, imag), -1, 0)
        gathered = jnp.fft.irfftn(gathered_hat, s=(size,) * 3, axes=(-3, -2, -1))[..., :n, :n, :n]
        gathered = jnp.moveaxis(gathered, (-3, -2, -1), (0, 1, 2)).reshape(s.shape)[:, inverse]
        return p_k[:, None] * gathered.astype(s.dtype)

    return apply


def delta_m_phase(phase, dtype):
    r"""δ-M (Wiscombe 1977): the phase as $f\,\delta(1 - \mu)/2\pi + (1 - f)\,p'(\mu)$ with $f = \chi_M$, M = L + 1,
    and $p'$'s normalised moments $\chi'_l = (\chi_l - f)/(1 - f)$ for l ≤ L (none beyond): p' is exactly what
    the degree-L basis holds. Returns (p'_k, χ'_k) spread over `angular_basis`, and f."""
    p_l = phase_legendre_coefficients(phase, dtype, degree=SH_DEGREE + 1)
    l = jnp.arange(SH_DEGREE + 2, dtype=dtype)
    chi = 4.0 * math.pi * p_l / (2.0 * l + 1.0)
    forward = jnp.clip(chi[SH_DEGREE + 1], 0.0, MAX_FORWARD_FRACTION)
    chi_t = (chi[:-1] - forward) / (1.0 - forward)
    p_t = chi_t * (2.0 * l[:-1] + 1.0) / (4.0 * math.pi)
    return basis_weights(p_t), basis_weights(chi_t), forward


def build_medium(index, medium, media, scene, options, orders, lights=None) -> SegmentedSource:
    """The segmented source of one bounded medium (or `FogRegion`) with `orders` orders (≥ 2) of scattering
    (module docstring), lit by `lights` (default: all the scene's)."""
    lights = tuple(scene.lights) if lights is None else tuple(lights)
    ((beta, absorption, phase),) = medium.components()
    dtype = beta.dtype
    grid = medium_grid(options, medium)
    voxels = _Voxels(medium, grid)
    p_k, chi_k, forward = delta_m_phase(phase, dtype)
    forward_beta = forward * beta  # f β (m⁻¹): the part of the scattering δ-M counts as unscattered
    scaled_beta = beta - forward_beta
    sigma_s = voxels.density[:, None] * scaled_beta[None, :]
    extinction = scaled_beta + absorption
    sigma_t = voxels.density[:, None] * extinction[None, :]
    stencil = _stencil(grid, options.neighbours)
    if voxels.heterogeneous:
        gather = _gather_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil)
    else:
        gather = _convolution_operator(voxels, sigma_s, sigma_t, extinction, p_k, chi_k, stencil)
    albedo = scaled_beta / jnp.where(extinction > 0, extinction, 1.0)
    gather, rescattered = _energy_conserving(gather, albedo * (1.0 - escape_probability(voxels, medium, extinction)))
    # The isotropic tail summed exactly (`_isotropic_tail`): by FFTs in a homogeneous box, densely in a grid fog
    # of up to `DENSE_TAIL_VOXELS`.
    exact_tail = options.tail and (not voxels.heterogeneous or voxels.centres.shape[0] <= DENSE_TAIL_VOXELS)
    if exact_tail:
        propagate = _isotropic_tail(voxels, medium, scaled_beta, absorption, chi_k, stencil)
    cells = VIEW_UPSAMPLING * grid
    fine = _fine_centres(medium, cells)
    to_camera = scene.camera.position - fine
    camera_distance = jnp.linalg.norm(to_camera, axis=-1)
    toward_camera = to_camera / jnp.maximum(camera_distance, 1e-9)[:, None]
    # δ-M on the view ray: it sees σ_s' T' = (1 − f) σ_s T e^{f β ℓ}, ℓ the column (m) from the point to the
    # camera; the march applies σ_s T, the rest goes into the table (every view ray starts at the camera).
    (column,) = jax.vmap(medium.columns_between)(fine, toward_camera, camera_distance)
    view_gain = jnp.exp(forward_beta[None, :] * column[:, None])  # (m³, c)
    total = 0.0
    for light in lights:
        s = _light_order_one(voxels, media, light, p_k, medium, forward_beta)
        previous = None
        for _ in range(orders - 1):
            previous = s
            s = gather(s)
            total = total + s
        if options.tail and previous is not None:
            tail = _geometric_tail(s, previous, sigma_s, jnp.max(rescattered, axis=0))
            if exact_tail:
                # The isotropic part of the orders beyond the last summed exactly (`_isotropic_tail`), from one
                # more order: the geometric tail assumes the last order's shape, which in a thick box is still
                # far from the slowest mode (the light has not yet reached the middle).
                following = gather(s)
                tail = tail.at[:, 0, :].set(following[:, 0, :] + propagate(following[:, 0, :]))
            total = total + tail
    fine_total = _upsample(total.reshape(total.shape[0], -1), grid, cells, dtype).reshape(
        (-1,) + total.shape[1:])
    fine_total = fine_total * (1.0 - forward)
    radiance = jnp.sum(angular_basis(toward_camera)[:, :, None] * fine_total, axis=1) * view_gain
    # A phase without a forward peak (Rayleigh, isotropic: its type says so, whatever the numbers) has f = 0,
    # so T' = T and both factors vanish: they are not computed.
    forward_factors = [_forward_peak_factor(fine, view_gain, media, light, medium, forward_beta, forward)
                       if phase.peaked else jnp.zeros((fine.shape[0], 2, beta.shape[0]), dtype)
                       for light in lights]
    table = jnp.concatenate([radiance[:, None, :]] + forward_factors, axis=1)
    lobe = peak_lobe(phase, dtype)
    medium_spacing = (medium.box_max - medium.box_min) / cells
    near_radius = NEAR_CAMERA_RADIUS_CELLS * jnp.max(medium_spacing)
    # The camera clamped into the box: the camera's distance to the box is its distance to that point (0
    # inside); beyond near_radius no view ray gets a correction.
    near_point = jnp.clip(scene.camera.position, medium.box_min, medium.box_max)
    outside = scene.camera.position - near_point
    camera_near = jnp.sqrt(jnp.sum(outside * outside)) < near_radius
    # The harmonics' linear expansion about that point for `ray_correction`: the interpolant of the voxels'
    # total and its central differences over a fine cell.
    step = jnp.max(medium_spacing)
    probes = near_point + jnp.concatenate([jnp.zeros((1, 3), dtype), step * jnp.eye(3, dtype=dtype),
                                           -step * jnp.eye(3, dtype=dtype)])
    probed = _interpolate(total.reshape(total.shape[0], -1), grid, medium, probes).reshape(
        (7,) + total.shape[1:]) * (1.0 - forward)
    near_gradient = (probed[1:4] - probed[4:7]) / (2.0 * step)
    return SegmentedSource(table=table, near_point=near_point, near_harmonics=probed[0], near_gradient=near_gradient,
                           near_radius=near_radius, camera_near=camera_near, forward_beta=forward_beta,
                           lobe=lobe, lights=lights, confined=medium.confined,
                           phase=phase, box_min=medium.box_min, box_max=medium.box_max, beta=beta, cells=cells,
                           medium_index=index)


def _scaled_light(x, media, light, medium, forward_beta):
    """(E (c,), T (c,), T' (c,), propagation direction (3,)) at x: the light's irradiance, its transmittance
    through every medium and the same with this medium's extinction δ-M scaled."""
    to_light, irradiance, distance = light.arriving(x)
    transmittance = light_transmittance(media, x, to_light, distance if light.positional else None)
    if light.positional:
        (own,) = medium.columns_between(x, to_light, distance)
    else:
        (own,) = medium.columns_toward(x, to_light)
    return irradiance, transmittance, transmittance * jnp.exp(forward_beta * own), -to_light


def _forward_peak_factor(points, view_gain, media, light, medium, forward_beta, forward):
    r"""(n, 2, c) at `points`: $F = E\,(T'_{light}e^{f\beta\ell} - T_{light})$ and $G = E\,f\,T'_{light}
    (e^{f\beta\ell} - 1)$, per unit σ_s and view transmittance (ℓ the column to the camera). The march adds
    $p(\theta)F - K(\theta)G$ at the ray's scattering angle θ.

    pF is Nakajima & Tanaka's (1988) single scattering in the δ-M medium (full phase, scaled transmittances)
    less the marcher's exact one: the light scattered into the forward peak (which δ-M keeps in the beam) and
    then once toward the camera. Without it the g = 0.8 boxes are 12–15% dark.

    KG takes off what pF counts twice. With the peak as unscattered light, a path that scatters only in the
    peak, N times, is a ray along the light's direction, and pF counts it once for each of its N scatterings
    taken as "the" one toward the camera, the others as the beam's on either leg: along a column of peak
    optical thickness a, $a e^a$ where those paths add up to $e^a - 1$. Counted once, at its last scattering
    (no peak scattering after it on the view leg), the excess is $f\,T'(e^{f\beta\ell} - 1)$ times the peak's
    own angular shape, K (`peak_lobe`): confined to the glow around the light, where the peak is not the δ
    δ-M makes it (at g = 0.8, f = g⁴ = 0.41 of the scattering). Seen toward the sun through an HG 0.8 box of
    τ 3 (camera outside, 9° from the sun) pF alone was 93% of the reference's image mean, the image 55% too
    bright, 72% off; with KG 16% (+11%). At other angles K vanishes, and with it the change. Taking the
    excess with δ-M's whole peak $(p - (1 - f)p')/f$ instead of K (it is no positive lobe: at 98° it is 80%
    of an HG 0.77 phase) made the flat g ≥ 0.8 slabs darker (box08 81% off, the HG 0.9 slab 28%); spreading
    the peak's scatterings by its Legendre moments (a Poisson sum, exact for collinear legs) rang at side
    angles (docs/multiple_scattering.md)."""

    def one(x, gain):
        irradiance, transmittance, scaled, _ = _scaled_light(x, media, light, medium, forward_beta)
        return jnp.stack([irradiance * (scaled * gain - transmittance),
                          irradiance * forward * scaled * (gain - 1.0)])

    return jax.vmap(one)(points, view_gain)


def peak_lobe(phase, dtype):
    r"""w (sr): the squared angular width of the forward peak's lobe K, $K(\theta) = e^{-2(1 - \cos\theta)/w} /
    (\pi w(1 - e^{-4/w}))$ (normalised on the sphere; $\approx e^{-\theta^2/w}/\pi w$, the small-angle Gaussian),
    whose forward value is δ-M's peak's, $p_f(1) = (p(1) - (1 - f)p'(1))/f$: $w = 1/(\pi p_f(1))$ (e.g. HG 0.8:
    11° wide, 0.9: 7°). The peak's weight f and its low moments are δ-M's; its width, which δ-M leaves out,
    is set by the one number of the peak a δ-M phase keeps exact at the forward direction. 1 where f = 0 (no
    peak). Traced in the phase's parameters."""
    p_l = phase_legendre_coefficients(phase, dtype, degree=SH_DEGREE + 1)
    l = jnp.arange(SH_DEGREE + 2, dtype=dtype)
    chi = 4.0 * math.pi * p_l / (2.0 * l + 1.0)
    forward = jnp.clip(chi[SH_DEGREE + 1], 0.0, MAX_FORWARD_FRACTION)
    scaled_forward = jnp.sum((chi[:-1] - forward) * (2.0 * l[:-1] + 1.0)) / (4.0 * math.pi)  # (1 − f) p′(1)
    one = jnp.ones((), dtype)
    peak = (phase.of_angle(one, 0.0 * one, 2.0 * one) - scaled_forward) / jnp.where(forward > 0, forward, 1.0)
    peak = jnp.maximum(peak, 1.0 / math.pi)
    return jnp.where(forward > 0, 1.0 / (math.pi * peak), 1.0)


def _fine_centres(medium, cells):
    index = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    spacing = (medium.box_max - medium.box_min) / cells
    return medium.box_min + (jnp.asarray(index, medium.box_min.dtype) + 0.5) * spacing


def _geometric_tail(last, previous, sigma_s, bound):
    r"""Orders beyond the last computed one, as the geometric series of its ratio to the one before:
    $s_V\,r/(1 - r)$, $r = E_V/E_{V-1}$ per channel, $E_v = \sum_i\sigma_s(i)\,s^v_0(i)$ (the orders'
    scattered power). High orders converge to the medium's slowest-decaying mode, so their shape is the last
    order's and their ratio settles (from below: the early orders, nearer the lit faces, escape more).

    r is capped at `bound` (c,), the largest fraction of any voxel's emission that the operator scatters
    again, $\max_j\varpi'(1 - P_{esc}(j))$ (`_energy_conserving`): the operator's column sums, which bound
    its spectral radius in the scattered-power norm (a power iteration cannot grow faster), and at
    `MAX_TAIL_RATIO`."""
    energy_last = jnp.sum(sigma_s * last[:, 0, :], axis=0)
    energy_previous = jnp.sum(sigma_s * previous[:, 0, :], axis=0)
    cap = jnp.minimum(bound, MAX_TAIL_RATIO)
    ratio = jnp.clip(energy_last / jnp.where(energy_previous > 0, energy_previous, 1.0), 0.0, cap)
    return last * (ratio / (1.0 - ratio))


def _mirrored_directions(polar, azimuths):
    """Unit directions (D, 3) and their quadrature weights (D,), summing to 1, closed under the mirrors of the
    three axes: over the positive octant `polar` Gauss–Legendre nodes in z × `azimuths` midpoints in azimuth,
    and their 8 sign images (D = 8 · polar · azimuths); no component exactly 0. Closed under the mirrors, the
    escape probabilities of a box's mirrored voxels are equal, so one octant of them serves all
    (`escape_probability`)."""
    x, w = np.polynomial.legendre.leggauss(polar)
    z = 0.5 * (x + 1.0)
    phi = (np.arange(azimuths) + 0.5) / azimuths * 0.5 * math.pi
    z, phi = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1.0 - z * z)
    octant = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1).reshape(-1, 3)
    weights = np.repeat(w, azimuths)
    signs = np.stack(np.meshgrid(*[[1.0, -1.0]] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    directions = (signs[:, None, :] * octant[None, :, :]).reshape(-1, 3)
    weights = np.tile(weights, 8)
    return directions, weights / np.sum(weights)


def escape_probability(voxels, medium, extinction):
    r"""(N, c): the probability that light emitted isotropically and uniformly over voxel i leaves the medium's
    box uncollided, $\frac{1}{4\pi}\int d\Omega\,\langle e^{-\tau(\mathbf x, \boldsymbol\omega)}\rangle_{\mathbf x
    \in i}$, τ the column of `extinction` (m⁻¹ per unit density: the δ-M scaled one) from x to the box's face
    along ω: `ESCAPE_NODES`³ Gauss points × the directions of `_mirrored_directions`; a grid fog's column averages the
    voxel densities at `ESCAPE_COLUMN_POINTS` points on the segment (nearest voxel, as `_Voxels.columns`)."""
    dtype = voxels.spacing.dtype
    x, w = np.polynomial.legendre.leggauss(ESCAPE_NODES)
    sub = np.stack(np.meshgrid(x, x, x, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5
    sub_w = np.prod(np.stack(np.meshgrid(w, w, w, indexing="ij"), axis=-1).reshape(-1, 3) * 0.5, axis=-1)
    directions, direction_weights = _mirrored_directions(ESCAPE_POLAR_NODES, ESCAPE_AZIMUTHS)
    inverse = jnp.asarray(1.0 / directions, dtype)  # (D, 3)
    directions = jnp.asarray(directions, dtype)
    centres = voxels.centres
    if not voxels.heterogeneous:
        # A homogeneous box and the directions are symmetric under the mirrors of its axes: one octant of
        # voxels (the middle layer of an odd grid included) is evaluated and mirrored, 8× less work, the same
        # numbers.
        n = voxels.grid
        half = (n + 1) // 2
        octant = np.stack(np.meshgrid(*[np.arange(half)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
        centres = centres[voxels.flat(octant)]
    points = centres[:, None, :] + jnp.asarray(sub, dtype) * voxels.spacing  # (N, Q, 3)
    t_a = (medium.box_min - points[:, :, None, :]) * inverse
    t_b = (medium.box_max - points[:, :, None, :]) * inverse
    t_exit = jnp.maximum(jnp.min(jnp.maximum(t_a, t_b), axis=-1), 0.0)  # (N, Q, D)
    if voxels.heterogeneous:
        fractions = jnp.asarray((np.arange(ESCAPE_COLUMN_POINTS) + 0.5) / ESCAPE_COLUMN_POINTS, dtype)

        def mean_density(block):  # (Q, 3) points, (Q, D) exits → (Q, D)
            at, exits = block
            along = at[:, None, None, :] + (exits[:, :, None] * fractions)[..., None] * directions[None, :, None, :]
            cells = jnp.clip(jnp.floor((along - voxels.centres[0] + 0.5 * voxels.spacing) / voxels.spacing), 0,
                             voxels.grid - 1).astype(jnp.int32)
            return jnp.mean(voxels.density[voxels.flat(cells)], axis=-1)

        column = jax.lax.map(mean_density, (points, t_exit)) * t_exit
    else:
        column = voxels.density[0] * t_exit
    uncollided = jnp.einsum("nqdc,d->nqc", jnp.exp(-column[..., None] * extinction),
                            jnp.asarray(direction_weights, dtype))  # (N, Q, c)
    probability = jnp.einsum("nqc,q->nc", uncollided, jnp.asarray(sub_w, dtype))
    if voxels.heterogeneous:
        return probability
    folded = np.minimum(np.arange(n), n - 1 - np.arange(n))  # each index's mirror image in the octant
    i, j, k = (folded[voxels.index[:, axis]] for axis in range(3))
    return probability[(i * half + j) * half + k]


def _isotropic_tail(voxels, medium, scaled_beta, absorption, chi_k, stencil):
    r"""The map $r \mapsto \sum_{k\ge1} A^k r = (I - A)^{-1}A\,r$ (N, c) → (N, c) on the isotropic part of an
    order, A the gather's isotropic block (the l = 0 → l = 0 terms: $p_0\,\sigma_s(j)T_{ij}K_{ij}$ and the own
    ball) in the similarity-scaled medium $\sigma_s^* = (1 - g')\sigma_s'$, $\sigma_t^* = \sigma_t' - g'\sigma_s'$
    (g' the δ-M scaled phase's mean cosine), energy-conserving as the gather (`_energy_conserving`). Solved per
    channel by conjugate gradients; the symmetric part S of A is applied by FFTs in a homogeneous box (a
    convolution, any grid: `_convolved_symmetric`) and as a dense (N × N) matrix in a grid fog (N ≤
    `DENSE_TAIL_VOXELS`); traced in β, g, ρ, its cost fixed by the grid.

    Why: high orders are nearly isotropic, and an isotropic medium of the transport coefficient carries their
    scalar flux as the anisotropic one does (the similarity relation behind diffusion's σ_tr); the full
    operator's orders would be needed in their hundreds in a box tens of mean free paths thick, where the
    light scattered V times has not reached the middle and the geometric tail, which keeps the last order's
    shape, leaves it dark (a camera at the centre of an albedo-1 box of τ 20: 6% of the path tracer).
    $I - A$ is invertible: A's column sums are $\varpi^*(1 - P^*_{esc}) < 1$."""
    g_scaled = chi_k[1]  # χ'_1
    sigma_scaled = (1.0 - g_scaled) * scaled_beta
    extinction = sigma_scaled + absorption
    sigma_s = voxels.density[:, None] * sigma_scaled[None, :]  # (N, c)
    sigma_t = voxels.density[:, None] * extinction[None, :]
    # A = S diag(d): S (c, N, N) symmetric (receiver i, source j: p₀T_ijK_ij, and the own ball's a·(1 − e^{−σ_t a})/
    # (σ_t a) on the diagonal), d (N, c) the sources' σ_s times the energy-conserving scale.
    if voxels.heterogeneous:
        sigma_bar = jnp.mean(sigma_t)
        near = near_field_kernels(voxels.spacing, jnp.reshape(sigma_bar, (1,)))[..., 0]  # (O, K, K)
        own = _own_kernel(voxels, sigma_t, sigma_bar, near[0])[:, 0, 0, :].T / (4.0 * math.pi)  # (c, N)
        off_diagonal = _dense_symmetric(voxels, extinction, stencil, sigma_bar, near)
    else:
        own = 0.0  # in the convolution's own kernel (`near_field_kernels`)
        off_diagonal = _convolved_symmetric(voxels, extinction, stencil)

    def symmetric(x):  # S x, x (c, N)
        return off_diagonal(x) + own * x

    albedo = sigma_scaled / jnp.where(extinction > 0, extinction, 1.0)
    rescattered = albedo * (1.0 - escape_probability(voxels, medium, extinction))
    discrete = symmetric(sigma_s.T).T  # row sums = the column sums of σ_t (symmetry)
    scale = jnp.where(discrete > 0, rescattered / jnp.where(discrete > 0, discrete, 1.0), 1.0)
    root = jnp.sqrt(sigma_s * scale).T  # (c, N): d^{1/2}
    # Â = d^{1/2} S d^{1/2} is symmetric with eigenvalues below 1 in modulus (A's column sums are), so I − Â is
    # positive definite: conjugate gradients, a fixed number of iterations (XLA's CPU LU took 0.3–0.9 s for
    # three 512² systems, CG 10 ms).

    def propagate(r):
        # y = Σ_{k≥1} A^k r solves y = A(r + y); with u = d^{1/2}(r + y): (I − Â)u = d^{1/2}r and y = S d^{1/2}u.
        rhs = root * r.T / (1.0 - g_scaled)
        u = _conjugate_gradients(lambda v: root * symmetric(root * v), rhs)
        return symmetric(root * u).T

    return propagate


def _dense_symmetric(voxels, extinction, stencil, sigma_bar, near):
    """x ↦ S x (c, N) → (c, N) off the diagonal of `_isotropic_tail`'s S, S_ij = p₀ T_ij K_ij, as a dense
    matrix per channel (the pairs' columns through a grid fog's densities; the kernels' sizes `_offset_sizes`'
    with the near kernels `near` (O, K, K) at the mean extinction `sigma_bar`)."""
    n = voxels.centres.shape[0]
    centres = voxels.centres
    offset = centres[:, None, :] - centres[None, :, :]
    distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1))
    cells = voxels.index
    squared = np.sum((cells[:, None, :] - cells[None, :, :]) ** 2, axis=-1)
    keep = squared > 0
    if stencil is not None:
        keep &= squared <= np.max(np.sum(np.asarray(stencil) ** 2, axis=-1))
    keep = jnp.asarray(keep)
    distance_safe = jnp.where(keep, distance, 1.0)
    if voxels.heterogeneous:
        receivers = jnp.arange(n, dtype=jnp.int32)
        sources = jnp.arange(n, dtype=jnp.int32)
        column = jax.vmap(lambda i, d: voxels.columns(i, sources, d))(receivers, distance_safe)
    else:
        column = voxels.density[0] * distance_safe
    sizes = _offset_sizes(voxels, sigma_bar, near)
    grid = voxels.grid
    side = 2 * grid - 1
    offset_cells = cells[:, None, :] - cells[None, :, :] + (grid - 1)
    flat_offset = (offset_cells[..., 0] * side + offset_cells[..., 1]) * side + offset_cells[..., 2]
    kernel = jnp.where(keep, sizes.reshape(-1)[flat_offset], 0.0) / (4.0 * math.pi)
    matrix = jnp.moveaxis(jnp.exp(-column[..., None] * extinction) * kernel[..., None], -1, 0)  # (c, N, N)
    return lambda x: jnp.einsum("cij,cj->ci", matrix, x)


def _convolved_symmetric(voxels, extinction, stencil):
    """`_dense_symmetric` for a homogeneous box, where S_ij depends on the offset i − j alone: a linear
    convolution, applied by real FFTs of size (2·grid)³ (zero-padded), so that the tail's cost grows as
    grid³ log grid, not grid⁶ (a 16³ grid's dense S would be 4096² per channel)."""
    n = voxels.grid
    size = 2 * n
    dtype = extinction.dtype
    # Index → offset in cells on the periodic (2n) grid: 0..n−1, then −n..−1 (−n never occurs: left out).
    r = np.concatenate([np.arange(n), np.arange(-n, 0)])
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1)  # (2n, 2n, 2n, 3)
    keep = np.all(np.abs(offsets) < n, axis=-1) & np.any(offsets != 0, axis=-1)
    if stencil is not None:
        keep &= np.sum(offsets ** 2, axis=-1) <= np.max(np.sum(np.asarray(stencil) ** 2, axis=-1))
    displacement = jnp.asarray(offsets, dtype) * voxels.spacing
    distance = jnp.sqrt(jnp.sum(displacement * displacement, axis=-1))
    keep = jnp.asarray(keep)
    distance_safe = jnp.where(keep, distance, 1.0)
    kernel = jnp.where(keep, ball_kernel(distance_safe, voxels.radius), 0.0)[..., None] / (4.0 * math.pi) * \
        jnp.exp(-(voxels.density[0] * distance_safe)[..., None] * extinction)  # (2n, 2n, 2n, c)
    # The near offsets' exact kernels, the voxel's own among them (`near_field_kernels`; its l = 0 term).
    allowed = None
    if stencil is not None:
        allowed = (np.sum(offsets ** 2, axis=-1) <= np.max(np.sum(np.asarray(stencil) ** 2, axis=-1))) | \
            np.all(offsets == 0, axis=-1)
    close, rows = _near_field_rows(offsets, n, allowed)
    own_and_near = near_field_kernels(voxels.spacing, voxels.density[0] * extinction)[:, 0, 0, :] / (4.0 * math.pi)
    kernel = kernel.at[close].set(own_and_near[rows])
    # The kernel is even in every axis: its spectrum is real.
    spectrum = jnp.fft.rfftn(jnp.moveaxis(kernel, -1, 0), axes=(-3, -2, -1)).real.astype(dtype)

    def apply(x):
        field = jnp.pad(x.reshape(x.shape[:1] + (n,) * 3), [(0, 0)] + [(0, n)] * 3)
        product = jnp.fft.irfftn(jnp.fft.rfftn(field, axes=(-3, -2, -1)) * spectrum, s=(size,) * 3,
                                 axes=(-3, -2, -1))
        return product[:, :n, :n, :n].reshape(x.shape).astype(x.dtype)

    return apply


def _conjugate_gradients(hat, rhs):
    """(c, N): the solution u of (I − Â)u = rhs by `TAIL_CG_ITERATIONS` of conjugate gradients per channel
    (Â symmetric, spectral radius < 1; `hat` applies it to (c, N)), from u = rhs.

    CG is scale-invariant (CG(k·rhs) = k·CG(rhs)), so it runs on rhs over its norm (a constant to the
    derivative) and a channel stops where its squared residual falls below the dtype's eps² (the most that
    precision holds): in float32 the residual of a converged channel reached ~1e-20, the curvature dᵀ(I − Â)d
    below 1e-19, and the forward-mode tangent of squared/curvature (its 1/curvature² overflowing) was NaN in
    every pixel of a fit's Jacobian."""
    norm = jnp.sqrt(jnp.sum(rhs * rhs, axis=-1, keepdims=True))
    scale = jax.lax.stop_gradient(jnp.where(norm > 0, norm, 1.0))
    rhs = rhs / scale
    floor = float(jnp.finfo(rhs.dtype).eps) ** 2

    def product(v):
        return v - hat(v)

    def step(state, _):
        u, residual, direction, squared = state
        q = product(direction)
        curvature = jnp.sum(direction * q, axis=-1)
        live = (squared > floor) & (curvature > floor)
        alpha = jnp.where(live, squared / jnp.where(live, curvature, 1.0), 0.0)
        u = u + alpha[:, None] * direction
        residual = residual - alpha[:, None] * q
        new_squared = jnp.where(live, jnp.sum(residual * residual, axis=-1), squared)
        beta = jnp.where(live, new_squared / jnp.where(live, squared, 1.0), 0.0)
        return (u, residual, residual + beta[:, None] * direction, new_squared), None

    residual = rhs - product(rhs)
    state = (rhs, residual, residual, jnp.sum(residual * residual, axis=-1))
    (u, _, _, _), _ = jax.lax.scan(step, state, None, length=TAIL_CG_ITERATIONS)
    return u * scale


def _energy_conserving(gather, rescattered):
    r"""The gather with each source voxel's column scaled so that the fraction of its isotropic emission that
    is scattered again is `rescattered` (N, c), $\varpi'(1 - P_{esc})$ (`escape_probability`), as in the
    medium: returns (the scaled map, rescattered).

    Why: the operator sees each receiver from its centre and each source as a ball of the voxel's volume; the
    balls of neighbouring voxels overlap the receiver's own ball, so near sources are counted twice, and the
    more so the thicker a voxel and the less cubic. In a 300 × 100 × 100 m box on the 8³ grid (voxels 37.5 ×
    12.5 × 12.5 m) of albedo 1 and blue σ_t = 0.03 m⁻¹ the unscaled operator scattered 1.15–1.40× the light
    the medium does, 1.076 of each central voxel's emission (a gain above 1): its orders' ratio tended to
    0.94 where the medium's is 0.75, and the geometric tail ran away (49× the path tracer). In the 100 m
    test cube (τ = 3) it was 0.995–1.10×. The scale multiplies the source field before the gather, so each
    order costs what it did; its column sums are the operator's row sums by the pairs' symmetry (σ_t/σ_s is
    the same in every voxel)."""
    size = rescattered.shape[0]
    k = (SH_DEGREE + 1) ** 2
    isotropic = jnp.zeros((size, k) + rescattered.shape[1:], rescattered.dtype).at[:, 0, :].set(1.0)
    discrete = gather(isotropic)[:, 0, :]
    scale = jnp.where(discrete > 0, rescattered / jnp.where(discrete > 0, discrete, 1.0), 1.0)
    return (lambda s: gather(scale[:, None, :] * s)), rescattered


def build(scene, media, options) -> list:
    """The sources this method contributes for the scene's media (a list of multiple.MultipleSource): one per
    bounded medium, and one per point or spot light in a height fog (its region), whose resolved number of
    orders is at least 2 (`multiple.resolve_orders`)."""

    if options.method != "segmented":
        return []
    sources = []
    for index, medium in enumerate(media):
        if not medium.is_bounded:
            continue
        orders = medium_orders(options, index)
        if orders < 2:
            continue
        sources.append(build_medium(index, medium, media, scene, options, orders))
    for index, medium in enumerate(media):
        for light_index, light in enumerate(scene.lights):
            if not serves_region(medium, light):
                continue
            orders = region_orders(options, index, light_index)
            if orders < 2:
                continue
            region = FogRegion(medium, *region_box(medium, light, scene.geometry))
            sources.append(build_medium(index, region, media, scene, options, orders, lights=(light,)))
    return sources
