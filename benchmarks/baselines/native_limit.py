r"""The native limit: the project's box-fog march as one fused native loop (numba, parallel, fastmath), per light.

What it measures: segment evaluations per second (one ray × one segment) of the project's renderer against a
native loop of the same arithmetic on the same machine. The fast kernels (`_fast_kernel`) do, per ray and per
segment, what `scatter_jax.integrate._march.march_ray` computes (`render.closed_form` false, jitter 0.5) for a
scene of ONE `box_fog` medium (HG or isotropic phase, RGB) lit by ONE light, directional, point or spot:

- the box's view interval (slab test), both ends clipped into [near, min(far, near + `MAX_RAY_LENGTH_M`)], cut
  at `linspace(0, 1, samples + 1)`; for a point or spot light also the light's chord (`interval`: ray–sphere,
  ray–cone), clipped the same way and split equiangularly as seen from the light (`equiangular_fractions`), the
  two sorted lists merged (`segment_boundaries` sorts their union; here a branch-free linear merge):
  2·(samples + 1) boundaries, 2·samples + 1 segments per ray;
- at each segment's centre: the density (inside test); the column toward the light by the slab test (to
  infinity, `columns_toward`; or over the distance to the light, `columns_between`), T_l = exp(−(β + a)·column);
  the source E·T_l·β·ρ·p with the direction, irradiance (inverse square within the range; a spot's cone) and
  distance of `arriving` and p of `phase.between` (1 ∓ cos θ from |d ∓ l|²/2);
- the exact segment integral T·S·Δ·(1 − e^{−y})/y (y = σ_t Δ), T ← T·e^{−y}.

Every ray marches all its segments, zero-length ones too, as the project does.

How: `prange` over chunks of `CHUNK_RAYS` rays, blocks of `SIMD_BLOCK` rays innermost, so that LLVM vectorises
across rays (8 float32 lanes per AVX2 register; checked in `kernel.inspect_asm`: the march loops are ymm code).
numba's `math.exp` is a libm call that the pip llvmlite (no SVML) cannot vectorise, so exp is inline:
Cody–Waite reduction, a polynomial (degree 5 fitted in float32, Taylor degree 12 in float64) and 2^−n built from
its bits (`_bits_to_float`, an LLVM bitcast). The same reduction gives expm1, so the segment integral needs
no division: T·S·Δ·(1 − e^{−y})/y = T·E·T_l·β·p·(−expm1(−y))/σ_t. tan (equiangular boundaries) is inline too.
Per-thread scratch is allocated outside the parallel loop and indexed without views, so that numba marks it
noalias. Per-ray set-up (slab test, ray–sphere, ray–cone, atan2) is scalar, without fastmath. `_make_kernel` is
the plain scalar loop (directional only, libm exp/expm1), kept to show what vectorising gains.

Run (one JSON line on stdout; `--out FILE` writes it indented):

    .venv/bin/python -m benchmarks.baselines.native_limit --out benchmarks/results/native_limit.json
    .venv/bin/python -m benchmarks.baselines.native_limit --no-project    # the native loops alone
    .venv/bin/python -m benchmarks.baselines.native_limit --check         # agreement, float32 and float64

The default run times, interleaved (median of `--repeats` 7 after a warm-up), `scatter_jax.render` (float32,
closed_form false, the default chunk_rays) and the fast kernel for each light at 320×180 and 1280×720, 64 and
256 samples. `evaluations_per_s` counts rays × samples (samples per medium segment, for point and spot lights
too); `merged_segment_evaluations_per_s` counts rays × (2·samples + 1), the segments a point or spot light's
rays do march. (`--width/--height/--samples/--scene/--chunk-rays`, as `run_baselines.py` passes them, time one
case, the scalar loop included, in the older `{"speed": ...}` form.) Needs numba:
`.venv/bin/pip install -c constraints.txt -e '.[bench]'`.

Measured 2026-12-23 on an AMD EPYC (Zen 3: family 25, model 1; 2 cores, AVX2, no AVX-512), numba 0.68.1 and
llvmlite 0.50.0 (2 threads, omp), float32; M segment evaluations/s = rays × samples / median time, in brackets
rays × merged segments (2·samples + 1) for point and spot lights (benchmarks/results/native_limit.json). "quiet":
`--no-project` right after, with no other job running; "full run": interleaved with the project while another
engineer's test jobs shared the two cores (load average 1.3–3.6), which is also the project's column:

    light       size      samples  native quiet   native full  project  project/native (full run)
    directional 320×180    64          316          113     19.2     5.9
    directional 320×180   256          336          259     32.1     8.1
    directional 1280×720   64          292          266     32.5     8.2
    directional 1280×720  256          350          303     37.2     8.1
    point       320×180    64     85 (171)      47 (94)      3.2    14.4
    point       320×180   256     88 (176)     60 (121)      3.5    17.3
    point       1280×720   64    108 (217)    103 (208)      5.2    19.7
    point       1280×720  256    101 (202)    105 (210)      4.5    23.1
    spot        320×180    64     87 (176)    114 (229)      5.7    19.9
    spot        320×180   256     91 (183)     99 (198)      4.9    20.2
    spot        1280×720   64     86 (172)    102 (206)      5.1    20.0
    spot        1280×720  256    105 (211)     88 (175)      4.0    21.6

Agreement with `scatter_jax.render` (64×48, 64 samples, relative RMSE): float32 3.1e-7 (directional), 9.4e-7
(point), 9.0e-7 (spot); float64 3.9e-16, 3.0e-16, 1.2e-15. The directional kernel reaches 290–350 M/s; point
and spot lights about 85–110 M/s counted per sample (170–220 M/s per merged segment): each ray marches twice the
segments, and each segment computes the light's direction, distance, irradiance, phase and slab test (a
square root, three reciprocals and a reciprocal square root per segment, which a directional light does once
per ray), besides the per-ray equiangular boundaries (inline tan) and the merge (about 15% of the time).
"""

from __future__ import annotations

import math
import statistics
import time

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from scatter_jax.integrate._march import MAX_RAY_LENGTH_M
from scatter_jax.media._phase import HenyeyGreensteinPhase, IsotropicPhase

_TINY_DIRECTION = 1e-20
LIGHT_KINDS = ("directional", "point", "spot")
SIMD_BLOCK = 16   # rays per block (two AVX2 registers of float32)
CHUNK_RAYS = 320  # rays per prange iteration (a multiple of SIMD_BLOCK)
# fastmath without `reassoc`, which would fold the two-part constants of the Cody–Waite reductions.
FASTMATH = {"nnan", "ninf", "nsz", "arcp", "contract", "afn"}


# ---------------------------------------------------------------------------------------------------------
# Inline exp, expm1 and tan that LLVM can vectorise.

@intrinsic
def _bits_to_float(typingctx, bits):
    """The float whose bits are `bits` (int32 → float32, int64 → float64): one LLVM bitcast."""
    if bits == types.int32:
        return types.float32(types.int32), lambda context, builder, sig, args: builder.bitcast(
            args[0], ir.FloatType())
    if bits == types.int64:
        return types.float64(types.int64), lambda context, builder, sig, args: builder.bitcast(
            args[0], ir.DoubleType())
    return None


