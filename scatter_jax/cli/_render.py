"""`scatter-render`: render a scene file to EXR (and a PNG preview). A thin shell over the Python API.

Bad input — a missing or malformed scene file, an unknown key, a value out of range, a bad `--set` — prints one
line on stderr naming the file or key and exits with status 2, with no traceback and no output file written.
"""

from __future__ import annotations

import json
import os
import time

from scatter_jax.cli import _time as _time_cli
from scatter_jax.cli._args import ArgumentParser, run_main
from scatter_jax.scene._parse import parse_scene, read_scene_document
from scatter_jax.schema._schema import SceneError, set_key_path


def _parser():
    p = ArgumentParser(prog="scatter-render", description="Render a scatter_jax scene file.")
    p.add_argument("scene", help="scene file (JSON)")
    p.add_argument("-o", "--output", help="output EXR (R, G, B radiance; A view transmittance; Z depth in m); "
                                          "default out/NAME.exr and out/NAME.png for scene file NAME.json")
    p.add_argument("--png", help="also write a tone-mapped sRGB preview here")
    p.add_argument("--exposure", type=float, help="preview exposure (default: automatic, key 0.18)")
    p.add_argument("--samples", type=int, help="override render.samples")
    p.add_argument("--scattering", help="override render.scattering")
    p.add_argument("--supersample", type=int, help="override render.supersample")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a scene key, e.g. --set media[0].phase.g=0.7 (VALUE is JSON); repeatable")
    p.add_argument("--float64", action="store_true", help="render in float64")
    p.add_argument("--check", action="store_true",
                   help="validate the scene and print it with every default filled in; render nothing")
    _time_cli.add_time_arguments(p)  # --time, --sequence, --preview, --fps
    return p


def _apply_overrides(document, args):
    for item in args.set:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise SceneError(f"--set {item}: expected KEY=VALUE")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            raise SceneError(f"--set {key}: {text!r} is not valid JSON (quote strings: '\"hg\"')") from None
        set_key_path(document, key, value)
    render = document.setdefault("render", {})
    if not isinstance(render, dict):
        raise SceneError("render: expected an object")
    for key in ("samples", "scattering", "supersample"):
        value = getattr(args, key)
        if value is not None:
            render[key] = value


def run(argv=None) -> int:
    args = _parser().parse_args(argv)
    if not args.check and not args.output:
        # Without -o: out/NAME.exr and its preview out/NAME.png beside the working directory's other renders.
        stem = os.path.splitext(os.path.basename(args.scene))[0]
        args.output = os.path.join("out", stem + ".exr")
        if args.png is None:
            args.png = os.path.join("out", stem + ".png")
        default_output_dir = "out"
    else:
        default_output_dir = None
    for path, suffix in ((args.output, ".exr"), (args.png, ".png")):
        if path and not path.lower().endswith(suffix):
            raise SceneError(f"{path}: expected a {suffix} file name")
    hours = _time_cli.check_time_arguments(args)
    document = read_scene_document(args.scene)
    _apply_overrides(document, args)
    _time_cli.apply_time_overrides(document, args, hours)
    import jax
    import jax.numpy as jnp

    if args.float64:
        jax.config.update("jax_enable_x64", True)
    try:
        scene = parse_scene(document, jnp.float64 if args.float64 else jnp.float32,
                            base_dir=os.path.dirname(os.path.abspath(args.scene)))
    except SceneError as e:
        raise SceneError(f"{args.scene}: {e}") from None
    if args.check:
        print(json.dumps(scene.document, indent=2))
        return 0

    from scatter_jax import __version__, io
    from scatter_jax.pipeline._render import exr_attributes, render_layers, render_metadata

    if default_output_dir is not None:
        os.makedirs(default_output_dir, exist_ok=True)  # only once the scene is known to be good
    if hours is not None:
        header = {"scatter_jax_version": __version__, "scene_file": str(args.scene),
                  "radiance_units": "W m^-2 sr^-1 per channel (linear)", **exr_attributes(render_metadata(scene))}
        return _time_cli.run_sequence(args, scene, hours, header)
    start = time.perf_counter()
    layers = render_layers(scene)
    layers = {k: jax.block_until_ready(v) for k, v in layers.items()}
    seconds = time.perf_counter() - start
    header = {"scatter_jax_version": __version__, "scene_sha256": scene.sha256,
              "scene_file": str(args.scene), "radiance_units": "W m^-2 sr^-1 per channel (linear)",
              "transmittance": "view-ray transmittance, mean over channels (channel A)",
              "depth_units": "m (channel Z; inf where the ray leaves the scene)",
              **exr_attributes(render_metadata(scene))}
    io.write_exr(args.output, layers["radiance"], layers["transmittance"], layers["depth"], header)
    written = [args.output]
    if args.png:
        io.write_png(args.png, layers["radiance"], args.exposure)
        written.append(args.png)
    height, width = scene.camera.height, scene.camera.width
    print(f"wrote {', '.join(written)} ({width}x{height}, {scene.options.samples} samples) "
          f"in {seconds:.2f} s including compilation")
    return 0


def main(argv=None) -> None:
    run_main(run, argv)


if __name__ == "__main__":
    main()
