r"""The native limit: the project's box-fog arithmetic as one fused loop (numba, parallel, fastmath).

The benchmark asks for the project's achieved segment evaluations per second (rays × segments / time) against
a native loop of the same arithmetic on the same machine. `march_box_fog` does, per ray and per segment, what
`scatter_jax.integrate._march.march_ray` does for a scene of one box fog lit by directional lights:

- the view interval: a slab test against the box, both ends clipped into [near, min(far, near +
  `MAX_RAY_LENGTH_M`)], cut into `samples` segments at the same fractions (`linspace(0, 1, samples + 1)`);
- at each segment's centre: the density (inside test), the column toward each light (slab test from the
  point toward the light, ρ·max(t_exit − max(t_enter, 0), 0)) and T_l = exp(−(β + a)·column), the source
  Σ_l E_l T_l β ρ p_HG(d·l);
- the exact per-segment integral T·S·Δ·(1 − e^{−σΔ})/(σΔ) and T ← T·e^{−σΔ}.

Every ray marches all its segments (zero-length ones where it misses the box), as the project does; RGB
mode (3 channels, kept in registers); with several lights it marches the ray once per light.

Two kernels: `_make_kernel`, the plain fused loop (one ray per iteration; `math.exp`/`math.expm1` are libm
calls, which the pip build of llvmlite cannot vectorise: it has no SVML), and `_make_simd_kernel`, the same
march over blocks of `SIMD_BLOCK` rays with the block innermost and exp inline, which LLVM vectorises (one
light only). Both agree with the project to ~1e-6 (float32) and 1e-15 / 1e-9 (float64).

    .venv/bin/python -m benchmarks.baselines.native_limit --chunk-rays default,1024 [--check] Rays come
from `scene.camera.rays(1)`. Works in the dtype of the arrays passed (float32 or float64).
"""

from __future__ import annotations

import math
import statistics
import time

import numba
import numpy as np

from scatter_jax.integrate._march import MAX_RAY_LENGTH_M
from scatter_jax.media._phase import HenyeyGreensteinPhase, IsotropicPhase

_TINY_DIRECTION = 1e-20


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



