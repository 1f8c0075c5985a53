"""`scatter-render --time` and `--sequence`: the time-of-day options of the command line (see cli.py).

- `--time HH:MM` sets the scene's `time.local` (creating the `time` section with its defaults), which sets
  the sun.
- `--sequence START END STEP` renders the frames START, START + STEP, … ≤ END (all `HH:MM`, within one day,
  END up to 24:00) into numbered files: `-o out.exr` writes `out_0000.exr`, `out_0001.exr`, …, `--png p.png`
  writes `p_0000.png`, …, and `--preview anim.gif` an animated GIF. The frames share one compiled render (the
  sun and the jitter frame are traced) and one exposure (`--exposure`, or the automatic exposure of the
  brightest frame), so that night stays dark.
"""

from __future__ import annotations

import os
import time

from scatter_jax.lights import _solar as solar
from scatter_jax.schema._schema import SceneError

PREVIEW_SUFFIXES = (".gif",)


def add_time_arguments(p) -> None:
    p.add_argument("--time", metavar="HH:MM",
                   help="local clock time of the sun (sets time.local; see the scene's time section)")
    p.add_argument("--sequence", nargs=3, metavar=("START", "END", "STEP"),
                   help="render frames from START to END every STEP (HH:MM each) into numbered files")
    p.add_argument("--preview", metavar="ANIM.gif", help="with --sequence: also write an animated GIF")
    p.add_argument("--fps", type=float, default=6.0, help="frames per second of the --preview (default 6)")


def check_time_arguments(args) -> list[float] | None:
    """Validate the options before anything is parsed or rendered; the sequence's clock hours or None."""
    from scatter_jax.pipeline._sequence import sequence_hours

    if args.time is not None and args.sequence is not None:
        raise SceneError("--time and --sequence: give one of them")
    if args.preview is not None:
        if args.sequence is None:
            raise SceneError("--preview: needs --sequence")
        if not args.preview.lower().endswith(PREVIEW_SUFFIXES):
            raise SceneError(f"{args.preview}: expected a .gif file name")
    if not args.fps > 0:
        raise SceneError(f"--fps: {args.fps:g} must be positive")
    if args.time is not None:
        solar.parse_clock(args.time, "--time")
        return None
    if args.sequence is not None:
        return sequence_hours(*args.sequence)
    return None


def apply_time_overrides(document: dict, args, hours) -> None:
    """`--time` / the sequence's first time into `document["time"]["local"]`."""
    local = args.time if args.time is not None else (solar.format_clock(hours[0]) if hours else None)
    if local is None:
        return
    section = document.get("time")
    if section is None:
        section = document["time"] = {}
    if not isinstance(section, dict):
        raise SceneError("time: expected an object")
    section["local"] = local


def numbered(path: str, index: int) -> str:
    stem, suffix = os.path.splitext(path)
    return f"{stem}_{index:04d}{suffix}"


def run_sequence(args, scene, hours, header: dict) -> int:
    """Render and write every frame of `--sequence`; returns the exit status."""
    import numpy as np

    from scatter_jax import io
    from scatter_jax.pipeline._render import trace_count
    from scatter_jax.pipeline._sequence import check_sky, render_sequence

    check_sky(scene, hours)  # before anything is written
    start = time.perf_counter()
    traces = trace_count()
    radiances = []
    for i, (hour, frame_scene, layers) in enumerate(render_sequence(scene, hours)):
        frame_header = dict(header, scene_sha256=frame_scene.sha256, local_time=solar.format_clock(hour),
                            frame=str(i))
        io.write_exr(numbered(args.output, i), layers["radiance"], layers["transmittance"], layers["depth"],
                     frame_header)
        radiances.append(np.asarray(layers["radiance"]))
    seconds = time.perf_counter() - start
    written = [f"{numbered(args.output, 0)} … {numbered(args.output, len(hours) - 1)}"]
    exposure = args.exposure if args.exposure is not None else fixed_exposure(radiances)
    if args.png or args.preview:
        images = [io.to_srgb8(r, exposure) for r in radiances]
        if args.png:
            for i, image in enumerate(images):
                io.write_srgb8_png(numbered(args.png, i), image)
            written.append(f"{numbered(args.png, 0)} …")
        if args.preview:
            write_gif(args.preview, images, args.fps)
            written.append(args.preview)
    height, width = scene.camera.height, scene.camera.width
    print(f"wrote {len(hours)} frames {solar.format_clock(hours[0])}–{solar.format_clock(hours[-1])}: "
          f"{', '.join(written)} ({width}x{height}, {scene.options.samples} samples, exposure {exposure:.4g}, "
          f"{trace_count() - traces} compilation) in {seconds:.2f} s")
    return 0


def fixed_exposure(radiances) -> float:
    """One exposure for a whole sequence: the automatic exposure (key 0.18) of its brightest frame (by mean
    luminance), so that darker frames — dusk, night — come out darker, not brightened one by one."""
    import numpy as np

    from scatter_jax import io

    luminance = [float(np.nanmean(np.asarray(r, float) @ np.array([0.2126, 0.7152, 0.0722]))) for r in radiances]
    return io.auto_exposure(radiances[int(np.argmax(luminance))])


def write_gif(path: str, images, fps: float) -> None:
    """An animated GIF (looping) of uint8 sRGB frames, written atomically."""
    import imageio.v3 as iio

    from scatter_jax.io._images import atomic_write

    duration_ms = 1000.0 / fps
    atomic_write(path, ".gif", lambda tmp: iio.imwrite(tmp, list(images), plugin="pillow", extension=".gif",
                                                       duration=duration_ms, loop=0))
