"""Multiple scattering, the "lut" method (work in progress: builds nothing yet)."""

from __future__ import annotations


def build(scene, media, options) -> list:
    """The sources this method contributes for the scene's media (a list of multiple.MultipleSource)."""
    return []
