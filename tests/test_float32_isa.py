"""The float32-against-float64 tests again, with XLA's CPU code generation restricted to older instruction sets.

XLA compiles for the CPU it runs on, and different vector widths and fused multiply–adds round float32
differently: a float32 test that passes on one machine by luck of rounding fails on another (the HG peak at
g = 0.999 was off by 15.5% on AMD EPYC and within 1e-4 on Intel Xeon). `--xla_cpu_max_isa` reproduces those
differences on this machine, so each float32 tolerance is checked against every code path a CI machine may
take (the AVX2 cap is skipped on a CPU whose own ISA is AVX2 and nothing wider: there it is the native
run). The runs here (the machine's own ISA and three restricted ones) compile at XLA's default backend
optimisation level, as users' renders do; the rest of the suite compiles at level 0 (conftest.py), and a
run that includes this file leaves the selection (helpers.FLOAT32_SELECTION) out of its own level-0 pass:
pytest reports them as deselected, and the native run here is the same check at the users' level.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import FLOAT32_SELECTION

TESTS = Path(__file__).resolve().parent


def _flags(isa):
    """XLA_FLAGS at the default backend optimisation level (conftest lowers it for the rest of the suite),
    with the CPU's ISA capped at `isa` (None: the machine's own)."""
    kept = [f for f in os.environ.get("XLA_FLAGS", "").split() if "xla_backend_optimization_level" not in f]
    return " ".join(kept + ([f"--xla_cpu_max_isa={isa}"] if isa else []))


def _cpu_flags() -> set:
    """The CPU's feature flags (Linux's /proc/cpuinfo; empty elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _native_is_avx2() -> bool:
    """Whether this CPU's own ISA is AVX2 with FMA and nothing wider (no AVX-512), so that capping XLA at AVX2
    changes nothing: on the 2-core AMD EPYC the native and AVX2 renders of the box fog (single, multiple)
    and of the default sky were bitwise the same, and AVX's differed."""
    flags = _cpu_flags()
    return {"avx2", "fma"} <= flags and not any(f.startswith("avx512") for f in flags)


@pytest.mark.parametrize("isa", [None, "SSE4_2", "AVX", "AVX2"], ids=["native", "SSE4_2", "AVX", "AVX2"])
def test_float32_tolerances_hold_under_restricted_isa(isa):
    if isa == "AVX2" and _native_is_avx2():
        pytest.skip("this CPU's own ISA is AVX2 (no AVX-512): the native run is the AVX2 run")
    # The float64 references of test_float32_matches_float64 are shared by the four reruns (see there), in
    # the run's scratch folder (conftest.py: shared by the workers, removed at exit).
    references = Path(os.environ["SCATTER_JAX_TEST_SCRATCH"]) / "float64_references"
    env = dict(os.environ, XLA_FLAGS=_flags(isa), SCATTER_JAX_TEST_OPTIMISED="1",
               SCATTER_JAX_FLOAT64_REFERENCES=str(references))
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
               *FLOAT32_SELECTION]
    result = subprocess.run(command, cwd=TESTS, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