def _make_simd_kernel(ft, block):
    """The same march, vectorised across a block of rays (the loop LLVM can vectorise is the innermost one,
    over the block's rays). numba's libm `exp`/`expm1` calls do not vectorise (the pip llvmlite has no SVML),
    so exp(−x) here is inline: Cody–Waite reduction, a degree-7 Taylor polynomial and 2^−k built from k's
    bits by selects; (1 − e^{−y})/y is its 8-term series below y = 0.5. Float32-accurate (about 1e-7
    relative), which is the whole difference from the project's arithmetic."""
    zero, half, one = ft(0.0), ft(0.5), ft(1.0)
    two = ft(2.0)
    inv_4pi = ft(1.0 / (4.0 * math.pi))
    tiny = ft(_TINY_DIRECTION)
    max_length = ft(MAX_RAY_LENGTH_M)
    log2e = ft(1.0 / math.log(2.0))
    ln2_hi = ft(0.693145751953125)
    ln2_lo = ft(1.428606765330187e-06)
    x_max = ft(87.0)
    c2, c3, c4, c5, c6, c7 = (ft(1.0 / math.factorial(n)) for n in range(2, 8))
    p1, p2, p3, p4, p5, p6, p7 = (ft((-1.0) ** n / math.factorial(n + 1)) for n in range(1, 8))
    powers = tuple(ft(2.0 ** -(1 << b)) for b in range(7))
    q0, q1, q2, q3, q4, q5, q6 = powers

    @numba.njit(inline="always", fastmath=True)
    def reciprocal(x):
        if abs(x) < tiny:
            return one / (-tiny if x < zero else tiny)
        return one / x

    @numba.njit(inline="always", fastmath=True)
    def exp_neg(x):
        """exp(−x) for x ≥ 0 (0 beyond 87)."""
        big = x > x_max
        x = min(x, x_max)
        k = math.floor(x * log2e + half)
        r = (x - k * ln2_hi) - k * ln2_lo
        p = one - r * (one - r * (c2 - r * (c3 - r * (c4 - r * (c5 - r * (c6 - r * c7))))))
        n = np.int32(k)
        scale = one
        scale *= q0 if (n & 1) else one
        scale *= q1 if (n & 2) else one
        scale *= q2 if (n & 4) else one
        scale *= q3 if (n & 8) else one
        scale *= q4 if (n & 16) else one
        scale *= q5 if (n & 32) else one
        scale *= q6 if (n & 64) else one
        return zero if big else p * scale

    @numba.njit(inline="always", fastmath=True)
    def phi(y, e):
        """(1 − e^{−y})/y given e = e^{−y}."""
        series = one + y * (p1 + y * (p2 + y * (p3 + y * (p4 + y * (p5 + y * (p6 + y * p7))))))
        return series if y < half else (one - e) / max(y, half)

    @numba.njit(parallel=True, fastmath=True)
    def kernel(directions, near, far, origin, box_min, box_max, beta, absorption, rho, g, to_light,
               irradiance, fractions, out):
        n_rays = directions.shape[0]  # a multiple of `block` (padded by the caller)
        samples = fractions.shape[0] - 1
        ox, oy, oz = origin[0], origin[1], origin[2]
        lo_x, lo_y, lo_z = box_min[0], box_min[1], box_min[2]
        hi_x, hi_y, hi_z = box_max[0], box_max[1], box_max[2]
        s0, s1, s2 = beta[0] + absorption[0], beta[1] + absorption[1], beta[2] + absorption[2]
        lx, ly, lz = to_light[0, 0], to_light[0, 1], to_light[0, 2]
        jx, jy, jz = reciprocal(lx), reciprocal(ly), reciprocal(lz)
        dtype = directions.dtype
        for blk in numba.prange(n_rays // block):
            r0 = blk * block
            dx = np.empty(block, dtype)
            dy = np.empty(block, dtype)
            dz = np.empty(block, dtype)
            t0 = np.empty(block, dtype)
            span = np.empty(block, dtype)
            w0 = np.empty(block, dtype)
            w1 = np.empty(block, dtype)
            w2 = np.empty(block, dtype)
            T0 = np.ones(block, dtype)
            T1 = np.ones(block, dtype)
            T2 = np.ones(block, dtype)
            L0 = np.zeros(block, dtype)
            L1 = np.zeros(block, dtype)
            L2 = np.zeros(block, dtype)
            for j in range(block):
                r = r0 + j
                ex, ey, ez = directions[r, 0], directions[r, 1], directions[r, 2]
                dx[j], dy[j], dz[j] = ex, ey, ez
                ix, iy, iz = reciprocal(ex), reciprocal(ey), reciprocal(ez)
                ax, bx = (lo_x - ox) * ix, (hi_x - ox) * ix
                ay, by = (lo_y - oy) * iy, (hi_y - oy) * iy
                az, bz = (lo_z - oz) * iz, (hi_z - oz) * iz
                t_enter = max(min(ax, bx), min(ay, by), min(az, bz))
                t_exit = min(max(ax, bx), max(ay, by), max(az, bz))
                t_end = min(far[r], near[r] + max_length)
                a = min(max(t_enter, near[r]), t_end)
                b = min(max(t_exit, a), t_end)
                t0[j] = a
                span[j] = b - a
                cos_theta = ex * lx + ey * ly + ez * lz
                if g >= zero:
                    denom = (one - g) * (one - g) + two * g * (one - cos_theta)
                else:
                    denom = (one + g) * (one + g) - two * g * (one + cos_theta)
                phase = inv_4pi * (one - g * g) / (denom * math.sqrt(denom))
                w0[j] = irradiance[0, 0] * beta[0] * phase
                w1[j] = irradiance[0, 1] * beta[1] * phase
                w2[j] = irradiance[0, 2] * beta[2] * phase
            for i in range(samples):
                fa, fb = fractions[i], fractions[i + 1]
                for j in range(block):  # the vectorised loop
                    t_a = t0[j] + span[j] * fa
                    length = (t0[j] + span[j] * fb) - t_a
                    t_mid = t_a + half * length
                    px, py, pz = ox + t_mid * dx[j], oy + t_mid * dy[j], oz + t_mid * dz[j]
                    inside = (px >= lo_x) & (px <= hi_x) & (py >= lo_y) & (py <= hi_y) \
                        & (pz >= lo_z) & (pz <= hi_z)
                    density = rho if inside else zero
                    qax, qbx = (lo_x - px) * jx, (hi_x - px) * jx
                    qay, qby = (lo_y - py) * jy, (hi_y - py) * jy
                    qaz, qbz = (lo_z - pz) * jz, (hi_z - pz) * jz
                    l_enter = max(max(min(qax, qbx), min(qay, qby)), min(qaz, qbz))
                    l_exit = min(min(max(qax, qbx), max(qay, qby)), max(qaz, qbz))
                    column = rho * max(l_exit - max(l_enter, zero), zero)
                    dl = density * length
                    y0, y1, y2 = s0 * dl, s1 * dl, s2 * dl
                    e0, e1, e2 = exp_neg(y0), exp_neg(y1), exp_neg(y2)
                    L0[j] += T0[j] * w0[j] * exp_neg(s0 * column) * dl * phi(y0, e0)
                    L1[j] += T1[j] * w1[j] * exp_neg(s1 * column) * dl * phi(y1, e1)
                    L2[j] += T2[j] * w2[j] * exp_neg(s2 * column) * dl * phi(y2, e2)
                    T0[j] *= e0
                    T1[j] *= e1
                    T2[j] *= e2
            for j in range(block):
                out[r0 + j, 0], out[r0 + j, 1], out[r0 + j, 2] = L0[j], L1[j], L2[j]

    return kernel


_KERNELS = {}


def _kernel(dtype):
    dtype = np.dtype(dtype)
    if dtype not in _KERNELS:
        _KERNELS[dtype] = _make_kernel(dtype.type)
    return _KERNELS[dtype]


def box_fog_inputs(scene):
    """The kernel's arguments (NumPy, in the scene's dtype) from a parsed box-fog scene."""
    from scatter_jax.media._media import BoxFog
    if len(scene.media) != 1 or not isinstance(scene.media[0], BoxFog):
        raise ValueError("native_limit: a scene with exactly one box_fog medium")
    fog = scene.media[0]
    if isinstance(fog.phase, HenyeyGreensteinPhase):
        g = fog.phase.g
    elif isinstance(fog.phase, IsotropicPhase):
        g = 0.0
    else:
        raise ValueError("native_limit: HG or isotropic phase")
    if fog.beta.shape != (3,) or scene.channels_to_rgb is not None:
        raise ValueError("native_limit: RGB mode (3 channels)")
    directions, near, far, _ = scene.camera.rays(1)
    dtype = np.dtype(scene.camera.position.dtype)

    def a(x):
        return np.ascontiguousarray(np.asarray(x, dtype))

    height, width = near.shape[:2]
    args = (a(directions).reshape(-1, 3), a(near).reshape(-1), a(far).reshape(-1), a(scene.camera.position),
            a(fog.box_min), a(fog.box_max), a(fog.beta), a(fog.absorption), dtype.type(fog.rho),
            dtype.type(g), a(np.stack([l.to_light for l in scene.lights])),
            a(np.stack([l.irradiance for l in scene.lights])),
            a(np.linspace(0.0, 1.0, scene.options.samples + 1)))
    return args, (height, width)


SIMD_BLOCK = 16
_SIMD_KERNELS = {}


def _simd_kernel(dtype):
    dtype = np.dtype(dtype)
    if dtype not in _SIMD_KERNELS:
        _SIMD_KERNELS[dtype] = _make_simd_kernel(dtype.type, SIMD_BLOCK)
    return _SIMD_KERNELS[dtype]


def _padded(args):
    """Pad the rays to a multiple of SIMD_BLOCK (copies of the last ray)."""
    directions, near, far = args[:3]
    n = directions.shape[0]
    extra = (-n) % SIMD_BLOCK
    if extra:
        directions = np.concatenate([directions, np.repeat(directions[-1:], extra, 0)])
        near = np.concatenate([near, np.repeat(near[-1:], extra)])
        far = np.concatenate([far, np.repeat(far[-1:], extra)])
    return (directions, near, far) + tuple(args[3:])


def march_box_fog(scene, samples=None, simd=False):
    """Radiance (H, W, c) of a box-fog scene by the native loop; `samples` overrides render.samples."""
    from scatter_jax.scene._parse import with_render_options
    if samples is not None:
        scene = with_render_options(scene, samples=int(samples))
    args, (height, width) = box_fog_inputs(scene)
    n = args[0].shape[0]
    if simd:
        if len(scene.lights) != 1:
            raise ValueError("native_limit: the SIMD kernel takes one light")
        args = _padded(args)
    out = np.empty((args[0].shape[0], 3), args[0].dtype)
    (_simd_kernel if simd else _kernel)(args[0].dtype)(*args, out)
    return out[:n].reshape(height, width, -1)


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


def check_agreement(document, samples=64, width=64, height=48):
    """Relative RMSE of the native loops (scalar and SIMD) against `scatter_jax.render` in float32 and float64
    (float64 only with x64 enabled); the target is below 1e-4."""
    import copy

    import jax
    import jax.numpy as jnp

    import scatter_jax as sj

    from .tutorial_marcher import relative_rmse
    document = copy.deepcopy(document)
    document["camera"].update(width=width, height=height)
    result = {"samples": samples, "width": width, "height": height}
    dtypes = [("float32", jnp.float32)] + ([("float64", jnp.float64)] if jax.config.jax_enable_x64 else [])
    for name, dtype in dtypes:
        scene = sj.load_scene(document, dtype=dtype)
        project = np.asarray(sj.render(scene, samples=samples))
        result[f"scalar_relative_rmse_{name}"] = relative_rmse(march_box_fog(scene, samples), project)
        result[f"simd_relative_rmse_{name}"] = relative_rmse(march_box_fog(scene, samples, simd=True), project)
    return result


def compare_speed(document, samples=256, width=320, height=180, repeats=5, chunk_rays=(None,), native=True):
    """Median time (of `repeats`, interleaved, after a warm-up) of `scatter_jax.render` (float32; one entry per
    `chunk_rays`, None: the scene's) and of the native loops, with segment evaluations per second
    (rays × segments / time) and each one's time over the native loops' (`..._over_native_*`)."""
    import copy
    import os

    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.scene._parse import with_render_options
    document = copy.deepcopy(document)
    document["camera"].update(width=width, height=height)
    scene = with_render_options(sj.load_scene(document, dtype=jnp.float32), samples=samples)
    functions = {}
    for chunk in chunk_rays:
        chunked = scene if chunk is None else with_render_options(scene, chunk_rays=int(chunk))
        name = f"project_chunk_rays_{chunked.options.chunk_rays}"
        functions[name] = (lambda s: (lambda: sj.render(s).block_until_ready()))(chunked)
    if native:
        args, _ = box_fog_inputs(scene)
        out = np.empty((args[0].shape[0], 3), args[0].dtype)
        scalar = _kernel(args[0].dtype)
        functions["native_scalar"] = lambda: scalar(*args, out)
        padded = _padded(args)
        out_padded = np.empty((padded[0].shape[0], 3), args[0].dtype)
        simd = _simd_kernel(args[0].dtype)
        functions["native_simd"] = lambda: simd(*padded, out_padded)
    times = interleaved_times(functions, repeats)
    evaluations = width * height * samples
    result = {"width": width, "height": height, "samples": samples, "repeats": repeats, "dtype": "float32",
              "segment_evaluations": evaluations, "xla_flags": os.environ.get("XLA_FLAGS", ""),
              "jax": jax.__version__, "numba": numba.__version__, "numba_threads": numba.get_num_threads(),
              "cpu_count": os.cpu_count(), "load_average": os.getloadavg(), "methods": {}}
    for name, values in times.items():
        median = statistics.median(values)
        result["methods"][name] = {"median_s": median, "min_s": min(values), "times_s": values,
                                   "evaluations_per_s": evaluations / median}
    if native:
        for name, entry in result["methods"].items():
            for ref in ("native_scalar", "native_simd"):
                entry[f"time_over_{ref}"] = entry["median_s"] / result["methods"][ref]["median_s"]
    return result


def main(argv=None):
    import argparse
    import json
    from pathlib import Path
    parser = argparse.ArgumentParser(description="Project vs native loop on the box-fog scene (JSON on stdout).")
    parser.add_argument("--scene", default=str(Path(__file__).resolve().parents[2] / "data/scenes/box_fog.json"))
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--chunk-rays", default="default", help="comma-separated; 'default': the scene's")
    parser.add_argument("--no-native", action="store_true", help="time the project only")
    parser.add_argument("--check", action="store_true", help="also check agreement (float32, float64)")
    args = parser.parse_args(argv)
    if args.check:
        import jax
        jax.config.update("jax_enable_x64", True)
    document = json.loads(Path(args.scene).read_text())
    chunks = tuple(None if c == "default" else int(c) for c in args.chunk_rays.split(","))
    result = {"speed": compare_speed(document, args.samples, args.width, args.height, args.repeats, chunks,
                                     native=not args.no_native)}
    if args.check:
        result["agreement"] = check_agreement(document)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
