"""Scene files: JSON in SI units (metres, m⁻¹, W), z up, right-handed; parsed into a `Scene`.

A `Scene` is an equinox Module: its structure (camera kind and size, which media and lights, render options)
is static, its numbers (β, g, ρ, colours, positions) are arrays, so changing them never recompiles a render.
Every key, its unit and default are documented in README.md ("The scene file").
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, replace

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from scatter_jax.geometry._camera import Camera
from scatter_jax.geometry._surfaces import Box, Ground, Heightfield
from scatter_jax.lights import _solar as solar
from scatter_jax.lights._lights import SUN_IRRADIANCE_RGB, DirectionalLight, PointLight, SpotLight
from scatter_jax.lights._shadow_maps import DEFAULT_RESOLUTION as DEFAULT_SHADOW_MAP_RESOLUTION
from scatter_jax.lights._shadow_maps import shadow_casters
from scatter_jax.media._grid_fog import GridFog
from scatter_jax.media._media import BoxFog, EarthAtmosphere, HeightFog
from scatter_jax.media._phase import (
    CORNETTE_SHANKS_G_RANGE,
    HG_G_RANGE,
    CornetteShanksPhase,
    HenyeyGreensteinPhase,
    IsotropicPhase,
    RayleighPhase,
)
from scatter_jax.multiple import MULTIPLE_METHODS, MultipleOptions, range_warnings, resolve_orders, unserved_lights
from scatter_jax.post import _spectral as spectral
from scatter_jax.post._composite import Composite, parse_composite
from scatter_jax.schema._schema import REQUIRED, SceneError, Section, describe
from scatter_jax.sky._background import HosekWilkieSky, spectral_resampling

# Earth, as in Hillaire 2020 ("A Scalable and Production Ready Sky and Atmosphere Rendering Technique").
EARTH_PLANET_RADIUS_M = 6360e3
EARTH_TOP_RADIUS_M = 6460e3
EARTH_RAYLEIGH_BETA = [5.802e-6, 13.558e-6, 33.1e-6]
EARTH_RAYLEIGH_SCALE_HEIGHT_M = 8000.0
EARTH_MIE_BETA = 3.996e-6
EARTH_MIE_ABSORPTION = 0.444e-6
EARTH_MIE_SCALE_HEIGHT_M = 1200.0
EARTH_MIE_G = 0.8
EARTH_OZONE_ABSORPTION = [0.650e-6, 1.881e-6, 0.085e-6]
EARTH_OZONE_CENTRE_M = 25e3
EARTH_OZONE_WIDTH_M = 30e3
EARTH_GROUND_ALBEDO = 0.1

SCATTERING_MODES = ("single", "multiple")
JITTER_MODES = ("none", "bayer", "white", "blue")
CAMERA_KINDS = ("pinhole", "fisheye", "equirectangular")
GEOMETRY_KINDS = ("ground", "box", "heightfield")
MEDIUM_KINDS = ("box_fog", "grid_fog", "height_fog", "earth_atmosphere")
LIGHT_KINDS = ("directional", "point", "spot")
PHASE_KINDS = ("isotropic", "rayleigh", "hg", "cornette_shanks")


@dataclass(frozen=True)
class RenderOptions:
    """The `render` section: all static (changing one recompiles)."""

    samples: int = 64
    scattering: str = "single"
    supersample: int = 1
    jitter: str = "none"
    seed: int = 0
    frame: int = 0  # shifts blue-noise and white jitter between the frames of a sequence
    spectral_wavelengths: int = 0  # 0: RGB mode
    chunk_rays: int = 0  # 0: automatic (render.default_chunk_rays)
    blur_sigma_px: float = 0.0  # 0: no blur
    blur_depth_sigma_m: float = 1.0
    blur_light_sigma: float = 0.0  # > 0: demodulate the blur by the light guide (blur.light_guide)
    interval_clipping: bool = True  # False: march each medium over the whole near–far range (benchmarks)
    # Single scattering integrated exactly where the scene allows (integrate/_closed_form.py); False: marched
    closed_form: bool = True
    multiple: MultipleOptions = MultipleOptions()  # render.multiple; used when scattering is "multiple"


class Scene(eqx.Module):
    camera: Camera
    media: tuple
    lights: tuple
    options: RenderOptions = eqx.field(static=True)
    # (c, 3) weights from the render's channels to linear sRGB; None in RGB mode.
    channels_to_rgb: jnp.ndarray | None
    # Radiance from beyond the scene for rays that leave it (None: black).
    sky: HosekWilkieSky | None = None
    # The scene document with every default filled in (not part of what a render traces).
    document: dict | None = None
    # Opaque surfaces (geometry.py), and per light the indices of those that can shadow it and the
    # resolution of its shadow map (shadows.py); both decided at load time, so static.
    geometry: tuple = ()
    shadow_casters: tuple = eqx.field(static=True, default=())
    shadow_map_resolutions: tuple = eqx.field(static=True, default=())
    # The colour-synthesis stage after the physical render (composite.py, the paper's Eq. 25–27); None: none.
    composite: Composite | None = None

    @property
    def sha256(self) -> str:
        return scene_sha256(self.document or {})


def scene_sha256(document: dict) -> str:
    return hashlib.sha256(json.dumps(document, sort_keys=True).encode()).hexdigest()


class _Channels:
    """Converts per-RGB-channel quantities to the render's channels (RGB or n wavelengths)."""

    def __init__(self, wavelengths_nm, dtype):
        self.wavelengths_nm = wavelengths_nm
        self.dtype = dtype

    def lambdas(self):
        return spectral.RGB_WAVELENGTHS_NM if self.wavelengths_nm is None else self.wavelengths_nm

    def from_rgb(self, rgb):
        values = np.asarray(rgb, float) if self.wavelengths_nm is None else \
            spectral.rgb_to_spectral(np.asarray(rgb, float), self.wavelengths_nm)
        return jnp.asarray(values, self.dtype)


