"""Peak resident memory of one 1920×1080 render of the default scene at 256 samples (float32).

Run as `/usr/bin/time -v python benchmarks/peak_memory.py` or read the ru_maxrss this script prints.
"""

import json
import resource
import sys
import time
from pathlib import Path

import scatter_jax as sj

ROOT = Path(__file__).resolve().parents[1]
width, height, samples = (int(a) for a in (sys.argv[1:4] if len(sys.argv) > 3 else (1920, 1080, 256)))
document = json.loads((ROOT / "data/scenes/default.json").read_text())
document["camera"].update(width=width, height=height)
scene = sj.load_scene(document)
start = time.perf_counter()
image = sj.render(scene, samples=samples).block_until_ready()
seconds = time.perf_counter() - start
peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
print(json.dumps({"width": width, "height": height, "samples": samples, "seconds_including_compile": seconds,
                  "peak_rss_gib": peak_gib, "finite": bool(float(image.sum()) == float(image.sum()))}))
