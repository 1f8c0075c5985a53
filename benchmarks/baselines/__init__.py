"""Baselines for the speed-against-error benchmarks (not part of the package).

- `tutorial_marcher`: a straightforward JAX single-scattering marcher as a tutorial writes it (whole
  near–far interval, uniform midpoint samples, an inner march toward the light), same physics as scatter_jax.
- `native_limit`: a fused native loop (numba, parallel, fastmath) of the project's box-fog arithmetic.
- `run_baselines`: measures both against the project in one run and prints / saves JSON.
"""