def _phase(section: Section, default_kind="isotropic"):
    kind = section.choice("kind", PHASE_KINDS, default_kind)
    if kind == "isotropic":
        phase = IsotropicPhase()
    elif kind == "rayleigh":
        phase = RayleighPhase()
    else:
        lo, hi = HG_G_RANGE if kind == "hg" else CORNETTE_SHANKS_G_RANGE
        g = section.number("g", 0.0, lo, hi)
        cls = HenyeyGreensteinPhase if kind == "hg" else CornetteShanksPhase
        phase = cls(g=jnp.asarray(g, section.dtype))
    section.finish()
    return phase


def _scalar(section, key, default=REQUIRED, **limits):
    return jnp.asarray(section.number(key, default, **limits), section.dtype)


def _fog_common(s: Section, ch: _Channels):
    beta = ch.from_rgb(s.colour("beta"))
    absorption = ch.from_rgb(s.colour("absorption", 0.0))
    rho = _scalar(s, "rho", 1.0, lo=0.0)
    phase_section = s.section("phase", {"kind": "isotropic"})
    return beta, absorption, rho, _phase(phase_section)


def _box_bounds(s: Section):
    """A box's `min` and `max` corners (m), `max` above `min` on every axis (fog boxes and geometry)."""
    lo = s.vector3("min")
    hi = s.vector3("max")
    for axis, (a, b) in enumerate(zip(lo, hi)):
        if not b > a:
            raise s.error("max", f"must exceed min on every axis (axis {'xyz'[axis]}: {b:g} <= {a:g}); "
                                 "the box is empty")
    return lo, hi


def _box_fog(s: Section, ch):
    lo, hi = _box_bounds(s)
    beta, absorption, rho, phase = _fog_common(s, ch)
    return BoxFog(box_min=jnp.asarray(lo, s.dtype), box_max=jnp.asarray(hi, s.dtype), beta=beta,
                  absorption=absorption, rho=rho, phase=phase)


def _grid_fog(s: Section, ch):
    lo, hi = _box_bounds(s)
    # Node-centred, (nx, ny, nz): see `grid_fog`; its shape is static (a new shape recompiles).
    density = s.array("density", ndim=3, lo=0.0)
    beta, absorption, rho, phase = _fog_common(s, ch)
    light_columns = s.choice("light_columns", ("exact", "precomputed"), "exact")
    return GridFog(box_min=jnp.asarray(lo, s.dtype), box_max=jnp.asarray(hi, s.dtype),
                   density=jnp.asarray(density, s.dtype), beta=beta, absorption=absorption, rho=rho,
                   phase=phase, light_columns=light_columns)