@intrinsic
def _float_to_bits(typingctx, x):
    """The bits of `x` (float32 → int32, float64 → int64): one LLVM bitcast."""
    if x == types.float32:
        return types.int32(types.float32), lambda context, builder, sig, args: builder.bitcast(
            args[0], ir.IntType(32))
    if x == types.float64:
        return types.int64(types.float64), lambda context, builder, sig, args: builder.bitcast(
            args[0], ir.IntType(64))
    return None


# (1 − e^{−r})/r on |r| ≤ ln 2 / 2, degree 5, least maximum relative error (1.07e-8; Lawson's iteration on
# Chebyshev nodes).
_Q_FLOAT32 = (1.0000000106344378, -0.4999999812364727, 0.1666650615432037, -0.04166713640052146,
              0.008369075836454735, -0.0013888872780623883)


def _horner(name, coefficients, ft):
    """An inline njit polynomial c0 + z·(c1 + z·(…)) with float-`ft` constants (generated source)."""
    namespace = {f"c{i}": ft(c) for i, c in enumerate(coefficients)}
    expr = f"c{len(coefficients) - 1}"
    for i in range(len(coefficients) - 2, -1, -1):
        expr = f"c{i} + z * ({expr})"
    exec(f"def {name}(z):\n    return {expr}\n", namespace)
    return numba.njit(inline="always", fastmath=FASTMATH)(namespace[name])


def _inline_math(ft):
    """(exp_neg_em1, exp_neg, tan, reciprocal) for float type `ft`."""
    single = ft is np.float32
    it = np.int32 if single else np.int64
    shift = 23 if single else 52
    bits = 32 if single else 64
    # Round to nearest by adding 1.5·2^mantissa: t = magic + n holds the integer n in its low bits, and
    # 2^{−n} is the float of bits (bias − n) << mantissa = C − (bits(t) << mantissa) (mod 2^bits).
    magic = ft(1.5 * 2.0 ** shift)
    magic_bits = int(np.asarray(magic).view(it))
    c_bits = (((127 if single else 1023) + magic_bits) << shift) % 2 ** bits
    c_bits = it(c_bits - 2 ** bits if c_bits >= 2 ** (bits - 1) else c_bits)
    x_max = ft(87.0 if single else 708.0)
    log2e = ft(1.0 / math.log(2.0))
    # ln 2 in two parts (the high one with trailing zero bits, so k·hi is exact for |k| < 2^8 or 2^11).
    ln2_hi = ft(0.693145751953125 if single else 0.6931471803691238)
    ln2_lo = ft(math.log(2.0) - float(ln2_hi))
    one, zero = ft(1.0), ft(0.0)
    # e^{−r} − 1 = −r·q(r), q ≈ (1 − e^{−r})/r on |r| ≤ ln 2 / 2: in float32 a degree-5 fit of least
    # relative error (1.1e-8), in float64 the Taylor series to degree 12 (1e-18).
    q_poly = _horner("q_poly", _Q_FLOAT32 if single else
                     [(-1.0) ** n / math.factorial(n + 1) for n in range(13)], ft)
    tiny = ft(_TINY_DIRECTION)

    @numba.njit(inline="always", fastmath=FASTMATH)
    def reduce(x):
        """(r, 2^{−n}) with x = n ln 2 + r, |r| ≤ ln 2 / 2, for 0 ≤ x (clamped to x_max)."""
        x = min(x, x_max)
        t = x * log2e + magic
        kf = t - magic
        r = (x - kf * ln2_hi) - kf * ln2_lo
        scale = _bits_to_float(it(c_bits - (_float_to_bits(t) << shift)))
        return r, scale

    @numba.njit(inline="always", fastmath=FASTMATH)
    def exp_neg_em1(x):
        """(e^{−x}, e^{−x} − 1) for x ≥ 0 (flushed toward e^{−x_max} beyond x_max)."""
        r, scale = reduce(x)
        m = -r * q_poly(r)  # e^{−r} − 1
        return scale + scale * m, scale * m + (scale - one)

    @numba.njit(inline="always", fastmath=FASTMATH)
    def exp_neg(x):
        r, scale = reduce(x)
        return scale - scale * (r * q_poly(r))

    # tan on (−π/2, π/2]: r = x − kπ/2 (k ∈ {−1, 0, 1}), sin and cos of r by Taylor polynomials in r².
    n_sin = 5 if single else 9
    sin_poly = _horner("sin_poly", [(-1.0) ** n / math.factorial(2 * n + 1) for n in range(n_sin)], ft)
    cos_poly = _horner("cos_poly", [(-1.0) ** n / math.factorial(2 * n) for n in range(n_sin + 1)], ft)
    two_over_pi = ft(2.0 / math.pi)
    pio2_hi = ft(math.pi / 2)
    pio2_lo = ft(math.pi / 2 - float(pio2_hi))

    @numba.njit(inline="always", fastmath=FASTMATH)
    def tan(x):
        kf = (x * two_over_pi + magic) - magic  # the nearest integer: −1, 0 or 1
        r = (x - kf * pio2_hi) - kf * pio2_lo
        z = r * r
        s = r * sin_poly(z)
        c = cos_poly(z)
        odd = kf != zero
        return (-c if odd else s) / (s if odd else c)

    @numba.njit(inline="always", fastmath=FASTMATH)
    def reciprocal(x):
        """`geometry._intersect.safe_reciprocal`."""
        return one / (x if abs(x) >= tiny else (-tiny if x < zero else tiny))

    return exp_neg_em1, exp_neg, tan, reciprocal


# ---------------------------------------------------------------------------------------------------------
# Per-ray set-up (scalar, strict IEEE: it handles infinite intervals).

