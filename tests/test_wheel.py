"""A wheel built from a clean copy of the tree works where it is installed, and writes nothing there.

The tree is copied from git's view of it (tracked and untracked-but-not-ignored files, so a stale `build/` or
`*.egg-info` is never packed), built into a wheel with the test venv's setuptools, and installed without its
dependencies into a fresh venv that sees the test venv's packages through a `.pth` line (that line adds the
directory to `sys.path` without running its `.pth` files, so the editable install of this checkout stays out).
A scene with a Hošek–Wilkie sky and blue-noise jitter (both read package data) then renders there, from a
working directory outside the checkout, and the installed files are listed before and after.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import json, sys
    from pathlib import Path
    import numpy as np
    import scatter_jax
    site = Path(sys.argv[1]).resolve()
    assert site in Path(scatter_jax.__file__).resolve().parents, scatter_jax.__file__
    doc = {"camera": {"position": [0, 0, 30], "look_at": [0, 1000, 60], "fov_y_deg": 60, "width": 8, "height": 6},
           "media": [{"kind": "height_fog", "beta": 0.0006, "rho": 1.0, "scale_height": 60, "top": 600,
                      "phase": {"kind": "hg", "g": 0.6}}],
           "lights": [{"kind": "directional", "to_light": [0.25, 1.0, 0.3]}],
           "sky": {"kind": "hosek_wilkie", "turbidity": 3.0},
           "render": {"samples": 8, "jitter": "blue"}}
    image = np.asarray(scatter_jax.render(scatter_jax.load_scene(doc)))
    assert image.shape == (6, 8, 3) and np.all(np.isfinite(image)) and image.max() > 0
    print(scatter_jax.__file__)
""")


def _listing(directory: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in directory.rglob("*") if p.is_file()}


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git to list the tree")
def test_wheel_installs_and_renders_with_package_data(tmp_path):
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    tree = tmp_path / "tree"
    for name in filter(None, files):
        source = ROOT / name
        if source.is_file():
            (tree / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, tree / name)
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "--disable-pip-version-check", "-w", str(wheels), str(tree)], check=True, capture_output=True)
    (wheel,) = wheels.glob("scatter_jax-*.whl")

    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "test_venv_packages.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-compile",
                    "--disable-pip-version-check", "--target", str(site), str(wheel)], check=True,
                   capture_output=True)
    before = _listing(site)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    result = subprocess.run([str(python), "-c", SCRIPT, str(site)], cwd=work, env=env, capture_output=True,
                            text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert _listing(site) == before, sorted(set(_listing(site)) ^ set(before))
    assert (site / "scatter_jax" / "_data" / "LICENSE.hosek_wilkie").is_file()