def _height_fog(s: Section, ch):
    beta, absorption, rho, phase = _fog_common(s, ch)
    base = s.number("base", 0.0)
    scale_height = s.number("scale_height", 100.0, lo=0.0, lo_open=True)
    top = s.number("top", base + 20.0 * scale_height)
    if not top > base:
        raise s.error("top", f"{top:g} must be above base ({base:g})")
    return HeightFog(beta=beta, absorption=absorption, rho=rho, base_m=jnp.asarray(base, s.dtype),
                     scale_height_m=jnp.asarray(scale_height, s.dtype), top_m=jnp.asarray(top, s.dtype),
                     phase=phase)


def _earth_atmosphere(s: Section, ch):
    dt = s.dtype
    planet = s.number("planet_radius", EARTH_PLANET_RADIUS_M, lo=0.0, lo_open=True)
    top = s.number("top_radius", EARTH_TOP_RADIUS_M)
    if not top > planet:
        raise s.error("top_radius", f"{top:g} must exceed planet_radius ({planet:g})")
    shape = s.choice("shape", ("sphere", "plane_parallel"), "sphere")
    lambdas = ch.lambdas()

    r = s.section("rayleigh", {})
    rayleigh_rgb = r.colour("beta", EARTH_RAYLEIGH_BETA)
    rayleigh_h = r.number("scale_height", EARTH_RAYLEIGH_SCALE_HEIGHT_M, lo=0.0, lo_open=True)
    r.finish()
    if ch.wavelengths_nm is None:
        rayleigh_beta = ch.from_rgb(rayleigh_rgb)
    else:  # Eq. (1) with standard constants; see spectral.rayleigh_scattering_coefficient
        if "beta" in r.data:
            warnings.warn(f"{r.key_path('beta')}: ignored in spectral mode (render.spectral is set): Rayleigh "
                          "scattering is computed from the wavelengths (README, RGB and spectral modes)",
                          stacklevel=4)
        rayleigh_beta = jnp.asarray(spectral.rayleigh_scattering_coefficient(lambdas), dt)

    m = s.section("mie", {})
    angstrom = m.number("angstrom_exponent", 0.0)
    falloff = jnp.asarray((np.asarray(lambdas) / 550.0) ** (-angstrom), dt)
    mie_beta = ch.from_rgb(m.colour("beta", EARTH_MIE_BETA)) * falloff
    mie_absorption = ch.from_rgb(m.colour("absorption", EARTH_MIE_ABSORPTION)) * falloff
    mie_rho = _scalar(m, "rho", 1.0, lo=0.0)
    mie_h = m.number("scale_height", EARTH_MIE_SCALE_HEIGHT_M, lo=0.0, lo_open=True)
    phase_section = m.section("phase", {"kind": "cornette_shanks", "g": EARTH_MIE_G})
    mie_phase = _phase(phase_section, "cornette_shanks")
    m.finish()

    o = s.section("ozone", {}, nullable=True)
    if o is None:
        ozone, centre, width = None, 0.0, 1.0
    else:
        ozone = ch.from_rgb(o.colour("absorption", EARTH_OZONE_ABSORPTION))
        centre = o.number("centre", EARTH_OZONE_CENTRE_M)
        width = o.number("width", EARTH_OZONE_WIDTH_M, lo=0.0, lo_open=True)
        o.finish()
    albedo = ch.from_rgb(s.colour("ground_albedo", EARTH_GROUND_ALBEDO, hi=1.0))
    return EarthAtmosphere(
        planet_radius_m=jnp.asarray(planet, dt), top_radius_m=jnp.asarray(top, dt),
        rayleigh_beta=rayleigh_beta, rayleigh_scale_height_m=jnp.asarray(rayleigh_h, dt),
        mie_beta=mie_beta, mie_absorption=mie_absorption, mie_rho=mie_rho,
        mie_scale_height_m=jnp.asarray(mie_h, dt), mie_phase=mie_phase,
        ozone_absorption=ozone, ozone_centre_m=jnp.asarray(centre, dt), ozone_width_m=jnp.asarray(width, dt),
        ground_albedo=albedo, plane_parallel=(shape == "plane_parallel"))