def _setup_functions(ft):
    zero, half, one, two = ft(0.0), ft(0.5), ft(1.0), ft(2.0)
    tiny = ft(_TINY_DIRECTION)
    inf = ft(np.inf)
    max_length = ft(MAX_RAY_LENGTH_M)
    e6, e9, e12, e30 = ft(1e-6), ft(1e-9), ft(1e-12), ft(1e-30)

    @numba.njit
    def safe_reciprocal(x):
        return one / (x if abs(x) >= tiny else (-tiny if x < zero else tiny))

    @numba.njit
    def dot(ax, ay, az, bx, by, bz):
        return ax * bx + ay * by + az * bz

    @numba.njit
    def view_interval(ox, oy, oz, dx, dy, dz, lo, hi, near, far):
        """The box's clipped interval (t0, t1) and the end of the march."""
        ix, iy, iz = safe_reciprocal(dx), safe_reciprocal(dy), safe_reciprocal(dz)
        ax, bx = (lo[0] - ox) * ix, (hi[0] - ox) * ix
        ay, by = (lo[1] - oy) * iy, (hi[1] - oy) * iy
        az, bz = (lo[2] - oz) * iz, (hi[2] - oz) * iz
        t_enter = max(max(min(ax, bx), min(ay, by)), min(az, bz))
        t_exit = min(min(max(ax, bx), max(ay, by)), max(az, bz))
        t_end = min(far, near + max_length)
        t0 = min(max(t_enter, near), t_end)
        t1 = min(max(t_exit, t0), t_end)
        return t0, t1, t_end

    @numba.njit
    def ray_sphere(ox, oy, oz, dx, dy, dz, c, radius):
        px, py, pz = ox - c[0], oy - c[1], oz - c[2]
        b = dot(px, py, pz, dx, dy, dz)
        qx, qy, qz = px - b * dx, py - b * dy, pz - b * dz
        disc = radius * radius - dot(qx, qy, qz, qx, qy, qz)
        if disc > zero:
            h = math.sqrt(disc)
            return -b - h, -b + h
        return inf, -inf

    @numba.njit
    def quadratic_roots(a, b, c):
        """`geometry._intersect.stable_quadratic_roots`."""
        disc = b * b - ft(4.0) * a * c
        has = disc >= zero
        root = math.sqrt(disc) if disc > zero else zero
        q = -half * (b + (-root if b < zero else root))
        linear = abs(a) < e12 * (abs(b) + abs(c) + e30)
        if linear:
            r1 = -c * safe_reciprocal(b)
            r2 = r1
        else:
            r1 = q / a
            r2 = c / q if abs(q) > zero else r1
        return min(r1, r2), max(r1, r2), has and ((not linear) or abs(b) > zero)

    @numba.njit
    def ray_cone(ox, oy, oz, dx, dy, dz, apex, axis, cos_half, height):
        """`geometry._intersect.ray_cone`."""
        ux, uy, uz = ox - apex[0], oy - apex[1], oz - apex[2]
        shift = -dot(ux, uy, uz, dx, dy, dz)
        cx, cy, cz = ux + shift * dx, uy + shift * dy, uz + shift * dz
        nx, ny, nz = axis[0], axis[1], axis[2]
        dn = dot(dx, dy, dz, nx, ny, nz)
        cn = dot(cx, cy, cz, nx, ny, nz)
        cos2 = cos_half * cos_half
        a = dn * dn - cos2
        b = two * (dn * cn - dot(dx, dy, dz, cx, cy, cz) * cos2)
        c = cn * cn - dot(cx, cy, cz, cx, cy, cz) * cos2
        r_low, r_high, has_roots = quadratic_roots(a, b, c)
        inv_dn = safe_reciprocal(dn)
        t_enter, t_exit = inf, -inf
        for k in range(4):
            if k == 0:
                cand, valid = r_low, has_roots
            elif k == 1:
                cand, valid = r_high, has_roots
            elif k == 2:
                cand, valid = (zero - cn) * inv_dn, abs(dn) > zero
            else:
                cand, valid = (height - cn) * inv_dn, abs(dn) > zero
            valid = valid and math.isfinite(cand)
            t = cand if valid else zero
            x, y, z = cx + t * dx, cy + t * dy, cz + t * dz
            along = dot(x, y, z, nx, ny, nz)
            xx = dot(x, y, z, x, y, z)
            scale = max(xx, height * height) * e6 + e12
            if (valid and along >= -e6 * height and along <= height * (one + e6)
                    and along * along - xx * cos2 >= -scale and along >= zero):
                t_enter = min(t_enter, cand)
                t_exit = max(t_exit, cand)
        return t_enter + shift, t_exit + shift

    @numba.njit
    def equiangular(ox, oy, oz, dx, dy, dz, light, t0, t1):
        """(t_closest, distance, θ0, θ1 − θ0) of `lights._lights.equiangular_fractions`."""
        lx, ly, lz = light[0] - ox, light[1] - oy, light[2] - oz
        t_closest = dot(lx, ly, lz, dx, dy, dz)
        qx = ox + t_closest * dx - light[0]
        qy = oy + t_closest * dy - light[1]
        qz = oz + t_closest * dz - light[2]
        distance = max(math.sqrt(dot(qx, qy, qz, qx, qy, qz)), e6 * (abs(t1 - t0) + e9))
        theta0 = math.atan2(t0 - t_closest, distance)
        theta1 = math.atan2(t1 - t_closest, distance)
        return t_closest, distance, theta0, theta1 - theta0

    return view_interval, ray_sphere, ray_cone, equiangular


# ---------------------------------------------------------------------------------------------------------
# The fast kernels.

def _phase_constants(ft, g):
    """HG's denominator as c0 + c_minus·(1 − cos θ) + c_plus·(1 + cos θ) (`_phase._hg_denominator`) and its
    numerator (1 − g)(1 + g)/(4π). Isotropic is g = 0."""
    g = float(g)
    if g >= 0:
        c0, cm, cp = (1.0 - g) ** 2, 2.0 * g, 0.0
    else:
        c0, cm, cp = (1.0 + g) ** 2, 0.0, -2.0 * g
    return ft(c0), ft(cm), ft(cp), ft((1.0 - g) * (1.0 + g) / (4.0 * math.pi))


