"""`scatter-fit`: fit β, g (and ρ) of a scene so its render matches one or more target images.

    scatter-fit --scene SCENE.json --target TARGET.exr|TARGET.png|hosek:turbidity=T,albedo=A
                --fit beta,g --out RESULT.json [--init beta=1e-2,g=0.2] [--solver lm|gauss-newton|bfgs|lbfgsb]
                [--exposure fixed|free|rgb] [--mask MASK.png] [--max-steps N] [--residual-png R.png]
                [--range beta=1e-3:1e-1,...]

`--scene`/`--target` pairs may repeat (a joint fit of several views sharing the parameters). Bad input prints
one line on stderr naming the file or key and exits with status 2; RESULT.json is written atomically.
Under multiple scattering the orders are chosen for the range the fit may visit (`--range`; default g's phase
range and 10× either side of the start for β, ρ: `fitting.structure`), and RESULT.json records them with the
method and table sizes (`scattering`, `method`, `orders`, `region_orders`, `tables`, `orders_range`).
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from scatter_jax.cli._args import ArgumentParser, run_main
from scatter_jax.schema._schema import SceneError


def _parser():
    p = ArgumentParser(prog="scatter-fit", description="Fit a scene's β, g, ρ to target images.")
    p.add_argument("--scene", action="append", required=True, help="scene file (repeat with --target)")
    p.add_argument("--target", action="append", required=True,
                   help="target image (.exr, .png) or hosek:turbidity=T,albedo=A")
    p.add_argument("--fit", required=True, help="comma-separated parameters: beta, g, rho, or scene paths")
    p.add_argument("--out", required=True, help="RESULT.json")
    p.add_argument("--init", default="", help="starting values, e.g. beta=1e-2,g=0.2 (default: the scene's)")
    p.add_argument("--solver", default="lm", choices=("lm", "gauss-newton", "bfgs", "lbfgsb"))
    p.add_argument("--exposure", default="fixed", choices=("fixed", "free", "rgb"))
    p.add_argument("--space", default="linear", choices=("linear", "log"))
    p.add_argument("--mask", action="append", default=[], help="mask image per view: fit where it is bright")
    p.add_argument("--max-steps", type=int, default=100)
    p.add_argument("--range", default="", dest="ranges",
                   help="values the fit may visit, e.g. beta=1e-3:0.1 (multiple scattering's orders are chosen "
                        "for them; default 10x either side of the start)")
    p.add_argument("--resize", action="store_true", help="resample targets to the camera's size")
    p.add_argument("--residual-png", help="write the (render − target) luminance residual of view 1")
    p.add_argument("--float64", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def _parse_init(text):
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise SceneError(f"--init {item}: expected NAME=NUMBER") from None
        if not sep:
            raise SceneError(f"--init {item}: expected NAME=NUMBER")
    return out


def _parse_ranges(text):
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        lo, colon, hi = value.partition(":")
        try:
            out[key.strip()] = (float(lo), float(hi))
        except ValueError:
            raise SceneError(f"--range {item}: expected NAME=LO:HI") from None
        if not sep or not colon:
            raise SceneError(f"--range {item}: expected NAME=LO:HI")
    return out


def _load_target(spec, scene, resize):
    from scatter_jax import io

    if spec.startswith("hosek:"):
        from .targets import hosek_wilkie_target
        return hosek_wilkie_target(spec, scene)
    try:
        image = io.read_image(spec)
    except (ValueError, OSError) as e:
        raise SceneError(str(e).splitlines()[0]) from None
    return _fit_size(image, scene, resize, spec)


def _fit_size(image, scene, resize, name):
    height, width = scene.camera.height, scene.camera.width
    if image.shape[:2] != (height, width):
        if not resize:
            raise SceneError(f"{name}: size {image.shape[1]}x{image.shape[0]} differs from the camera's "
                             f"{width}x{height} (pass --resize to resample it)")
        import jax

        image = np.asarray(jax.image.resize(np.asarray(image, np.float32), (height, width, image.shape[2]),
                                            "linear"))
    bad = ~np.isfinite(image) | (image < 0)
    if bad.any():
        print(f"warning: {name}: {int(bad.any(axis=-1).sum())} pixels are NaN, Inf or negative; "
              "they are left out of the fit", file=sys.stderr)
        image = np.where(bad, np.nan, image)
        if not np.isfinite(image).any():
            raise SceneError(f"{name}: no finite pixel to fit")
    return image


def _load_mask(path, scene, resize):
    from scatter_jax import io

    try:
        image = io.read_image(path)
    except (ValueError, OSError) as e:
        raise SceneError(str(e).splitlines()[0]) from None
    image = _fit_size(image, scene, resize, path)
    return (np.nan_to_num(image).mean(axis=-1) > 0.5).astype(float)


def run(argv=None) -> int:
    args = _parser().parse_args(argv)
    if len(args.scene) != len(args.target):
        raise SceneError("scatter-fit: give one --target for each --scene")
    if args.mask and len(args.mask) != len(args.scene):
        raise SceneError("scatter-fit: give one --mask for each --scene, or none")
    if args.max_steps < 1:
        raise SceneError(f"--max-steps: {args.max_steps} must be at least 1")
    if not args.out.lower().endswith(".json"):
        raise SceneError(f"{args.out}: expected a .json file name")
    free = tuple(filter(None, (s.strip() for s in args.fit.split(","))))
    init = _parse_init(args.init)
    ranges = _parse_ranges(args.ranges)

    import jax
    import jax.numpy as jnp

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    import scatter_jax as sj
    from scatter_jax import io

    from .fit import View, backend_compiles, fit_views

    dtype = jnp.float64 if args.float64 else jnp.float32
    views = []
    for i, (scene_path, target_spec) in enumerate(zip(args.scene, args.target)):
        scene = sj.load_scene(scene_path, dtype)
        target = _load_target(target_spec, scene, args.resize)
        weights = _load_mask(args.mask[i], scene, args.resize) if args.mask else None
        views.append(View(scene, target, weights))

    def progress(step, loss, values):  # not with --quiet: the loss it prints would compile once more
        shown = ", ".join(f"{k}={v:.6g}" for k, v in values.items())
        print(f"step {step:3d}  loss {loss:.6e}  {shown}", file=sys.stderr, flush=True)

    start = time.perf_counter()
    result = fit_views(views, free, init=init, solver=args.solver, exposure=args.exposure, space=args.space,
                       max_steps=args.max_steps, ranges=ranges, progress=None if args.quiet else progress)
    document = result.to_json()
    document.update(time_s=time.perf_counter() - start, version=sj.__version__,
                    scene_sha256=views[0].scene.sha256, scenes=args.scene, targets=args.target,
                    solver=args.solver, exposure_mode=args.exposure,
                    # XLA programs this process compiled up to here (0 on a rerun of the same scene shape: the
                    # persistent compilation cache, `scatter_jax.cli.enable_compilation_cache`)
                    backend_compiles=backend_compiles())
    text = json.dumps(_json_safe(document), indent=2, allow_nan=False)
    io.atomic_write(args.out, ".json", lambda tmp: open(tmp, "w").write(text + "\n"))
    if args.residual_png:
        _write_residual_png(args.residual_png, views[0], result, free)
    print(f"{'converged' if result.converged else 'NOT converged'} in {result.steps} steps "
          f"({result.time_s:.1f} s): " + ", ".join(f"{k}={v}" for k, v in result.params.items())
          + f"; wrote {args.out}")
    if result.degeneracy:
        print(f"warning: {result.degeneracy}", file=sys.stderr)
    return 0


def _json_safe(value):
    """JSON has no NaN or Infinity: non-finite numbers become null."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    return value


def _write_residual_png(path, view, result, free):
    import imageio.v3 as iio
    import matplotlib

    import scatter_jax as sj
    from scatter_jax import io

    from . import params as P
    from . import structure

    parameters = P.resolve(view.scene, free)
    values = [np.mean(result.params[p.name]) for p in parameters]
    scene = view.scene
    if result.orders_range:  # the orders the fit was rendered with, not the scene file's
        scene = structure.for_range(scene, parameters, [result.orders_range[p.name] for p in parameters])
    image = np.asarray(sj.render(P.set_values(scene, parameters, values)))
    if result.exposure:
        image = image * np.asarray(result.exposure)
    luminance = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
    residual = np.nan_to_num(luminance(image) - luminance(np.asarray(view.target)))
    limit = max(float(np.max(np.abs(residual))), 1e-30)
    rgba = matplotlib.colormaps["RdBu_r"](0.5 + 0.5 * residual / limit)
    io.atomic_write(path, ".png", lambda tmp: iio.imwrite(tmp, (rgba[..., :3] * 255).astype(np.uint8),
                                                          extension=".png"))


def main(argv=None) -> None:
    run_main(run, argv)


if __name__ == "__main__":
    main()