def _camera(s: Section):
    dt = s.dtype
    kind = s.choice("kind", CAMERA_KINDS, "pinhole")
    position = s.vector3("position")
    look_at = s.vector3("look_at")
    up = s.vector3("up", [0.0, 0.0, 1.0], nonzero=True)
    forward = np.subtract(look_at, position)
    if not np.linalg.norm(forward) > 0:
        raise s.error("look_at", "equals position: the camera has no view direction")
    forward = forward / np.linalg.norm(forward)
    if np.linalg.norm(np.cross(forward, np.asarray(up) / np.linalg.norm(up))) < 1e-6:
        raise s.error("up", f"{describe(up)} is parallel to the view direction; choose another up")
    if kind == "pinhole":
        fov = s.number("fov_y_deg", 50.0, lo=0.0, hi=180.0, lo_open=True, hi_open=True)
    elif kind == "fisheye":
        fov = s.number("fov_deg", 180.0, lo=0.0, hi=360.0, lo_open=True)
    else:
        fov = 360.0
    width = s.number("width", 64, lo=1, hi=16384, integer=True)
    height = s.number("height", 48, lo=1, hi=16384, integer=True)
    near = s.number("near", 0.1, lo=0.0)
    far = s.number("far", None, lo=0.0, lo_open=True, allow_inf=True)
    if not far > near:
        raise s.error("far", f"{far:g} must exceed near ({near:g})")
    s.finish()
    return Camera(position=jnp.asarray(position, dt), look_at=jnp.asarray(look_at, dt), up=jnp.asarray(up, dt),
                  fov_deg=jnp.asarray(fov, dt), near_m=jnp.asarray(near, dt), far_m=jnp.asarray(far, dt),
                  width=width, height=height, kind=kind)


def _positional_light(s: Section, ch: _Channels, kind: str):
    dt = s.dtype
    position = jnp.asarray(s.vector3("position"), dt)
    intensity = ch.from_rgb(s.colour("intensity"))
    range_m = jnp.asarray(s.number("range", lo=0.0, lo_open=True), dt)
    if kind == "point":
        s.finish()
        return PointLight(position=position, intensity=intensity, range_m=range_m)
    axis = np.asarray(s.vector3("direction", nonzero=True))
    half_angle = s.number("half_angle_deg", lo=0.0, hi=90.0, lo_open=True, hi_open=True)
    s.finish()
    return SpotLight(position=position, axis=jnp.asarray(axis / np.linalg.norm(axis), dt),
                     cos_half_angle=jnp.asarray(math.cos(math.radians(half_angle)), dt), range_m=range_m,
                     intensity=intensity)


def _light(s: Section, ch: _Channels):
    kind = s.choice("kind", LIGHT_KINDS)
    if kind != "directional":
        return _positional_light(s, ch, kind)
    to_light = np.asarray(s.vector3("to_light", nonzero=True))
    to_light = to_light / np.linalg.norm(to_light)
    if "irradiance" in s.data:
        irradiance = ch.from_rgb(s.colour("irradiance"))
    else:
        s.normalised["irradiance"] = list(SUN_IRRADIANCE_RGB)
        irradiance = (ch.from_rgb(SUN_IRRADIANCE_RGB) if ch.wavelengths_nm is None else
                      jnp.asarray(spectral.solar_spectral_irradiance(ch.wavelengths_nm), s.dtype))
    radius = s.number("angular_radius_deg", None, lo=0.0, hi=90.0, lo_open=True, allow_inf=True) \
        if "angular_radius_deg" in s.data else None
    s.finish()
    return DirectionalLight(to_light=jnp.asarray(to_light, s.dtype), irradiance=irradiance,
                            angular_radius_rad=None if radius is None else jnp.asarray(math.radians(radius), s.dtype))