def _make_directional(ft, block, chunk):
    exp_neg_em1, exp_neg, _, reciprocal = _inline_math(ft)
    view_interval = _setup_functions(ft)[0]
    zero, half, one = ft(0.0), ft(0.5), ft(1.0)

    @numba.njit(parallel=True, fastmath=FASTMATH)
    def kernel(directions, near, far, origin, box_min, box_max, beta, absorption, rho, phase_c, to_light,
               irradiance, fractions, out):
        n_rays = directions.shape[0]  # a multiple of `block` (padded by the caller)
        samples = fractions.shape[0] - 1
        ox, oy, oz = origin[0], origin[1], origin[2]
        lo_x, lo_y, lo_z = box_min[0], box_min[1], box_min[2]
        hi_x, hi_y, hi_z = box_max[0], box_max[1], box_max[2]
        s0, s1, s2 = beta[0] + absorption[0], beta[1] + absorption[1], beta[2] + absorption[2]
        # (1 − e^{−y})/y·Δρ = −expm1(−y)/σ_t; a channel with σ_t = 0 has β = 0 and scatters nothing.
        k0 = irradiance[0] * beta[0] / s0 if s0 > zero else zero
        k1 = irradiance[1] * beta[1] / s1 if s1 > zero else zero
        k2 = irradiance[2] * beta[2] / s2 if s2 > zero else zero
        lx, ly, lz = to_light[0], to_light[1], to_light[2]
        jx, jy, jz = reciprocal(lx), reciprocal(ly), reciprocal(lz)
        # The box's faces the light's direction leaves through.
        ex_ = hi_x if jx > zero else lo_x
        ey_ = hi_y if jy > zero else lo_y
        ez_ = hi_z if jz > zero else lo_z
        c0, cm, cp, numerator = phase_c[0], phase_c[1], phase_c[2], phase_c[3]
        n_chunks = (n_rays + chunk - 1) // chunk
        dtype = directions.dtype
        # Per-thread scratch indexed [thread, ray] (no views: the parallel loop's body gets noalias arrays).
        nt = numba.get_num_threads()
        dx_ = np.empty((nt, block), dtype)
        dy_ = np.empty((nt, block), dtype)
        dz_ = np.empty((nt, block), dtype)
        t0_ = np.empty((nt, block), dtype)
        span_ = np.empty((nt, block), dtype)
        w_ = np.empty((nt, block), dtype)
        T0_ = np.empty((nt, block), dtype)
        T1_ = np.empty((nt, block), dtype)
        T2_ = np.empty((nt, block), dtype)
        L0_ = np.empty((nt, block), dtype)
        L1_ = np.empty((nt, block), dtype)
        L2_ = np.empty((nt, block), dtype)
        for c in numba.prange(n_chunks):
            tid = numba.get_thread_id()
            for r0 in range(c * chunk, min(n_rays, (c + 1) * chunk), block):
                for j in range(block):
                    r = r0 + j
                    ex, ey, ez = directions[r, 0], directions[r, 1], directions[r, 2]
                    dx_[tid, j], dy_[tid, j], dz_[tid, j] = ex, ey, ez
                    a, b, _ = view_interval(ox, oy, oz, ex, ey, ez, box_min, box_max, near[r], far[r])
                    t0_[tid, j] = a
                    span_[tid, j] = b - a
                    # `phase.between`: 1 ∓ cos θ = |d ∓ l|²/2.
                    mx, my, mz = ex - lx, ey - ly, ez - lz
                    px, py, pz = ex + lx, ey + ly, ez + lz
                    denom = c0 + cm * (half * (mx * mx + my * my + mz * mz)) \
                        + cp * (half * (px * px + py * py + pz * pz))
                    w_[tid, j] = numerator / (denom * math.sqrt(denom))
                    T0_[tid, j], T1_[tid, j], T2_[tid, j] = one, one, one
                    L0_[tid, j], L1_[tid, j], L2_[tid, j] = zero, zero, zero
                for i in range(samples):
                    fa, fb = fractions[i], fractions[i + 1]
                    for j in range(block):  # the vectorised loop
                        t_a = t0_[tid, j] + span_[tid, j] * fa
                        length = (t0_[tid, j] + span_[tid, j] * fb) - t_a
                        t_mid = t_a + half * length
                        px, py, pz = ox + t_mid * dx_[tid, j], oy + t_mid * dy_[tid, j], oz + t_mid * dz_[tid, j]
                        inside = (px >= lo_x) & (px <= hi_x) & (py >= lo_y) & (py <= hi_y) \
                            & (pz >= lo_z) & (pz <= hi_z)
                        dl = rho * length if inside else zero
                        # The slab test toward the light from a point inside the box: t_enter ≤ 0, t_exit = min
                        # over axes of (far face − p)·j. Elsewhere ρ = 0 and the column does not matter: 0 there
                        # (a far point's column would make T_l denormal, which is slow).
                        l_exit = min(min((ex_ - px) * jx, (ey_ - py) * jy), (ez_ - pz) * jz)
                        column = rho * max(l_exit, zero) if inside else zero
                        e0, m0 = exp_neg_em1(s0 * dl)
                        e1, m1 = exp_neg_em1(s1 * dl)
                        e2, m2 = exp_neg_em1(s2 * dl)
                        wj = w_[tid, j]
                        L0_[tid, j] -= T0_[tid, j] * (k0 * wj) * exp_neg(s0 * column) * m0
                        L1_[tid, j] -= T1_[tid, j] * (k1 * wj) * exp_neg(s1 * column) * m1
                        L2_[tid, j] -= T2_[tid, j] * (k2 * wj) * exp_neg(s2 * column) * m2
                        T0_[tid, j] *= e0
                        T1_[tid, j] *= e1
                        T2_[tid, j] *= e2
                for j in range(block):
                    out[r0 + j, 0], out[r0 + j, 1], out[r0 + j, 2] = L0_[tid, j], L1_[tid, j], L2_[tid, j]

    return kernel


def _lane_merge(lanes):
    """An inline njit merge of `lanes` rays side by side (independent chains, in registers, branch-free): ray
    j0 + g's two sorted lists box[tid, j0 + g, :] and light[tid, j0 + g, :] (each with a sentinel last) into
    merged[tid, :, j0 + g] (generated source)."""
    lines = ["def merge(box, light, merged, tid, j0, n_bounds):"]
    for g in range(lanes):
        lines += [f"    pa{g} = 0", f"    pb{g} = 0",
                  f"    a{g} = box[tid, j0 + {g}, 0]", f"    b{g} = light[tid, j0 + {g}, 0]"]
    lines.append("    for k in range(n_bounds):")
    for g in range(lanes):
        lines += [f"        take{g} = a{g} <= b{g}", f"        merged[tid, k, j0 + {g}] = min(a{g}, b{g})",
                  f"        pa{g} += 1 if take{g} else 0", f"        pb{g} += 0 if take{g} else 1",
                  f"        a{g} = box[tid, j0 + {g}, pa{g}]", f"        b{g} = light[tid, j0 + {g}, pb{g}]"]
    namespace = {}
    exec("\n".join(lines) + "\n", namespace)
    return numba.njit(inline="always", fastmath=FASTMATH)(namespace["merge"])


