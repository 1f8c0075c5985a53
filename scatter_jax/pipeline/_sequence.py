"""Time of day for a parsed scene: move the sun (and the composite's clock) without recompiling, and render
a time-lapse (the paper's Fig. 9: sunrise to midnight).

A scene's `time` section (`solar.parse_time_section`) fixes the date and place; `scene_at(scene, hours)`
returns the same scene with the first directional light's `to_light` (a traced array) computed by
`solar` for that clock time, so every frame of a sequence reuses one compiled render. `render_sequence`
also sets `render.frame` per frame, which shifts the blue-noise jitter by golden-ratio offsets (`noise.py`)
without recompiling (the texture is a traced input of the render).
"""

from __future__ import annotations

import copy
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from scatter_jax.lights import _solar as solar
from scatter_jax.pipeline._render import render_layers
from scatter_jax.scene._parse import Scene
from scatter_jax.schema._schema import SceneError, Section

MAX_FRAMES = 10000


def sequence_hours(start: str, end: str, step: str) -> list[float]:
    """Clock hours from `start` to `end` inclusive (a frame at `end` when the steps land on it) every `step`;
    all `"HH:MM"`. `SceneError` for a bad time, an end before the start or a step that is not positive."""
    t0 = solar.parse_clock(start, "--sequence START")
    t1 = solar.parse_clock(end, "--sequence END")
    dt = solar.parse_clock(step, "--sequence STEP")
    if not dt > 0:
        raise SceneError(f"--sequence STEP: {step!r} must be longer than 00:00")
    if t1 < t0:
        raise SceneError(f"--sequence END: {end} is before START {start} (a sequence runs within one day)")
    count = int(np.floor((t1 - t0) / dt + 1e-9)) + 1
    if count > MAX_FRAMES:
        raise SceneError(f"--sequence: {count} frames; at most {MAX_FRAMES} (use a longer STEP)")
    return [t0 + i * dt for i in range(count)]


def scene_clock(scene: Scene) -> solar.SunClock:
    """The scene's `time` section as a `SunClock`; `SceneError` if the scene has none."""
    document = scene.document or {}
    if document.get("time") is None:
        raise SceneError("time: the scene has no time section (add \"time\": {\"local\": \"12:00\"} or use --time)")
    return solar.parse_time_section(Section(copy.deepcopy(document["time"]), "time"))


def _sun_index(scene: Scene) -> int:
    index = solar.sun_light_index((scene.document or {}).get("lights"))
    if index is None:
        raise SceneError("time: needs a directional light (the sun) in lights")
    return index


def check_sky(scene: Scene, hours) -> None:
    """`SceneError` naming the first time at which a Hosek–Wilkie sky would have the sun below the horizon."""
    if scene.sky is None:
        return
    clock = scene_clock(scene)
    elevations = np.atleast_1d(clock.elevation_deg(np.asarray(hours, float)))
    for hour, elevation in zip(np.atleast_1d(hours), elevations):
        if elevation < 0:
            raise SceneError(f"sky.kind: at {solar.format_clock(hour)} the sun is {-elevation:.2f}° below the "
                             "horizon, where the Hosek–Wilkie sky is not defined; remove the sky (the "
                             "earth_atmosphere medium renders twilight and night) or end the sequence earlier")


def scene_at(scene: Scene, hours: float) -> Scene:
    """The scene with the sun at clock time `hours` of its `time` section (and the composite's time with it,
    where the composite takes its time from the scene's clock). Arrays only change: no recompilation."""
    clock = scene_clock(scene)
    index = _sun_index(scene)
    light = scene.lights[index]
    direction = clock.to_light(hours)
    to_light = jnp.asarray(direction, light.to_light.dtype)
    scene = eqx.tree_at(lambda s: s.lights[index].to_light, scene, to_light)
    composite = scene.composite
    if composite is not None and composite.time_from_clock:
        scene = eqx.tree_at(lambda s: s.composite.time_h, scene,
                            jnp.asarray(hours, composite.time_h.dtype))
    document = copy.deepcopy(scene.document)
    document["time"]["local"] = solar.format_clock(hours)
    document["lights"][index]["to_light"] = [float(x) for x in direction]  # as parse_scene writes it
    if composite is not None and composite.time_from_clock:
        document["composite"]["time_h"] = float(hours)
    return dataclasses.replace(scene, document=document)


def render_sequence(scene: Scene, hours, **render_options):
    """Yield `(hours, scene_at(scene, hours), layers)` for each clock time, frame index i as `render.frame`.

    The Hosek–Wilkie sky is checked for every time first (`check_sky`), so a bad sequence renders nothing.
    """
    hours = list(hours)
    check_sky(scene, hours)
    first_frame = int(scene.options.frame)
    for i, hour in enumerate(hours):
        frame_scene = scene_at(scene, hour)
        layers = render_layers(frame_scene, frame=first_frame + i, **render_options)
        yield hour, frame_scene, {k: jax.block_until_ready(v) for k, v in layers.items()}
