"""scatter-render end to end: outputs, --set, --check, and bad input (one line, exit 2, nothing written)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from scatter_jax import io

SCENE = {
    "camera": {"position": [0, -120, 10], "look_at": [0, 0, 0], "fov_y_deg": 50, "width": 8, "height": 6},
    "media": [{"kind": "box_fog", "min": [-50, -50, -50], "max": [50, 50, 50], "beta": 0.015,
               "phase": {"kind": "hg", "g": 0.55}}],
    "lights": [{"kind": "directional", "to_light": [0.3, -0.5, 0.8], "irradiance": [1.0, 0.9, 0.8]}],
    "render": {"samples": 8},
}


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "scatter_jax.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(SCENE))
    return path


def test_render_without_output_writes_out_name(tmp_path, scene_file):
    """`scatter-render NAME.json` alone writes out/NAME.exr and out/NAME.png under the working directory."""
    result = run_cli(scene_file, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    radiance = io.read_exr(tmp_path / "out" / "scene.exr")["radiance"]
    assert radiance.shape == (6, 8, 3) and np.all(np.isfinite(radiance)) and radiance.max() > 0
    assert (tmp_path / "out" / "scene.png").stat().st_size > 0


def test_bad_scene_without_output_creates_nothing(tmp_path):
    result = run_cli(tmp_path / "missing.json", cwd=tmp_path)
    assert result.returncode == 2 and not (tmp_path / "out").exists()


def test_render_writes_exr_and_png(tmp_path, scene_file):
    out = tmp_path / "out.exr"
    png = tmp_path / "out.png"
    result = run_cli(scene_file, "-o", out, "--png", png, "--set", "media[0].phase.g=0.2", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "wrote" in result.stdout and "s including compilation" in result.stdout
    exr = io.read_exr(out)
    assert exr["radiance"].shape == (6, 8, 3) and np.all(np.isfinite(exr["radiance"]))
    assert exr["transmittance"].shape == (6, 8) and exr["depth"].shape == (6, 8)
    assert len(exr["header"]["scene_sha256"]) == 64
    assert exr["header"]["scatter_jax_version"]
    assert png.exists()


def test_check_prints_defaults(tmp_path, scene_file):
    result = run_cli(scene_file, "--check", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["media"][0]["absorption"] == 0.0
    assert document["camera"]["up"] == [0.0, 0.0, 1.0]
    assert list(tmp_path.iterdir()) == [scene_file]


@pytest.mark.parametrize("args, message", [
    (["--set", "media[0].phase.g=1.5"], "scene.json: media[0].phase.g: 1.5 is outside [-0.999, 0.999]"),
    (["--set", "media[0].phase.g"], "--set media[0].phase.g: expected KEY=VALUE"),
    (["--set", "media[2].beta=1"], "media[2]: no such key"),
    (["--set", "media[0].phase.kind=hg2"], "is not valid JSON"),
    (["--samples", "0"], "render.samples: 0 is outside"),
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, scene_file, args, message):
    out = tmp_path / "out.exr"
    result = run_cli(scene_file, "-o", out, *args, cwd=tmp_path)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert message in lines[0]
    assert not out.exists()


def test_missing_and_corrupt_scene_files(tmp_path):
    result = run_cli(tmp_path / "nope.json", "-o", tmp_path / "o.exr", cwd=tmp_path)
    assert result.returncode == 2 and "nope.json: cannot read" in result.stderr
    broken = tmp_path / "broken.json"
    broken.write_text('{"camera": ')
    result = run_cli(broken, "-o", tmp_path / "o.exr", cwd=tmp_path)
    assert result.returncode == 2 and "broken.json: invalid JSON" in result.stderr
    assert sorted(os.listdir(tmp_path)) == ["broken.json"]


def test_existing_output_survives_bad_input(tmp_path, scene_file):
    out = tmp_path / "keep.exr"
    out.write_bytes(b"precious")
    result = run_cli(scene_file, "-o", out, "--set", "render.samples=-3", cwd=tmp_path)
    assert result.returncode == 2
    assert out.read_bytes() == b"precious"