def _make_positional(ft, block, chunk, spot, forward):
    exp_neg_em1, exp_neg, tan, reciprocal = _inline_math(ft)
    view_interval, ray_sphere, ray_cone, equiangular = _setup_functions(ft)
    zero, half, one = ft(0.0), ft(0.5), ft(1.0)
    big = ft(np.finfo(ft).max)
    lanes = 4
    lane_merge = _lane_merge(lanes)

    @numba.njit(parallel=True, fastmath=FASTMATH)
    def kernel(directions, near, far, origin, box_min, box_max, beta, absorption, rho, phase_c, light_position,
               axis, cos_half, range_m, intensity, fractions, out):
        n_rays = directions.shape[0]  # a multiple of `block`
        samples = fractions.shape[0] - 1
        n_bounds = 2 * (samples + 1)
        ox, oy, oz = origin[0], origin[1], origin[2]
        lo_x, lo_y, lo_z = box_min[0], box_min[1], box_min[2]
        hi_x, hi_y, hi_z = box_max[0], box_max[1], box_max[2]
        cx, cy, cz = light_position[0], light_position[1], light_position[2]
        nx, ny, nz = axis[0], axis[1], axis[2]
        s0, s1, s2 = beta[0] + absorption[0], beta[1] + absorption[1], beta[2] + absorption[2]
        k0 = intensity[0] * beta[0] / s0 if s0 > zero else zero
        k1 = intensity[1] * beta[1] / s1 if s1 > zero else zero
        k2 = intensity[2] * beta[2] / s2 if s2 > zero else zero
        # HG's denominator: c0 + 2g·|d − l|²/2 (g ≥ 0, `forward`) or c0 − 2g·|d + l|²/2 (g < 0).
        c0, numerator = phase_c[0], phase_c[3]
        c_half = half * (phase_c[1] if forward else phase_c[2])
        min_distance = ft(1e-6) * range_m
        n_chunks = (n_rays + chunk - 1) // chunk
        dtype = directions.dtype
        # Per-thread scratch, allocated outside the parallel loop and indexed [thread, ...] (no views): numba
        # then passes the arrays to the loop's body as noalias arguments, so that LLVM may vectorise it.
        nt = numba.get_num_threads()
        dx_ = np.empty((nt, block), dtype)
        dy_ = np.empty((nt, block), dtype)
        dz_ = np.empty((nt, block), dtype)
        T0_ = np.empty((nt, block), dtype)
        T1_ = np.empty((nt, block), dtype)
        T2_ = np.empty((nt, block), dtype)
        L0_ = np.empty((nt, block), dtype)
        L1_ = np.empty((nt, block), dtype)
        L2_ = np.empty((nt, block), dtype)
        box_t_ = np.empty((nt, block, samples + 2), dtype)  # per ray, each list with a sentinel last
        light_t_ = np.empty((nt, block, samples + 2), dtype)
        merged_ = np.empty((nt, n_bounds, block), dtype)
        for c in numba.prange(n_chunks):
            tid = numba.get_thread_id()
            for r0 in range(c * chunk, min(n_rays, (c + 1) * chunk), block):
                for j in range(block):  # per ray: set-up (scalar), then its two lists (vectorised over i)
                    r = r0 + j
                    ex, ey, ez = directions[r, 0], directions[r, 1], directions[r, 2]
                    dx_[tid, j], dy_[tid, j], dz_[tid, j] = ex, ey, ez
                    t0, t1, t_end = view_interval(ox, oy, oz, ex, ey, ez, box_min, box_max, near[r], far[r])
                    span = t1 - t0
                    if spot:
                        u0, u1 = ray_cone(ox, oy, oz, ex, ey, ez, light_position, axis, cos_half, range_m)
                    else:
                        u0, u1 = ray_sphere(ox, oy, oz, ex, ey, ez, light_position, range_m)
                    u0 = min(max(u0, near[r]), t_end)
                    u1 = min(max(u1, u0), t_end)
                    tc, dc, th0, dth = equiangular(ox, oy, oz, ex, ey, ez, light_position, u0, u1)
                    T0_[tid, j], T1_[tid, j], T2_[tid, j] = one, one, one
                    L0_[tid, j], L1_[tid, j], L2_[tid, j] = zero, zero, zero
                    for i in range(samples + 1):
                        f = fractions[i]
                        box_t_[tid, j, i] = t0 + span * f
                        light_t_[tid, j, i] = min(max(tc + dc * tan(th0 + f * dth), u0), u1)
                    box_t_[tid, j, samples + 1] = big
                    light_t_[tid, j, samples + 1] = big
                for j0 in range(0, block, lanes):
                    lane_merge(box_t_, light_t_, merged_, tid, j0, n_bounds)
                for k in range(1, n_bounds):
                    for j in range(block):  # the vectorised loop
                        t_a = merged_[tid, k - 1, j]
                        length = merged_[tid, k, j] - t_a
                        t_mid = t_a + half * length
                        ex, ey, ez = dx_[tid, j], dy_[tid, j], dz_[tid, j]
                        px, py, pz = ox + t_mid * ex, oy + t_mid * ey, oz + t_mid * ez
                        inside = (px >= lo_x) & (px <= hi_x) & (py >= lo_y) & (py <= hi_y) \
                            & (pz >= lo_z) & (pz <= hi_z)
                        dl = rho * length if inside else zero
                        # `arriving`: direction, inverse-square irradiance (and the cone), the clamped distance.
                        fx, fy, fz = cx - px, cy - py, cz - pz
                        distance = math.sqrt(fx * fx + fy * fy + fz * fz)
                        d_safe = max(distance, min_distance)
                        inv = one / d_safe
                        lx, ly, lz = fx * inv, fy * inv, fz * inv
                        if spot:
                            along = -(lx * nx + ly * ny + lz * nz) * distance
                            lit = (along >= distance * cos_half) & (along <= range_m)
                        else:
                            lit = distance <= range_m
                        if forward:
                            mx, my, mz = ex - lx, ey - ly, ez - lz
                        else:
                            mx, my, mz = ex + lx, ey + ly, ez + lz
                        denom = c0 + c_half * (mx * mx + my * my + mz * mz)
                        rs = one / math.sqrt(denom)
                        weight = numerator * (inv * inv) * (rs * rs * rs) if lit else zero
                        # `columns_between`: the slab test toward the light up to the (clamped) distance, from a
                        # point inside the box: t_enter ≤ 0, t_exit = min over axes of (far face − p)·j. Elsewhere
                        # ρ = 0 and the column does not matter: 0 there (else T_l may be denormal: slow).
                        jx, jy, jz = reciprocal(lx), reciprocal(ly), reciprocal(lz)
                        l_exit = min(min(((hi_x if jx > zero else lo_x) - px) * jx,
                                         ((hi_y if jy > zero else lo_y) - py) * jy),
                                     ((hi_z if jz > zero else lo_z) - pz) * jz)
                        column = rho * max(min(l_exit, d_safe), zero) if inside else zero
                        e0, m0 = exp_neg_em1(s0 * dl)
                        e1, m1 = exp_neg_em1(s1 * dl)
                        e2, m2 = exp_neg_em1(s2 * dl)
                        L0_[tid, j] -= T0_[tid, j] * (k0 * weight) * exp_neg(s0 * column) * m0
                        L1_[tid, j] -= T1_[tid, j] * (k1 * weight) * exp_neg(s1 * column) * m1
                        L2_[tid, j] -= T2_[tid, j] * (k2 * weight) * exp_neg(s2 * column) * m2
                        T0_[tid, j] *= e0
                        T1_[tid, j] *= e1
                        T2_[tid, j] *= e2
                for j in range(block):
                    out[r0 + j, 0], out[r0 + j, 1], out[r0 + j, 2] = L0_[tid, j], L1_[tid, j], L2_[tid, j]

    return kernel


_FAST_KERNELS = {}


def _fast_kernel(kind, dtype, forward=True):
    """The fast kernel for a light kind and dtype (`forward`: HG g ≥ 0, chosen when compiled)."""
    key = (kind, np.dtype(dtype), kind == "directional" or bool(forward))
    if key not in _FAST_KERNELS:
        ft = np.dtype(dtype).type
        if kind == "directional":
            _FAST_KERNELS[key] = _make_directional(ft, SIMD_BLOCK, CHUNK_RAYS)
        else:
            _FAST_KERNELS[key] = _make_positional(ft, SIMD_BLOCK, CHUNK_RAYS, kind == "spot", forward)
    return _FAST_KERNELS[key]


# ---------------------------------------------------------------------------------------------------------
# The plain scalar loop (directional lights; libm exp and expm1: not vectorised).