def _sky(s: Section, lights, wavelengths):
    s.choice("kind", ("hosek_wilkie",))
    turbidity = s.number("turbidity", 3.0, lo=1.0, hi=10.0)
    albedo = s.number("albedo", 0.1, lo=0.0, hi=1.0)
    scale = s.number("scale", 1.0, lo=0.0)
    s.finish()
    if not lights or lights[0].positional:
        raise s.error("kind", "a Hosek–Wilkie sky is lit by the sun: lights[0] must be a directional light")
    to_sun = np.asarray(lights[0].to_light, float)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, to_sun[2]))))
    if elevation < 0:
        raise s.error("kind", f"the Hosek–Wilkie sky is defined only for the sun above the horizon; "
                              f"lights[0].to_light is {elevation:.2f}° below it")
    resample = None if wavelengths is None else jnp.asarray(spectral_resampling(wavelengths), s.dtype)
    return HosekWilkieSky(turbidity=jnp.asarray(turbidity, s.dtype), albedo=jnp.asarray(albedo, s.dtype),
                          scale=jnp.asarray(scale, s.dtype), spectral_to_channels=resample)


def parse_render_options(s: Section) -> RenderOptions:
    samples = s.number("samples", 64, lo=1, hi=65536, integer=True)
    scattering = s.choice("scattering", SCATTERING_MODES, "single")
    supersample = s.number("supersample", 1, lo=1, hi=32, integer=True)
    jitter = s.choice("jitter", JITTER_MODES, "none")
    seed = s.number("seed", 0, lo=0, integer=True)
    frame = s.number("frame", 0, lo=0, integer=True)
    sp = s.section("spectral", None, nullable=True)
    wavelengths = 0
    if sp is not None:
        wavelengths = sp.number("wavelengths", 16, lo=3, hi=256, integer=True)
        sp.finish()
    chunk = s.number("chunk_rays", 0, lo=0, integer=True)
    clipping = s.boolean("interval_clipping", True)
    closed_form = s.boolean("closed_form", True)
    blur = s.section("blur", None, nullable=True)
    blur_sigma, blur_depth_sigma, blur_light_sigma = 0.0, 1.0, 0.0
    if blur is not None:
        blur_sigma = blur.number("sigma", 1.0, lo=0.0, hi=32.0, lo_open=True)
        blur_depth_sigma = blur.number("depth_sigma", 1.0, lo=0.0, lo_open=True)
        blur_light_sigma = blur.number("light_sigma", 0.0, lo=0.0)
        if blur_light_sigma > 0 and scattering != "single":
            # The guide models single scattering only: multiple scattering outside it would be zeroed.
            raise blur.error("light_sigma", 'demodulation by the light guide needs render.scattering "single"')
        blur.finish()
    multiple = _multiple_options(s.section("multiple", {}))
    s.finish()
    return RenderOptions(samples=samples, scattering=scattering, supersample=supersample, jitter=jitter,
                         seed=seed, frame=frame, spectral_wavelengths=wavelengths, chunk_rays=chunk,
                         interval_clipping=clipping, closed_form=closed_form, blur_sigma_px=blur_sigma,
                         blur_depth_sigma_m=blur_depth_sigma, blur_light_sigma=blur_light_sigma,
                         multiple=multiple)


def _grid(s: Section, default: int) -> int:
    """`render.multiple.grid`: 0 (chosen by the medium, `multiple.medium_grid`) or 2–128 voxels per axis."""
    grid = s.number("grid", default, lo=0, hi=128, integer=True)
    if grid == 1:
        raise s.error("grid", "1 is not a grid: 0 (chosen by the medium) or 2–128 voxels per axis")
    return grid


def _multiple_options(s: Section) -> MultipleOptions:
    defaults = MultipleOptions()
    options = MultipleOptions(
        method=s.choice("method", MULTIPLE_METHODS, defaults.method),
        orders=s.number("orders", defaults.orders, lo=0, hi=32, integer=True),
        grid=_grid(s, defaults.grid),
        neighbours=s.number("neighbours", defaults.neighbours, lo=0, integer=True),
        tolerance=s.number("tolerance", defaults.tolerance, lo=0.0, hi=1.0, lo_open=True),
        directions=s.number("directions", defaults.directions, lo=4, hi=4096, integer=True),
        tail=s.boolean("tail", defaults.tail))
    s.finish()
    return options


