"""Recovery of β and g from images another renderer made (issue 16, item 3).

Targets rendered with all orders by Mitsuba 3 `volpath` (box fogs: HG outside, Cornette–Shanks outside, the
camera inside a flat Cornette–Shanks box) and by DISORT (plane-parallel skies: the sun at 30° over a ground of
albedo 0.3, and a low sun at 9.5° over 0.19), each fitted with `"scattering": "multiple"` and with `"single"`
from 0.3×β and g = 0.1 (β and g free, everything else at the truth; the range the orders are chosen for: 10×
either side of the start for β, g's phase range). Nothing is rendered by another renderer here: the targets
are the multiple-scattering validation campaign's cached references
(`benchmarks/results/multiple_validation_refs/`, `benchmarks/multiple_validation.py`), copied with their scene
documents into `tests/data/recovery_targets.npz` (float32, 32×24) by `--build-cache`; the study reads only
that file, so it reruns on any branch that has it.

For a box fog β is the fog's scattering coefficient (absorption fixed at the truth); for a sky it is the
earth atmosphere's Mie β (`media[0].mie.beta`, ρ fixed at the scene's haze), and g the Mie phase's.

Usage:
    python benchmarks/recovery.py --build-cache          # tests/data/recovery_targets.npz from the campaign
    python benchmarks/recovery.py [--case NAME ...] [--scattering multiple|single ...]
                                                          # fits; merged into benchmarks/results/recovery.json
    python benchmarks/recovery.py --own-target --scattering multiple [--case NAME ...]
                                                          # control: the project's own render as the target
    python benchmarks/recovery.py --report                # docs/recovery.md's table from the JSON

A fit's time is the wall clock of its `fitting.fit` call (`wall_s`: compilation, the steps, the final Jacobian
and render; `time_s` is FitResult's, which leaves out the final render; `compile_s` XLA's share), on the
machine named in the JSON. A case whose structure equals the one fitted before it in the same process (the
same orders, the same kind of medium) reuses its compiled functions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "tests" / "data" / "recovery_targets.npz"
RESULTS = ROOT / "benchmarks" / "results" / "recovery.json"
DOCS = ROOT / "docs" / "recovery.md"

# case name → (the campaign's scene, its reference, a description)
CASES = {
    "fog_hg": ("box14", "mitsuba", "box fog, HG g 0.71, τ 0.43, camera outside"),
    "fog_cs": ("box13", "mitsuba", "box fog, Cornette–Shanks g 0.54, τ 1.59, camera outside"),
    "fog_inside_cs": ("fixed_inside_flat_cs07", "mitsuba",
                      "flat 4:4:1 box fog, Cornette–Shanks g 0.7, τ 2, camera inside"),
    "sky_sun30_ground03": ("fixed_sky_ground03", "disort",
                           "plane-parallel sky, Mie HG g 0.7, τ 0.05, sun 30°, ground albedo 0.3"),
    "sky_sun10_ground019": ("sky03", "disort",
                            "plane-parallel sky, Mie HG g 0.83, τ 0.012, sun 9.5°, ground albedo 0.19"),
}
START_FACTOR = 0.3  # β starts at 0.3× the truth
START_G = 0.1
RANGE_FACTOR = 10.0  # the range the orders are chosen for: β ∈ [start/10, start·10]
MAX_STEPS = 50
# The bounds for the multiple-scattering fits
BETA_TOLERANCE = 0.03  # relative
G_TOLERANCE = 0.02  # absolute


# ----------------------------------------------------------------------------------------------------------
# The cache

def build_cache():
    """Copy the campaign's references of CASES (float32) and their scene documents into CACHE."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import multiple_validation as mv

    scenes = {s["name"]: s for s in mv.all_scenes()}
    out = {}
    for case, (name, kind, description) in CASES.items():
        document = scenes[name]["document"]
        reference = (mv.load_mitsuba if kind == "mitsuba" else mv.load_reference)(name, document)
        if reference is None:
            raise SystemExit(f"{case}: no {kind} reference of {name} for its current document")
        assert kind in str(reference["source"]), (case, reference["source"])
        out[f"{case}/target"] = np.asarray(reference["radiance"], np.float32)
        out[f"{case}/document"] = np.array(json.dumps(document, sort_keys=True))
        out[f"{case}/noise"] = np.array(float(reference["noise"]), np.float32)
        out[f"{case}/source"] = np.array(str(reference["source"]))
        out[f"{case}/scene"] = np.array(name)
        out[f"{case}/description"] = np.array(description)
        print(f"{case}: {name}, {reference['source']}, noise {float(reference['noise']):.4f}, "
              f"{out[f'{case}/target'].shape}")
    CACHE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(CACHE, **out)
    print(f"wrote {CACHE} ({CACHE.stat().st_size / 1024:.0f} KiB)")


