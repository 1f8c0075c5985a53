"""`python -m scatter_jax.cli`: the same as `scatter-render`."""

from scatter_jax.cli._render import main

main()
