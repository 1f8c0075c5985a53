"""Image input and output at the edges of the renderer.

Nothing here is traced by JAX: every function accepts NumPy or JAX arrays and
converts them with `np.asarray`.

**OpenEXR output.** [`write_exr`][] stores one render as a single-part,
scanline, ZIP-compressed OpenEXR file with 32-bit float channels:

| Channel   | Content                                                 | Units                    |
|-----------|---------------------------------------------------------|--------------------------|
| `R, G, B` | linear radiance                                         | W m^-2 sr^-1 per channel |
| `A`       | transmittance of the view ray                           | dimensionless, in [0, 1] |
| `Z`       | depth along the view ray; `+inf` if it leaves the scene | m                        |

Extra metadata (version, scene hash, units, ...) goes in string attributes of
the EXR header. Files are written atomically: to a temporary file in the target
directory, then renamed onto the target, so a failed write leaves neither a
partial file nor a damaged older file.

**Display output.** [`to_srgb8`][] / [`write_png`][] scale the radiance by an
exposure (by default [`auto_exposure`][]: the log-average luminance maps to
middle grey, Reinhard et al. 2002), apply the ACES filmic tone-map curve fit of
Narkowicz (2015) ([`tonemap`][]), then sRGB-encode and quantise to 8 bits.

**References.**

- K. Narkowicz, "ACES Filmic Tone Mapping Curve", 2015,
  <https://knarkowicz.wordpress.com/2016/01/06/aces-filmic-tone-mapping-curve/>.
- E. Reinhard, M. Stark, P. Shirley, J. Ferwerda, "Photographic Tone
  Reproduction for Digital Images", SIGGRAPH 2002.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "write_exr",
    "read_exr",
    "tonemap",
    "auto_exposure",
    "to_srgb8",
    "write_png",
    "read_image",
]

PathLike = str | os.PathLike[str]

# Rec. 709 / sRGB luminance weights.
_LUMA = np.array([0.2126, 0.7152, 0.0722])
# First four bytes of every OpenEXR file.
_EXR_MAGIC = b"\x76\x2f\x31\x01"
# Header attributes managed by OpenEXR itself; user attributes may not use them.
_RESERVED_ATTRIBUTES = frozenset(
    {
        "channels",
        "chunkCount",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "name",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "tiles",
        "type",
        "version",
    }
)
_PNG_SUFFIXES = frozenset({".png"})
_JPEG_SUFFIXES = frozenset({".jpg", ".jpeg"})


def _one_line(exc: BaseException) -> str:
    """A one-line description of `exc`."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _default_file_mode() -> int:
    """The mode a newly created file would get: 0o666 minus the umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write(path: PathLike, suffix: str, writer: Callable[[str], None]) -> None:
    """Call `writer(tmp_path)` on a temporary file next to `path`, then rename it
    onto `path`. On any failure the temporary file is removed and `path` is left
    as it was."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(
        dir=directory, prefix="." + os.path.basename(path) + ".", suffix=suffix
    )
    try:
        os.close(fd)
        writer(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        if os.path.exists(path):
            mode = os.stat(path).st_mode & 0o7777
        else:
            mode = _default_file_mode()
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise


def _as_real_array(name: str, x: ArrayLike) -> np.ndarray:
    a = np.asarray(x)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
            or a.dtype == np.bool_):
        raise ValueError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    return a


def _check_radiance(radiance: ArrayLike) -> np.ndarray:
    r = _as_real_array("radiance", radiance)
    if r.ndim != 3 or r.shape[-1] != 3:
        raise ValueError(f"radiance must have shape (H, W, 3), got {r.shape}")
    if r.shape[0] == 0 or r.shape[1] == 0:
        raise ValueError(f"radiance must have a non-empty image, got shape {r.shape}")
    return r


