"""The box fog's closed-form single scattering (`render.closed_form`) against the march, side by side.

The scene of tests/test_closed_form.py (a homogeneous 100×60×40 m box fog, HG g = 0.6, coloured β, one
directional light, the camera outside) at 320×180, float32, no jitter: the closed form and the march at 64 and
256 samples, each timed as the median of 5 renders after a warm-up, and its relative RMSE against the float64
closed form (equal to the float64 march at 8192 samples to 1e-6: the test). Writes
benchmarks/results/closed_form.json. Usage: `python benchmarks/closed_form.py`.
"""

from __future__ import annotations

import copy
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import scatter_jax as sj  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from helpers import relative_rmse  # noqa: E402
from test_closed_form import BOX  # noqa: E402

REPEATS = 5


def main() -> int:
    doc = copy.deepcopy(BOX)
    doc["camera"].update(width=320, height=180)
    doc["lights"] = doc["lights"][:1]
    reference = np.asarray(sj.render(sj.load_scene(doc, dtype=jnp.float64), closed_form=True))
    scene = sj.load_scene(doc, dtype=jnp.float32)
    rows = []
    methods = (("closed form", dict(closed_form=True)), ("march, 64 samples", dict(samples=64, closed_form=False)),
               ("march, 256 samples", dict(samples=256, closed_form=False)))
    for label, options in methods:
        sj.render(scene, **options).block_until_ready()
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            image = sj.render(scene, **options).block_until_ready()
            times.append(time.perf_counter() - start)
        rows.append({"method": label, "frame_ms": 1e3 * statistics.median(times),
                     "relative_rmse": float(relative_rmse(np.asarray(image, float), reference))})
        print(json.dumps(rows[-1]), flush=True)
    cpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((line.split(":", 1)[1].strip() for line in cpu.splitlines() if line.startswith("Model name")),
                 platform.processor())
    result = {"cpu": model, "size": [320, 180], "repeats": REPEATS, "rows": rows}
    (ROOT / "benchmarks" / "results" / "closed_form.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
