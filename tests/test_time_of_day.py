"""Time of day: the NOAA solar position against published values, the scene's `time` section, a
sunrise-to-midnight sequence (one compilation, night finite and dark, smooth between frames), and the CLI."""

import json
import math
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import scene_document

import scatter_jax
from scatter_jax import SceneError, io
from scatter_jax.lights import _solar as solar
from scatter_jax.pipeline._render import render_layers, trace_count
from scatter_jax.pipeline._sequence import render_sequence, scene_at, sequence_hours

# --- solar position ---------------------------------------------------------------------------------------

def test_julian_day_meeus_examples():
    # Meeus, Astronomical Algorithms (2nd ed.), Example 7.a and the J2000.0 epoch.
    assert solar.julian_day(1957, 10, 4.81) == pytest.approx(2436116.31, abs=1e-6)
    assert solar.julian_day(2000, 1, 1, 12.0) == pytest.approx(2451545.0, abs=1e-9)
    assert solar.julian_day(1992, 10, 13) == pytest.approx(2448908.5, abs=1e-9)


def test_solar_coordinates_meeus_example_25a_and_28b():
    # Meeus Example 25.a (1992 October 13.0 TD): apparent λ = 199°.90895, α = 13h13m31.4s = 198°.38083,
    # δ = −7°47′06″ = −7°.78507; Example 28.b (same instant, Eq. 28.3): E = +13m42.7s.
    c = solar.solar_coordinates(2448908.5)
    assert c.apparent_longitude_deg == pytest.approx(199.90895, abs=2e-4)
    assert c.right_ascension_deg == pytest.approx(15 * (13 + 13 / 60 + 31.4 / 3600), abs=2e-4)
    assert c.declination_deg == pytest.approx(-(7 + 47 / 60 + 6 / 3600), abs=2e-4)
    assert c.equation_of_time_min == pytest.approx(13 + 42.7 / 60, abs=0.05)


# 2026's equinoxes and solstices (UTC, to the minute, as published in almanacs): the apparent longitude is
# 0°, 90°, 180°, 270° and the declination 0 or ± the obliquity (23.4362° in 2026).
@pytest.mark.parametrize("month, day, hour, minute, longitude, declination", [
    (3, 20, 14, 46, 0.0, 0.0), (6, 21, 8, 24, 90.0, 23.4362),
    (9, 23, 0, 5, 180.0, 0.0), (12, 21, 20, 50, 270.0, -23.4362)])
def test_equinoxes_and_solstices_2026(month, day, hour, minute, longitude, declination):
    c = solar.solar_coordinates(solar.julian_day(2026, month, day, hour + minute / 60))
    assert (c.apparent_longitude_deg - longitude + 180) % 360 - 180 == pytest.approx(0.0, abs=0.02)
    assert c.declination_deg == pytest.approx(declination, abs=0.01)


def test_spencer_series_agrees_roughly():
    """Spencer (1971)'s Fourier series, written here, is a coarse independent check of the shape over a
    year (it drifts by up to ~0.5° and ~0.9 min with the leap-year cycle): catches sign and phase errors."""
    days = np.arange(1, 366)
    c = solar.solar_coordinates(solar.julian_day(2026, 1, days, 12.0))
    g = 2 * np.pi * (days - 1) / 365
    delta = (0.006918 - 0.399912 * np.cos(g) + 0.070257 * np.sin(g) - 0.006758 * np.cos(2 * g)
             + 0.000907 * np.sin(2 * g) - 0.002697 * np.cos(3 * g) + 0.00148 * np.sin(3 * g))
    eot = 229.18 * (0.000075 + 0.001868 * np.cos(g) - 0.032077 * np.sin(g) - 0.014615 * np.cos(2 * g)
                    - 0.040849 * np.sin(2 * g))
    assert np.max(np.abs(np.degrees(delta) - c.declination_deg)) < 0.6
    assert np.max(np.abs(eot - c.equation_of_time_min)) < 1.0