def write_exr(
    path: PathLike,
    radiance: ArrayLike,
    transmittance: ArrayLike | None,
    depth: ArrayLike | None,
    header: Mapping[str, str] | None = None,
) -> None:
    """Write a render as an OpenEXR file with float32 channels R, G, B, A, Z.

    The file is ZIP-compressed and written atomically (temporary file in the same
    directory, then `os.replace`); on failure no partial file is left and an
    existing file at `path` is untouched.

    **Arguments:**

    - `path`: output file name.
    - `radiance`: linear radiance, shape `(H, W, 3)`, stored as `R, G, B`.
    - `transmittance`: shape `(H, W)`, stored as `A`; `None` to omit it.
    - `depth`: depth in metres, shape `(H, W)`, stored as `Z`; may contain
        `+inf`. `None` to omit it.
    - `header`: extra string attributes for the EXR header, e.g.
        `{"scene_sha256": ..., "depth_units": "m"}`.

    **Returns:**

    Nothing.

    **Raises:**

    `ValueError` for inputs of the wrong shape or type, or header attributes
    that are not `str -> str` or clash with OpenEXR's own attributes; `OSError`
    if the file cannot be written.
    """
    rad = _check_radiance(radiance)
    height, width = rad.shape[:2]
    channels: dict[str, np.ndarray] = {
        c: np.ascontiguousarray(rad[..., i], dtype=np.float32)
        for i, c in enumerate("RGB")
    }
    for channel, name, value in (("A", "transmittance", transmittance), ("Z", "depth", depth)):
        if value is None:
            continue
        v = _as_real_array(name, value)
        if v.shape != (height, width):
            raise ValueError(
                f"{name} must have shape {(height, width)} to match radiance, got {v.shape}"
            )
        channels[channel] = np.ascontiguousarray(v, dtype=np.float32)

    import OpenEXR

    exr_header: dict[str, Any] = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
    }
    for key, value in (header or {}).items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"header keys must be non-empty strings, got {key!r}")
        if not isinstance(value, str):
            raise ValueError(
                f"header value for {key!r} must be a str, got {type(value).__name__}"
            )
        if key in _RESERVED_ATTRIBUTES:
            raise ValueError(f"header key {key!r} is reserved by OpenEXR")
        exr_header[key] = value

    def writer(tmp: str) -> None:
        try:
            OpenEXR.File(exr_header, channels).write(tmp)
        except RuntimeError as e:
            raise OSError(f"{os.fspath(path)}: cannot write EXR: {_one_line(e)}") from e

    atomic_write(path, ".exr", writer)


