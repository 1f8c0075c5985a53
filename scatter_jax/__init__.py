"""scatter_jax: a differentiable JAX renderer of light scattering in the atmosphere and in fog.

After Guo, Ren, Zhao and Tang, "Efficient Simulation of Light Scattering Effects in the Atmosphere".
"""

from importlib.metadata import PackageNotFoundError, version

from ._schema import SceneError as SceneError
from .batch import render_batch as render_batch
from .render import render as render
from .render import render_layers as render_layers
from .render import trace_count as trace_count
from .scene import Scene as Scene
from .scene import load_scene as load_scene

try:
    __version__ = version("scatter_jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
