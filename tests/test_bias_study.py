"""The bias study (issue 16 item 5, examples/bias_single_vs_multiple.py) on a tiny configuration: at τ = 3 the
single-scattering posterior of β and g sits many σ from the truth of a multiple-scattering target, the
multiple-scattering one within 3σ, and the chains' summaries are finite and shaped as the docs' table reads
them."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _study_module():
    spec = importlib.util.spec_from_file_location("bias_single_vs_multiple",
                                                  ROOT / "examples" / "bias_single_vs_multiple.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


# Slow (58–68 s of make test's CPU, the suite's largest single test); `make test-all` runs it.
@pytest.mark.slow
def test_single_scattering_posterior_is_biased_at_tau_3_and_multiple_is_not():
    B = _study_module()
    # Small and short: 6×4 px, 60 steps; β's prior [β/3, 3β] and the target's 8 orders (0.02% from all 32 at
    # τ = 3) keep the multiple-scattering render's orders few.
    # The mode search starts at the truth (the study starts at 0.5β, g 0.3): from there its compass search
    # takes half the iterations (the test 88 s → 62 s, measured beside another job), and the single-scattering
    # model still walks far from it.
    config = B.Config(taus=(3.0,), width=6, height=4, samples=8, walkers=8, steps=60, burn=20, max_steps=60,
                      beta_factor=3.0, target_orders=8, start={"beta": 1.0, "g": 0.6})
    result = B.run_study(config, log=lambda *a: None)
    (case,) = result["cases"]
    assert set(case["models"]) == {"single", "multiple"}
    assert case["target_render"]["orders"] == [config.target_orders]
    single, multiple = case["models"]["single"], case["models"]["multiple"]
    assert single["render"]["scattering"] == "single"
    assert multiple["render"]["scattering"] == "multiple" and multiple["render"]["orders"][0] > 1
    for row in (single, multiple):
        assert row["steps"] == 60 and row["walkers"] == 8
        assert 0.15 < row["acceptance"] < 0.9
        assert row["compilations"] == 1
        for name in ("beta", "g"):
            q = row[name]
            assert np.isfinite(q["mean"]) and q["std"] > 0 and np.isfinite(q["tau"]) and q["ess"] > 0
        assert result["_samples"][(3.0, row["model"])].shape == ((60 - 20) * 8, 2)
    # The truth is far outside the single-scattering posterior, and inside the multiple-scattering one.
    assert abs(single["beta"]["offset_sigma"]) > 10 and abs(single["g"]["offset_sigma"]) > 10
    assert abs(multiple["beta"]["offset_sigma"]) < 3 and abs(multiple["g"]["offset_sigma"]) < 3
    # The table's rows exist for both models.
    assert B.table(result).count("| 3 |") == 2
