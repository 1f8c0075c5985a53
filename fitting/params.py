"""Fitted parameters: see `scatter_jax.parameters` (names, scene paths, smooth bounds)."""

from scatter_jax.parameters import Parameter as Parameter  # noqa: F401
from scatter_jax.parameters import check_start as check_start  # noqa: F401
from scatter_jax.parameters import colours as colours  # noqa: F401
from scatter_jax.parameters import resolve as resolve  # noqa: F401
from scatter_jax.parameters import scalar_value as scalar_value  # noqa: F401
from scatter_jax.parameters import set_values as set_values  # noqa: F401