def _surface(s: Section, ch: _Channels):
    kind = s.choice("kind", GEOMETRY_KINDS)
    dt = s.dtype
    albedo = ch.from_rgb(s.colour("albedo", 0.3, hi=1.0))
    if kind == "ground":
        surface = Ground(height_m=_scalar(s, "height", 0.0), albedo=albedo)
    elif kind == "box":
        lo, hi = _box_bounds(s)
        surface = Box(box_min=jnp.asarray(lo, dt), box_max=jnp.asarray(hi, dt), albedo=albedo)
    else:
        origin = s.vector3("origin")
        size = s.raw("size")
        if not (isinstance(size, list) and len(size) == 2 and all(isinstance(x, (int, float)) and
                                                                 not isinstance(x, bool) for x in size)):
            raise s.error("size", f"expected [size_x, size_y] in metres, got {describe(size)}")
        if not all(math.isfinite(x) and x > 0 for x in size):
            raise s.error("size", f"{describe(size)}: both sizes must be finite and > 0")
        s.normalised["size"] = [float(x) for x in size]
        # (ny, nx): row j at y0 + j·size_y/(ny − 1); its shape is static (a new shape recompiles).
        heights = s.array("heights", ndim=2)
        if min(heights.shape) < 2:
            raise s.error("heights", f"needs at least 2×2 values (a grid of cells), got shape {heights.shape}")
        surface = Heightfield(origin=jnp.asarray(origin, dt), size=jnp.asarray(size, dt),
                              heights=jnp.asarray(heights, dt), albedo=albedo)
    s.finish()
    return surface


_MEDIUM_PARSERS = {"box_fog": _box_fog, "grid_fog": _grid_fog, "height_fog": _height_fog,
                   "earth_atmosphere": _earth_atmosphere}


def _warn_unserved_lights(media, lights, options):
    """A warning for each positional light whose multiple scattering in a height fog is left out."""
    for i, k in unserved_lights(media, lights, options):
        kind = lights[k].kind
        warnings.warn(f"render.multiple.method: lights[{k}] ({kind}) adds no multiple scattering in media[{i}] "
                      f"(height_fog) with {options.method!r}, only single: the \"segmented\" method computes it "
                      f"(docs/multiple_scattering.md)", stacklevel=4)


def _warn_out_of_range(media, options):
    """A warning for each bounded medium outside the range where the segmented method is accurate."""
    for message in range_warnings(media, options):
        warnings.warn(f"render.multiple: {message}", stacklevel=4)


def parse_scene(document: dict, dtype=jnp.float32, base_dir=None) -> Scene:
    """Validate a scene document and build the `Scene` (raises `SceneError` naming the key path).

    `base_dir`: the folder that relative file paths in the document (.npy arrays) are relative to, normally
    the scene file's; None: the working directory.
    """
    root = Section(copy.deepcopy(document), "", dtype, base_dir)
    render_section = root.section("render", {})
    options = parse_render_options(render_section)
    wavelengths = spectral.wavelengths_nm(options.spectral_wavelengths) if options.spectral_wavelengths else None
    ch = _Channels(wavelengths, dtype)

    camera_section = root.section("camera")
    camera = _camera(camera_section)

    media, kinds = [], []
    for s in root.items("media", min_length=1):
        kind = s.choice("kind", MEDIUM_KINDS)
        media.append(_MEDIUM_PARSERS[kind](s, ch))
        kinds.append(kind)
        s.finish()
    if kinds.count("earth_atmosphere") > 1:
        raise SceneError("media: at most one earth_atmosphere per scene")
    # A `time` section sets the sun (the first directional light's to_light) before the lights are read.
    time_section = root.section("time", None, nullable=True)
    clock = None if time_section is None else solar.parse_time_section(time_section)
    if clock is not None:
        solar.set_sun_in_document(root.data, clock)
    lights, resolutions = [], []
    for s in root.items("lights", min_length=1):
        resolution = s.number("shadow_map_resolution", DEFAULT_SHADOW_MAP_RESOLUTION, lo=0, hi=8192, integer=True)
        if 0 < resolution < 8:
            raise s.error("shadow_map_resolution", f"{resolution} is below 8 texels (0: the light casts no shadows)")
        resolutions.append(resolution)
        lights.append(_light(s, ch))
    geometry = tuple(_surface(s, ch) for s in root.items("geometry", []))
    # `render.multiple.orders: 0` becomes a static number per medium (and per positional light in a height
    # fog, `multiple_segmented.region_box`), from the scene's values now (only under multiple scattering: a
    # single-scattering render's compiled structure does not depend on values).
    if options.scattering == "multiple":
        options = replace(options, multiple=resolve_orders(options.multiple, media, lights, geometry))
    # A resolution of 0 turns the light's shadows off: no map, no lookups, surfaces unshadowed from it.
    casters = tuple(shadow_casters(light, geometry) if resolution else ()
                    for light, resolution in zip(lights, resolutions))
    sky_section = root.section("sky", None, nullable=True)
    sky = None if sky_section is None else _sky(sky_section, lights, wavelengths)
    composite_section = root.section("composite", None, nullable=True)
    composite = None if composite_section is None else \
        parse_composite(composite_section, lights, camera, clock, dtype)
    root.finish()
    if options.scattering == "multiple":  # said once the scene is known to load
        _warn_unserved_lights(media, lights, options.multiple)
        _warn_out_of_range(media, options.multiple)
    to_rgb = None if wavelengths is None else jnp.asarray(spectral.spectral_to_linear_srgb(wavelengths), dtype)
    return Scene(camera=camera, media=tuple(media), lights=tuple(lights), options=options,
                 channels_to_rgb=to_rgb, sky=sky, document=root.normalised, geometry=geometry,
                 shadow_casters=casters, shadow_map_resolutions=tuple(resolutions), composite=composite)


