"""Mitsuba 3's spectral `sunsky` reads past its tables at exactly 720 nm: how often that gives a non-finite value.

Its `eval` interpolates channels floor(n) and floor(n) + 1, n = (λ − 320 nm) / 40 nm, and reads both even at
λ = 720 nm (n = 10), where channel 11 lies past the 11-channel tables; the value read there is weighted by 0,
but 0 · NaN = NaN. This counts, over fresh emitters of random turbidity and albedo (a third kept alive, so the
heap changes), the evaluations that are not finite at 720 nm and at 720 − 1e-3 nm — why
tests/reference/test_mitsuba_sunsky.py queries the latter. Needs the `reference` extra (mitsuba 3.9.1).
Usage:
    python benchmarks/mitsuba_sunsky_720nm.py [--emitters 3000]
"""

from __future__ import annotations

import argparse

import mitsuba as mi
import numpy as np


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--emitters", type=int, default=3000)
    args = parser.parse_args()
    mi.set_variant("scalar_spectral")
    rng = np.random.default_rng(0)
    kept, at_720, inside = [], 0, 0
    for k in range(args.emitters):
        emitter = mi.load_dict({"type": "sunsky", "sun_direction": [0.3, 0.2, 0.9], "sun_scale": 0.0,
                                "turbidity": float(rng.uniform(1, 10)), "albedo": float(rng.uniform(0, 1))})
        if k % 3 == 0:
            kept.append(emitter)
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(-0.5, 0.0, -0.8)
        si.wavelengths = mi.Spectrum([720.0] * 4)
        at_720 += not np.all(np.isfinite(np.array(emitter.eval(si))))
        si.wavelengths = mi.Spectrum([720.0 - 1e-3] * 4)
        inside += not np.all(np.isfinite(np.array(emitter.eval(si))))
    print(f"{args.emitters} emitters: non-finite at 720 nm {at_720}, at 720 - 1e-3 nm {inside}")


if __name__ == "__main__":
    main()
