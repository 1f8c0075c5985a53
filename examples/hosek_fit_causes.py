"""What keeps the multiple-scattering Hošek–Wilkie fits above 7%: the residual under changed assumptions.

`examples/hosek_fit_table.py` fits the earth atmosphere's Mie β and g to Hošek–Wilkie (HW) skies; with multiple
scattering and a per-channel exposure (`rgb`) its rows stay at 10–16% relative RMSE, spread over the whole sky
(the horizon band worst). Each variant here changes one assumption of that fit, on the same rows, and refits:

- `baseline`: the table's fit (Cornette–Shanks Mie phase, Mie scale height 1.2 km, ground albedo 0.1 in the
  target and the model, RGB mode);
- `ground_0`: a black ground in both the HW target and the model — the lit ground's light (which the segmented
  sky is 6–12% short of against DISORT, docs/multiple_validation.md) taken out of the comparison;
- `hg`: a Henyey–Greenstein Mie phase instead of Cornette–Shanks (the aerosol phase's shape);
- `mie_h_2400`: the Mie scale height doubled to 2.4 km (HW's aerosol profile is not ours; the horizon's
  brightness follows the haze's height);
- `spectral`: 8 wavelengths over 380–780 nm instead of RGB (the colour synthesis);
- `no_ozone`: the model's ozone layer taken out (`ozone: null`);
- `angstrom_1.3`: Mie β falling with wavelength as λ^−1.3 (a typical continental haze) instead of flat;
- `mie_absorption_0`: no aerosol absorption (the model's default absorbs a fixed 4.44·10⁻⁷ m⁻¹ at sea level
  whatever the fitted β).

    python examples/hosek_fit_causes.py [--variants baseline hg ...] [--json PATH]

Writes benchmarks/results/hosek_fit_causes.json (per row and variant: the fit, its residual and the residual
by region) and prints a table of the median residual per variant.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import hosek_fit_table as T  # examples/ is on sys.path when this runs as a script
import numpy as np

import fitting
import scatter_jax as sj
from fitting.targets import hosek_wilkie_target

ROOT = Path(__file__).resolve().parents[1]
ROWS = ((2, 15), (4, 15), (8, 15), (2, 30), (4, 30), (8, 30))  # (turbidity, sun elevation °)
VARIANTS = ("baseline", "ground_0", "hg", "mie_h_2400", "spectral", "no_ozone", "angstrom_1.3", "mie_absorption_0")




def document(variant, elevation, size, samples, beta=None, g=None):
    doc = T.document_for(elevation, size, samples, "multiple", 8 if variant == "spectral" else 0, beta, g)
    medium = doc["media"][0]
    if variant == "ground_0":
        medium["ground_albedo"] = 0.0
    mie = medium.setdefault("mie", {})
    if variant == "hg" and "phase" in mie:
        mie["phase"]["kind"] = "hg"
    if variant == "hg" and "phase" not in mie:
        mie["phase"] = {"kind": "hg", "g": 0.75}
    if variant == "mie_h_2400":
        mie["scale_height"] = 2400.0
    if variant == "no_ozone":
        medium["ozone"] = None
    if variant == "angstrom_1.3":
        mie["angstrom_exponent"] = 1.3
    if variant == "mie_absorption_0":
        mie["absorption"] = 0.0
    if not mie:
        medium.pop("mie")
    return doc


def fit_variant(variant, turbidity, elevation, size, samples):
    scene = sj.load_scene(document(variant, elevation, size, samples))
    albedo = 0.0 if variant == "ground_0" else T.ALBEDO
    target = hosek_wilkie_target(f"hosek:turbidity={turbidity},albedo={albedo}", scene)
    start = time.perf_counter()
    result = fitting.fit(scene, target, ("beta", "g"), exposure="rgb",
                         init={"beta": 4e-6 * turbidity, "g": 0.75}, max_steps=60)  # as the table
    seconds = time.perf_counter() - start
    beta = result.params["beta"]
    if np.ndim(beta):  # a coloured β (the Ångström falloff): the fitted list is the document's β times it
        unit = np.asarray(sj.load_scene(document(variant, elevation, size, samples, 1.0, 0.7)).media[0].mie_beta)
        beta = float(np.mean(np.asarray(beta) / unit))
    fitted = sj.load_scene(document(variant, elevation, size, samples, beta, result.params["g"]))
    image = np.asarray(sj.render(fitted), float) * np.asarray(result.exposure, float)
    regions = T.region_rmse(image, np.asarray(target, float), T.region_masks(scene, elevation))
    return {"variant": variant, "turbidity": turbidity, "elevation_deg": elevation,
            "beta": float(beta), "g": float(result.params["g"]),
            "relative_rmse": float(result.relative_rmse[0]), **{f"rmse_{k}": v for k, v in regions.items()},
            "converged": bool(result.converged), "steps": int(result.steps), "time_s": seconds}


def summary(rows):
    lines = ["| variant | rows | median rel. RMSE | worst | median near the sun | median horizon band | median rest |",
             "|---|---|---|---|---|---|---|"]
    for variant in dict.fromkeys(r["variant"] for r in rows):
        sel = [r for r in rows if r["variant"] == variant]

        def med(key, sel=sel):
            return float(np.nanmedian([r[key] for r in sel]))

        lines.append(f"| {variant} | {len(sel)} | {med('relative_rmse'):.1%} | "
                     f"{max(r['relative_rmse'] for r in sel):.1%} | {med('rmse_near_sun'):.1%} | "
                     f"{med('rmse_horizon'):.1%} | {med('rmse_rest'):.1%} |")
    return "\n".join(lines)


def _cpu():
    for line in Path("/proc/cpuinfo").read_text().splitlines() if Path("/proc/cpuinfo").exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="*", choices=VARIANTS, default=list(VARIANTS))
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--json", default=str(ROOT / "benchmarks" / "results" / "hosek_fit_causes.json"))
    parser.add_argument("--keep", action="store_true", help="keep the JSON's rows of the variants not run")
    args = parser.parse_args()
    began = time.perf_counter()
    rows = []
    if args.keep and Path(args.json).exists():
        rows = [r for r in json.loads(Path(args.json).read_text())["rows"] if r["variant"] not in args.variants]
    for variant in args.variants:
        for turbidity, elevation in ROWS:
            row = fit_variant(variant, turbidity, elevation, args.size, args.samples)
            print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            rows.append(row)
    out = {"rows": rows, "size": args.size, "samples": args.samples, "time_s": time.perf_counter() - began,
           "machine": {"cpu": _cpu(), "cpus": os.cpu_count()}}
    Path(args.json).write_text(json.dumps(out, indent=1))
    print(summary(rows))
    print(f"{out['time_s'] / 60:.0f} min")


if __name__ == "__main__":
    main()
