"""The render path runs without the edge libraries (the GPU machine has no colour-science, OpenEXR, jaxopt
or emcee), and benchmarks/gpu.sh --dry runs on the CPU."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_render_without_edge_libraries():
    code = (
        "import sys\n"
        "for name in ('colour', 'OpenEXR', 'jaxopt', 'emcee'): sys.modules[name] = None\n"
        "import json, numpy as np, scatter_jax as sj\n"
        "d = json.load(open('data/scenes/default.json')); d['camera'].update(width=8, height=6)\n"
        "image = np.asarray(sj.render(sj.load_scene(d), samples=8))\n"
        "assert image.shape == (6, 8, 3) and np.isfinite(image).all()\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.slow
@pytest.mark.ci
def test_gpu_script_dry_run(tmp_path):
    env = dict(os.environ, OUT=str(tmp_path))
    result = subprocess.run(["bash", "benchmarks/gpu.sh", "--dry"], cwd=ROOT, capture_output=True, text=True,
                            timeout=300, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    assert (tmp_path / "gpu_frames.json").exists()