def load_case(case, path=CACHE):
    """(document, target (H, W, 3) float32, reference noise, source) of a cached case."""
    with np.load(path) as data:
        return (json.loads(str(data[f"{case}/document"])), np.asarray(data[f"{case}/target"], np.float32),
                float(data[f"{case}/noise"]), str(data[f"{case}/source"]))


def downsampled(document, target, factor):
    """The case at 1/factor the resolution: the target's factor×factor pixel blocks averaged (a box-filtered
    image stays a box-filtered image of the same view), the camera's width and height divided."""
    document = json.loads(json.dumps(document))
    h, w, c = target.shape
    target = target.reshape(h // factor, factor, w // factor, factor, c).mean(axis=(1, 3))
    document["camera"]["width"], document["camera"]["height"] = w // factor, h // factor
    return document, target.astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# A fit

def truth(document):
    """(true β, true g) of a case: the fitted numbers' values in the scene the target was rendered from."""
    import jax

    import fitting
    import scatter_jax as sj

    with jax.enable_x64(False):
        scene = sj.load_scene(document)
        beta, g = fitting.params.resolve(scene, ("beta", "g"))
        return fitting.params.scalar_value(beta, scene), fitting.params.scalar_value(g, scene)


def fit_case(document, target, scattering, max_steps=MAX_STEPS, render=None):
    """Fit β and g to `target` from START_FACTOR × β and g = START_G under `scattering` ("multiple" or
    "single"); `render` overrides the document's render settings. Returns a dict of the truth, the fit and
    its time."""
    import jax

    import fitting
    import scatter_jax as sj

    document = json.loads(json.dumps(document))
    document["render"]["scattering"] = scattering
    document["render"].update(render or {})
    beta_true, g_true = truth(document)
    start = START_FACTOR * beta_true
    with jax.enable_x64(False):  # as a default session and scatter-fit: float32 with 64-bit types off
        scene = sj.load_scene(document)
        began = time.perf_counter()
        result = fitting.fit(scene, target, ("beta", "g"), init={"beta": start, "g": START_G},
                             ranges={"beta": (start / RANGE_FACTOR, start * RANGE_FACTOR)}, max_steps=max_steps)
        wall = time.perf_counter() - began
    beta = float(np.mean(result.params["beta"]))
    g = float(result.params["g"])
    return {"scattering": scattering, "beta_true": beta_true, "g_true": g_true, "beta": beta, "g": g,
            "beta_relative_error": beta / beta_true - 1.0, "g_error": g - g_true,
            "beta_std": None if result.std["beta"] is None else float(np.mean(result.std["beta"])),
            "g_std": result.std["g"], "steps": result.steps, "converged": bool(result.converged),
            "message": result.message, "relative_rmse": result.relative_rmse[0], "time_s": result.time_s,
            "compile_s": result.compile_s, "wall_s": wall, "method": result.method, "orders": result.orders,
            "tables": result.tables, "orders_range": result.orders_range}


# ----------------------------------------------------------------------------------------------------------
# The study and its report

def machine():
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": os.getloadavg()[0]}


def git_commit():
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                              text=True).stdout.strip()
    except OSError:
        return None


def own_render(document):
    """The project's own multiple-scattering render of a case at its true values (float32): the control target
    of `--own-target`, which a fit through the same render should recover to its solver's precision."""
    import jax

    import scatter_jax as sj

    with jax.enable_x64(False):
        return np.asarray(sj.render(sj.load_scene(document)), np.float32)


