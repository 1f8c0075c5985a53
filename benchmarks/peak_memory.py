"""Peak resident memory of one 1920×1080 render of the default scene at 256 samples (float32), single or
multiple scattering (`--multiple`: the scene's `render.scattering` set to "multiple", the default method), and
of its forward-mode Jacobian in β, g, ρ (the height fog's; `--jacobian`).

    python benchmarks/peak_memory.py [WIDTH HEIGHT SAMPLES] [--multiple] [--jacobian]

Prints one JSON line with the time (including compilation) and the process's peak RSS (ru_maxrss). Issue 19
bounds the frame's peak at 4 GB on the CPU, single and multiple.
"""

import json
import resource
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import scatter_jax as sj
from scatter_jax.scene import _parameters as P

ROOT = Path(__file__).resolve().parents[1]
args = [a for a in sys.argv[1:] if not a.startswith("--")]
jacobian = "--jacobian" in sys.argv
multiple = "--multiple" in sys.argv
width, height, samples = (int(a) for a in (args[:3] if len(args) >= 3 else (1920, 1080, 256)))
document = json.loads((ROOT / "data/scenes/default.json").read_text())
document["camera"].update(width=width, height=height)
if multiple:
    document["render"]["scattering"] = "multiple"
scene = sj.load_scene(document)
start = time.perf_counter()
if jacobian:
    names = ("beta", "g", "rho")
    parameters = P.resolve(scene, names)
    colours = P.colours(scene, parameters)
    values = jnp.asarray([P.scalar_value(p, scene) for p in parameters], jnp.float32)

    def image(v):
        return sj.render(P.set_values(scene, parameters, [v[0], v[1], v[2]], colours), samples=samples)

    out = jax.jit(jax.jacfwd(image))(values).block_until_ready()  # (H, W, 3, 3): forward mode, 3 tangents
else:
    out = sj.render(scene, samples=samples).block_until_ready()
seconds = time.perf_counter() - start
peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
print(json.dumps({"width": width, "height": height, "samples": samples,
                  "scattering": document["render"]["scattering"], "jacobian": jacobian,
                  "seconds_including_compile": seconds, "peak_rss_gib": peak_gib,
                  "finite": bool(jnp.all(jnp.isfinite(out)))}))