def _make_kernel(ft):
    """A kernel whose constants are of float type `ft` (so float32 stays float32)."""
    zero, half, one, two = ft(0.0), ft(0.5), ft(1.0), ft(2.0)
    sixth = ft(1.0 / 6.0)
    inv_4pi = ft(1.0 / (4.0 * math.pi))
    tiny = ft(_TINY_DIRECTION)
    small = ft(1e-4)
    max_length = ft(MAX_RAY_LENGTH_M)

    @numba.njit(inline="always", fastmath=True)
    def reciprocal(x):
        if abs(x) < tiny:
            return one / (-tiny if x < zero else tiny)
        return one / x

    @numba.njit(inline="always", fastmath=True)
    def phi(y):
        if y < small:
            return one - half * y + y * y * sixth
        return -math.expm1(-y) / y

    @numba.njit(parallel=True, fastmath=True)
    def kernel(directions, near, far, origin, box_min, box_max, beta, absorption, rho, g, to_light,
               irradiance, fractions, out):
        # RGB (3 channels), held in scalars so the whole march stays in registers.
        n_rays = directions.shape[0]
        n_lights = to_light.shape[0]
        samples = fractions.shape[0] - 1
        ox, oy, oz = origin[0], origin[1], origin[2]
        lo_x, lo_y, lo_z = box_min[0], box_min[1], box_min[2]
        hi_x, hi_y, hi_z = box_max[0], box_max[1], box_max[2]
        s0, s1, s2 = beta[0] + absorption[0], beta[1] + absorption[1], beta[2] + absorption[2]
        for r in numba.prange(n_rays):
            dx, dy, dz = directions[r, 0], directions[r, 1], directions[r, 2]
            ix, iy, iz = reciprocal(dx), reciprocal(dy), reciprocal(dz)
            ax, bx = (lo_x - ox) * ix, (hi_x - ox) * ix
            ay, by = (lo_y - oy) * iy, (hi_y - oy) * iy
            az, bz = (lo_z - oz) * iz, (hi_z - oz) * iz
            t_enter = max(min(ax, bx), min(ay, by), min(az, bz))
            t_exit = min(max(ax, bx), max(ay, by), max(az, bz))
            t_end = min(far[r], near[r] + max_length)
            # Both ends clipped into [near, end]; a missed box collapses to zero-length segments.
            t0 = min(max(t_enter, near[r]), t_end)
            t1 = min(max(t_exit, t0), t_end)
            span = t1 - t0
            T0, T1, T2 = one, one, one
            L0, L1, L2 = zero, zero, zero
            for k in range(n_lights):
                # β·p(cos θ) is constant along the ray; the light's slab test uses its reciprocal direction.
                lx, ly, lz = to_light[k, 0], to_light[k, 1], to_light[k, 2]
                jx, jy, jz = reciprocal(lx), reciprocal(ly), reciprocal(lz)
                cos_theta = dx * lx + dy * ly + dz * lz
                if g >= zero:
                    denom = (one - g) * (one - g) + two * g * (one - cos_theta)
                else:
                    denom = (one + g) * (one + g) - two * g * (one + cos_theta)
                phase = inv_4pi * (one - g * g) / (denom * math.sqrt(denom))
                w0 = irradiance[k, 0] * beta[0] * phase
                w1 = irradiance[k, 1] * beta[1] * phase
                w2 = irradiance[k, 2] * beta[2] * phase
                if k > 0:  # more lights: only the source adds (the marched transmittance is per ray)
                    T0, T1, T2 = one, one, one
                for i in range(samples):
                    t_a = t0 + span * fractions[i]
                    t_b = t0 + span * fractions[i + 1]
                    length = t_b - t_a
                    t_mid = t_a + half * length
                    px, py, pz = ox + t_mid * dx, oy + t_mid * dy, oz + t_mid * dz
                    inside = (px >= lo_x) and (px <= hi_x) and (py >= lo_y) and (py <= hi_y) \
                        and (pz >= lo_z) and (pz <= hi_z)
                    density = rho if inside else zero
                    qax, qbx = (lo_x - px) * jx, (hi_x - px) * jx
                    qay, qby = (lo_y - py) * jy, (hi_y - py) * jy
                    qaz, qbz = (lo_z - pz) * jz, (hi_z - pz) * jz
                    l_enter = max(min(qax, qbx), min(qay, qby), min(qaz, qbz))
                    l_exit = min(max(qax, qbx), max(qay, qby), max(qaz, qbz))
                    column = rho * max(l_exit - max(l_enter, zero), zero)
                    y0, y1, y2 = s0 * density * length, s1 * density * length, s2 * density * length
                    dl = density * length
                    L0 += T0 * w0 * math.exp(-s0 * column) * dl * phi(y0)
                    L1 += T1 * w1 * math.exp(-s1 * column) * dl * phi(y1)
                    L2 += T2 * w2 * math.exp(-s2 * column) * dl * phi(y2)
                    T0 *= math.exp(-y0)
                    T1 *= math.exp(-y1)
                    T2 *= math.exp(-y2)
            out[r, 0], out[r, 1], out[r, 2] = L0, L1, L2

    return kernel


_KERNELS = {}


def _kernel(dtype):
    dtype = np.dtype(dtype)
    if dtype not in _KERNELS:
        _KERNELS[dtype] = _make_kernel(dtype.type)
    return _KERNELS[dtype]


# ---------------------------------------------------------------------------------------------------------
# Inputs from a parsed scene.

def light_kind(scene):
    """"directional", "point" or "spot": the kind of the scene's one light."""
    if len(scene.lights) != 1:
        raise ValueError("native_limit: the fast kernels take one light")
    kind = type(scene.lights[0]).kind
    if kind not in LIGHT_KINDS:
        raise ValueError(f"native_limit: a directional, point or spot light, not {kind!r}")
    return kind


def _fog_and_rays(scene):
    from scatter_jax.media._media import BoxFog
    if len(scene.media) != 1 or not isinstance(scene.media[0], BoxFog):
        raise ValueError("native_limit: a scene with exactly one box_fog medium")
    fog = scene.media[0]
    if isinstance(fog.phase, HenyeyGreensteinPhase):
        g = float(fog.phase.g)
    elif isinstance(fog.phase, IsotropicPhase):
        g = 0.0  # HG at g = 0 is 1/(4π) exactly
    else:
        raise ValueError("native_limit: HG or isotropic phase")
    if fog.beta.shape != (3,) or scene.channels_to_rgb is not None:
        raise ValueError("native_limit: RGB mode (3 channels)")
    options = scene.options
    if (options.supersample != 1 or options.jitter != "none" or options.blur_sigma_px > 0
            or options.scattering != "single" or not options.interval_clipping or scene.geometry):
        raise ValueError("native_limit: single scattering, supersample 1, jitter none, no blur, no geometry")
    directions, near, far, _ = scene.camera.rays(1)
    dtype = np.dtype(scene.camera.position.dtype)
    height, width = near.shape[:2]

    def a(x):
        return np.ascontiguousarray(np.asarray(x, dtype))

    rays = (a(directions).reshape(-1, 3), a(near).reshape(-1), a(far).reshape(-1))
    return fog, g, rays, dtype, (height, width)