def run(cases, scatterings, own_target=False):
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"cases": {}}
    results.setdefault("cases", {})
    for scattering in scatterings:  # every case's multiple fit first: they are what the issue bounds
        for case in cases:
            document, target, noise, source = load_case(case)
            if own_target:
                target, key = own_render(document), f"{scattering}_own_target"
            else:
                key = scattering
            entry = results["cases"].setdefault(case, {})
            entry.update(scene=CASES[case][0], description=CASES[case][2], source=source, reference_noise=noise,
                         size=[target.shape[1], target.shape[0]], render=document["render"])
            row = fit_case(document, target, scattering)
            row.update(machine=machine(), commit=git_commit(),
                       date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
            entry[key] = row
            print(f"{case} {key}: β {row['beta']:.6g} (true {row['beta_true']:.6g}, "
                  f"{row['beta_relative_error']:+.2%}), g {row['g']:.4f} (true {row['g_true']:.4f}, "
                  f"{row['g_error']:+.4f}), {row['steps']} steps, converged {row['converged']}, relative RMSE "
                  f"{row['relative_rmse']:.4f}, {row['time_s']:.0f} s (compile {row['compile_s']:.0f} s)",
                  flush=True)
            RESULTS.write_text(json.dumps(results, indent=1) + "\n")
    return results


def _row(case, entry, scattering):
    r = entry.get(scattering)
    if r is None:
        return "— | — | — | —"
    mark = "" if scattering == "single" or (abs(r["beta_relative_error"]) <= BETA_TOLERANCE
                                            and abs(r["g_error"]) <= G_TOLERANCE) else " ✗"
    return (f"{r['beta']:.4g} ({r['beta_relative_error']:+.1%}) | {r['g']:.3f} ({r['g_error']:+.3f}){mark} | "
            f"{r['relative_rmse']:.3f} | {r['wall_s']:.0f} s ({r['compile_s']:.0f} s), {r['steps']}"
            f"{'' if r['converged'] else ', not converged'}")


def report():
    results = json.loads(RESULTS.read_text())
    lines = ["| case | reference (noise) | true β | true g | multiple: β (error) | g (error) | rel. RMSE | time "
             "(compile), steps | single: β (error) | g (error) | rel. RMSE | time (compile), steps |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for case, entry in results["cases"].items():
        any_row = entry.get("multiple") or entry.get("single")
        lines.append(f"| {case}: {entry['description']} ({entry['scene']}) | {entry['source']} "
                     f"({entry['reference_noise']:.1%}) | {any_row['beta_true']:.4g} | {any_row['g_true']:.3f} | "
                     f"{_row(case, entry, 'multiple')} | {_row(case, entry, 'single')} |")
    machines = {r["machine"]["cpu"] for e in results["cases"].values() for k, r in e.items()
                if k in ("multiple", "single")}
    table = "\n".join(lines)
    text = DOCS.read_text() if DOCS.exists() else "<!-- recovery-table -->\n<!-- /recovery-table -->\n"
    head, rest = text.split("<!-- recovery-table -->", 1)
    _, tail = rest.split("<!-- /recovery-table -->", 1)
    note = (f"Measured by `python benchmarks/recovery.py` (float32, 32×24, the campaign's render settings: 128 "
            f"samples, supersample 2, the default `segmented` method) on {', '.join(sorted(machines))}, 2 cores "
            f"(the fogs' multiple-scattering fits of 2026-12-23 with nothing else running; the rest shared with other work, "
            f"load average 7–16 at the fits' ends); time: the wall clock of "
            f"the whole `fitting.fit` call (compilation, the LM steps, the final Jacobian and render), with XLA's "
            f"compilation in brackets — 0 s where the fit reused the previous case's compiled functions (same "
            f"structure). β error relative, g error absolute; rel. RMSE: the fitted image against the target. ✗: "
            f"outside the issue's bounds (β within {BETA_TOLERANCE:.0%}, g within {G_TOLERANCE}).")
    DOCS.write_text(f"{head}<!-- recovery-table -->\n\n{note}\n\n{table}\n\n<!-- /recovery-table -->{tail}")
    print(table)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--build-cache", action="store_true", help="copy the campaign's references of the cases")
    parser.add_argument("--case", action="append", choices=list(CASES), help="fit these cases (default: all)")
    parser.add_argument("--scattering", action="append", choices=("multiple", "single"),
                        help="fit with these (default: both)")
    parser.add_argument("--own-target", action="store_true",
                        help="control: fit the project's own render at the truth instead of the reference "
                             "(stored as <scattering>_own_target)")
    parser.add_argument("--report", action="store_true", help="write docs/recovery.md's table from the JSON")
    args = parser.parse_args()
    if args.build_cache:
        build_cache()
        return
    if not args.report:
        run(args.case or list(CASES), args.scattering or ["multiple", "single"], args.own_target)
    report()


if __name__ == "__main__":
    main()