def test_noon_and_morning_geometry():
    date = "2026-06-21"
    c = solar.solar_coordinates(solar.julian_day(2026, 6, 21, 12.0))
    noon = 12.0 - c.equation_of_time_min / 60.0  # true solar noon at longitude 0, UTC
    enu = solar.sun_enu(date, noon, 45.0, 0.0, 0.0)
    elevation, azimuth = solar.elevation_azimuth_deg(enu)
    assert np.linalg.norm(enu) == pytest.approx(1.0, abs=1e-12)
    assert elevation == pytest.approx(90.0 - 45.0 + c.declination_deg, abs=1e-3)
    assert azimuth == pytest.approx(180.0, abs=0.05)
    # A longitude 15° east moves the same sun one hour earlier on the UTC clock; a UTC offset of +1 puts it
    # back at the same local clock time.
    assert np.allclose(solar.sun_enu(date, noon - 1, 45.0, 15.0, 0.0), enu, atol=2e-4)
    assert np.allclose(solar.sun_enu(date, noon, 45.0, 15.0, 1.0), enu, atol=2e-4)
    _, morning_azimuth = solar.elevation_azimuth_deg(solar.sun_enu(date, 8.0, 45.0, 0.0, 0.0))
    assert 45 < morning_azimuth < 135  # east
    south = solar.elevation_azimuth_deg(solar.sun_enu(date, noon, -30.0, 0.0, 0.0))[1]
    assert min(abs(south), abs(south - 360)) < 0.05  # the southern hemisphere sees the noon sun in the north


def test_clock_parsing():
    assert solar.parse_clock("06:30") == 6.5
    assert solar.parse_clock("24:00") == 24.0
    assert solar.parse_clock("7:05:30") == pytest.approx(7 + 5 / 60 + 30 / 3600)
    assert solar.format_clock(6.5) == "06:30"
    for bad in ("6h30", "24:01", "12:60", "", "12"):
        with pytest.raises(SceneError, match="where"):
            solar.parse_clock(bad, "where")


# --- the scene's time section -----------------------------------------------------------------------------

def _fog_doc(**time):
    doc = scene_document("fig7a_directional")
    doc["camera"].update(width=8, height=6)
    doc["render"]["samples"] = 8
    doc["time"] = time
    return doc


def test_time_section_sets_the_sun(load_scene):
    scene = load_scene(_fog_doc(local="09:15", date="2026-06-21", latitude_deg=48.1, longitude_deg=11.6,
                                utc_offset_h=2))
    expected = solar.sun_enu("2026-06-21", 9.25, 48.1, 11.6, 2.0)
    assert np.allclose(np.asarray(scene.lights[0].to_light), expected, atol=1e-12)
    assert scene.document["time"]["local"] == "09:15"
    assert scene.document["lights"][0]["to_light"] == pytest.approx(list(expected))
    # North along +x: east becomes −y.
    turned = load_scene(_fog_doc(local="09:15", date="2026-06-21", latitude_deg=48.1, longitude_deg=11.6,
                                 utc_offset_h=2, north=[1, 0, 0]))
    e, n, u = expected
    assert np.allclose(np.asarray(turned.lights[0].to_light), [n, -e, u], atol=1e-12)


def test_time_section_defaults(load_scene):
    scene = load_scene(_fog_doc(local="12:00", utc_offset_h=1))
    assert scene.document["time"] == {"local": "12:00", "date": solar.DEFAULT_DATE, "latitude_deg": 45.0,
                                      "utc_offset_h": 1, "longitude_deg": 15.0, "north": [0.0, 1.0, 0.0]}
    elevation = math.degrees(math.asin(float(scene.lights[0].to_light[2])))
    assert elevation == pytest.approx(45.0, abs=0.5)  # equinox noon at 45° N


@pytest.mark.parametrize("time, message", [
    ({"local": "6h30"}, "time.local: '6h30' is not a time"),
    ({}, "time.local: is required"),
    ({"local": "06:30", "date": "2026-13-01"}, "time.date: '2026-13-01' is not a date"),
    ({"local": "06:30", "latitude_deg": 95}, r"time.latitude_deg: 95 is outside \[-90, 90\]"),
    ({"local": "06:30", "north": [0, 0, 1]}, "time.north: .* is vertical"),
    ({"local": "06:30", "zone": 1}, "time.zone: unknown key"),
])
def test_time_section_errors(load_scene, time, message):
    with pytest.raises(SceneError, match=message):
        load_scene(_fog_doc(**time))


def test_time_needs_a_directional_light(load_scene):
    doc = _fog_doc(local="06:30")
    doc["lights"] = [{"kind": "point", "position": [0, 0, 10], "intensity": 1.0, "range": 20}]
    with pytest.raises(SceneError, match="time: needs a directional light"):
        load_scene(doc)


def test_hosek_wilkie_below_the_horizon_is_an_error(load_scene):
    doc = _fog_doc(local="23:00")
    doc["sky"] = {"kind": "hosek_wilkie"}
    with pytest.raises(SceneError, match="sky.kind: the Hosek–Wilkie sky is defined only for the sun above"):
        load_scene(doc)