def box_fog_inputs(scene, samples=None):
    """(the fast kernel's arguments but `out` (NumPy, in the scene's dtype; rays not padded), (height, width))
    from a parsed scene of one box fog and one light; `samples` overrides render.samples."""
    import jax.numpy as jnp
    kind = light_kind(scene)
    fog, g, rays, dtype, shape = _fog_and_rays(scene)
    ft = dtype.type
    samples = int(samples or scene.options.samples)
    fractions = np.asarray(jnp.linspace(0.0, 1.0, samples + 1, dtype=dtype))  # as `segment_boundaries`

    def a(x):
        return np.ascontiguousarray(np.asarray(x, dtype))

    medium = (a(scene.camera.position), a(fog.box_min), a(fog.box_max), a(fog.beta), a(fog.absorption),
              ft(fog.rho), np.asarray(_phase_constants(ft, g), dtype))
    light = scene.lights[0]
    if kind == "directional":
        lighting = (a(light.to_light), a(light.irradiance))
    elif kind == "point":
        lighting = (a(light.position), np.zeros(3, dtype), ft(0.0), ft(light.range_m), a(light.intensity))
    else:
        lighting = (a(light.position), a(light.axis), ft(light.cos_half_angle), ft(light.range_m),
                    a(light.intensity))
    return rays + medium + lighting + (fractions,), shape


def _scalar_inputs(scene, samples=None):
    """The plain scalar kernel's arguments (directional lights only)."""
    fog, g, rays, dtype, shape = _fog_and_rays(scene)
    if any(l.positional for l in scene.lights):
        raise ValueError("native_limit: the scalar kernel takes directional lights")
    samples = int(samples or scene.options.samples)

    def a(x):
        return np.ascontiguousarray(np.asarray(x, dtype))

    args = rays + (a(scene.camera.position), a(fog.box_min), a(fog.box_max), a(fog.beta), a(fog.absorption),
                   dtype.type(fog.rho), dtype.type(g), a(np.stack([l.to_light for l in scene.lights])),
                   a(np.stack([l.irradiance for l in scene.lights])), a(np.linspace(0.0, 1.0, samples + 1)))
    return args, shape


def _padded(args):
    """Pad the rays to a multiple of SIMD_BLOCK (copies of the last ray)."""
    directions, near, far = args[:3]
    extra = (-directions.shape[0]) % SIMD_BLOCK
    if extra:
        directions = np.concatenate([directions, np.repeat(directions[-1:], extra, 0)])
        near = np.concatenate([near, np.repeat(near[-1:], extra)])
        far = np.concatenate([far, np.repeat(far[-1:], extra)])
    return (directions, near, far) + tuple(args[3:])


def native_function(scene, samples=None, simd=True):
    """A no-argument function that runs the native loop for `scene` into a preallocated buffer and returns it
    ((rays, 3); padded rays at the end): the inputs are prepared once, outside the timing."""
    if simd:
        args, _ = box_fog_inputs(scene, samples)
        args = _padded(args)
        kernel = _fast_kernel(light_kind(scene), args[0].dtype, forward=args[9][2] == 0)  # phase_c: c_plus = 0
    else:
        args, _ = _scalar_inputs(scene, samples)
        kernel = _kernel(args[0].dtype)
    out = np.empty((args[0].shape[0], 3), args[0].dtype)

    def run():
        kernel(*args, out)
        return out

    return run


def march_box_fog(scene, samples=None, simd=True):
    """Radiance (H, W, 3) of a scene of one box fog and one light by the native loop (the fast kernel; `simd`
    False: the plain scalar one, directional lights only); `samples` overrides render.samples."""
    height, width = scene.camera.height, scene.camera.width
    out = native_function(scene, samples, simd)()
    return out[:height * width].reshape(height, width, 3).copy()


# ---------------------------------------------------------------------------------------------------------
# Scenes, agreement and timing.

def scene_documents(box_fog_path=None):
    """{light kind: scene document}: data/scenes/box_fog.json (directional) and the same box lit by a point
    light inside it (its sphere reaching out of the box) and by a spot light outside it pointing in."""
    import copy
    import json
    from pathlib import Path
    path = box_fog_path or Path(__file__).resolve().parents[2] / "data/scenes/box_fog.json"
    box = json.loads(Path(path).read_text())
    point = copy.deepcopy(box)
    point["lights"] = [{"kind": "point", "position": [10, -5, 8], "intensity": [400, 330, 250], "range": 70}]
    spot = copy.deepcopy(box)
    spot["lights"] = [{"kind": "spot", "position": [-20, -10, 80], "direction": [0.2, 0.1, -1],
                       "half_angle_deg": 25, "range": 150, "intensity": [1500, 1400, 1200]}]
    return {"directional": box, "point": point, "spot": spot}


def _document(document, width, height, samples, chunk_rays=None):
    """`document` at width × height with every render option the native loop needs in its render section
    (samples, closed_form false, jitter none, supersample 1, single scattering, no blur)."""
    import copy
    document = copy.deepcopy(document)
    document["camera"].update(width=int(width), height=int(height))
    render = dict(document.get("render", {}))
    render.pop("blur", None)
    render.update(samples=int(samples), closed_form=False, jitter="none", supersample=1, scattering="single")
    if chunk_rays is not None:
        render["chunk_rays"] = int(chunk_rays)
    document["render"] = render
    return document


def check_agreement(document, samples=64, width=64, height=48):
    """Relative RMSE of the native loops against `scatter_jax.render` (closed_form false) in float32, and in
    float64 with x64 enabled; targets: 1e-5 (float32), 1e-9 (float64). The scalar loop only for directional
    lights."""
    import jax
    import jax.numpy as jnp

    import scatter_jax as sj

    from .tutorial_marcher import relative_rmse
    document = _document(document, width, height, samples)
    result = {"samples": samples, "width": width, "height": height}
    dtypes = [("float32", jnp.float32)] + ([("float64", jnp.float64)] if jax.config.jax_enable_x64 else [])
    for name, dtype in dtypes:
        scene = sj.load_scene(document, dtype=dtype)
        result["light"] = light_kind(scene)
        project = np.asarray(sj.render(scene))  # all options are in the document's render section
        fast = march_box_fog(scene)
        result[f"simd_relative_rmse_{name}"] = relative_rmse(fast, project)
        result[f"simd_max_relative_error_{name}"] = float(np.max(np.abs(fast - project))
                                                          / np.max(np.abs(project)))
        if result["light"] == "directional":
            result[f"scalar_relative_rmse_{name}"] = relative_rmse(march_box_fog(scene, simd=False), project)
    return result


def interleaved_times(functions, repeats):
    """{name: [seconds, ...]}: one warm-up call each (compilation), then `repeats` rounds calling each
    function once per round, so that a shared machine's changing load falls on all of them alike."""
    for fn in functions.values():
        fn()
    times = {name: [] for name in functions}
    for _ in range(repeats):
        for name, fn in functions.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return times


def _threading_layer():
    try:
        return numba.threading_layer()  # the one in use, once a parallel kernel has run
    except ValueError:
        return numba.config.THREADING_LAYER


