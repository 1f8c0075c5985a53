"""render_batch: a parameter sweep equals one render per value, on one device and sharded over four."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]
SWEEP = {"beta": [0.005, 0.01, 0.02], "g": [0.0, 0.5, 0.8]}


def small_box():
    document = json.loads((ROOT / "data/scenes/box_fog.json").read_text())
    document["camera"].update(width=8, height=6)
    document["render"]["samples"] = 16
    return document


def test_batch_equals_single_renders():
    scene = sj.load_scene(small_box(), dtype=jnp.float64)
    images = np.asarray(sj.render_batch(scene, SWEEP))
    assert images.shape == (3, 6, 8, 3)
    import equinox as eqx

    for k in range(3):
        one = eqx.tree_at(lambda s: (s.media[0].beta, s.media[0].phase.g), scene,
                          (jnp.full(3, SWEEP["beta"][k]), jnp.asarray(SWEEP["g"][k])))
        np.testing.assert_allclose(images[k], np.asarray(sj.render(one)), rtol=1e-12)


def test_batch_errors():
    scene = sj.load_scene(small_box())
    with pytest.raises(ValueError, match="different batch sizes"):
        sj.render_batch(scene, {"beta": [0.1, 0.2], "g": [0.1]})
    with pytest.raises(sj.SceneError, match="cannot fit"):
        sj.render_batch(scene, {"media[0].phase.x": [0.1]})


def test_four_devices_equal_one():
    """The same sweep sharded over 4 host devices (a subprocess, so the XLA flag applies before jax starts)."""
    code = textwrap.dedent(f"""
        import json, numpy as np, jax
        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp, scatter_jax as sj
        document = json.loads({json.dumps(json.dumps(small_box()))})
        scene = sj.load_scene(document, dtype=jnp.float64)
        sweep = {json.dumps(SWEEP)}
        assert len(jax.devices()) == 4, jax.devices()
        many = np.asarray(sj.render_batch(scene, sweep))
        one = np.asarray(sj.render_batch(scene, sweep, devices=jax.devices()[:1]))
        print(json.dumps({{"max_rel": float(np.max(np.abs(many - one) / np.maximum(np.abs(one), 1e-30)))}}))
    """)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(result.stdout.strip().splitlines()[-1])["max_rel"] <= 1e-6
