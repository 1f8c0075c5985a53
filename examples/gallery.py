"""The paper's Figs. 7–12 from the presets in data/scenes/, on one labelled contact sheet (docs/gallery.png).

Each panel is a render with `scatter_jax.render_layers`, labelled with what it shows and how long it took
(wall-clock, including the compilation of the first render of each program: panels that reuse a compiled
render, such as Fig. 10's ρ sweep, show the steady-state time). In Figs. 8–11 the panels of one figure share
one exposure (the automatic exposure of its brightest panel), so that brightness compares within a figure:
Fig. 9's midnight is dark, Fig. 10's denser fog brighter; Figs. 7 and 12 expose each panel on its own.

- Fig. 7: `fig7a_directional`, `fig7b_point`, `fig7c_spot`.
- Fig. 8: `fig8_town` at 16, 64 and 256 samples without blur, and 16 and 64 with the preset's blur.
- Fig. 9: `fig9_grid_fog` (non-uniform fog under the earth atmosphere) through a day, the sun from the scene's
  `time` section: morning, noon, after sunset, midnight (21 June, 45° N).
- Fig. 10: `fig10_street` at ρ = 0, 0.1, 0.3, 0.5 (`media[0].rho`).
- Fig. 11: the project's sky (`earth_atmosphere`, as in data/scenes/default.json) at solar elevations 15° and
  2°, beside the Hosek–Wilkie sky (`"sky": {"kind": "hosek_wilkie"}`) for the same sun.
- Fig. 12: `fig12_room`.

A preset that does not exist (yet) is drawn as a labelled "missing" panel, and one that fails to load or
render as an "error" panel with the one-line message, so the sheet is always written.

    python examples/gallery.py                    # half the presets' resolution: a few minutes on 2 CPU cores
    python examples/gallery.py --quick            # quarter resolution, at most 32 samples: a smoke run
    python examples/gallery.py --scale 1 --output docs/gallery_full.png
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import textwrap
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "data" / "scenes"
FIG8 = "Fig. 8 — sample counts, without / with blur"
FIG9 = "Fig. 9 — non-uniform fog through the day (21 June, 45° N)"
FIG10 = "Fig. 10 — atmospheric density ratio ρ"
FIG11 = "Fig. 11 — project sky vs Hosek–Wilkie, same sun"
# Figures whose panels compare brightness share one exposure; Figs. 7 and 12 expose each panel on its own.
SHARED_EXPOSURE = (FIG8, FIG9, FIG10, FIG11)


@dataclass
class Panel:
    label: str
    preset: str | None                  # data/scenes/<preset>.json, or None for a scene built here
    edit: callable = None               # document -> document (after the preset is read)
    image: np.ndarray | None = None     # linear radiance
    seconds: float | None = None
    note: str = ""                      # "missing" / error text
    extra: dict = field(default_factory=dict)


def _set(path, value):
    from scatter_jax.schema._schema import set_key_path

    def edit(document):
        set_key_path(document, path, value)
        return document
    return edit


def _chain(*edits):
    def edit(document):
        for e in edits:
            document = e(document)
        return document
    return edit


def _samples(n):
    def edit(document):
        document.setdefault("render", {})["samples"] = n
        return document
    return edit


def _no_blur(document):
    document.setdefault("render", {})["blur"] = None
    return document


def _time(local):
    def edit(document):
        document["time"] = {"local": local, "date": "2026-06-21", "latitude_deg": 45.0, "longitude_deg": 7.5,
                            "utc_offset_h": 1.0}
        return document
    return edit


def _fig11(elevation_deg, hosek_wilkie):
    """data/scenes/default.json with the sun at `elevation_deg`, 30° right of the view; either the project's
    earth_atmosphere or, in its place, the Hosek–Wilkie sky over a flat ground of the same albedo (0.1), the
    height fog kept in both."""
    def edit(document):
        e = math.radians(elevation_deg)
        a = math.radians(30.0)
        document["lights"][0]["to_light"] = [math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)]
        if hosek_wilkie:
            document["media"] = [m for m in document["media"] if m["kind"] != "earth_atmosphere"]
            document["sky"] = {"kind": "hosek_wilkie", "turbidity": 3.0}
            # The planet's ground goes with the atmosphere: a flat one of the same albedo in its place.
            document["geometry"] = [{"kind": "ground", "height": 0.0, "albedo": 0.1}]
        return document
    return edit


def figures():
    """[(title, [Panel])] in the paper's order."""
    return [
        ("Fig. 7 — light sources", [
            Panel("(a) directional", "fig7a_directional"), Panel("(b) point", "fig7b_point"),
            Panel("(c) spot", "fig7c_spot")]),
        (FIG8, [
            Panel("N=16, no blur", "fig8_town", _chain(_samples(16), _no_blur)),
            Panel("N=64, no blur", "fig8_town", _chain(_samples(64), _no_blur)),
            Panel("N=256, no blur", "fig8_town", _chain(_samples(256), _no_blur)),
            Panel("N=16, blur", "fig8_town", _samples(16)),
            Panel("N=64, blur", "fig8_town", _samples(64))]),
        (FIG9, [
            Panel("morning 05:30", "fig9_grid_fog", _time("05:30")),
            Panel("noon 12:30", "fig9_grid_fog", _time("12:30")),
            Panel("sunset 20:05", "fig9_grid_fog", _time("20:05")),
            Panel("midnight 24:00", "fig9_grid_fog", _time("24:00"))]),
        (FIG10, [
            Panel(f"ρ = {rho:g}", "fig10_street", _set("media[0].rho", rho)) for rho in (0.0, 0.1, 0.3, 0.5)]),
        (FIG11, [
            Panel("earth_atmosphere, sun 15°", "default", _fig11(15.0, False)),
            Panel("Hosek–Wilkie, sun 15°", "default", _fig11(15.0, True)),
            Panel("earth_atmosphere, sun 2°", "default", _fig11(2.0, False)),
            Panel("Hosek–Wilkie, sun 2°", "default", _fig11(2.0, True))]),
        ("Fig. 12 — a room lit through a window", [Panel("room", "fig12_room")]),
    ]


