"""scatter_jax: a differentiable JAX renderer of light scattering in the atmosphere and in fog.

After Guo, Ren, Zhao and Tang, "Efficient Simulation of Light Scattering Effects in the Atmosphere".
"""

from importlib.metadata import PackageNotFoundError, version

from scatter_jax.integrate._pathtrace import pathtrace as pathtrace
from scatter_jax.pipeline._batch import render_batch as render_batch
from scatter_jax.pipeline._render import render as render
from scatter_jax.pipeline._render import render_layers as render_layers
from scatter_jax.pipeline._render import render_metadata as render_metadata
from scatter_jax.pipeline._render import trace_count as trace_count
from scatter_jax.scene._parse import Scene as Scene
from scatter_jax.scene._parse import load_scene as load_scene
from scatter_jax.schema._schema import SceneError as SceneError

try:
    __version__ = version("scatter_jax")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