# --- frames and sequences ---------------------------------------------------------------------------------

def test_frame_index_does_not_recompile(load_scene):
    scene = load_scene(_fog_doc(local="10:00"))
    # Marched (closed_form off: the box would be integrated exactly, with no samples to jitter).
    scene = scatter_jax.load_scene(dict(scene.document, render=dict(scene.document["render"], jitter="blue",
                                                                    closed_form=False)), dtype=jnp.float64)
    images = [np.asarray(render_layers(scene, frame=0)["radiance"])]
    before = trace_count()
    images += [np.asarray(render_layers(scene, frame=k)["radiance"]) for k in (1, 2)]
    assert trace_count() == before
    assert not np.allclose(images[0], images[1])  # the golden-ratio shift moved the jitter


@pytest.fixture(scope="module")
def day_sequence():
    """default.json (earth atmosphere + height fog) at 24×16, 16 samples, blue-noise jitter, 21 June at
    45° N from 04:00 to midnight every 30 minutes."""
    doc = scene_document("default")
    doc["camera"].update(width=24, height=16)
    doc["render"].update(samples=16, jitter="blue")
    doc["time"] = {"local": "04:00", "date": "2026-06-21", "latitude_deg": 45.0, "longitude_deg": 7.5,
                   "utc_offset_h": 1.0}
    scene = scatter_jax.load_scene(doc, dtype=jnp.float32)
    hours = sequence_hours("04:00", "24:00", "00:30")
    before = trace_count()
    frames = [(h, float(s.lights[0].to_light[2]), np.asarray(layers["radiance"], np.float64))
              for h, s, layers in render_sequence(scene, hours)]
    return scene, frames, trace_count() - before


def test_sequence_compiles_once(day_sequence):
    _, frames, traces = day_sequence
    assert len(frames) == 41
    assert traces <= 1


def test_night_is_finite_and_dark(day_sequence):
    _, frames, _ = day_sequence
    means = np.array([r.mean() for _, _, r in frames])
    elevations = np.degrees(np.arcsin([z for _, z, _ in frames]))
    assert all(np.all(np.isfinite(r)) for _, _, r in frames)
    night = elevations < -6.0
    day = elevations > 10.0
    assert night.sum() >= 4 and day.sum() >= 10
    assert np.all(means[night] <= 1e-3 * means[day].max())
    assert np.all(means[day] > 0.2 * means[day].max())


def test_consecutive_frames_differ_smoothly(day_sequence):
    _, frames, _ = day_sequence
    peak = max(r.mean() for _, _, r in frames)
    for (h0, z0, r0), (h1, z1, r1) in zip(frames, frames[1:]):
        # Nowhere does the image jump by more than a third of the day's brightest mean in half an hour (the
        # largest step is at sunrise, where single scattering lights the sky within minutes) ...
        assert abs(r1.mean() - r0.mean()) <= 0.35 * peak, (h0, h1)
        if min(z0, z1) > math.sin(math.radians(8.0)):
            # ... and in daylight pixels change by a bounded fraction (sun motion plus the jitter's shift).
            change = np.sqrt(np.mean((r1 - r0) ** 2)) / np.sqrt(np.mean(r0 ** 2))
            assert change < 0.25, (h0, h1, change)


def test_sequence_frame_equals_a_single_render(day_sequence):
    scene, frames, _ = day_sequence
    index = 16  # 12:00
    hours, _, radiance = frames[index]
    assert hours == 12.0
    document = json.loads(json.dumps(scene.document))
    document["time"]["local"] = "12:00"
    single = scatter_jax.load_scene(document, dtype=jnp.float32)
    expected = np.asarray(render_layers(single, frame=index)["radiance"], np.float64)
    np.testing.assert_allclose(radiance, expected, rtol=1e-4, atol=1e-7)
    assert scene_at(scene, 12.0).sha256 == single.sha256


@pytest.mark.slow
def test_night_gradients_are_finite(load_scene):
    """The sun below the horizon: the render and its gradient in the fog's ρ stay finite (not NaN)."""
    doc = scene_document("default")
    doc["camera"].update(width=4, height=3)
    doc["render"]["samples"] = 8
    doc["time"] = {"local": "23:30", "date": "2026-06-21"}
    scene = load_scene(doc)

    def mean_radiance(rho):
        s = eqx.tree_at(lambda t: t.media[1].rho, scene, rho)
        return jnp.mean(render_layers(s)["radiance"])

    value, grad = jax.value_and_grad(mean_radiance)(jnp.asarray(1.0))
    assert np.isfinite(value) and np.isfinite(grad)