def machine():
    """What the timings ran on: CPU model, cores, numba and its threads, load average."""
    import os
    import platform

    import jax
    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    except OSError:
        pass
    return {"cpu_model": model, "cpu_count": os.cpu_count(), "numba": numba.__version__,
            "llvmlite": __import__("llvmlite").__version__, "numba_threads": numba.get_num_threads(),
            "numba_threading_layer": _threading_layer(), "jax": jax.__version__,
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "load_average": os.getloadavg()}


def compare_speed(document, samples=256, width=320, height=180, repeats=7, chunk_rays=(None,), native=True,
                  project=True, scalar=None):
    """Median time (of `repeats`, interleaved, after a warm-up) of `scatter_jax.render` (float32, closed_form
    false; one entry per `chunk_rays`, None: the default) and of the native loops (`native_simd`, the fast
    kernel; `native_scalar`, the plain one: by default for a directional light at up to 320×180), with
    evaluations per second: rays × samples / time (samples per medium segment; for point and spot lights also
    `merged_segment_evaluations_per_s`, rays × (2·samples + 1) / time) and each one's time over the native
    loops' (`time_over_native_*`)."""
    import os

    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    scene = sj.load_scene(_document(document, width, height, samples), dtype=jnp.float32)
    try:
        kind = light_kind(scene)
    except ValueError:
        if native:
            raise
        kind = None  # the project alone on another scene (run_baselines.py's default scene)
    if scalar is None:
        scalar = kind == "directional" and width * height <= 320 * 180
    functions = {}
    if project:
        from scatter_jax.pipeline._render import default_chunk_rays
        for chunk in dict.fromkeys(default_chunk_rays() if c is None else int(c) for c in chunk_rays):
            chunked = sj.load_scene(_document(document, width, height, samples, chunk), dtype=jnp.float32)
            functions[f"project_chunk_rays_{chunk}"] = (lambda s: (lambda: sj.render(s).block_until_ready()))(chunked)
    if native:
        functions["native_simd"] = native_function(scene)
        if scalar:
            functions["native_scalar"] = native_function(scene, simd=False)
    load_before = os.getloadavg()
    times = interleaved_times(functions, repeats)
    rays = width * height
    evaluations = rays * samples
    merged = rays * (2 * samples + 1 if kind in ("point", "spot") else samples)
    result = {"light": kind, "width": width, "height": height, "samples": samples, "repeats": repeats,
              "dtype": "float32", "segment_evaluations": evaluations, "merged_segment_evaluations": merged,
              "xla_flags": os.environ.get("XLA_FLAGS", ""), "jax": jax.__version__, "numba": numba.__version__,
              "numba_threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
              "load_average_before": load_before, "load_average": os.getloadavg(), "methods": {}}
    for name, values in times.items():
        median = statistics.median(values)
        result["methods"][name] = {"median_s": median, "min_s": min(values), "times_s": values,
                                   "evaluations_per_s": evaluations / median,
                                   "merged_segment_evaluations_per_s": merged / median}
    for name, entry in result["methods"].items():
        for ref in ("native_scalar", "native_simd"):
            if ref in result["methods"]:
                entry[f"time_over_{ref}"] = entry["median_s"] / result["methods"][ref]["median_s"]
    return result


def _summary(cases):
    rows = []
    for case in cases:
        methods = case["methods"]
        row = {k: case[k] for k in ("light", "width", "height", "samples")}
        if "native_simd" in methods:
            row["native_M_per_s"] = round(methods["native_simd"]["evaluations_per_s"] / 1e6, 1)
            row["native_merged_M_per_s"] = round(methods["native_simd"]["merged_segment_evaluations_per_s"] / 1e6, 1)
        project = next((m for k, m in methods.items() if k.startswith("project_")), None)
        if project is not None:
            row["project_M_per_s"] = round(project["evaluations_per_s"] / 1e6, 2)
            if "native_simd" in methods:
                row["project_time_over_native"] = round(project["time_over_native_simd"], 1)
        row["load_average"] = [round(x, 2) for x in case["load_average"]]
        rows.append(row)
    return rows


def main(argv=None):
    import argparse
    import json
    import sys
    from pathlib import Path
    parser = argparse.ArgumentParser(description="The project against the native loop on box fog (JSON).")
    parser.add_argument("--lights", default=",".join(LIGHT_KINDS), help="comma-separated light kinds")
    parser.add_argument("--sizes", default="320x180,1280x720", help="comma-separated WxH")
    parser.add_argument("--samples", default="64,256", help="comma-separated sample counts")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--chunk-rays", default="default", help="comma-separated; 'default': the project's")
    parser.add_argument("--no-native", action="store_true", help="time the project only")
    parser.add_argument("--no-project", action="store_true", help="time the native loops only")
    parser.add_argument("--check", action="store_true", help="agreement only (float32, float64), 64×48, 64 samples")
    parser.add_argument("--out", help="also write the JSON here")
    # One case in the older form (run_baselines.py): {"speed": compare_speed(...)}.
    parser.add_argument("--scene", help="a scene file (one case, its light; the older output)")
    parser.add_argument("--width", type=int)
    parser.add_argument("--height", type=int)
    args = parser.parse_args(argv)
    documents = scene_documents()
    chunks = tuple(None if c == "default" else int(c) for c in args.chunk_rays.split(","))
    if args.check:
        import jax
        jax.config.update("jax_enable_x64", True)
        result = {"agreement": {kind: check_agreement(documents[kind]) for kind in args.lights.split(",")},
                  "machine": machine()}
    elif args.scene or args.width or args.height:
        document = json.loads(Path(args.scene).read_text()) if args.scene else documents["directional"]
        native = not args.no_native
        if native:
            import scatter_jax as sj
            try:
                light_kind(sj.load_scene(_document(document, 8, 8, 1)))
                _fog_and_rays(sj.load_scene(_document(document, 8, 8, 1)))
            except ValueError:
                native = False  # no native loop for this scene (run_baselines asks for the project alone)
        result = {"speed": compare_speed(document, int(args.samples.split(",")[-1]), args.width or 320,
                                         args.height or 180, args.repeats, chunks, native=native,
                                         project=not args.no_project)}
    else:
        sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
        cases = []
        for kind in args.lights.split(","):
            for width, height in sizes:
                for samples in (int(s) for s in args.samples.split(",")):
                    case = compare_speed(documents[kind], samples, width, height, args.repeats, chunks,
                                         native=not args.no_native, project=not args.no_project, scalar=False)
                    cases.append(case)
                    print(json.dumps(_summary([case])[0]), flush=True, file=sys.stderr)
        result = {"machine": machine(), "summary": _summary(cases), "cases": cases,
                  "note": "evaluations_per_s: rays × samples / median time (samples per medium segment, also for "
                          "point and spot lights, whose rays march 2·samples + 1 merged segments: "
                          "merged_segment_evaluations_per_s)"}
    print(json.dumps(result))  # one line (run_baselines.py reads the last line)
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