def render_panel(panel: Panel, scale: float, max_samples: int | None) -> None:
    import jax
    import jax.numpy as jnp

    import scatter_jax as sj
    from scatter_jax.scene._parse import parse_scene, read_scene_document

    path = SCENES / f"{panel.preset}.json"
    if not path.exists():
        panel.note = f"missing: data/scenes/{path.name}"
        return
    try:
        document = read_scene_document(path)
        if panel.edit is not None:
            document = panel.edit(copy.deepcopy(document))
        camera = document["camera"]
        camera["width"] = max(8, int(round(camera.get("width", 64) * scale)))
        camera["height"] = max(6, int(round(camera.get("height", 48) * scale)))
        render = document.setdefault("render", {})
        if max_samples is not None:
            render["samples"] = min(render.get("samples", 64), max_samples)
        scene = parse_scene(document, jnp.float32, base_dir=str(SCENES))
        start = time.perf_counter()
        layers = sj.render_layers(scene)
        panel.image = np.asarray(jax.block_until_ready(layers["radiance"]), np.float64)
        panel.seconds = time.perf_counter() - start
        panel.extra = {"width": camera["width"], "height": camera["height"], "samples": scene.options.samples}
        if (scene.document or {}).get("time"):
            z = float(np.clip(scene.lights[0].to_light[2], -1, 1))
            panel.extra["sun_elevation_deg"] = math.degrees(math.asin(z))
    except Exception as e:  # a preset being edited, a feature not there yet: show it, go on
        message = str(e).splitlines()[0] if str(e) else type(e).__name__
        panel.note = f"error: {message}"
        traceback.print_exc(limit=1)


def contact_sheet(rows, output: Path, title: str) -> None:
    from scatter_jax import io

    columns = max(len(panels) for _, panels in rows)
    fig, axes = plt.subplots(len(rows), columns, figsize=(2.9 * columns + 0.9, 2.05 * len(rows) + 0.5),
                             squeeze=False, gridspec_kw={"wspace": 0.06, "hspace": 0.42, "left": 0.07,
                                                         "right": 0.995, "top": 0.94, "bottom": 0.03})
    for r, (figure_title, panels) in enumerate(rows):
        images = [p.image for p in panels if p.image is not None]
        brightest = max(images, key=lambda x: float(np.mean(x))) if images else None
        shared = io.auto_exposure(brightest) if brightest is not None else 1.0
        for c in range(columns):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(panels):
                ax.axis("off")
                continue
            p = panels[c]
            if p.image is not None:
                exposure = shared if figure_title in SHARED_EXPOSURE else io.auto_exposure(p.image)
                ax.imshow(io.to_srgb8(p.image, exposure), interpolation="nearest", aspect="auto")
                info = f"{p.extra['width']}×{p.extra['height']}, N={p.extra['samples']}, {p.seconds:.1f} s"
                if "sun_elevation_deg" in p.extra:
                    info += f", sun {p.extra['sun_elevation_deg']:+.1f}°"
                ax.set_xlabel(info, fontsize=7, labelpad=2)
            else:
                ax.imshow(np.full((9, 16, 3), 0.85), aspect="auto")
                ax.text(0.5, 0.5, p.note.replace(": ", ":\n", 1), ha="center", va="center", fontsize=7,
                        wrap=True, transform=ax.transAxes)
            ax.set_title(p.label, fontsize=8, pad=3)
            if c == 0:
                name, _, what = figure_title.partition(" — ")
                ax.set_ylabel(f"{name}\n" + textwrap.fill(what, 26), fontsize=7)
    fig.suptitle(title, fontsize=9)
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scale", type=float, default=0.5, help="fraction of each preset's resolution (0.5)")
    p.add_argument("--max-samples", type=int, default=None, help="cap every render's samples")
    p.add_argument("--quick", action="store_true", help="--scale 0.25 --max-samples 32")
    p.add_argument("--output", type=Path, default=ROOT / "docs" / "gallery.png")
    p.add_argument("--json", type=Path, help="also write the panels' times and sizes here")
    args = p.parse_args(argv)
    if args.quick:
        args.scale, args.max_samples = 0.25, 32
    start = time.perf_counter()
    rows = figures()
    for figure_title, panels in rows:
        for panel in panels:
            render_panel(panel, args.scale, args.max_samples)
            state = f"{panel.seconds:.1f} s" if panel.image is not None else panel.note
            print(f"{figure_title.split(' — ')[0]:8s} {panel.label:32s} {state}", flush=True)
    total = time.perf_counter() - start
    title = (f"scatter_jax gallery: the paper's Figs. 7–12 at {args.scale:g}× the presets' resolution"
             + (f", ≤ {args.max_samples} samples" if args.max_samples else "")
             + f"; {total:.0f} s in all on this machine (times include compilation)")
    contact_sheet(rows, args.output, title)
    print(f"wrote {args.output} in {total:.1f} s")
    if args.json:
        table = [{"figure": t, "panel": p.label, "preset": p.preset, "seconds": p.seconds, "note": p.note,
                  **p.extra} for t, panels in rows for p in panels]
        args.json.write_text(json.dumps({"total_seconds": total, "scale": args.scale,
                                         "max_samples": args.max_samples, "panels": table}, indent=1))


if __name__ == "__main__":
    main()