# --- the command line -------------------------------------------------------------------------------------
# In-process (`cli.main` exits like the installed command) so that each case does not pay for importing JAX.

def run_cli(capsys, monkeypatch, cwd, *args):
    from scatter_jax.cli import _render as cli

    monkeypatch.chdir(cwd)
    with pytest.raises(SystemExit) as exit_info:
        cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return exit_info.value.code, out, err


@pytest.fixture
def tiny_scene(tmp_path):
    doc = scene_document("default")
    doc["camera"].update(width=12, height=8)
    doc["render"]["samples"] = 8
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize("args, message", [
    (["--time", "25:00"], "--time: '25:00' is outside 00:00"),
    (["--time", "6h"], "--time: '6h' is not a time"),
    (["--sequence", "06:00", "05:00", "00:30"], "--sequence END: 05:00 is before START 06:00"),
    (["--sequence", "06:00", "08:00", "00:00"], "--sequence STEP: '00:00' must be longer"),
    (["--sequence", "06:00", "08:00", "1h"], "--sequence STEP: '1h' is not a time"),
    (["--sequence", "06:00", "08:00"], "--sequence: expected 3 arguments"),
    (["--time", "06:00", "--sequence", "06:00", "08:00", "01:00"], "--time and --sequence"),
    (["--sequence", "06:00", "08:00", "01:00", "--preview", "a.mp4"], "a.mp4: expected a .gif"),
])
def test_cli_bad_times_exit_2(capsys, monkeypatch, tmp_path, tiny_scene, args, message):
    code, _, err = run_cli(capsys, monkeypatch, tmp_path, tiny_scene, "-o", "out.exr", *args)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]


def test_cli_bad_times_exit_2_from_the_shell(tmp_path, tiny_scene):
    result = subprocess.run([sys.executable, "-m", "scatter_jax.cli", str(tiny_scene), "-o", "out.exr",
                             "--time", "7:75"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert result.stderr.strip() == "error: --time: '7:75' has minutes or seconds beyond 59"


def test_cli_hosek_wilkie_sequence_into_the_night_exit_2(capsys, monkeypatch, tmp_path):
    doc = scene_document("default")
    doc["camera"].update(width=8, height=6)
    doc["sky"] = {"kind": "hosek_wilkie"}
    (tmp_path / "hw.json").write_text(json.dumps(doc))
    code, _, err = run_cli(capsys, monkeypatch, tmp_path, "hw.json", "-o", "f.exr",
                           "--sequence", "08:00", "23:00", "01:00")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "sky.kind: at 19:00 the sun is" in lines[0] and "below the horizon" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hw.json"]


def test_cli_sequence_writes_frames_and_preview(capsys, monkeypatch, tmp_path, tiny_scene):
    code, out, err = run_cli(capsys, monkeypatch, tmp_path, tiny_scene, "-o", "f.exr", "--png", "f.png",
                             "--preview", "anim.gif", "--sequence", "12:00", "22:00", "05:00")
    assert code == 0, err
    assert "3 frames" in out and "1 compilation" in out
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["anim.gif", "f_0000.exr", "f_0000.png", "f_0001.exr", "f_0001.png", "f_0002.exr",
                     "f_0002.png", "scene.json"]
    exrs = [io.read_exr(tmp_path / f"f_{i:04d}.exr") for i in range(3)]
    assert [e["header"]["local_time"] for e in exrs] == ["12:00", "17:00", "22:00"]
    pngs = [io.read_image(tmp_path / f"f_{i:04d}.png") for i in range(3)]
    # One exposure for all: the night frame stays dark instead of being brightened to mid-grey.
    assert pngs[2].mean() < 0.02 < pngs[0].mean()
    import imageio.v3 as iio
    assert iio.imread(tmp_path / "anim.gif", index=None).shape[0] == 3


def test_cli_time_option(capsys, monkeypatch, tmp_path, tiny_scene):
    code, out, err = run_cli(capsys, monkeypatch, tmp_path, tiny_scene, "--check", "--time", "07:45")
    assert code == 0, err
    document = json.loads(out)
    assert document["time"]["local"] == "07:45"
    expected = solar.sun_enu(solar.DEFAULT_DATE, 7.75, 45.0, 0.0, 0.0)
    assert document["lights"][0]["to_light"] == pytest.approx(list(expected))