def _read_exr_channels(path: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    import OpenEXR

    try:
        with open(path, "rb") as f:
            magic = f.read(4)
    except OSError as e:
        raise ValueError(f"{path}: cannot open file: {_one_line(e)}") from None
    if magic != _EXR_MAGIC:
        raise ValueError(f"{path}: not an OpenEXR file")
    try:
        exr = OpenEXR.File(path, separate_channels=True)
        # A file with a valid header but damaged pixel data opens with zero
        # parts; the accessors then raise.
        if not exr.parts:
            raise ValueError("no readable image part")
        header = dict(exr.header())
        channels = {name: ch.pixels for name, ch in exr.channels().items()}
    except Exception as e:
        raise ValueError(f"{path}: corrupt or unreadable OpenEXR file: {_one_line(e)}") from None
    return channels, header


def read_exr(path: PathLike) -> dict[str, Any]:
    """Read an OpenEXR file (first part) written by [`write_exr`][] or by other tools.

    Channels `R, G, B` are required (also accepted as an interleaved `RGB` /
    `RGBA` channel); `A` and `Z` are optional. Half or integer channels are
    converted to float32.

    **Arguments:**

    - `path`: the EXR file.

    **Returns:**

    A dict with keys

    - `"radiance"`: `(H, W, 3)` float32;
    - `"transmittance"`: `(H, W)` float32 from channel `A`, or `None`;
    - `"depth"`: `(H, W)` float32 from channel `Z`, or `None`;
    - `"header"`: dict of the header's string attributes.

    **Raises:**

    `ValueError` naming `path` if the file is missing, not an EXR file, corrupt,
    or lacks `R, G, B` channels.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    channels, header = _read_exr_channels(path)

    def plane(name: str) -> np.ndarray | None:
        if name in channels:
            return channels[name]
        for group in ("RGBA", "RGB"):  # interleaved form of the 3.x API
            if name in group and group in channels:
                return channels[group][..., group.index(name)]
        return None

    planes = {c: plane(c) for c in "RGBAZ"}
    missing = [c for c in "RGB" if planes[c] is None]
    if missing:
        raise ValueError(
            f"{path}: missing channel(s) {', '.join(missing)}; "
            f"found {', '.join(sorted(channels)) or 'none'}"
        )
    shape = np.shape(planes["R"])
    out: dict[str, np.ndarray | None] = {}
    for c, p in planes.items():
        if p is None:
            out[c] = None
            continue
        a = np.asarray(p)
        if a.shape != shape or a.ndim != 2 or a.dtype.kind not in "fiub":
            raise ValueError(
                f"{path}: channel {c} has unsupported layout (shape {a.shape}, dtype {a.dtype})"
            )
        out[c] = a.astype(np.float32, copy=False)
    radiance = np.stack([out["R"], out["G"], out["B"]], axis=-1)
    return {
        "radiance": radiance,
        "transmittance": out["A"],
        "depth": out["Z"],
        "header": {k: v for k, v in header.items() if isinstance(k, str) and isinstance(v, str)},
    }


def tonemap(radiance: ArrayLike, exposure: float = 1.0) -> np.ndarray:
    r"""ACES filmic tone-map (curve fit of Narkowicz 2015).

    With $x = \max(0, \text{exposure} \cdot \text{radiance})$, per channel,

    $$y = \operatorname{clip}\left(
        \frac{x\,(2.51x + 0.03)}{x\,(2.43x + 0.59) + 0.14}, 0, 1\right).$$

    The curve is increasing for $x \ge 0$, $y(0) = 0$, and it saturates at 1
    for $x \gtrsim 7.24$. Negative inputs are clamped to 0 *before* the curve
    (the rational fit is not monotone for $x < 0$); NaN maps to 0 and $+\infty$
    to 1.

    Reference: K. Narkowicz, "ACES Filmic Tone Mapping Curve" (2015),
    <https://knarkowicz.wordpress.com/2016/01/06/aces-filmic-tone-mapping-curve/>.

    **Arguments:**

    - `radiance`: linear radiance, any shape.
    - `exposure`: scale applied before the curve.

    **Returns:**

    Display-linear float32 values in `[0, 1]`, same shape as `radiance`.
    """
    exposure = float(exposure)
    if not (np.isfinite(exposure) and exposure >= 0.0):
        raise ValueError(f"exposure must be finite and non-negative, got {exposure}")
    x = np.asarray(radiance, dtype=np.float32) * np.float32(exposure)
    # Clamp into the monotone, finite range of the fit; beyond 1e4 the output is 1.
    x = np.clip(np.nan_to_num(x, nan=0.0, posinf=1e4, neginf=0.0), 0.0, 1e4)
    y = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
    return np.clip(y, 0.0, 1.0).astype(np.float32, copy=False)


def auto_exposure(radiance: ArrayLike, key: float = 0.18) -> float:
    r"""Exposure that maps the log-average luminance to `key` (Reinhard et al. 2002).

    With Rec. 709 luminance $L = 0.2126R + 0.7152G + 0.0722B$ over the finite
    pixels brighter than $10^{-3} L_{99}$ ($L_{99}$ the 99th percentile, so that a sun's disk in
    view does not set the threshold), the log-average is
    $\bar L = \exp(\operatorname{mean}\log L)$ and the exposure is $\text{key} / \bar L$.
    Leaving out the (nearly) black pixels — the empty space around a fog box,
    the night around a lamp — keeps them from over-exposing what is lit; the
    threshold relative to the maximum makes the result scale-invariant:
    `auto_exposure(c * x) == auto_exposure(x) / c`.

    **Arguments:**

    - `radiance`: linear radiance, shape `(..., 3)`.
    - `key`: target (middle grey) value, 0.18 by default.

    **Returns:**

    The exposure as a Python float; 1.0 if there is no finite positive
    luminance (a black image).
    """
    r = np.asarray(radiance, dtype=np.float64)
    if r.ndim < 1 or r.shape[-1] != 3:
        raise ValueError(f"radiance must have shape (..., 3), got {r.shape}")
    lum = r @ _LUMA
    lum = lum[np.isfinite(lum)]
    lum = np.maximum(lum, 0.0)
    if lum.size == 0 or not np.max(lum) > 0.0:
        return 1.0
    lit = lum[lum > 1e-3 * float(np.percentile(lum, 99))]
    if lit.size == 0:  # fewer than 1% of the pixels are lit
        lit = lum[lum > 0]
    log_average = float(np.exp(np.mean(np.log(lit))))
    return float(key) / log_average


def to_srgb8(radiance: ArrayLike, exposure: float | None = None) -> np.ndarray:
    """Tone-map linear radiance to an 8-bit sRGB image.

    Exposure (or [`auto_exposure`][] when `None`), [`tonemap`][], sRGB encoding
    (IEC 61966-2-1, via colour-science) and rounding to `uint8`.

    **Arguments:**

    - `radiance`: linear radiance, shape `(H, W, 3)`.
    - `exposure`: scale applied before the tone-map; `None` for automatic.

    **Returns:**

    `uint8` array of shape `(H, W, 3)`.
    """
    import colour

    rad = _check_radiance(radiance)
    if exposure is None:
        exposure = auto_exposure(rad)
    display = tonemap(rad, exposure)
    encoded = np.asarray(colour.cctf_encoding(display, function="sRGB"))
    return np.clip(np.rint(encoded * 255.0), 0, 255).astype(np.uint8)


def write_png(path: PathLike, radiance: ArrayLike, exposure: float | None = None) -> None:
    """Write radiance as an 8-bit sRGB PNG (see [`to_srgb8`][]), atomically.

    **Arguments:**

    - `path`: output file name.
    - `radiance`: linear radiance, shape `(H, W, 3)`.
    - `exposure`: scale applied before the tone-map; `None` for automatic.

    **Returns:**

    Nothing.
    """
    write_srgb8_png(path, to_srgb8(radiance, exposure))


def write_srgb8_png(path: PathLike, image: np.ndarray) -> None:
    """Write an already tone-mapped 8-bit sRGB image `(H, W, 3)` as a PNG, atomically."""
    import imageio.v3 as iio

    def writer(tmp: str) -> None:
        iio.imwrite(tmp, image, plugin="pillow", extension=".png")

    atomic_write(path, ".png", writer)


def read_image(path: PathLike) -> np.ndarray:
    """Read an image as linear RGB.

    `.exr` files go through [`read_exr`][] (radiance only). PNG and JPEG files
    are read with imageio, scaled to `[0, 1]` and decoded from sRGB to linear
    (colour-science); an alpha channel is dropped and grayscale is broadcast
    to three channels.

    **Arguments:**

    - `path`: an `.exr`, `.png`, `.jpg` or `.jpeg` file.

    **Returns:**

    float32 array of shape `(H, W, 3)`, linear.

    **Raises:**

    `ValueError` naming `path` if the file is missing, unreadable, corrupt or of
    an unsupported format.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"{path}: no such file")
    suffix = os.path.splitext(path)[1].lower()
    if suffix == ".exr":
        return read_exr(path)["radiance"]
    if suffix not in _PNG_SUFFIXES | _JPEG_SUFFIXES:
        raise ValueError(f"{path}: unsupported image format {suffix or '(no suffix)'!r}")

    import colour
    import imageio.v3 as iio

    try:
        pixels = np.asarray(iio.imread(path, index=0, plugin="pillow"))
    except Exception as e:
        raise ValueError(f"{path}: cannot read image: {_one_line(e)}") from None
    if pixels.dtype == np.bool_:
        values = pixels.astype(np.float64)
    elif pixels.dtype in (np.uint8, np.uint16):
        values = pixels.astype(np.float64) / np.iinfo(pixels.dtype).max
    else:
        raise ValueError(f"{path}: unsupported pixel type {pixels.dtype}")
    if values.ndim == 2:
        values = values[..., None]
    if values.ndim != 3 or values.shape[-1] not in (1, 2, 3, 4):
        raise ValueError(f"{path}: unsupported image shape {pixels.shape}")
    if values.shape[-1] in (2, 4):  # drop alpha
        values = values[..., :-1]
    if values.shape[-1] == 1:
        values = np.broadcast_to(values, values.shape[:2] + (3,))
    linear = np.asarray(colour.cctf_decoding(values, function="sRGB"))
    return np.ascontiguousarray(linear, dtype=np.float32)