def read_scene_document(path: str | os.PathLike) -> dict:
    """Read a scene file's JSON, with one-line errors naming the file."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise SceneError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as e:
        raise SceneError(f"{path}: invalid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    if not isinstance(document, dict):
        raise SceneError(f"{path}: a scene file holds a JSON object")
    return document


def load_scene(source, dtype=jnp.float32, base_dir=None) -> Scene:
    """A `Scene` from a file path or a scene dict. `dtype` sets the precision of every traced number.

    Relative .npy paths in a scene file are relative to its folder; in a dict, to `base_dir` (default: the
    working directory). Errors raise `SceneError` (a `ValueError`) with one line; for a file, prefixed with
    its path.
    """
    if isinstance(source, dict):
        return parse_scene(source, dtype, base_dir)
    document = read_scene_document(source)
    try:
        return parse_scene(document, dtype, os.path.dirname(os.path.abspath(source)))
    except SceneError as e:
        raise SceneError(f"{source}: {e}") from None


def with_render_options(scene: Scene, **overrides) -> Scene:
    """The scene with `render.*` keys replaced (e.g. `samples=256`), validated like the file's."""
    if not overrides:
        return scene
    if "spectral" in overrides:
        raise SceneError("spectral: set render.spectral in the scene (it changes the channels of every medium)")
    document = dict((scene.document or {}).get("render", {}))
    document.update(overrides)
    document.pop("spectral", None)
    options = parse_render_options(Section(document, "render"))
    options = replace(options, spectral_wavelengths=scene.options.spectral_wavelengths)
    if options.scattering == "multiple":
        loaded = scene.options.multiple
        if (scene.options.scattering == "multiple"
                and replace(options.multiple, resolved=loaded.resolved,
                            resolved_regions=loaded.resolved_regions) == loaded):
            # The same multiple-scattering options: keep the orders chosen at load time, so that a fit
            # calling render(scene_with_new_beta, samples=...) does not re-choose them and recompile.
            options = replace(options, multiple=loaded)
        else:
            options = replace(options, multiple=resolve_orders(options.multiple, scene.media, scene.lights,
                                                               scene.geometry))
        if scene.options.scattering != "multiple" or options.multiple.method != loaded.method:
            _warn_unserved_lights(scene.media, scene.lights, options.multiple)
    # The document keeps the overrides, so that a second call adds to them instead of undoing the first.
    rendered = None if scene.document is None else {
        **scene.document, "render": {**scene.document.get("render", {}), **overrides}}
    return dataclasses.replace(scene, options=options, document=rendered)
