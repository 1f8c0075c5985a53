"""Tests of scatter_jax.io (EXR/PNG output, tone-map, exposure)."""

from __future__ import annotations

import os
from pathlib import Path

import colour
import imageio.v3 as iio
import numpy as np
import OpenEXR
import pytest

from scatter_jax import io

H, W = 6, 7


def _render(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    radiance = rng.lognormal(-1.0, 1.5, size=(H, W, 3)).astype(np.float32)
    transmittance = rng.uniform(0.0, 1.0, size=(H, W)).astype(np.float32)
    depth = rng.uniform(1.0, 1e5, size=(H, W)).astype(np.float32)
    depth[0, 0] = np.inf
    depth[2, 3] = np.inf
    return radiance, transmittance, depth


HEADER = {
    "scatter_jax_version": "0.1.0",
    "scene_sha256": "ab" * 32,
    "radiance_units": "W m^-2 sr^-1 per channel",
    "depth_units": "m",
}


# --------------------------------------------------------------------------- EXR


def test_exr_round_trip_exact(tmp_path: Path) -> None:
    radiance, transmittance, depth = _render()
    path = tmp_path / "render.exr"
    io.write_exr(path, radiance, transmittance, depth, header=HEADER)
    out = io.read_exr(path)
    assert out["radiance"].dtype == np.float32
    assert out["radiance"].shape == (H, W, 3)
    np.testing.assert_array_equal(out["radiance"], radiance)
    np.testing.assert_array_equal(out["transmittance"], transmittance)
    np.testing.assert_array_equal(out["depth"], depth)
    assert np.isposinf(out["depth"][0, 0]) and np.isposinf(out["depth"][2, 3])
    for key, value in HEADER.items():
        assert out["header"][key] == value
    assert all(isinstance(v, str) for v in out["header"].values())
    assert sorted(os.listdir(tmp_path)) == ["render.exr"]


def test_exr_file_layout(tmp_path: Path) -> None:
    """Channel names, FLOAT type and ZIP compression as seen by OpenEXR itself."""
    radiance, transmittance, depth = _render()
    path = tmp_path / "render.exr"
    io.write_exr(str(path), radiance.astype(np.float64), transmittance, depth)
    f = OpenEXR.File(str(path), separate_channels=True)
    channels = f.channels()
    assert sorted(channels) == ["A", "B", "G", "R", "Z"]
    assert all(ch.type() == OpenEXR.FLOAT for ch in channels.values())
    assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION


def test_exr_accepts_jax_arrays(tmp_path: Path) -> None:
    jnp = pytest.importorskip("jax.numpy")
    radiance, transmittance, depth = _render()
    path = tmp_path / "render.exr"
    io.write_exr(path, jnp.asarray(radiance), jnp.asarray(transmittance), jnp.asarray(depth))
    np.testing.assert_array_equal(io.read_exr(path)["radiance"], radiance)


def test_read_exr_rgb_only(tmp_path: Path) -> None:
    radiance, _, _ = _render()
    path = tmp_path / "rgb.exr"
    OpenEXR.File({}, {c: radiance[..., i].copy() for i, c in enumerate("RGB")}).write(str(path))
    out = io.read_exr(path)
    np.testing.assert_array_equal(out["radiance"], radiance)
    assert out["transmittance"] is None
    assert out["depth"] is None
    np.testing.assert_array_equal(io.read_image(path), radiance)


def test_read_exr_interleaved_and_half(tmp_path: Path) -> None:
    radiance, _, _ = _render()
    path = tmp_path / "half.exr"
    OpenEXR.File({}, {"RGB": radiance.astype(np.float16)}).write(str(path))
    out = io.read_exr(path)
    assert out["radiance"].dtype == np.float32
    np.testing.assert_array_equal(out["radiance"], radiance.astype(np.float16).astype(np.float32))


def test_read_exr_missing_rgb(tmp_path: Path) -> None:
    path = tmp_path / "depth_only.exr"
    OpenEXR.File({}, {"Z": np.ones((H, W), np.float32)}).write(str(path))
    with pytest.raises(ValueError, match="missing channel") as info:
        io.read_exr(path)
    assert str(path) in str(info.value)


def test_read_exr_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "corrupt.exr"
    path.write_bytes(np.random.default_rng(1).bytes(1000))
    with pytest.raises(ValueError) as info:
        io.read_exr(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_read_exr_truncated(tmp_path: Path) -> None:
    radiance, transmittance, depth = _render()
    good = tmp_path / "good.exr"
    io.write_exr(good, radiance, transmittance, depth)
    data = good.read_bytes()
    for n in (len(data) - 10, len(data) // 2, 10):
        path = tmp_path / f"truncated_{n}.exr"
        path.write_bytes(data[:n])
        with pytest.raises(ValueError) as info:
            io.read_exr(path)
        assert str(path) in str(info.value)
        assert "\n" not in str(info.value)


def test_read_exr_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.exr"
    with pytest.raises(ValueError, match="nope.exr"):
        io.read_exr(path)


@pytest.mark.parametrize(
    "bad",
    [
        dict(radiance=np.zeros((H, W, 4))),
        dict(radiance=np.zeros((H, W))),
        dict(transmittance=np.zeros((H, W + 1))),
        dict(depth=np.zeros((H + 1, W))),
        dict(header={"compression": "none"}),
        dict(header={"answer": 42}),
    ],
    ids=["rgba", "2d", "transmittance", "depth", "reserved-key", "non-str-value"],
)
def test_write_exr_invalid_leaves_target_untouched(tmp_path: Path, bad: dict) -> None:
    radiance, transmittance, depth = _render()
    path = tmp_path / "render.exr"
    io.write_exr(path, radiance, transmittance, depth)
    before = path.read_bytes()
    args = dict(radiance=radiance, transmittance=transmittance, depth=depth, header=None)
    args.update(bad)
    with pytest.raises(ValueError) as info:
        io.write_exr(path, **args)
    assert "\n" not in str(info.value)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["render.exr"]


def test_write_exr_invalid_creates_nothing(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="radiance"):
        io.write_exr(tmp_path / "x.exr", np.zeros((H, W, 2)), None, None)
    assert os.listdir(tmp_path) == []


def test_write_exr_missing_directory(tmp_path: Path) -> None:
    radiance, transmittance, depth = _render()
    with pytest.raises(OSError):
        io.write_exr(tmp_path / "missing" / "x.exr", radiance, transmittance, depth)
    assert os.listdir(tmp_path) == []


def test_write_exr_failure_during_write_cleans_up(tmp_path: Path, monkeypatch) -> None:
    radiance, transmittance, depth = _render()
    path = tmp_path / "render.exr"
    io.write_exr(path, radiance, transmittance, depth)
    before = path.read_bytes()

    class Boom(Exception):
        pass

    def fail(*args, **kwargs):
        raise Boom

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(Boom):
        io.write_exr(path, 2 * radiance, transmittance, depth)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["render.exr"]


def test_write_exr_onto_directory_cleans_up(tmp_path: Path) -> None:
    radiance, transmittance, depth = _render()
    target = tmp_path / "adir.exr"
    target.mkdir()
    with pytest.raises(OSError):
        io.write_exr(target, radiance, transmittance, depth)
    assert target.is_dir()
    assert sorted(os.listdir(tmp_path)) == ["adir.exr"]


# --------------------------------------------------------------------------- tone-map


def test_tonemap_monotone_and_bounded() -> None:
    x = np.concatenate([[0.0], np.logspace(-6, 4, 2001)])
    y = io.tonemap(x)
    assert y.dtype == np.float32
    assert y[0] == 0.0
    assert np.all(np.diff(y) >= 0)
    assert np.all((y >= 0) & (y <= 1))
    assert y[-1] == 1.0


def test_tonemap_formula_and_exposure() -> None:
    x = np.array([0.01, 0.18, 0.5, 1.0, 3.0])
    ref = np.clip(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0, 1)
    np.testing.assert_allclose(io.tonemap(x), ref, rtol=1e-6)
    np.testing.assert_allclose(io.tonemap(x / 4, exposure=4.0), ref, rtol=1e-6)


def test_tonemap_edge_values() -> None:
    y = io.tonemap(np.array([0.0, -1.0, -0.2, np.nan, np.inf, -np.inf]))
    np.testing.assert_array_equal(y, [0, 0, 0, 0, 1, 0])
    with pytest.raises(ValueError):
        io.tonemap(np.ones(3), exposure=-1.0)


# --------------------------------------------------------------------------- exposure


@pytest.mark.parametrize("lum", [1e-4, 0.5, 3.0, 2e4])
@pytest.mark.parametrize("key", [0.18, 0.5])
def test_auto_exposure_constant(lum: float, key: float) -> None:
    radiance = np.full((H, W, 3), lum)
    e = io.auto_exposure(radiance, key=key)
    assert isinstance(e, float)
    np.testing.assert_allclose(e, key / lum, rtol=1e-5)


def test_auto_exposure_coloured_constant_and_nonfinite() -> None:
    rgb = np.array([0.3, 0.6, 0.9])
    lum = 0.2126 * 0.3 + 0.7152 * 0.6 + 0.0722 * 0.9
    radiance = np.broadcast_to(rgb, (H, W, 3)).copy()
    radiance[0, 0] = np.nan
    radiance[1, 1, 2] = np.inf
    np.testing.assert_allclose(io.auto_exposure(radiance), 0.18 / lum, rtol=1e-5)


def test_auto_exposure_black() -> None:
    assert io.auto_exposure(np.zeros((H, W, 3))) == 1.0
    assert io.auto_exposure(np.full((H, W, 3), np.nan)) == 1.0


# --------------------------------------------------------------------------- sRGB / PNG


def test_to_srgb8_dtype_shape() -> None:
    radiance, _, _ = _render()
    image = io.to_srgb8(radiance)
    assert image.dtype == np.uint8
    assert image.shape == (H, W, 3)
    assert io.to_srgb8(np.zeros((H, W, 3))).max() == 0
    assert io.to_srgb8(np.full((H, W, 3), 1e6), exposure=1.0).min() == 255
    with pytest.raises(ValueError):
        io.to_srgb8(np.zeros((H, W)))


def test_png_round_trip(tmp_path: Path) -> None:
    radiance, _, _ = _render()
    exposure = 0.7
    path = tmp_path / "render.png"
    io.write_png(path, radiance, exposure=exposure)
    assert sorted(os.listdir(tmp_path)) == ["render.png"]
    assert iio.imread(path).dtype == np.uint8
    back = io.read_image(path)
    assert back.dtype == np.float32 and back.shape == (H, W, 3)
    expected = io.tonemap(radiance, exposure)
    # Within half a quantisation step in the encoded domain ...
    encode = lambda x: np.asarray(colour.cctf_encoding(x, function="sRGB"))  # noqa: E731
    np.testing.assert_allclose(encode(back), encode(expected), atol=0.5 / 255 + 1e-6)
    # ... which is at most ~2.3 * 0.5/255 in the linear domain.
    np.testing.assert_allclose(back, expected, atol=2.3 * 0.5 / 255)


def test_png_auto_exposure_default(tmp_path: Path) -> None:
    radiance, _, _ = _render()
    path = tmp_path / "auto.png"
    io.write_png(path, radiance)
    expected = io.to_srgb8(radiance, io.auto_exposure(radiance))
    np.testing.assert_array_equal(iio.imread(path), expected)


def test_write_png_failure_leaves_target(tmp_path: Path) -> None:
    path = tmp_path / "render.png"
    io.write_png(path, np.ones((H, W, 3)))
    before = path.read_bytes()
    with pytest.raises(ValueError):
        io.write_png(path, np.ones((H, W, 4)))
    with pytest.raises(OSError):
        io.write_png(tmp_path / "missing" / "x.png", np.ones((H, W, 3)))
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["render.png"]


# --------------------------------------------------------------------------- read_image


def test_read_image_gray_and_alpha(tmp_path: Path) -> None:
    gray = np.arange(H * W, dtype=np.uint8).reshape(H, W) * 5
    iio.imwrite(tmp_path / "gray.png", gray)
    out = io.read_image(tmp_path / "gray.png")
    assert out.shape == (H, W, 3)
    expected = np.asarray(colour.cctf_decoding(gray / 255.0, function="sRGB"))
    for c in range(3):
        np.testing.assert_allclose(out[..., c], expected, rtol=1e-6, atol=1e-7)

    rgba = np.dstack([np.full((H, W, 3), 128, np.uint8), np.full((H, W), 7, np.uint8)])
    iio.imwrite(tmp_path / "rgba.png", rgba)
    out = io.read_image(tmp_path / "rgba.png")
    assert out.shape == (H, W, 3)
    np.testing.assert_allclose(out, colour.cctf_decoding(128 / 255, function="sRGB"), rtol=1e-6)


def test_read_image_jpeg(tmp_path: Path) -> None:
    iio.imwrite(tmp_path / "x.jpg", np.full((8, 8, 3), 200, np.uint8))
    out = io.read_image(tmp_path / "x.jpg")
    assert out.shape == (8, 8, 3)
    np.testing.assert_allclose(out, colour.cctf_decoding(200 / 255, function="sRGB"), atol=0.02)


@pytest.mark.parametrize("name", ["corrupt.png", "corrupt.jpg", "corrupt.exr", "empty.png"])
def test_read_image_corrupt(tmp_path: Path, name: str) -> None:
    path = tmp_path / name
    if name.startswith("corrupt"):
        header = b"\x89PNG\r\n\x1a\n" if name.endswith(".png") else b""
        path.write_bytes(header + np.random.default_rng(2).bytes(500))
    else:
        path.write_bytes(b"")
    with pytest.raises(ValueError) as info:
        io.read_image(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_read_image_unsupported_and_missing(tmp_path: Path) -> None:
    path = tmp_path / "notes.txt"
    path.write_text("hello")
    with pytest.raises(ValueError, match="unsupported"):
        io.read_image(path)
    with pytest.raises(ValueError, match="missing.png"):
        io.read_image(tmp_path / "missing.png")


def test_written_file_mode_follows_umask(tmp_path: Path) -> None:
    umask = os.umask(0o022)
    try:
        io.write_png(tmp_path / "a.png", np.ones((H, W, 3)))
        io.write_exr(tmp_path / "a.exr", np.ones((H, W, 3)), None, None)
    finally:
        os.umask(umask)
    for name in ("a.png", "a.exr"):
        assert (tmp_path / name).stat().st_mode & 0o777 == 0o644
