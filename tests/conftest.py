"""Shared test setup: float64 enabled at import (scenes choose their own dtype), and a scene loader."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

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
