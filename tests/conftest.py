"""Shared test setup: float64 enabled at import (scenes choose their own dtype), a compilation cache for the
session, and a scene loader."""

from __future__ import annotations

import atexit
import copy
import json
import os
import shutil
import tempfile
from pathlib import Path

# JAX's persistent compilation cache in a temporary folder for this run, shared by the xdist workers and the
# subprocesses the tests start (they inherit the variable): a fit builds its step functions anew each call, and
# many tests render scenes of the same structure in different processes; their XLA programs are compiled once.
# (Keys include the XLA flags, so the restricted-ISA reruns compile their own.) The process that made the
# folder removes it at exit.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="scatter_jax_test_xla_cache_")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
# A scratch folder for this run, shared the same way (the float32 ISA reruns share their float64 references
# in it) and removed by the process that made it.
if "SCATTER_JAX_TEST_SCRATCH" not in os.environ:
    _scratch = tempfile.mkdtemp(prefix="scatter_jax_test_scratch_")
    os.environ["SCATTER_JAX_TEST_SCRATCH"] = _scratch
    atexit.register(shutil.rmtree, _scratch, ignore_errors=True)
# Every program, not only those over a second: a subprocess's many small ones too (as the CLI keeps them).
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# Most of the suite's time is XLA compiling for the CPU, most of that LLVM optimising the generated code: the
# suite compiles at XLA's backend optimisation level 0 (the same programs, optimised less; compile and run
# times of a path-tracer test: 53 s → 34 s of CPU). What the optimiser changes is float32 rounding, so the
# float32-against-float64 tests run again at the default level, under the machine's own ISA and each
# restricted one (test_float32_isa.py; it sets SCATTER_JAX_TEST_OPTIMISED=1 for them). The subprocesses the
# tests start inherit XLA_FLAGS.
if os.environ.get("SCATTER_JAX_TEST_OPTIMISED") != "1" and "xla_backend_optimization_level" not in \
        os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402
from helpers import FLOAT32_SELECTION  # noqa: E402

import scatter_jax  # noqa: E402

SCENES_DIR = Path(__file__).resolve().parent.parent / "data" / "scenes"


def scene_document(name: str) -> dict:
    """A fresh (deep-copied) scene document from data/scenes/<name>.json."""
    with open(SCENES_DIR / f"{name}.json", encoding="utf-8") as f:
        return copy.deepcopy(json.load(f))


@pytest.fixture
def load_scene():
    """`load_scene(doc_or_name, dtype=jnp.float64)`: a Scene from a dict or a data/scenes name."""

    def _load(source, dtype=jnp.float64):
        if isinstance(source, str):
            source = scene_document(source)
        return scatter_jax.load_scene(source, dtype=dtype)

    return _load


@pytest.hookimpl(trylast=True)  # after -k and -m have chosen: the native run must be among what runs
def pytest_collection_modifyitems(config, items):
    """Where test_float32_isa.py's native run is collected, the float32 selection runs there (at the default
    optimisation level, as users compile) and not again here at level 0."""
    if os.environ.get("SCATTER_JAX_TEST_OPTIMISED") == "1" or not any(
            item.path.name == "test_float32_isa.py" and "native" in item.name for item in items):
        return
    selection = set(FLOAT32_SELECTION)
    kept, dropped = [], []
    for item in items:
        (dropped if f"{item.path.name}::{item.originalname}" in selection else kept).append(item)
    if dropped:
        config.hook.pytest_deselected(items=dropped)
        items[:] = kept
