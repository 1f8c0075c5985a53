"""Cached Mitsuba 3 renders for the CI cases of the Mitsuba comparisons that would cost minutes live.

Writes tests/data/mitsuba_ci_references.npz (float32 images, their relative noise, the spp and Mitsuba's
version) for:
- `volpath_outside_hg`: the box fog of tests/reference (HG 0.55, β 0.015, camera outside) at 16×12, all orders
  (`max_depth = -1`), 65536 spp over four seeds: the reference of the path tracer's CI case
  (tests/reference/test_mitsuba_multiple.py::test_path_tracer_matches_cached_mitsuba);
- `single_outside_hg`: the same scene, single scattering (`max_depth = 2`), 16384 spp: the target of the fit's CI
  case (tests/reference/test_mitsuba_fit.py::test_fit_recovers_beta_and_g_from_cached_mitsuba).

With `--renders`, also tests/data/mitsuba_ci_renders.npz: every Mitsuba render the CI cases of tests/reference
(`slow and ci`) ask for, each seed's image, keyed by `mitsuba_scenes.render_key` (recorded by running those
tests with `SCATTER_JAX_RECORD_MITSUBA` set, which renders every case live).

    .venv/bin/python benchmarks/make_mitsuba_ci_references.py [--renders]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.reference.mitsuba_scenes import box_fog_doc, render_mitsuba  # noqa: E402

WIDTH, HEIGHT = 16, 12
HG = {"kind": "hg", "g": 0.55}
CASES = {
    "volpath_outside_hg": dict(max_depth=-1, spp=65536, seeds=(0, 1, 2, 3)),
    "single_outside_hg": dict(max_depth=2, spp=16384, seeds=(0, 1, 2, 3)),
}


def record_ci_renders() -> None:
    """Run the CI cases of tests/reference with recording on and pack their renders."""
    from tests.reference.mitsuba_scenes import RECORD_ENV, RENDER_CACHE

    with tempfile.TemporaryDirectory() as folder:
        env = dict(os.environ, **{RECORD_ENV: folder})
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "slow and ci",
                        "tests/reference"], cwd=ROOT, env=env, check=True)
        renders = {path.stem: np.load(path) for path in sorted(Path(folder).glob("*.npy"))}
        np.savez_compressed(RENDER_CACHE, **renders)
        print(f"{len(renders)} cases recorded in {time.perf_counter() - start:.0f} s → {RENDER_CACHE}")


def main() -> int:
    if "--renders" in sys.argv[1:]:
        record_ci_renders()
        return 0
    import mitsuba as mi

    arrays = {"mitsuba_version": np.array(mi.__version__)}
    for name, case in CASES.items():
        doc = box_fog_doc("outside", phase=HG, beta=0.015, width=WIDTH, height=HEIGHT)
        start = time.perf_counter()
        image, noise = render_mitsuba(doc, case["spp"], seeds=case["seeds"], max_depth=case["max_depth"])
        print(f"{name}: {case['spp']} spp, noise {noise:.4f}, {time.perf_counter() - start:.1f} s", flush=True)
        arrays[name] = image.astype(np.float32)
        arrays[name + "_noise"] = np.array(noise)
        arrays[name + "_spp"] = np.array(case["spp"])
    np.savez_compressed(ROOT / "tests" / "data" / "mitsuba_ci_references.npz", **arrays)
    return 0


if __name__ == "__main__":
    sys.exit(main())
